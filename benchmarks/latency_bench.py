"""Latency of one expression at a time (a robot, `refexp-explain locate`), and of a small warm-cache evaluation.

Per code version (a folder put first on PYTHONPATH of a fresh Python process), with the model loaded first:
  first  = `heatmap(photo, expression)` for the first expression on a photo the process has not seen,
  second = `heatmap(photo, another expression)` right after, on the same photo,
each without a heatmap cache (so it is the computation, not a disk read), median (and 90th percentile) over the
bundled photos, the expressions the dataset's own (the photo's first two distinct ones);
  segmenting = `concept.image_segments(photo)` alone (scikit-image's felzenszwalb before, the compiled one after);
  evaluate = the wall time of `evaluate(ds, 'gradcam', images=SMALL)` with the heatmap cache already warm, once with the
default workers (the command line's default `--jobs`, `default_workers()`) and once with n_jobs=1. SMALL is the
first easy and the first medium image (18 expressions), as in nbs/05_sweep.

A/B: `--old DIR` (a worktree of the base commit, e.g. `git worktree add /tmp/old e77dda4`) and this checkout run one
after the other in one invocation (`--rounds N` alternates them N times), and both are printed, with the load
average: timings drift with the machine's load, so compare the two columns of one run.

    python benchmarks/latency_bench.py --old /tmp/old [--photos N] [--rounds 2] [--threads 2]
"""
import argparse, json, os, statistics, subprocess, sys, tempfile, time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

def child(args):
    "One code version, in this (fresh) process: print its figures as JSON on the last line."
    import numpy as np, torch
    torch.set_num_threads(args.threads)
    from refexp_explain import gradcam
    try: from refexp_explain import concept  # the concept scorer's own module (since #21)
    except ImportError: concept = gradcam  # older code: it lived in gradcam
    from refexp_explain.data import load_dataset, bundled_dataset_path
    from refexp_explain.evaluation import evaluate, default_workers
    t0 = time.perf_counter()
    sc = gradcam.default_scorer()
    sc.model, sc.vocab  # the model (and the vocabulary's embeddings) loaded first, as a robot's process has them
    warm = np.full((300, 400, 3), 128, np.uint8); warm[50:150, 50:200] = (200, 30, 30)
    gradcam.heatmap(warm, 'the red box'); gradcam.heatmap(warm, 'the gray part')  # compiled kernels loaded, text encoder warm
    load_s = time.perf_counter() - t0
    ds = load_dataset(bundled_dataset_path())
    rows = []
    for iid in list(ds.images)[:args.photos]:
        img = ds.image(iid)
        exprs = list(dict.fromkeys(s.expression for s in ds if s.image.id == iid))[:2]
        t = time.perf_counter(); gradcam.heatmap(img, exprs[0], sc); t1 = time.perf_counter()
        gradcam.heatmap(img, exprs[1], sc); t2 = time.perf_counter()
        concept.image_segments(img); t3 = time.perf_counter()
        rows.append(dict(image=iid, size=list(img.shape[:2]), first=t1 - t, second=t2 - t1, segments=t3 - t2))
    small = [next(i for i, info in ds.images.items() if info.difficulty == d) for d in ('easy', 'medium')]
    cache = gradcam.HeatmapCache(args.cache)
    evaluate(ds, 'gradcam', images=small, cache=cache, progress=False, n_jobs=1)  # fills the cache (in this process: no workers yet)
    ev = {}
    for name, nj in (('default', default_workers()), ('jobs1', 1)):
        t = time.perf_counter(); r = evaluate(ds, 'gradcam', images=small, cache=cache, progress=False, n_jobs=nj)
        ev[name] = time.perf_counter() - t
    ev['expressions'], ev['default_jobs'] = len(r.records), default_workers()
    print(json.dumps(dict(load_s=load_s, rows=rows, evaluate=ev, load=os.getloadavg())))

def run_child(code:Path, args)->dict:
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [sys.executable, __file__, '--child', '--threads', str(args.threads), '--photos', str(args.photos), '--cache', str(Path(tmp) / 'cache')]
        env = dict(os.environ, PYTHONPATH=str(code), REFEXP_CACHE=str(Path(tmp) / 'cache'))
        p = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=str(code))
    if p.returncode != 0: sys.exit(f"{code}: child failed:\n{p.stderr[-3000:]}")
    return json.loads(p.stdout.strip().splitlines()[-1])

def summary(r:dict)->dict:
    f, s, g = [x['first'] for x in r['rows']], [x['second'] for x in r['rows']], [x['segments'] for x in r['rows']]
    q = lambda v, p: sorted(v)[min(len(v) - 1, int(p * len(v)))]
    return dict(segments=statistics.median(g), first=statistics.median(f), first90=q(f, .9), second=statistics.median(s), second90=q(s, .9),
                ev_default=r['evaluate']['default'], ev_1=r['evaluate']['jobs1'], n=r['evaluate']['expressions'],
                jobs=r['evaluate']['default_jobs'], photos=len(f), load=r['load'][0])

def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--old', default=None, help='folder of the old code (a git worktree of the base commit) to run beside this checkout')
    ap.add_argument('--photos', type=int, default=35, help='how many of the bundled photos (default all 35)')
    ap.add_argument('--rounds', type=int, default=1, help='run old and new this many times, alternating')
    ap.add_argument('--threads', type=int, default=2, help='torch threads (default 2: the target machine has 2 cores)')
    ap.add_argument('--json', default=None, help='also write every figure to this file')
    ap.add_argument('--cache', default=None, help=argparse.SUPPRESS)
    ap.add_argument('--child', action='store_true', help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child: return child(args)
    versions = ([('old', Path(args.old).resolve())] if args.old else []) + [('new', ROOT)]
    out = {name: [] for name, _ in versions}
    for _ in range(args.rounds):
        for name, code in versions: out[name].append(run_child(code, args))
    print(f"torch threads {args.threads}; {os.cpu_count()} CPUs; photos: the first {args.photos} bundled; times in seconds")
    print(f"{'code':4s} {'round':>5s} {'first expr (median / p90)':>27s} {'another, same photo':>22s} "
          f"{'segmenting':>10s} {'evaluate default jobs':>22s} {'evaluate jobs 1':>16s} {'load avg':>9s}")
    for name, rs in out.items():
        for i, r in enumerate(rs):
            s = summary(r)
            print(f"{name:4s} {i + 1:5d} {s['first']:16.3f} / {s['first90']:.3f} {s['second']:13.3f} / {s['second90']:.3f} {s['segments']:10.3f} "
                  f"{s['ev_default']:13.2f} (n_jobs {s['jobs']}) {s['ev_1']:12.2f} {s['load']:9.2f}   ({s['n']} expressions)")
    if args.json: Path(args.json).write_text(json.dumps(out, indent=1))

if __name__ == '__main__': main()
