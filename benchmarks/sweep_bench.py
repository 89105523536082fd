"""Speed of the sweep engine and of the explorer's updates, from a warm heatmap cache.

    python benchmarks/sweep_bench.py [--dataset data/refexp-real] [--n-jobs 2] [--settings 100]

Targets (issue 6): one setting over data/refexp-real from a warm cache ≤ 5 s on 2 cores; a 100-setting grid
≤ 3 minutes; the explorer's single-sample update ≤ 1 s and its dataset panel ≤ 5 s. The heatmaps are read from
the cache ($REFEXP_CACHE, else ~/.cache/refexp-explain); the first run fills it (minutes) and says so.
The machine's load average is printed with the figures: other work on the machine slows them down.
"""
import argparse, os, statistics, sys, time
from pathlib import Path

def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--dataset', default=None, help='dataset folder (default: the bundled data/refexp-real)')
    ap.add_argument('--n-jobs', type=int, default=2, help='joblib worker processes (default 2)')
    ap.add_argument('--settings', type=int, default=100, choices=(25, 50, 100), help='size of the grid (default 100)')
    ap.add_argument('--repeat', type=int, default=3, help='timed repetitions of the one-setting sweep (default 3)')
    ap.add_argument('--grid', default='shared', choices=('shared', 'kmeans'),
                    help="'shared': T_h × w_r × min_area (settings share K-means through the label memo); "
                         "'kmeans': T_h × T_m × kernel (most settings need their own K-means)")
    ap.add_argument('--threads', type=int, default=None, help="the dataset panel's threads (default: the explorer's, the CPU count, at most 4)")
    ap.add_argument('--skip', default='', help="comma-separated parts to skip: one, grid, explorer")
    a = ap.parse_args(argv)
    from refexp_explain.evaluation import default_workers
    if a.threads is None: a.threads = default_workers()
    import numpy as np
    from refexp_explain.data import load_dataset, bundled_dataset_path
    from refexp_explain.regions import Params
    from refexp_explain.sweep import cache_heatmaps, sweep
    ds = load_dataset(a.dataset or bundled_dataset_path())
    print(f"dataset {ds.name}: {len(ds.images)} images, {len(ds)} expressions; n_jobs={a.n_jobs}; cpus={os.cpu_count()}; "
          f"load average at start {os.getloadavg()[0]:.2f}")

    t = time.perf_counter(); hm = cache_heatmaps(ds, n_jobs=a.n_jobs, progress=False); dt = time.perf_counter() - t
    print(f"heatmaps: {len(hm)} maps in {dt:.1f} s ({hm.hits} read from the cache, {hm.misses} computed)")
    if hm.misses:
        t = time.perf_counter(); hm = cache_heatmaps(ds, n_jobs=a.n_jobs, progress=False); dt = time.perf_counter() - t
        print(f"heatmaps again, warm cache: {dt:.1f} s ({hm.misses} computed)")

    skip = set(filter(None, a.skip.split(',')))
    # one setting over the whole dataset: the first call also starts the worker processes
    times = []
    if 'one' in skip: a.repeat = -1
    for i in range(a.repeat + 1):
        t = time.perf_counter(); tab = sweep(ds, [{}], heatmaps=hm, n_jobs=a.n_jobs, progress=False); times.append(time.perf_counter() - t)
    if times:
        print(f"one setting (Params()), {len(ds)} expressions: first call {times[0]:.2f} s (starts the workers)" +
              (f", then median {statistics.median(times[1:]):.2f} s, best {min(times[1:]):.2f} s" if len(times) > 1 else '') + "  [target ≤ 5 s]", flush=True)
        print(tab[['difficulty', 'n', 'hit@1', 'hit@3', 'none', 'mean_S', 'candidates']].to_string(index=False), flush=True)
    if 'grid' not in skip: run_grid(a, ds, hm, sweep, np)
    if 'explorer' not in skip: run_explorer(a, ds, hm, np)
    print(f"load average at end {os.getloadavg()[0]:.2f} (1 min), {os.getloadavg()[1]:.2f} (5 min)")

def run_grid(a, ds, hm, sweep, np):
    # the grid: 5 × 5 × 4 = 100 settings (or 25 / 50)
    if a.grid == 'shared': grid = {'t_h': [0.7, 0.8, 0.85, 0.9, 0.95], 'w_r': [0.3, 0.5, 0.7, 0.85, 1.0], 'min_area': [50, 150, 400, 1000][: a.settings // 25]}
    else: grid = {'t_h': [0.7, 0.8, 0.85, 0.9, 0.95], 't_m': [0.3, 0.4, 0.5, 0.6, 0.7], 'kernel': [5, 11, 21, 31][: a.settings // 25]}
    n = int(np.prod([len(v) for v in grid.values()]))
    t = time.perf_counter(); big = sweep(ds, grid, heatmaps=hm, n_jobs=a.n_jobs, progress=False); dt = time.perf_counter() - t
    print(f"grid of {n} settings × {len(ds)} expressions: {dt:.1f} s ({dt / n:.2f} s per setting)  [target ≤ 180 s for 100]")
    best = big[big.difficulty == 'all'].sort_values('hit@3', ascending=False).head(3)
    print("best settings by hit@3:\n" + best[list(grid) + ['hit@1', 'hit@3', 'mean_S', 'candidates']].to_string(index=False), flush=True)

def run_explorer(a, ds, hm, np):
    from refexp_explain.regions import Params
    from refexp_explain.sweep import select_samples, sample_view, render_sample, dataset_table, outcome_bars, LabelMemo
    # the explorer: one sample's update (stages + four PNG panels) and the dataset panel
    samples = select_samples(ds)
    rng = np.random.default_rng(0)
    upd = []
    for i in rng.choice(len(samples), size=min(30, len(samples)), replace=False):
        s = samples[int(i)]
        img = ds.image(s.image.id)
        p = Params(t_h=float(rng.choice([0.7, 0.8, 0.9])), kernel=int(rng.choice([5, 11, 21])))
        t = time.perf_counter(); v = sample_view(hm.cam(s.id), s, p); render_sample(v, img); upd.append(time.perf_counter() - t)
    print(f"explorer, one sample's update (30 samples, image decoded beforehand): median {1000 * statistics.median(upd):.0f} ms, "
          f"max {1000 * max(upd):.0f} ms  [target ≤ 1 s]")
    for threads in sorted({1, a.threads}):  # the explorer's default: the CPU count, at most 4
        memo = LabelMemo(1e9)
        for what, p in (('new K-means (first view)', Params()), ('T_h moved (K-means shared where K is unchanged)', Params(t_h=0.85)),
                        ('w_r moved (K-means shared)', Params(t_h=0.85, w_r=0.5, w_g=0.5))):
            t = time.perf_counter(); tb = dataset_table(samples, hm, p, n_jobs=1, memo=memo, threads=threads); outcome_bars(tb); dt = time.perf_counter() - t
            print(f"explorer, dataset panel ({len(samples)} expressions, {threads} thread{'s' * (threads > 1)}), {what}: {dt:.2f} s  [target ≤ 5 s]", flush=True)
    t = time.perf_counter(); tb = dataset_table(samples, hm, Params(t_m=0.45), n_jobs=a.n_jobs); dt = time.perf_counter() - t
    print(f"explorer, dataset panel with n_jobs={a.n_jobs}, new K-means: {dt:.2f} s", flush=True)

if __name__ == '__main__': sys.exit(main())
