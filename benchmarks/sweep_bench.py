"""Speed of the sweep engine and of the explorer's updates, from a warm heatmap cache.

    python benchmarks/sweep_bench.py [--dataset data/refexp-real] [--n-jobs 2] [--settings 100]
    python benchmarks/sweep_bench.py --old /work/wt-pre [--rounds 2] [--json OUT.json]   # A/B: old and new alternating

Targets (issue 6): one setting over data/refexp-real from a warm cache ≤ 5 s on 2 cores; a 100-setting grid
≤ 3 minutes; the explorer's single-sample update ≤ 1 s and its dataset panel ≤ 5 s. The heatmaps are read from
the cache ($REFEXP_CACHE, else ~/.cache/refexp-explain); the first run fills it (minutes) and says so.
The machine's load average is printed with the figures: other work on the machine slows them down.

With `--old DIR` (a checkout of the base commit), each round runs the old code (DIR first on PYTHONPATH) and this
checkout, each in a fresh process, one after the other, and prints every figure of both side by side: timings drift
with the machine's load, so compare the columns of one run. `--json` writes the figures (`nbs/experiments` prints its
tables from such a file).
"""
import argparse, json, os, statistics, subprocess, sys, time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--dataset', default=None, help='dataset folder (default: the bundled data/refexp-real)')
    ap.add_argument('--n-jobs', type=int, default=2, help='joblib worker processes (default 2)')
    ap.add_argument('--settings', type=int, default=100, choices=(25, 50, 100), help='size of the grid (default 100)')
    ap.add_argument('--repeat', type=int, default=3, help='timed repetitions of the one-setting sweep (default 3)')
    ap.add_argument('--grid', default='shared', choices=('shared', 'kmeans'),
                    help="'shared': T_h × w_r × min_area (settings share K-means through the label memo); "
                         "'kmeans': T_h × T_m × kernel (most settings need their own K-means)")
    ap.add_argument('--threads', type=int, default=None,
                    help="the dataset panel's threads (default: the explorer's, the CPU count, at most 4)")
    ap.add_argument('--skip', default='', help="comma-separated parts to skip: one, grid, explorer")
    ap.add_argument('--old', default=None, help='folder of the old code: run it and this checkout alternating')
    ap.add_argument('--rounds', type=int, default=1, help='with --old: how many times to run old and new')
    ap.add_argument('--json', default=None, help='write the figures to this file')
    ap.add_argument('--child', action='store_true', help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.old: return ab(a, argv if argv is not None else sys.argv[1:])
    figs = run(a)
    if a.child: print(json.dumps(figs))
    elif a.json: Path(a.json).write_text(json.dumps(figs, indent=1))

def run(a)->dict:
    "Run the benchmark in this process, printing each figure; the figures (seconds) by name."
    from refexp_explain.evaluation import default_workers
    if a.threads is None: a.threads = default_workers()
    import numpy as np
    from refexp_explain.data import load_dataset, bundled_dataset_path
    from refexp_explain.sweep import cache_heatmaps, sweep
    ds = load_dataset(a.dataset or bundled_dataset_path())
    print(f"dataset {ds.name}: {len(ds.images)} images, {len(ds)} expressions; n_jobs={a.n_jobs}; cpus={os.cpu_count()}; "
          f"load average at start {os.getloadavg()[0]:.2f}")
    figs = {'load at start': os.getloadavg()[0]}
    t = time.perf_counter()
    hm = cache_heatmaps(ds, n_jobs=a.n_jobs, progress=False)
    dt = time.perf_counter() - t
    print(f"heatmaps: {len(hm)} maps in {dt:.1f} s ({hm.hits} read from the cache, {hm.misses} computed)")
    if hm.misses:
        t = time.perf_counter()
        hm = cache_heatmaps(ds, n_jobs=a.n_jobs, progress=False)
        dt = time.perf_counter() - t
        print(f"heatmaps again, warm cache: {dt:.1f} s ({hm.misses} computed)")
    figs['heatmaps from the warm cache'] = dt
    skip = set(filter(None, a.skip.split(',')))
    if 'one' not in skip: run_one(a, ds, hm, sweep, figs)
    if 'grid' not in skip: run_grid(a, ds, hm, sweep, np, figs)
    if 'explorer' not in skip: run_explorer(a, ds, hm, np, figs)
    figs['load at end'] = os.getloadavg()[0]
    print(f"load average at end {os.getloadavg()[0]:.2f} (1 min), {os.getloadavg()[1]:.2f} (5 min)")
    return figs

def run_one(a, ds, hm, sweep, figs):
    "One setting over the whole dataset: the first call also starts the worker processes."
    times = []
    for i in range(a.repeat + 1):
        t = time.perf_counter()
        tab = sweep(ds, [{}], heatmaps=hm, n_jobs=a.n_jobs, progress=False)
        times.append(time.perf_counter() - t)
    figs['one setting, first call'] = times[0]
    if len(times) > 1: figs['one setting, median of the others'] = statistics.median(times[1:])
    print(f"one setting (Params()), {len(ds)} expressions: first call {times[0]:.2f} s (starts the workers)" +
          (f", then median {statistics.median(times[1:]):.2f} s, best {min(times[1:]):.2f} s" if len(times) > 1 else '')
          + "  [target ≤ 5 s]", flush=True)
    print(tab[['difficulty', 'n', 'hit@1', 'hit@3', 'none', 'mean_S', 'candidates']].to_string(index=False), flush=True)

def run_grid(a, ds, hm, sweep, np, figs):
    "The grid: 5 × 5 × 4 = 100 settings (or 25 / 50)."
    if a.grid == 'shared':
        grid = {'t_h': [0.7, 0.8, 0.85, 0.9, 0.95], 'w_r': [0.3, 0.5, 0.7, 0.85, 1.0],
                'min_area': [50, 150, 400, 1000][: a.settings // 25]}
    else:
        grid = {'t_h': [0.7, 0.8, 0.85, 0.9, 0.95], 't_m': [0.3, 0.4, 0.5, 0.6, 0.7],
                'kernel': [5, 11, 21, 31][: a.settings // 25]}
    n = int(np.prod([len(v) for v in grid.values()]))
    t = time.perf_counter()
    big = sweep(ds, grid, heatmaps=hm, n_jobs=a.n_jobs, progress=False)
    dt = time.perf_counter() - t
    figs[f'grid of {n} settings'] = dt
    print(f"grid of {n} settings × {len(ds)} expressions: {dt:.1f} s ({dt / n:.2f} s per setting)  [target ≤ 180 s for 100]")
    best = big[big.difficulty == 'all'].sort_values('hit@3', ascending=False).head(3)
    print("best settings by hit@3:\n" + best[list(grid) + ['hit@1', 'hit@3', 'mean_S', 'candidates']].to_string(index=False),
          flush=True)

def run_explorer(a, ds, hm, np, figs):
    "The explorer: one sample's update (stages + four PNG panels) and the dataset panel."
    from refexp_explain.regions import Params
    from refexp_explain.sweep import select_samples, sample_view, render_sample, dataset_table, outcome_bars, LabelMemo
    samples = select_samples(ds)
    rng = np.random.default_rng(0)
    upd = []
    for i in rng.choice(len(samples), size=min(30, len(samples)), replace=False):
        s = samples[int(i)]
        img = ds.image(s.image.id)
        p = Params(t_h=float(rng.choice([0.7, 0.8, 0.9])), kernel=int(rng.choice([5, 11, 21])))
        t = time.perf_counter()
        render_sample(sample_view(hm.cam(s.id), s, p), img)
        upd.append(time.perf_counter() - t)
    figs["explorer, one sample's update (median)"] = statistics.median(upd)
    print(f"explorer, one sample's update (30 samples, image decoded beforehand): median {1000 * statistics.median(upd):.0f} ms, "
          f"max {1000 * max(upd):.0f} ms  [target ≤ 1 s]")
    for threads in sorted({1, a.threads}):  # the explorer's default: the CPU count, at most 4
        memo = LabelMemo(1e9)
        for what, p in (('new K-means (first view)', Params()), ('T_h moved (K-means shared where K is unchanged)', Params(t_h=0.85)),
                        ('w_r moved (K-means shared)', Params(t_h=0.85, w_r=0.5, w_g=0.5))):
            t = time.perf_counter()
            outcome_bars(dataset_table(samples, hm, p, n_jobs=1, memo=memo, threads=threads))
            dt = time.perf_counter() - t
            figs[f"explorer, dataset panel, {threads} thread{'s' * (threads > 1)}, {what.split(' (')[0]}"] = dt
            print(f"explorer, dataset panel ({len(samples)} expressions, {threads} thread{'s' * (threads > 1)}), {what}: "
                  f"{dt:.2f} s  [target ≤ 5 s]", flush=True)
    t = time.perf_counter()
    dataset_table(samples, hm, Params(t_m=0.45), n_jobs=a.n_jobs)
    dt = time.perf_counter() - t
    figs[f"explorer, dataset panel, n_jobs={a.n_jobs}, new K-means"] = dt
    print(f"explorer, dataset panel with n_jobs={a.n_jobs}, new K-means: {dt:.2f} s", flush=True)

def ab(a, argv:list):
    "Old and new code alternating, each in a fresh process; a table of every figure, old beside new."
    drop = {'--old', '--rounds', '--json'}
    args, skip = [], False
    for x in argv:
        if skip: skip = False
        elif x.split('=')[0] in drop: skip = '=' not in x
        else: args.append(x)
    versions = [('old', Path(a.old).resolve()), ('new', ROOT)]
    out = {name: [] for name, _ in versions}
    for _ in range(a.rounds):
        for name, code in versions:
            env = dict(os.environ, PYTHONPATH=str(code))
            p = subprocess.run([sys.executable, __file__, '--child', *args], capture_output=True, text=True, env=env)
            if p.returncode != 0: sys.exit(f"{code}: child failed:\n{p.stderr[-3000:]}")
            out[name].append(json.loads(p.stdout.strip().splitlines()[-1]))
            print(f"{name} round {len(out[name])} done (load {out[name][-1]['load at end']:.1f})", flush=True)
    names = list(out['new'][0])
    w = max(map(len, names))
    cols = [f"{v} {i + 1}" for i in range(a.rounds) for v in out]
    print(f"seconds; old = {a.old}, new = {ROOT}; rounds alternate old, new")
    print(f"{'figure':{w}s} " + ' '.join(f"{c:>8s}" for c in cols) + f" {'old med':>8s} {'new med':>8s}")
    for n in names:
        vals = [out[v][i].get(n, float('nan')) for i in range(a.rounds) for v in out]
        med = [statistics.median(r.get(n, float('nan')) for r in out[v]) for v in out]
        print(f"{n:{w}s} " + ' '.join(f"{x:8.2f}" for x in vals) + ' ' + ' '.join(f"{x:8.2f}" for x in med))
    if a.json: Path(a.json).write_text(json.dumps(dict(old=str(a.old), new=str(ROOT), runs=out), indent=1))

if __name__ == '__main__': sys.exit(main())
