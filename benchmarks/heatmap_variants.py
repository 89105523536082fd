"""Stage-1 variants that reshape the concept scorer's raw Grad-CAM maps (`Design(segments=0)`, 14×14 cells)
before the paper's stages 2–3 (`Params()`), each scored on the whole dataset: hit@1 and hit@3 (S > 0), top-1
IoU >= 0.5, the pointing game, and how many of the expressions have *any* candidate with IoU >= 0.5 (what no
ranking can exceed). The variants:

- `segments` (with --segments; about 6–8 minutes, most of it segmenting): the raw map pooled over the image's
  segments (`concept.refine_cam`, stored at 1/4 as the default is), Felzenszwalb–Huttenlocher at several
  scales and mixes α, their average over scales, and SLIC superpixels; and the default (scale 300, α 0.5)
  against the raw maps on each half of a fixed split of the images (by an MD5 of the image id);

- `gamma G`: the map of cells raised to the power G (a sharper peak; pointwise, so pointing is unchanged);
- `unsharp A/S`: unsharp masking of the cells, max(c + A·(c − blur_S(c)), 0) (narrower warm areas);
- `zoom` (with --zoom; about 2–3 minutes per window setting): a second raw Grad-CAM of the same expression on
  the crop around the first map's warm window (pixels >= a level, widened by a margin), pasted back into
  the first map: 'replace' (the crop's map, scaled to the window's maximum), 'geo' (geometric mean with
  the first map), 'mean' (arithmetic mean). The crop's maps are cached under $REFEXP_CACHE/zoom.

    python benchmarks/heatmap_variants.py [--dataset DIR] [--segments] [--zoom] [--json OUT.json]

With --json the figures are also written to OUT.json (rewritten after every variant, so an interrupted run
keeps the variants it measured): {'settings': …, 'variants': [{'label', 'kind', its parameters, 'hit1', 'hit3',
'iou_top1', 'iou_any', 'pointing', 'candidates', 'n', 'seconds'}, …], 'split': {half: {'n', 'raw', 'default'}}}.
"""
import argparse, json, time
import numpy as np, cv2

def window(v, level, margin, min_frac):
    "The box [x1, y1, x2, y2) around the pixels of `v` >= level, widened by `margin` of its size on each side, at least `min_frac` of the image."
    H, W = v.shape
    ys, xs = np.nonzero(v >= level)
    y1, y2, x1, x2 = ys.min(), ys.max() + 1, xs.min(), xs.max() + 1
    h2, w2 = max((y2 - y1) * (1 + 2 * margin), min_frac * H), max((x2 - x1) * (1 + 2 * margin), min_frac * W)
    cy, cx = (y1 + y2) / 2, (x1 + x2) / 2
    return int(max(0, cx - w2 / 2)), int(max(0, cy - h2 / 2)), int(min(W, cx + w2 / 2)), int(min(H, cy + h2 / 2))

def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--dataset', default=None, help='dataset folder (default: the bundled data/refexp-real)')
    ap.add_argument('--segments', action='store_true', help='also the segment-pooling variants (slow: segments every image several times)')
    ap.add_argument('--zoom', action='store_true', help='also the zoomed second Grad-CAM (slow: new heatmaps of every crop)')
    ap.add_argument('--json', default=None, help='also write the figures to this JSON file (after each variant)')
    a = ap.parse_args(argv)
    from refexp_explain import gradcam, concept
    from refexp_explain.data import load_dataset, bundled_dataset_path
    from refexp_explain.regions import Params
    from refexp_explain.clusters import candidate_boxes
    from refexp_explain.evaluation import Prediction, score_prediction
    from refexp_explain.sweep import cache_heatmaps
    ds = load_dataset(a.dataset or bundled_dataset_path())
    samples, P = list(ds.samples()), Params()
    raw = concept.ConceptScorer(design=concept.Design(segments=0))
    hm = cache_heatmaps(ds, scorer=raw, progress=False, n_jobs=2)
    default = cache_heatmaps(ds, progress=False, n_jobs=2)
    print(f"dataset {ds.name}: {len(samples)} expressions; raw maps: {raw.name} {raw.version}; default: {default.scorer.get('version')}")
    out = {'settings': {'dataset': ds.name, 'n': len(samples), 'raw': f'{raw.name} {raw.version}',
                        'default': default.scorer.get('version'), 'params': 'Params()'}, 'variants': [], 'split': {}}
    def save():
        if a.json: open(a.json, 'w').write(json.dumps(out, indent=1, ensure_ascii=False))
    def numbers(rs):
        S, I, f = [r['scores'] for r in rs], [r['ious'] for r in rs], lambda v: float(np.mean(v))
        return {'hit1': f([len(x) > 0 and x[0] > 0 for x in S]), 'hit3': f([any(v > 0 for v in x[:3]) for x in S]),
                'iou_top1': f([len(x) > 0 and x[0] >= .5 for x in I]), 'iou_any': f([any(v >= .5 for v in x) for x in I]),
                'pointing': f([bool(r['pointing']) for r in rs]), 'candidates': f([len(x) for x in S]), 'n': len(rs)}
    def figures(rs):
        S, I, f = [r['scores'] for r in rs], [r['ious'] for r in rs], np.mean
        return (f"hit@1 {f([len(x) > 0 and x[0] > 0 for x in S]):.3f}  hit@3 {f([any(v > 0 for v in x[:3]) for x in S]):.3f}  "
                f"IoU>=0.5 top-1 {f([len(x) > 0 and x[0] >= .5 for x in I]):.3f}, any {f([any(v >= .5 for v in x) for x in I]):.3f}  "
                f"pointing {f([bool(r['pointing']) for r in rs]):.3f}  candidates {f([len(x) for x in S]):.1f}")
    def report(label, maps, kind, **meta):
        t, rs = time.time(), []
        for s, cam in zip(samples, maps):
            rs.append(score_prediction(Prediction(candidate_boxes(cam, P, image=None), heatmap=cam), s))
        print(f"{label:34s} {figures(rs)}  ({time.time() - t:.0f} s)", flush=True)
        out['variants'].append({'label': label, 'kind': kind, **meta, **numbers(rs), 'seconds': round(time.time() - t, 1)})
        save()
        return rs

    up = lambda c, s: gradcam.upsample_cam(c, hm.sizes[s.id])
    r_raw = report('raw maps (segments=0)', (hm.cam(s.id) for s in samples), 'raw')
    r_def = report('default (segments 300, α 0.5)', (default.cam(s.id) for s in samples), 'default')
    for g in (1.5, 2, 3):
        report(f'gamma {g}', (up(hm.cells[s.id] ** g, s) for s in samples), 'gamma', gamma=g)
    for amount in (0.5, 1, 2):
        for sigma in (1, 2):
            def f(c, amount=amount, sigma=sigma):
                return np.maximum(c + amount * (c - cv2.GaussianBlur(c, (0, 0), sigma, borderType=cv2.BORDER_REPLICATE)), 0)
            report(f'unsharp {amount}/{sigma} cells', (up(f(hm.cells[s.id]), s) for s in samples), 'unsharp', amount=amount, sigma=sigma)
    if not (a.segments or a.zoom): return
    images = {s.image.id: ds.image(s.image.id) for s in samples}  # decoded once, for both parts
    if a.segments:
        import hashlib
        from skimage.segmentation import slic
        half = np.array([int(hashlib.md5(s.image.id.encode()).hexdigest(), 16) % 2 for s in samples])
        for h in (0, 1):
            sel = lambda rs: [r for r, k in zip(rs, half) if k == h]
            print(f"split half {h} ({(half == h).sum()} expressions): raw {figures(sel(r_raw))}\n{'':22s}default {figures(sel(r_def))}")
            out['split'][str(h)] = {'n': int((half == h).sum()), 'raw': numbers(sel(r_raw)), 'default': numbers(sel(r_def))}
        save()
        t = time.time()
        labels = {k: {sc: concept.image_segments(im, sc) for sc in (100, 300, 1000, 3000)} for k, im in images.items()}
        for k, im in images.items(): labels[k].update({f'slic{n}': slic(im, n_segments=n, compactness=10, start_label=0) for n in (100, 200, 400)})
        print(f"segmented {len(images)} images at 4 scales and 3 SLIC sizes: {time.time() - t:.0f} s")
        pooled = lambda s, key, mix: gradcam.upsample_cam(concept.refine_cam(hm.cells[s.id], labels[s.image.id][key], mix, 4), hm.sizes[s.id])
        for sc in (100, 300, 1000, 3000):
            for mix in (0.3, 0.5, 0.7, 1.0):
                report(f'segments {sc}, α {mix}', (pooled(s, sc, mix) for s in samples), 'segments', scales=[sc], mix=mix)
        for scales in ((100, 300, 1000), (300, 1000, 3000)):
            for mix in (0.5, 0.7):
                report(f'segments {"+".join(map(str, scales))}, α {mix}', (sum(pooled(s, sc, mix) for sc in scales) / len(scales) for s in samples),
                       'segments', scales=list(scales), mix=mix)
        for n in (100, 200, 400):
            for mix in (0.5, 1.0): report(f'SLIC {n}, α {mix}', (pooled(s, f'slic{n}', mix) for s in samples), 'slic', superpixels=n, mix=mix)
    if not a.zoom: return
    cache = gradcam.HeatmapCache(gradcam.HeatmapCache().root / 'zoom')
    for level, margin, min_frac in ((0.5, 0.25, 0.3), (0.3, 0.15, 0.3)):
        maps, t = {m: [] for m in ('replace', 'geo', 'mean')}, time.time()
        for s in samples:
            v0, image = hm.cam(s.id), images[s.image.id]
            x1, y1, x2, y2 = window(v0, level, margin, min_frac)
            v1 = gradcam.heatmap(np.ascontiguousarray(image[y1:y2, x1:x2]), s.expression, raw, cache)
            inner = v0[y1:y2, x1:x2]
            for m, paste in (('replace', v1 * inner.max()), ('geo', np.sqrt(v1 * inner)), ('mean', (v1 * inner.max() + inner) / 2)):
                out = v0.copy(); out[y1:y2, x1:x2] = paste
                maps[m].append((out - out.min()) / max(float(out.max() - out.min()), 1e-6))
        print(f"zoom windows at level {level}, margin {margin}, at least {min_frac} of each side: heatmaps {time.time() - t:.0f} s")
        for m, ms in maps.items(): report(f'zoom {level}/{margin} {m}', ms, 'zoom', level=level, margin=margin, paste=m)

if __name__ == '__main__': main()
