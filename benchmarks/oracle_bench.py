"""How well could any h×w heatmap do? The paper's stages 2–3 run on an *oracle* map: each target's own box,
area-resampled to the heatmap's grid of cells (the fraction of each cell the box covers, scaled to max 1) and
upsampled to the image as a Grad-CAM map is. Prints, per grid size, the share of expressions whose top-1
candidate has IoU >= 0.5 with the target (issue 5's goal for the method: 0.20), overall and for targets under
2 % of the image; hit@1 and hit@3 (S > 0) of the oracle; and, for the default method's maps (read from the
heatmap cache; computed there first if missing), how the top-1 boxes that find the target (S > 0) but miss
IoU 0.5 compare in area with the target.

    python benchmarks/oracle_bench.py [--dataset DIR] [--grids 14,20,28] [--no-method] [--raw] [--json OUT.json]
"""
import argparse, json
import numpy as np, cv2

def oracle_cells(box, size, g):
    "The target box as a g×g map of cells: the fraction of each cell it covers, scaled to max 1."
    w, h = size
    m = np.zeros((h, w), np.float32)
    x1, y1, x2, y2 = [int(round(v)) for v in box]
    m[y1:y2, x1:x2] = 1
    cells = cv2.resize(m, (g, g), interpolation=cv2.INTER_AREA)
    return cells / cells.max()

def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--dataset', default=None, help='dataset folder (default: the bundled data/refexp-real)')
    ap.add_argument('--grids', default='14,20,28', help='grid sizes (cells per side) to try; the default scorer has 14 at 448 px')
    ap.add_argument('--no-method', action='store_true', help="skip the default method's boxes (no heatmaps needed)")
    ap.add_argument('--raw', action='store_true', help='also the method on the raw maps (`Design(segments=0)`, no segment pooling)')
    ap.add_argument('--json', default=None, help='also write the figures to this JSON file')
    a = ap.parse_args(argv)
    from refexp_explain.data import load_dataset, bundled_dataset_path
    from refexp_explain.regions import Params
    from refexp_explain.clusters import candidate_boxes
    from refexp_explain.evaluation import iou, diou
    ds = load_dataset(a.dataset or bundled_dataset_path())
    samples, p = list(ds.samples()), Params()
    area = {s.id: (s.target.box[2] - s.target.box[0]) * (s.target.box[3] - s.target.box[1]) / (s.image.width * s.image.height) for s in samples}
    small = np.array([area[s.id] < 0.02 for s in samples])
    print(f"dataset {ds.name}: {len(samples)} expressions of {len(ds.targets)} targets; {small.sum()} expressions name a target under 2 % of the image")
    out = {'settings': {'dataset': ds.name, 'n': len(samples), 'targets': len(ds.targets), 'n_small': int(small.sum()),
                        'target_area_median': float(np.median([area[s.id] for s in samples])), 'params': 'Params()'},
           'oracle': {}, 'methods': {}}
    def save():
        if a.json: open(a.json, 'w').write(json.dumps(out, indent=1, ensure_ascii=False))
    for g in map(int, a.grids.split(',')):
        per_target = {}
        for s in samples:  # the oracle map depends on the target only
            if s.target.id in per_target: continue
            box = [float(v) for v in s.target.box]
            b = candidate_boxes(oracle_cells(box, (s.image.width, s.image.height), g), p, size=(s.image.height, s.image.width))
            S = np.atleast_1d(diou(b, box)) if b else np.zeros(0)
            per_target[s.target.id] = (bool(b) and float(np.atleast_1d(iou(b[:1], box))[0]) >= 0.5,
                                       bool(len(S)) and S[0] > 0, bool((S[:3] > 0).any()))
        r = np.array([per_target[s.target.id] for s in samples])
        print(f"{g}×{g} oracle: top-1 IoU >= 0.5 {r[:, 0].mean():.3f} ({r[:, 0].sum()} of {len(r)}); targets < 2 %: {r[small, 0].mean():.3f}, "
              f"others {r[~small, 0].mean():.3f}; hit@1 {r[:, 1].mean():.3f}, hit@3 {r[:, 2].mean():.3f}")
        out['oracle'][str(g)] = {'iou_top1': float(r[:, 0].mean()), 'n_iou_top1': int(r[:, 0].sum()), 'small': float(r[small, 0].mean()),
                                 'others': float(r[~small, 0].mean()), 'hit1': float(r[:, 1].mean()), 'hit3': float(r[:, 2].mean())}
    if a.no_method: return save()
    from refexp_explain import gradcam, concept
    from refexp_explain.sweep import cache_heatmaps
    methods = {'default method (Params())': cache_heatmaps(ds, progress=False)}
    if a.raw: methods['raw maps (segments=0)'] = cache_heatmaps(ds, scorer=concept.ConceptScorer(design=concept.Design(segments=0)), progress=False)
    for label, hm in methods.items(): out['methods'][label] = method_figures(label, ds, hm, area)
    save()

def method_figures(label, ds, hm, area):
    "Top-1 IoU >= 0.5 of the method on maps `hm` (overall, small / other targets, any candidate), and its near-miss boxes' areas."
    from refexp_explain.sweep import sweep_records
    df = sweep_records(ds, [{}], heatmaps=hm, n_jobs=2, progress=False)
    by_id = {s.id: s for s in ds.samples()}
    ratio, ok, anyc = [], [], []
    for _, rec in df.iterrows():
        anyc.append(bool(rec['candidates']) and max(rec['ious']) >= 0.5)
        if not rec['candidates']: ok.append(False); continue
        ok.append(rec['ious'][0] >= 0.5)
        if rec['scores'][0] > 0 and rec['ious'][0] < 0.5:
            b, s = rec['candidates'][0], by_id[rec['sample']]
            ratio.append((b[2] - b[0]) * (b[3] - b[1]) / (area[s.id] * s.image.width * s.image.height))
    ok, ratio = np.array(ok), np.array(ratio)
    sm = np.array([area[sid] < 0.02 for sid in df['sample']])
    print(f"{label}: top-1 IoU >= 0.5 {ok.mean():.3f} ({ok.sum()}); targets < 2 %: {ok[sm].mean():.3f}, others {ok[~sm].mean():.3f}; "
          f"any candidate {np.mean(anyc):.3f}")
    print(f"its top-1 boxes with S > 0 but IoU < 0.5: {len(ratio)}; box area / target area median {np.median(ratio):.2f} "
          f"(quartiles {np.percentile(ratio, 25):.2f}, {np.percentile(ratio, 75):.2f}); larger than the target: {(ratio > 1).mean():.0%}")
    return {'iou_top1': float(ok.mean()), 'n_iou_top1': int(ok.sum()), 'small': float(ok[sm].mean()), 'others': float(ok[~sm].mean()),
            'n_small': int(ok[sm].sum()), 'n_others': int(ok[~sm].sum()), 'iou_any': float(np.mean(anyc)), 'near_misses': len(ratio),
            'near_miss_area_median': float(np.median(ratio)), 'near_miss_area_quartiles': [float(np.percentile(ratio, q)) for q in (25, 75)],
            'near_miss_larger': float((ratio > 1).mean())}

if __name__ == '__main__': main()
