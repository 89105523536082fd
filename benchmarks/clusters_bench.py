"""Benchmark of stage 3's clustering paths on the bundled dataset's Grad-CAM heatmaps at full image size.

Prints: agreement of the exact and the reduced path with the literal per-pixel scikit-learn K-means (same
candidate boxes, IoU >= 0.99 per box), the literal version against itself with another seed (the floor),
median ms per heatmap of each path, and heatmap- vs photo-colour features by the fraction of expressions whose
target gets a candidate with DIoU > 0 among the top 3.

    python benchmarks/clusters_bench.py                 # one expression per target for the literal comparison
    python benchmarks/clusters_bench.py --literal-n 0   # skip the (slow) literal runs
    python benchmarks/clusters_bench.py --parts 336     # accelerated pieces vs their references, A/B, then exit
Heatmaps come from refexp_explain.gradcam.heatmaps with the default HeatmapCache (computed once, then cached).
"""
import argparse, json, os, platform, statistics, sys, time
import numpy as np

from refexp_explain.data import load_dataset, bundled_dataset_path
from refexp_explain.gradcam import heatmaps, HeatmapCache
from refexp_explain.regions import Params, heatmap_colours, active_regions
from refexp_explain.clusters import blur, cluster_mask, feature_colours, cluster_labels, background_of, candidates_from_labels, find_candidates

def iou(a, b):
    ix = max(0, min(a[2], b[2]) - max(a[0], b[0])); iy = max(0, min(a[3], b[3]) - max(a[1], b[1]))
    u = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - ix * iy
    return ix * iy / u if u > 0 else 0.0

def diou(a, b):
    "Distance-IoU: IoU − (centre distance)² / (diagonal of the enclosing box)²."
    cx = lambda r: ((r[0] + r[2]) / 2, (r[1] + r[3]) / 2)
    (ax, ay), (bx, by) = cx(a), cx(b)
    ex = max(a[2], b[2]) - min(a[0], b[0]); ey = max(a[3], b[3]) - min(a[1], b[1])
    return iou(a, b) - ((ax - bx) ** 2 + (ay - by) ** 2) / (ex ** 2 + ey ** 2)

def same_boxes(A, B, thr=0.99):
    "Same number of boxes and a one-to-one matching with IoU >= thr."
    if len(A) != len(B): return False
    free = list(B)
    for a in A:
        j = next((j for j, b in enumerate(free) if iou(a, b) >= thr), None)
        if j is None: return False
        free.pop(j)
    return True

def prepare(cam, params, image=None):
    H = heatmap_colours(cam, params); R = active_regions(H, params); H_g = blur(H, params)
    mask = cluster_mask(H_g, params); colours = feature_colours(H_g, params, image)
    return H, R, H_g, mask, colours

def boxes_by(cam, prep, params):
    "Time the clustering (labels) alone; return (ms, boxes)."
    H, R, H_g, mask, colours = prep
    t, c = time.perf_counter(), time.process_time()
    labels = cluster_labels(colours, mask, R.k, params, H_g)
    ms, cpu = (time.perf_counter() - t) * 1e3, (time.process_time() - c) * 1e3
    return (ms, cpu), [c.box for c in candidates_from_labels(labels, H, params, background_of(labels, mask))]

def stage_split(samples, P):
    "Median CPU ms of each step of the exact path."
    from refexp_explain.clusters import GridKMeans, xy_scale
    T = {}
    def tm(name, f):
        c = time.process_time(); r = f(); T.setdefault(name, []).append((time.process_time() - c) * 1e3); return r
    for s, img, cam in samples:
        H = tm('colour map (gradcam.colormap)', lambda: heatmap_colours(cam, P)); R = tm('stage 2: U, components, K', lambda: active_regions(H, P))
        Hg = tm('blur', lambda: blur(H, P)); M = tm('clustered mask', lambda: cluster_mask(Hg, P))
        G = tm('GridKMeans: block statistics', lambda: GridKMeans(Hg, M, *xy_scale(M.shape, P)))
        init = tm('random init (10 runs)', lambda: G.random_init(R.k, P.n_init, P.seed))
        c, I, n = tm('Lloyd, 10 runs (kernel)', lambda: G.fit(init, P.max_iter, P.tol))
        lab = tm('labels of the best run', lambda: G.labels(c[int(np.argmin(I))]))
        tm('parts, activation, ranking', lambda: candidates_from_labels(lab, H, P, background_of(lab, M)))
        tm('TOTAL find_candidates', lambda: find_candidates(cam, P))
    print(f"CPU ms per step, median over {len(samples)} heatmaps with long side >= 1000 px (load {os.getloadavg()[0]:.1f}):")
    for k, v in T.items(): print(f"  {k:32s} {statistics.median(v):7.1f}")

def parts_ab(samples, P, reps=3):
    """The accelerated pieces of stages 2–3 outside the K-means engine against their plain references, alternating per map
    (which goes first alternates too): the compiled parts labelling vs scikit-image's, and the components of U on the
    mask's bounding box vs OpenCV on the whole mask. Prints ms per pass over the maps (each the mean of `reps` runs)."""
    import cv2
    from refexp_explain.regions import components, warm_mask
    from refexp_explain.clusters import _label_parts, _label_parts_reference, _foreground_window
    def whole(m):
        n, lab, st, _ = cv2.connectedComponentsWithStats(m.view(np.uint8), connectivity=8, ltype=cv2.CV_32S)
        return lab, st[1:]
    T = {}
    def tm(key, f):
        t = time.perf_counter()
        for _ in range(reps): r = f()
        T[key] = T.get(key, 0.0) + (time.perf_counter() - t) / reps
        return r
    for j, (s, img, cam) in enumerate(samples):
        H, R, H_g, mask, colours = prepare(cam, P)
        lab = cluster_labels(colours, mask, R.k, P, H_g) if R.k else np.zeros(mask.shape, np.int32)
        bg = background_of(lab, mask)
        box = _foreground_window(lab, bg) if bg >= 0 else (0, 0) + lab.shape
        if box is None: continue
        win = np.ascontiguousarray(lab[box[0]:box[2], box[1]:box[3]], np.int32)
        Hw = np.ascontiguousarray(H[box[0]:box[2], box[1]:box[3]], np.float32)
        U = warm_mask(H, P.t_h)
        res = {}
        for side in (('fast', 'reference') if j % 2 else ('reference', 'fast')):
            f, c = (_label_parts, components) if side == 'fast' else (_label_parts_reference, whole)
            res[side] = (tm(('parts of the clusters (labelling, stats)', side), lambda: f(win, bg, 8, Hw, P.w_r, P.w_g)),
                         tm(('components of U', side), lambda: c(U)))
        for got, want in zip(res['fast'], res['reference']):
            assert all(np.array_equal(x, y) for x, y in zip(got, want)), s.id
    print(f"{len(samples)} heatmaps, ms per pass over them (mean of {reps}; load {os.getloadavg()[0]:.1f}); same results:")
    for name in dict.fromkeys(k for k, _ in T):
        a, b = T[(name, 'fast')] * 1e3, T[(name, 'reference')] * 1e3
        print(f"  {name:42s} accelerated {a:7.0f}   reference {b:7.0f}   saves {b - a:6.0f}")

def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--literal-n', type=int, default=56, help='heatmaps compared with the literal path (one expression per target, in order); 0: skip')
    ap.add_argument('--reps', type=int, default=3, help='timing repetitions of the fast paths (median taken)')
    ap.add_argument('--samples', type=int, default=0, help='limit the speed and colour comparisons to the first N expressions (0: all)')
    ap.add_argument('--stages', type=int, default=0, help='only print the median CPU ms of each step of find_candidates over the first N heatmaps with a long side >= 1000 px, then exit')
    ap.add_argument('--parts', type=int, default=0, help='only time the accelerated parts labelling and components of U against their references (A/B) over the first N heatmaps, then exit')
    ap.add_argument('--json', default=None, help='also write the figures to this JSON file')
    a = ap.parse_args(argv)
    ds = load_dataset(bundled_dataset_path()); cache = HeatmapCache()
    P = Params()
    print(f"# clusters benchmark — {platform.node()}, {os.cpu_count()} CPUs, load {os.getloadavg()[0]:.1f} at start; Params: paper preset")
    # heatmaps of every expression, at the image's size
    samples = []  # (sample, image, cam)
    t0 = time.perf_counter()
    for iid, info in ds.images.items():
        img = ds.image(iid); ss = [s for s in ds if s.image.id == iid]
        for s, cam in zip(ss, heatmaps(img, [s.expression for s in ss], cache=cache)): samples.append((s, img, cam))
    print(f"heatmaps: {len(samples)} ({time.perf_counter() - t0:.1f} s; cache hits {cache.hits}, misses {cache.misses})")
    if a.parts: return parts_ab(samples[:a.parts], P)
    if a.stages: return stage_split([x for x in samples if max(x[2].shape) >= 1000][:a.stages], P)
    out = {}
    all_samples = samples
    samples = samples[:a.samples] if a.samples else samples
    # 1. exact / reduced / literal on one expression per target
    per_target = list({s.target.id: (s, img, cam) for s, img, cam in all_samples[::-1]}.values())[::-1]
    n = min(a.literal_n, len(per_target)) if a.literal_n > 0 else 0
    rows = []
    for i, (s, img, cam) in enumerate(per_target[:max(n, 0)] if n else []):
        prep = prepare(cam, P)
        te, be = zip(*[boxes_by(cam, prep, P) for _ in range(a.reps)])
        tr, br = zip(*[boxes_by(cam, prep, P.replace(path='reduced')) for _ in range(a.reps)])
        tl, bl = boxes_by(cam, prep, P.replace(path='literal'))
        tl2, bl2 = boxes_by(cam, prep, P.replace(path='literal', seed=1))
        rows.append(dict(id=s.id, shape=cam.shape, k=prep[1].k, active=float(prep[3].mean()), exact_ms=statistics.median(t[0] for t in te), reduced_ms=statistics.median(t[0] for t in tr),
                         literal_ms=tl[0], exact_cpu=statistics.median(t[1] for t in te), reduced_cpu=statistics.median(t[1] for t in tr), literal_cpu=tl[1], exact_ok=same_boxes(be[0], bl), reduced_ok=same_boxes(br[0], bl), floor_ok=same_boxes(bl2, bl),
                         reduced_vs_exact=same_boxes(br[0], be[0]), top1_ok=(be[0][:1] == bl[:1]) or (bool(be[0]) and bool(bl) and iou(be[0][0], bl[0]) >= 0.99),
                         n_boxes=len(bl)))
        r = rows[-1]
        print(f"  {i + 1:2d}/{n} {s.id:40s} {cam.shape[1]}×{cam.shape[0]} K={r['k']} active {r['active']:.2f}  literal {tl[0]:7.0f} ms (cpu {tl[1]:6.0f})  exact {r['exact_ms']:6.1f} ms (cpu {r['exact_cpu']:6.1f}) {'=' if r['exact_ok'] else '≠'}  reduced {r['reduced_ms']:6.1f} ms {'=' if r['reduced_ok'] else '≠'}  literal(seed 1) {'=' if r['floor_ok'] else '≠'}", flush=True)
    if rows:
        big = [r for r in rows if max(r['shape']) >= 1000]
        f = lambda key, rs=rows: statistics.median(r[key] for r in rs)
        rate = lambda key, rs=rows: sum(r[key] for r in rs) / len(rs)
        sp = statistics.median(r['literal_ms'] / r['exact_ms'] for r in rows)
        spr = statistics.median(r['literal_ms'] / r['reduced_ms'] for r in rows)
        out['agreement'] = dict(n=len(rows), exact_vs_literal=rate('exact_ok'), reduced_vs_literal=rate('reduced_ok'), literal_seed0_vs_seed1=rate('floor_ok'),
                                reduced_vs_exact=rate('reduced_vs_exact'), exact_top1_vs_literal=rate('top1_ok'))
        out['speed_ms_clustering'] = dict(literal=f('literal_ms'), exact=f('exact_ms'), reduced=f('reduced_ms'), speedup_exact=sp, speedup_reduced=spr,
                                          n_long_side_ge_1000=len(big), exact_long_side_ge_1000=f('exact_ms', big) if big else None,
                                          literal_long_side_ge_1000=f('literal_ms', big) if big else None)
        print(f"\nagreement on {len(rows)} heatmaps (same boxes, IoU ≥ 0.99 each): exact vs literal {rate('exact_ok'):.1%}, reduced vs literal {rate('reduced_ok'):.1%}, "
              f"literal seed 0 vs seed 1 {rate('floor_ok'):.1%}, reduced vs exact {rate('reduced_vs_exact'):.1%}; same top-1 box exact vs literal {rate('top1_ok'):.1%}")
        print(f"clustering (labels) median ms: literal {f('literal_ms'):.0f}, exact {f('exact_ms'):.1f} (×{sp:.0f} faster, median of ratios), reduced {f('reduced_ms'):.1f} (×{spr:.0f})")
        print(f"clustering (labels) median CPU ms (all threads; less sensitive to other load): literal {f('literal_cpu'):.0f}, exact {f('exact_cpu'):.1f} (×{statistics.median(r['literal_cpu'] / r['exact_cpu'] for r in rows):.0f}), reduced {f('reduced_cpu'):.1f}")
        out['speed_cpu_ms_clustering'] = dict(literal=f('literal_cpu'), exact=f('exact_cpu'), reduced=f('reduced_cpu'))
        if big: print(f"  long side ≥ 1000 px ({len(big)} heatmaps): literal {f('literal_ms', big):.0f}, exact {f('exact_ms', big):.1f}, reduced {f('reduced_ms', big):.1f}")
    # 2. whole find_candidates (stages 2+3) per heatmap, exact and reduced, all expressions
    tt = {'exact': [], 'reduced': []}; tc = {'exact': [], 'reduced': []}
    for s, img, cam in samples:
        for path in tt:
            q = P.replace(path=path); t, c = time.perf_counter(), time.process_time(); find_candidates(cam, q); tt[path].append((time.perf_counter() - t) * 1e3); tc[path].append((time.process_time() - c) * 1e3)
    out['speed_ms_find_candidates'] = {k: statistics.median(v) for k, v in tt.items()}
    out['speed_cpu_ms_find_candidates'] = {k: statistics.median(v) for k, v in tc.items()}
    big = [i for i, (s, img, cam) in enumerate(samples) if max(cam.shape) >= 1000]
    if big: out['speed_ms_find_candidates_long_side_ge_1000'] = {k: statistics.median(v[i] for i in big) for k, v in tt.items()}
    if big: print(f"  long side ≥ 1000 px ({len(big)} heatmaps): exact {out['speed_ms_find_candidates_long_side_ge_1000']['exact']:.1f} ms, reduced {out['speed_ms_find_candidates_long_side_ge_1000']['reduced']:.1f} ms; "
                  f"CPU ms exact {statistics.median(tc['exact'][i] for i in big):.1f}")
    print(f"find_candidates (colour map + stage 2 + stage 3) median ms over {len(samples)} heatmaps: exact {statistics.median(tt['exact']):.1f} (cpu {statistics.median(tc['exact']):.1f}), reduced {statistics.median(tt['reduced']):.1f} (cpu {statistics.median(tc['reduced']):.1f})")
    # 3. heatmap vs photo colours: target among the top 3 (DIoU > 0)
    hit = {'heatmap': [], 'image': []}
    for s, img, cam in samples:
        for feat in hit:
            cands = find_candidates(cam, P.replace(features=feat), image=img)
            hit[feat].append(any(diou(c.box, s.target.box) > 0 for c in cands[:3]))
    out['top3_diou_gt0'] = {k: sum(v) / len(v) for k, v in hit.items()}
    both = sum(a and b for a, b in zip(hit['heatmap'], hit['image'])); only_h = sum(a and not b for a, b in zip(hit['heatmap'], hit['image'])); only_i = sum(b and not a for a, b in zip(hit['heatmap'], hit['image']))
    out['top3_diou_gt0']['discordant_heatmap_only_image_only'] = (only_h, only_i)
    print(f"target with DIoU > 0 in the top 3, {len(samples)} expressions: heatmap colours {out['top3_diou_gt0']['heatmap']:.1%}, photo colours {out['top3_diou_gt0']['image']:.1%} "
          f"(both {both}, heatmap only {only_h}, photo only {only_i})")
    print(f"load at end {os.getloadavg()[0]:.1f}")
    if a.json: json.dump(out, open(a.json, 'w'), indent=1, default=float)

if __name__ == '__main__': main()
