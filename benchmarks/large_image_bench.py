"""Time and peak memory of `refexp-explain locate` on a large photo (#20 item 3): the 7900×7900 flat PNG (about 200 KB on disk).

Each code version runs `python -m refexp_explain.cli locate PHOTO EXPRESSION --no-cache --out FIG.png` in a fresh
subprocess with its folder first on PYTHONPATH, and prints its wall time (model loading included), its peak resident
memory and the candidates' boxes. The peak is `resource.getrusage(RUSAGE_CHILDREN).ru_maxrss`, read by a fresh
intermediate process (this script with `--measure`) whose only child is that `locate`: RUSAGE_CHILDREN is the largest
of all of a process's children, so each version gets its own parent.

A/B in one invocation: `--old DIR` (a worktree of the base commit, e.g. `git worktree add /tmp/old 0b309ff`) and this
checkout. The old code held every stage at the photo's size (about 11 GB and a minute on 7900×7900); `--old-side N`
gives it a smaller square photo (e.g. 6000) where that is too heavy for the machine, and says so in the output.

    python benchmarks/large_image_bench.py --old /tmp/old [--side 7900] [--old-side 7900] [--expression "the red square"]
"""
import argparse, json, os, resource, subprocess, sys, tempfile, time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

def flat_photo(path:Path, side:int)->Path:
    "A flat light-grey side×side PNG with a red square (a fifth of the side) right of centre: a few hundred KB."
    import numpy as np
    from PIL import Image
    img = np.full((side, side, 3), 235, np.uint8)
    y, x, s = side // 3, side * 3 // 5, side // 5
    img[y:y + s, x:x + s] = (220, 30, 30)
    Image.fromarray(img).save(path, optimize=False)
    return path

def measure(code_dir:str, photo:str, expression:str, out:str):
    "In the intermediate process: run one `locate` on `code_dir`'s code and print wall seconds, its peak RSS (GiB) and its JSON as one JSON line."
    env = dict(os.environ, PYTHONPATH=code_dir)
    t0 = time.perf_counter()
    p = subprocess.run([sys.executable, '-m', 'refexp_explain.cli', 'locate', photo, expression, '--no-cache', '--out', out],
                       capture_output=True, text=True, env=env, cwd=code_dir)
    wall = time.perf_counter() - t0
    peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024 ** 2  # (KiB on Linux) → GiB; its only child
    if p.returncode != 0: print(json.dumps(dict(error=f"locate failed ({p.returncode}): {p.stderr.strip()[-2000:]}"))); return
    print(json.dumps(dict(wall_s=wall, peak_gb=peak, result=json.loads(p.stdout))))

def run_locate(code_dir:Path, photo:Path, expression:str, out:Path)->dict:
    "One `locate` on `code_dir`'s code, measured in its own intermediate process."
    p = subprocess.run([sys.executable, __file__, '--measure', str(code_dir), str(photo), expression, str(out)], capture_output=True, text=True)
    r = json.loads(p.stdout.strip().splitlines()[-1]) if p.stdout.strip() else dict(error=p.stderr.strip()[-2000:])
    if 'error' in r: raise SystemExit(f"{code_dir}: {r['error']}")
    return r

def main():
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--old', metavar='DIR', help='a checkout of the base commit, run first (A/B)')
    ap.add_argument('--side', type=int, default=7900, help='side of the square photo for this checkout (default 7900)')
    ap.add_argument('--old-side', type=int, help='side of the photo for the old code (default: --side); smaller where the old code is too heavy')
    ap.add_argument('--expression', default='the red square')
    ap.add_argument('--measure', nargs=4, metavar=('CODE', 'PHOTO', 'EXPRESSION', 'OUT'), help=argparse.SUPPRESS)  # (the intermediate process)
    args = ap.parse_args()
    if args.measure: return measure(*args.measure)
    tmp = Path(tempfile.mkdtemp(prefix='large-image-bench-'))
    runs = []  # (label, code dir, side)
    if args.old: runs.append(('old', Path(args.old).resolve(), args.old_side or args.side))
    runs.append(('new', ROOT, args.side))
    photos = {}
    for _, _, side in runs:
        if side not in photos: photos[side] = flat_photo(tmp / f'flat-{side}.png', side)
    print(f"load average at the start {os.getloadavg()}; python {sys.executable}")
    for side, ph in photos.items(): print(f"photo {side}×{side}: {ph.stat().st_size / 1e3:.0f} KB on disk")
    if args.old_side and args.old_side != args.side: print(f"the old code gets a {args.old_side}×{args.old_side} photo (--old-side), not {args.side}×{args.side}")
    for label, code, side in runs:
        r = run_locate(code, photos[side], args.expression, tmp / f'{label}.png')
        res = r['result']
        boxes = [c['box'] for c in res['candidates']]
        print(f"{label:>3} ({code}) on {side}×{side}: locate {r['wall_s']:.1f} s wall, peak RSS {r['peak_gb']:.2f} GiB; "
              f"working size {res.get('working_size', '(none: the stages at the photo size)')}; boxes {boxes}", flush=True)
    print(f"load average at the end {os.getloadavg()}")

if __name__ == '__main__': main()
