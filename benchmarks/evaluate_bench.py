"""Benchmark the full evaluation (refexp_explain.evaluation.evaluate) on a dataset: quality and speed.

Quality: hit@1, hit@3 (S > 0 among the top 3), none, pointing game and top-1 IoU >= 0.5, overall and by difficulty,
for the paper's method (gradcam) beside the reference methods centre and random.
Speed: the gradcam evaluation is timed twice, each in a fresh Python process so that the model load counts:
  cold = an empty heatmap cache (a new temporary REFEXP_CACHE folder), warm = the same folder again.
Reported: the process wall time (imports, model load, evaluation), its CPU time (all threads), evaluate()'s own wall
time, and the load average (the machine is shared: compare CPU time when it is busy).
Targets of the issue: cold <= 180 s and warm <= 15 s on 2 cores.

With --splits FILE (e.g. ../shared/data/refexp-real/splits.json: image ids under 'tune' and 'report'), the figures are also
printed for each half of the images.

Usage: python benchmarks/evaluate_bench.py [DATASET] [--threads N] [--jobs N] [--images N] [--save DIR] [--json OUT.json] [--cache DIR [--warm-only]] [--splits FILE]
"""
import argparse, json, os, subprocess, sys, tempfile, time
from pathlib import Path

COLS = ['n', 'hit@1', 'hit@3', 'none', 'pointing', 'iou@0.5', 'mean_S']

def child(args):
    "Run one gradcam evaluation in this (fresh) process and print its figures as JSON on the last line."
    t0 = time.perf_counter()
    import torch
    torch.set_num_threads(args.threads)
    from refexp_explain.data import load_dataset, bundled_dataset_path
    from refexp_explain.evaluation import evaluate, save_results
    from refexp_explain.gradcam import HeatmapCache
    t_import = time.perf_counter() - t0
    ds = load_dataset(args.dataset or bundled_dataset_path())
    cache = HeatmapCache(os.environ['REFEXP_CACHE'])
    t1 = time.perf_counter()
    res = evaluate(ds, 'gradcam', images=args.images, cache=cache, progress=False, n_jobs=args.jobs)
    t_eval = time.perf_counter() - t1
    if args.save: save_results(res, args.save, figures=False)
    print(json.dumps(dict(import_s=t_import, evaluate_s=t_eval, process_s=time.perf_counter() - t0, cpu_s=time.process_time(),
                          load=os.getloadavg(), hits=cache.hits,
                          misses=cache.misses, summary=res.summary, versions=res.versions)))

def run_child(args, cache_dir, save=None):
    cmd = [sys.executable, __file__, '--child', '--threads', str(args.threads), '--jobs', str(args.jobs)] + ([args.dataset] if args.dataset else [])
    if args.images: cmd += ['--images', str(args.images)]
    if save: cmd += ['--save', str(save)]
    t0 = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True, env=dict(os.environ, REFEXP_CACHE=str(cache_dir)))
    wall = time.perf_counter() - t0
    if p.returncode != 0: sys.exit(f"child run failed:\n{p.stderr[-3000:]}")
    out = json.loads(p.stdout.strip().splitlines()[-1]); out['wall_s'] = wall
    return out

def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('dataset', nargs='?', default=None, help='dataset folder (default: the bundled refexp-real)')
    ap.add_argument('--threads', type=int, default=2, help='torch threads (default 2: the target machine has 2 cores)')
    ap.add_argument('--images', type=int, default=None, help='only the first N images (a quick check)')
    ap.add_argument('--save', default=None, help='also write the results folder (gradcam vs centre and random) here')
    ap.add_argument('--json', default=None, help='write all figures to this JSON file')
    ap.add_argument('--cache', default=None, help='heatmap cache folder to use and keep (default: a temporary one, emptied first)')
    ap.add_argument('--warm-only', action='store_true', help='skip the cold run (with --cache: time a cache filled earlier)')
    ap.add_argument('--jobs', type=int, default=None, help="joblib workers for the clustering (evaluate(n_jobs=...); default: the CLI's, the CPU count, at most 4)")
    ap.add_argument('--splits', default=None, help="JSON file of image-id lists ('tune', 'report'): also print the figures of each half")
    ap.add_argument('--child', action='store_true', help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child: return child(args)  # (the parent passes --jobs: the child's imports are timed)
    if args.jobs is None:
        from refexp_explain.evaluation import default_workers
        args.jobs = default_workers()

    import pandas as pd
    from refexp_explain.data import load_dataset, bundled_dataset_path
    from refexp_explain.evaluation import evaluate, compare, save_results, load_results
    with tempfile.TemporaryDirectory() as tmp:
        cache_dir = Path(args.cache) if args.cache else Path(tmp) / 'cache'
        save = Path(tmp) / 'gradcam'
        cold = None if args.warm_only else run_child(args, cache_dir)
        warm = run_child(args, cache_dir, save=save)
        res = load_results(save)
    ds = load_dataset(args.dataset or bundled_dataset_path())
    others = [evaluate(ds, m, images=args.images, progress=False) for m in ('centre', 'random')]
    print(f"dataset {ds.name}: {res.dataset['images']} images, {res.dataset['expressions']} expressions; torch threads {args.threads}; "
          f"scorer {res.versions.get('scorer')}")
    for name, r in (('cold (empty cache)', cold), ('warm (cache full) ', warm)):
        if r is None: continue
        print(f"{name}: process {r['wall_s']:.1f} s wall, {r.get('cpu_s', float('nan')):.1f} s CPU (imports {r['import_s']:.1f} s, "
              f"evaluate {r['evaluate_s']:.1f} s; cache hits {r['hits']}, misses {r['misses']}; load average at the end {r.get('load')})")
    table = pd.concat({r.name: r.table()[COLS] for r in [res, *others]}, names=['method', 'difficulty'])
    print(table.to_string(float_format=lambda v: f"{v:.3f}"))
    if args.splits:
        from refexp_explain.evaluation import summarise
        halves = {k: set(v) for k, v in json.loads(Path(args.splits).read_text()).items() if isinstance(v, list)}
        rows = {h: summarise([r for r in res.records if r['image'] in ids], res.k)['all'] for h, ids in halves.items()}
        print(f"\ngradcam by half of {args.splits}:")
        print(pd.DataFrame(rows).T[COLS].to_string(float_format=lambda v: f"{v:.3f}"))
    cmps = {o.name: compare(res, o) for o in others}
    for name, c in cmps.items():
        print(f"\ngradcam versus {name}:")
        print(c.tests[['n', 'chi2', 'chi2_p', 'fisher_p', 'test', 'a_only', 'b_only', 'mcnemar_p', 'mcnemar_exact_p']].to_string(float_format=lambda v: f"{v:.4g}"))
    if args.save:
        save_results(res, args.save, others=others, dataset=ds)
        print(f"\nwrote {args.save}/report.md")
    if args.json:
        Path(args.json).write_text(json.dumps(dict(cold=cold, warm=warm, threads=args.threads,
                                                  summary={r.name: r.summary for r in [res, *others]}), indent=1, default=str))

if __name__ == '__main__': main()
