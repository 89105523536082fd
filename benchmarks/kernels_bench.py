"""Stage 1's compiled kernels (refexp_explain._kernels) against their plain references, A/B in one run.

For the bundled benchmark's maps, per pass over the dataset (336 maps; 35 photos for the segmentation):
  warm       regions.warm_mask (compiled) vs regions.warm_mask_reference (NumPy), at T_h 0.9 on every map's colours;
  upsample   gradcam.upsample_cam (compiled) vs gradcam.upsample_reference (PyTorch interpolate + min–max);
  segments   concept.felzenszwalb (compiled) vs skimage.segmentation.felzenszwalb, on every photo (--photos N).
Each pair alternates over --rounds rounds; the median seconds per pass, the saving, and whether the outputs agree are
printed. A kernel earns its place when it saves more than about 10 ms per pass (issue 21).

    python benchmarks/kernels_bench.py [--rounds 7] [--photos 35] [--threads 2]
The stored maps come from the heatmap cache ($REFEXP_CACHE); the first run fills it (minutes).
"""
import argparse, os, statistics, time
import numpy as np

def timed(f, *args):
    t = time.perf_counter()
    out = f(*args)
    return time.perf_counter() - t, out

def ab(name, fast, ref, items, rounds, agree):
    "Alternate the two versions over the items `rounds` times: (median s per pass of each, whether outputs agree)."
    tf, tr, ok = [], [], True
    for r in range(rounds):  # the order alternates: the first of a round pays for fresh memory
        if r % 2 == 0:
            a = [timed(fast, *it) for it in items]
            b = [timed(ref, *it) for it in items]
        else:
            b = [timed(ref, *it) for it in items]
            a = [timed(fast, *it) for it in items]
        tf.append(sum(t for t, _ in a))
        tr.append(sum(t for t, _ in b))
        ok = ok and all(agree(x, y) for (_, x), (_, y) in zip(a, b))
    f, r = statistics.median(tf), statistics.median(tr)
    print(f"{name:9s} {len(items):4d} items  compiled {f * 1e3:8.1f} ms  reference {r * 1e3:8.1f} ms  "
          f"saves {(r - f) * 1e3:8.1f} ms/pass  agree={ok}")

def main():
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--rounds', type=int, default=7)
    ap.add_argument('--photos', type=int, default=35, help='photos segmented per pass (0: skip)')
    ap.add_argument('--threads', type=int, default=2)
    a = ap.parse_args()
    import torch
    torch.set_num_threads(a.threads)
    from refexp_explain.data import load_dataset, bundled_dataset_path
    from refexp_explain import gradcam, concept
    from refexp_explain.sweep import cache_heatmaps
    ds = load_dataset(bundled_dataset_path())
    hm = cache_heatmaps(ds, progress=False)
    ids = [s.id for s in ds]
    cells = [(hm.cells[i], hm.sizes[i]) for i in ids]
    print(f"load average {os.getloadavg()[0]:.1f}; {len(ids)} maps, {a.rounds} rounds, {a.threads} threads")
    close = lambda x, y: np.abs(x - y).max() <= 2.4e-7
    ab('upsample', gradcam.upsample_cam, lambda c, s: gradcam.upsample_reference(c[None], s)[0], cells, a.rounds, close)
    full = [(gradcam.colormap(gradcam.upsample_cam(c, s)), 0.9) for c, s in cells]
    same = lambda x, y: np.array_equal(x, y)
    from refexp_explain.regions import warm_mask, warm_mask_reference
    ab('warm', warm_mask, warm_mask_reference, full, a.rounds, same)
    if a.photos:
        from skimage.segmentation import felzenszwalb as reference
        photos = [(ds.image(i), 300., 0.8, 50) for i in list(ds.images)[:a.photos]]  # all at most 1024 px a side
        ab('segments', concept.felzenszwalb, reference, photos, max(1, a.rounds - 2), same)

if __name__ == '__main__': main()
