"Tests of refexp_explain.evaluation: scores, statistics against R, methods, the evaluation run, saving and loading."
import itertools, json, math, os
from pathlib import Path
import numpy as np, pandas as pd, pytest
from scipy import stats
from scipy.special import comb
from refexp_explain.data import load_dataset
from refexp_explain.regions import Params
from refexp_explain import evaluation as ev
from refexp_explain.evaluation import (diou, iou, outcome, ordinal, pointing, chi2_independence, fisher_exact, mcnemar,
                                       choose_test, bootstrap_ci, evaluate, compare, save_results, load_results,
                                       register_method, Prediction, METHODS, RESULT_KEYS, random_boxes)
from conftest import DATA

SHARED = Path(__file__).resolve().parent.parent.parent / 'shared' / 'reference'  # the project's reference files
LOCAL = Path(__file__).resolve().parent / 'reference'  # copies, so a clone without shared/ still runs the tests
REF = SHARED if (SHARED / 'stats_reference.json').is_file() else LOCAL

def _ref(name): return json.loads((REF / name).read_text())

def test_reference_copies_match_shared():
    if not SHARED.is_dir(): pytest.skip('no shared/reference next to the repository')
    for name in ('stats_reference.json', 'diou_reference.json'):
        assert json.loads((LOCAL / name).read_text()) == json.loads((SHARED / name).read_text()), name

# --- scores -----------------------------------------------------------------------------------------------------------

def test_diou_reference():
    cases = _ref('diou_reference.json')['cases']
    assert len(cases) >= 10
    for c in cases:
        assert diou(c['box'], c['target']) == pytest.approx(c['score'], abs=1e-9), c
        assert iou(c['box'], c['target']) == pytest.approx(c['iou'], abs=1e-9), c

def test_diou_vectorised():
    cases = _ref('diou_reference.json')['cases']
    t = cases[6]['target']
    boxes = np.array([c['box'] for c in cases])
    assert np.allclose(diou(boxes, t), [diou(b, t) for b in boxes], atol=1e-12)
    assert np.allclose(iou(boxes, t), [iou(b, t) for b in boxes], atol=1e-12)
    assert isinstance(diou(boxes[0], t), float) and diou(boxes, t).shape == (len(cases),)

def test_diou_properties():
    assert diou([1, 2, 30, 40], [1, 2, 30, 40]) == 1.0
    assert diou([0, 0, 10, 10], [0, 0, 20, 20]) == pytest.approx(0.25 - 50 / 800)  # IoU 1/4, d² = 50, c² = 800
    far = diou([0, 0, 1, 1], [999, 999, 1000, 1000])
    assert -1 < far < -0.99
    assert diou([5, 5, 5, 5], [0, 0, 10, 10]) == 0.0  # zero-area box at the target's centre: IoU 0, d 0

@pytest.mark.parametrize('box,target', [([0, 0, 10], [0, 0, 1, 1]), ([0, 0, 10, 10], [0, 0, 0, 10]), ([5, 0, 1, 1], [0, 0, 1, 1]),
                                        ([0, 0, np.nan, 1], [0, 0, 1, 1]), ([0, 0, 1, 1], [[0, 0, 1, 1]])])
def test_diou_bad_boxes(box, target):
    with pytest.raises(ValueError): diou(box, target)

def test_outcome_rule():
    assert outcome([0.1, 0.9, 0.5]) == '1st'
    assert outcome([0.0, -0.3, 0.2]) == '3rd'  # S must be strictly above the threshold
    assert outcome([-0.1, -0.1, -0.1, 0.8]) == 'none'  # only the top 3 count
    assert outcome([-0.1, -0.1, -0.1, 0.8], k=4) == '4th'
    assert outcome([0.3, 0.6], threshold=0.5) == '2nd' and outcome([]) == 'none'
    with pytest.raises(ValueError): outcome([0.5], k=0)
    assert [ordinal(i) for i in (1, 2, 3, 4, 11, 12, 13, 21, 22, 111)] == ['1st', '2nd', '3rd', '4th', '11th', '12th', '13th', '21st', '22nd', '111th']

def test_pointing_edges_and_ties():
    h = np.zeros((10, 20), np.float32); h[4, 9] = 1.0
    assert pointing(h, [9, 4, 10, 5]) is True  # exactly the pixel
    assert pointing(h, [0, 0, 9, 10]) is False  # right edge exclusive: column 9 is outside [0, 9)
    assert pointing(h, [10, 0, 20, 10]) is False
    assert pointing(h, [0, 5, 20, 10]) is False  # row 4 above the box
    assert pointing(h, [0, 0, 9, 10], tolerance=1) is True
    assert pointing(h, [19.5, 8, 22, 12], size=(40, 20)) is False and pointing(h, [18, 8, 20, 10], size=(40, 20)) is True  # scaled 2×
    h[0, 0] = 1.0  # tie: both must be inside
    assert pointing(h, [9, 4, 10, 5]) is False and pointing(h, [0, 0, 10, 5]) is True
    assert pointing(np.ones((5, 5)), [0, 0, 4, 5]) is False and pointing(np.ones((5, 5)), [0, 0, 5, 5]) is True
    assert pointing(None, [0, 0, 1, 1]) is None
    with pytest.raises(ValueError): pointing(np.zeros(5), [0, 0, 1, 1])

# --- statistics against R ---------------------------------------------------------------------------------------------

def _rel(a, b): return abs(a - b) <= 1e-9 * abs(b)

def test_contingency_reference():
    for c in _ref('stats_reference.json')['contingency_2xC']:
        f = fisher_exact(c['table'])
        assert _rel(f.pvalue, c['fisher_exact_p']), (c['table'], f.pvalue)
        ch = chi2_independence(c['table'])
        assert ch.df == c['chi2_df']
        if c['chi2'] is None:
            assert math.isnan(ch.statistic) and math.isnan(ch.pvalue)
        else:
            assert _rel(ch.statistic, c['chi2']) or (c['chi2'] == 0 and ch.statistic == 0), (c['table'], ch)
            assert _rel(ch.pvalue, c['chi2_p']), (c['table'], ch)

def test_mcnemar_reference():
    for c in _ref('stats_reference.json')['paired_2x2']:
        assert _rel(mcnemar(c['table']).pvalue, c['mcnemar_corrected_p'])
        assert _rel(mcnemar(c['table'], correction=False).pvalue, c['mcnemar_uncorrected_p'])
        assert _rel(mcnemar(c['table'], exact=True).pvalue, c['exact_binomial_p'])

def _fisher_brute(t):
    "Two-sided Freeman–Halton p-value by plain enumeration with itertools (independent of the implementation)."
    t = np.asarray(t); cols = t.sum(0); r1 = t[0].sum(); n = t.sum()
    def prob(x): return np.prod([comb(c, v, exact=True) for c, v in zip(cols, x)]) / comb(n, r1, exact=True)
    p0 = prob(t[0])
    ps = [prob(x) for x in itertools.product(*[range(c + 1) for c in cols]) if sum(x) == r1]
    assert math.isclose(sum(ps), 1.0)
    return sum(p for p in ps if p <= p0 * (1 + 1e-7))

def test_fisher_against_brute_force():
    rng = np.random.default_rng(5)
    for _ in range(25):
        c = rng.integers(2, 5)
        t = rng.integers(0, 6, size=(2, c))
        if (t.sum(1) == 0).any(): continue
        assert fisher_exact(t).pvalue == pytest.approx(_fisher_brute(t), rel=1e-9), t.tolist()

def test_fisher_2x2_and_shapes():
    for t in ([[3, 1], [1, 3]], [[10, 2], [3, 15]], [[0, 5], [5, 0]]):
        assert fisher_exact(t).pvalue == pytest.approx(stats.fisher_exact(t).pvalue, rel=1e-9)
    t = np.array([[3, 0, 2], [1, 4, 0]])
    assert fisher_exact(t.T).pvalue == pytest.approx(fisher_exact(t).pvalue, rel=1e-12)
    assert fisher_exact([[5, 0, 3], [0, 0, 0]]).pvalue == 1.0  # one table only
    with pytest.raises(ValueError, match='2×C'): fisher_exact(np.ones((3, 3), int))
    with pytest.raises(ValueError, match='non-negative integers'): fisher_exact([[1, 2], [3, -1]])
    with pytest.raises(ValueError, match='partial tables'): fisher_exact([[500, 500, 500, 500], [500, 500, 500, 500]], max_tables=10_000)

def _fisher_enumerated(t):
    "Fisher's p by enumerating every table column by column, the last column determined (the former algorithm; no closed-form tails)."
    t = np.asarray(t); cols, r1, n = t.sum(0), int(t[0].sum()), int(t.sum())
    lc = lambda c, x: ev._log_choose(c, x)
    s, lp = np.zeros(1, np.int64), np.zeros(1)
    for c in cols[:-1]:
        x = np.arange(c + 1); s, lp = (s[:, None] + x).ravel(), (lp[:, None] + lc(c, x)).ravel()
        keep = s <= r1; s, lp = s[keep], lp[keep]
    keep = r1 - s <= cols[-1]; s, lp = s[keep], lp[keep] + lc(cols[-1], r1 - s[keep])
    p, p0 = np.exp(lp - lc(n, r1)), np.exp(lc(cols, t[0]).sum() - lc(n, r1))
    return p[p <= p0 * (1 + 1e-7)].sum()

def test_fisher_exact_on_large_tables():
    "Tables past the former enumeration's limit: exact where an independent enumeration is still possible, and fast at 5 000 a row."
    t = [[500, 240, 3, 257], [490, 250, 6, 254]]  # a 9-count column: the paper's rule wants Fisher
    assert choose_test(t) == 'fisher' and fisher_exact(t).pvalue == pytest.approx(_fisher_enumerated(t), rel=1e-9)
    t = [[61, 0, 17, 2, 40], [35, 4, 30, 1, 50]]
    assert fisher_exact(t).pvalue == pytest.approx(_fisher_enumerated(t), rel=1e-9)
    big = np.array([[2500, 1200, 3, 1297], [2450, 1250, 6, 1294]])  # 5 000 expressions a method: the former code needed > 5e7 partial tables
    assert choose_test(big) == 'fisher'
    p = fisher_exact(big).pvalue
    mc = stats.fisher_exact(big, method=stats.MonteCarloMethod(n_resamples=20000, rng=np.random.default_rng(0))).pvalue
    assert abs(p - mc) < 4 * math.sqrt(p * (1 - p) / 20000), (p, mc)  # SciPy's Monte Carlo estimate, within 4 standard errors
    assert fisher_exact([[7000, 3000, 4, 4996], [6000, 3500, 5, 5495]]).pvalue == pytest.approx(1.43675817926e-30, rel=1e-6)

def _synthetic_run(name, outcomes, difficulty):
    "A Results of `name` with one record per outcome (images of 50 expressions)."
    recs = [dict(sample=f's{i}', image=f'{difficulty[i]}{i // 50}', difficulty=difficulty[i], outcome=o) for i, o in enumerate(outcomes)]
    return ev.Results({}, dict(name=name, k=3), {}, {}, {}, recs)

def test_compare_with_5000_expressions_a_difficulty():
    "The comparison that failed after the whole evaluation: 5 200 expressions a difficulty, a '3rd' column too small for chi-square."
    rng = np.random.default_rng(1)
    n = 5200; diff = [d for d in ('easy', 'medium', 'hard') for _ in range(n)]
    def outs(p): 
        o = rng.choice(['1st', '2nd', 'none'], size=3 * n, p=p).astype(object)
        o[rng.choice(3 * n, 4, replace=False)] = '3rd'; return list(o)
    a, b = _synthetic_run('a', outs([0.5, 0.2, 0.3]), diff), _synthetic_run('b', outs([0.48, 0.21, 0.31]), diff)
    c = compare(a, b, n_boot=50)
    for d, tab in c.tables.items():
        row = c.tests.loc[d]
        assert row.test == choose_test(tab.values) and row.n == (3 * n if d == 'all' else n)
        if row.test == 'fisher': assert row.p == row.fisher_p == pytest.approx(fisher_exact(tab.values).pvalue, rel=1e-12)
        else: assert row.p == row.chi2_p
    assert (c.tests.loc[['easy', 'medium', 'hard'], 'test'] == 'fisher').all()

def test_chi2_2x2_yates_and_manual():
    t = [[12, 5], [7, 30]]
    assert chi2_independence(t).pvalue == pytest.approx(stats.chi2_contingency(t, correction=True).pvalue)
    assert chi2_independence(t, correction=False).pvalue == pytest.approx(stats.chi2_contingency(t, correction=False).pvalue)
    t = np.array([[20, 25, 3, 22], [50, 15, 5, 0]])
    e = np.outer(t.sum(1), t.sum(0)) / t.sum()
    assert chi2_independence(t).statistic == pytest.approx(((t - e) ** 2 / e).sum(), rel=1e-12)
    assert chi2_independence(t, correction=True).statistic == chi2_independence(t, correction=False).statistic  # no correction beyond 2×2

def test_mcnemar_edges():
    assert mcnemar([[4, 0], [0, 6]]).pvalue == 1.0 and mcnemar([[4, 0], [0, 6]], exact=True).pvalue == 1.0
    r = mcnemar([[40, 12], [5, 43]])
    assert r.statistic == pytest.approx(36 / 17) and r.df == 1
    with pytest.raises(ValueError): mcnemar([[1, 2, 3], [4, 5, 6]])

def test_choose_test():
    assert choose_test([[50, 50, 50, 50], [40, 60, 45, 55]]) == 'chi2'
    assert choose_test([[20, 25, 3, 22], [50, 15, 5, 0]]) == 'fisher'  # expected count 4 in the '3rd' column
    assert choose_test([[10, 0, 0, 0], [0, 10, 0, 0]]) == 'fisher'

def test_bootstrap_resamples_images():
    g = np.repeat(np.arange(20), 5)
    v = np.repeat(np.arange(20) % 2, 5).astype(float)  # every expression of an image agrees
    est, lo, hi = bootstrap_ci(v, g, seed=3)
    assert est == 0.5 and (est, lo, hi) == bootstrap_ci(v, g, seed=3) and lo < 0.5 < hi
    assert bootstrap_ci(v, g, seed=4) != (est, lo, hi)
    # resampling images: the rates of a resample can only be multiples of 1/20 (whole images), here 5 expressions each
    est2, lo2, hi2 = bootstrap_ci(v, g, n_boot=500, seed=1)
    assert abs(lo2 * 20 - round(lo2 * 20)) < 1e-9 and abs(hi2 * 20 - round(hi2 * 20)) < 1e-9
    assert bootstrap_ci(np.ones(10), np.arange(10))[1:] == (1.0, 1.0)
    with pytest.raises(ValueError): bootstrap_ci([1, 0], [1])

# --- methods and the run ----------------------------------------------------------------------------------------------

@pytest.fixture(scope='module')
def ds(): return load_dataset(DATA)

def test_builtin_methods_registered():
    assert {'gradcam', 'centre', 'random'} <= set(METHODS)
    assert METHODS['gradcam'].needs == ('scorer', 'cache', 'parallel') and METHODS['centre'].needs == ()
    with pytest.raises(ValueError, match='unknown method'): ev.get_method('nope')
    with pytest.raises(ValueError, match='unknown needs'): register_method('x', lambda *a, **k: [], needs=('gpu',))

def test_random_is_deterministic_per_sample(ds):
    full = {r['sample']: r['candidates'] for r in evaluate(ds, 'random', progress=False).records}
    ids = list(ds.images)
    sub = evaluate(ds, 'random', images=ids[::-1][:4], progress=False)
    assert len(sub.records) > 0 and all(full[r['sample']] == r['candidates'] for r in sub.records)
    other = evaluate(ds, 'random', images=ids[:2], seed=7, progress=False)
    assert any(full[r['sample']] != r['candidates'] for r in other.records)
    for b in random_boxes(100, 50, 'k', n=50):
        assert 0 <= b[0] < b[2] <= 100 and 0 <= b[1] < b[3] <= 50 and b[2] - b[0] >= 10

def test_centre_boxes(ds):
    r = evaluate(ds, 'centre', images=1, progress=False).records[0]
    W, H = ds.images[r['image']].width, ds.images[r['image']].height
    areas = [(b[2] - b[0]) * (b[3] - b[1]) / (W * H) for b in r['candidates']]
    assert areas == pytest.approx([0.5625, 0.25, 0.0625])
    assert all(((b[0] + b[2]) / 2, (b[1] + b[3]) / 2) == pytest.approx((W / 2, H / 2)) for b in r['candidates'])
    assert r['pointing'] is None

def _oracle(image, samples, params, **ctx):
    "Test method: the target box itself, then a far-away box; a heatmap peaked at the target's centre."
    out = []
    for s in samples:
        x1, y1, x2, y2 = s.target.box
        h = np.zeros(image.shape[:2], np.float32); h[int((y1 + y2) / 2), int((x1 + x2) / 2)] = 1
        out.append(Prediction([list(s.target.box), [0, 0, 1, 1]], h))
    return out

def test_evaluate_with_an_oracle(ds):
    register_method('oracle', _oracle)
    try:
        res = evaluate(ds, 'oracle', images=3, progress=False)
    finally: METHODS.pop('oracle')
    s = res.summary['all']
    assert s['hit@1'] == s['hit@3'] == s['pointing'] == s['iou@0.5'] == s['mean_S'] == 1.0 and s['none'] == 0
    assert s['n'] == len(res.records) == sum(len(t.expressions) for i in list(ds.images)[:3] for t in ds.targets_of(i))
    r = res.records[0]
    assert set(r) >= {'image', 'target', 'expression', 'difficulty', 'candidates', 'scores', 'outcome', 'pointing', 'seconds'}
    assert r['scores'][0] == 1.0 and r['scores'][1] < 0 and r['outcome'] == '1st' and r['pointing'] is True and r['seconds'] >= 0

def test_evaluate_rejects_bad_input(ds):
    with pytest.raises(ValueError, match='unknown method'): evaluate(ds, 'magic')
    with pytest.raises(ValueError, match='unknown image'): evaluate(ds, 'centre', images=['nope'])
    with pytest.raises(ValueError, match='k must'): evaluate(ds, 'centre', k=0)
    register_method('short', lambda image, samples, params, **ctx: [])
    try:
        with pytest.raises(RuntimeError, match='returned 0 predictions'): evaluate(ds, 'short', images=1, progress=False)
    finally: METHODS.pop('short')

def test_summary_counts(ds):
    res = evaluate(ds, 'random', progress=False)
    t = res.table()
    assert list(t.index) == ['all', 'easy', 'medium', 'hard']
    assert t.loc['all', 'n'] == len(ds) == t.loc[['easy', 'medium', 'hard'], 'n'].sum()
    for d in t.index:
        assert t.loc[d, ['n_1st', 'n_2nd', 'n_3rd', 'n_none']].sum() == t.loc[d, 'n']
        assert t.loc[d, 'hit@3'] == pytest.approx(1 - t.loc[d, 'none'])
        assert t.loc[d, 'hit@1'] == pytest.approx(t.loc[d, 'n_1st'] / t.loc[d, 'n'])

def test_save_and_load(ds, tmp_path):
    a = evaluate(ds, 'random', images=4, progress=False)
    b = evaluate(ds, 'centre', images=4, progress=False)
    paths = save_results(a, tmp_path / 'out', others=[b], dataset=ds, n_boot=100)
    raw = json.loads(paths['results'].read_text())
    assert tuple(raw) == RESULT_KEYS
    assert set(raw['records'][0]) >= {'image', 'target', 'expression', 'difficulty', 'candidates', 'scores', 'outcome', 'pointing', 'seconds'}
    assert raw['params'] == Params().to_dict() and raw['versions']['numpy'] == np.__version__
    back = load_results(tmp_path / 'out')
    assert back.records == a.records and back.table().equals(a.table()) and back.method == a.method
    assert load_results(paths['results-centre']).records == b.records
    csv = pd.read_csv(paths['records'])
    assert len(csv) == len(a.records) and json.loads(csv.loc[0, 'candidates']) == a.records[0]['candidates']
    report = paths['report'].read_text()
    assert '`random` versus `centre`' in report and 'outcomes.png' in report and 'gallery.png' in report
    assert paths['outcomes'].stat().st_size > 1000 and paths['gallery'].stat().st_size > 1000
    (tmp_path / 'bad.json').write_text('{"dataset": 1}')
    with pytest.raises(ValueError, match='missing'): load_results(tmp_path / 'bad.json')
    with pytest.raises(FileNotFoundError): load_results(tmp_path / 'none')

@pytest.mark.parametrize('threshold', [math.nan, 1.5, -1.5, math.inf, True, '0.1'])
def test_threshold_outside_the_range_of_diou_refused(ds, threshold):
    with pytest.raises(ValueError, match=r'threshold must be a number in \[-1, 1\]'): evaluate(ds, 'centre', threshold=threshold, progress=False)

def test_threshold_ends_of_the_range(ds):
    assert evaluate(ds, 'centre', images=1, threshold=1, progress=False).summary['all']['n_none'] == evaluate(ds, 'centre', images=1, progress=False).summary['all']['n']
    assert evaluate(ds, 'centre', images=1, threshold=-1, progress=False).summary['all']['n_none'] == 0

# --- atomic results -----------------------------------------------------------------------------------------------------

def _complete_or_absent(out):
    "The invariant of a results folder: no temporary file left, and results.json either absent or complete beside its report and records."
    assert not list(out.rglob('.*.tmp')), list(out.rglob('*'))
    if (out / 'results.json').exists():
        load_results(out)  # parses, with every part
        assert (out / 'report.md').is_file() and (out / 'records.csv').is_file()

def test_failing_figure_leaves_no_results(ds, tmp_path, monkeypatch):
    "A figure writer that raises: the save fails, and leaves neither a results.json nor a temporary file (an earlier save's results.json included)."
    a = evaluate(ds, 'centre', images=2, progress=False)
    out = tmp_path / 'out'
    save_results(a, out, dataset=ds, figures=False)
    assert (out / 'results.json').is_file()
    import matplotlib.figure
    def broken(self, fname, **kw):
        with open(fname, 'wb') as f: f.write(b'\x89PNG half a figure')
        raise OSError('disk full (injected)')
    monkeypatch.setattr(matplotlib.figure.Figure, 'savefig', broken)
    with pytest.raises(OSError, match='injected'): save_results(a, out, dataset=ds)
    assert not (out / 'results.json').exists() and not (out / 'outcomes.png').exists()
    _complete_or_absent(out)

_SAVE_CHILD = """
import os, signal, sys, resource
from refexp_explain import evaluation as ev
from refexp_explain.data import load_dataset
ds = load_dataset(sys.argv[1]); res = ev.evaluate(ds, 'random', progress=False)
if sys.argv[3] == 'fsize':  # files may grow to this many bytes, no more (a full disk, as the kernel does it: EFBIG)
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN); lim = int(sys.argv[4]); resource.setrlimit(resource.RLIMIT_FSIZE, (lim, lim))
else:  # SIGKILL in the middle of writing one output (argv[4], or the temporary file for it): part of it written
    import builtins, io
    target, real_open = os.path.abspath(os.path.join(sys.argv[2], sys.argv[4])), io.open
    def dying_open(file, mode='r', *a, **kw):
        f = real_open(file, mode, *a, **kw)
        if isinstance(file, (str, os.PathLike)) and ('w' in mode or 'x' in mode):
            d, b = os.path.split(os.path.abspath(os.fspath(file)))
            if os.path.join(d, b) == target or (d == os.path.dirname(target) and b.startswith('.' + os.path.basename(target) + '.')):
                f.write(b'{"dataset": ' if 'b' in mode else '{"dataset": '); f.flush(); os.kill(os.getpid(), signal.SIGKILL)
        return f
    builtins.open = io.open = dying_open
ev.save_results(res, sys.argv[2], others=[ev.evaluate(ds, 'centre', progress=False)], dataset=ds, figures=False, n_boot=50)
"""

def _save_child(tmp_path, *args):
    import subprocess, sys
    from conftest import ROOT
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.run([sys.executable, '-c', _SAVE_CHILD, str(DATA), str(tmp_path / 'out'), *args], capture_output=True, text=True, env=env, timeout=300)

@pytest.mark.parametrize('name', ['records.csv', 'report.md', 'results.json'])
def test_kill_during_save(ds, tmp_path, name):
    "SIGKILL while one output is half written: no results.json (each of these is written before it is complete), no truncated output; the next save cleans up."
    p = _save_child(tmp_path, 'kill', name)
    assert p.returncode == -9, p.stderr
    out = tmp_path / 'out'
    assert not (out / 'results.json').exists() and not (out / name).exists(), sorted(f.name for f in out.iterdir())
    assert list(out.glob(f'.{name}.*.tmp'))  # the half-written file is the temporary one
    save_results(evaluate(ds, 'centre', images=1, progress=False), out, figures=False)
    _complete_or_absent(out); assert (out / 'results.json').is_file()

def test_disk_full_during_results_json(tmp_path):
    "A write that fails part way (files limited below results.json's size): no truncated results.json, no temporary file."
    full = tmp_path / 'full'
    p = _save_child(full, 'fsize', str(2 ** 40))
    assert p.returncode == 0, p.stderr
    sizes = {str(f.relative_to(full / 'out')): f.stat().st_size for f in (full / 'out').rglob('*') if f.is_file()}
    small = max(v for k, v in sizes.items() if not k.endswith('results.json'))
    assert min(sizes['results.json'], sizes['centre/results.json']) > 1.2 * small, sizes
    p = _save_child(tmp_path, 'fsize', str((min(sizes['results.json'], sizes['centre/results.json']) + small) // 2))
    assert p.returncode != 0 and 'File too large' in p.stderr, p.stderr
    out = tmp_path / 'out'
    assert (out / 'records.csv').is_file() and not list(out.rglob('results.json'))  # the first results.json failed part way
    _complete_or_absent(out); _complete_or_absent(out / 'centre')

def test_compare(ds):
    a = evaluate(ds, 'random', progress=False); b = evaluate(ds, 'centre', progress=False)
    c = compare(a, b, n_boot=300)
    assert list(c.tests.index) == ['all', 'easy', 'medium', 'hard']
    for d, tab in c.tables.items():
        assert tab.values.sum() == 2 * a.summary[d]['n']
        row = c.tests.loc[d]
        assert row.fisher_p == pytest.approx(fisher_exact(tab.values).pvalue) and row.test == choose_test(tab.values)
        assert row.a_only - row.b_only == round(a.summary[d]['n'] * (a.summary[d]['hit@3'] - b.summary[d]['hit@3']))
    iv = c.intervals.set_index(['difficulty', 'figure', 'method'])
    assert iv.loc[('all', 'hit@3', 'random'), 'estimate'] == pytest.approx(a.summary['all']['hit@3'])
    assert (iv.low <= iv.estimate + 1e-12).all() and (iv.estimate <= iv.high + 1e-12).all()
    with pytest.raises(ValueError, match='same expressions'): compare(a, evaluate(ds, 'centre', images=2, progress=False))

def test_gradcam_method_small(ds, tmp_path, monkeypatch):
    "The real method on one image, with a fresh heatmap cache: records, pointing, and the cache hit on a second run."
    monkeypatch.setenv('REFEXP_CACHE', str(tmp_path / 'cache'))
    one = list(ds.images)[:1]
    r1 = evaluate(ds, 'gradcam', images=one, progress=False)
    assert r1.summary['all']['n'] == len(r1.records) > 0 and r1.versions['scorer']['name']
    assert all(isinstance(r['pointing'], bool) and len(r['scores']) == len(r['candidates']) for r in r1.records)
    assert r1.method['cache'] and Path(r1.method['cache']).is_relative_to(tmp_path)
    r2 = evaluate(ds, 'gradcam', images=one, progress=False)
    assert [r['candidates'] for r in r2.records] == [r['candidates'] for r in r1.records]


def test_gradcam_records_do_not_depend_on_the_workers(ds, tmp_path, monkeypatch):
    "The clustering mapped over 2 joblib workers gives the records of the serial run (the seconds aside)."
    from refexp_explain import evaluation
    from refexp_explain.gradcam import HeatmapCache
    cache = HeatmapCache(tmp_path / 'cache')
    ids = [i for i in ds.images][:2]
    one = evaluate(ds, 'gradcam', images=ids, cache=cache, progress=False)
    monkeypatch.setattr(evaluation, 'TASKS_PER_WORKER', 1)  # a few expressions are worth two workers here, to compare them
    two = evaluate(ds, 'gradcam', images=ids, cache=cache, progress=False, n_jobs=2)
    strip = lambda r: [{k: v for k, v in x.items() if k not in ('seconds',)} for x in r.records]
    assert len(one.records) > 5 and strip(one) == strip(two)
    assert one.method['workers'] == 1 and two.method['workers'] == 2

def test_small_work_runs_without_workers(ds, tmp_path):
    "Workers start only when each gets TASKS_PER_WORKER expressions: a few images run in this process whatever n_jobs asks (#20 item 14)."
    from refexp_explain.evaluation import workers_for, TASKS_PER_WORKER
    from refexp_explain.gradcam import HeatmapCache
    assert workers_for(2, 18) == 1 and workers_for(4, 2 * TASKS_PER_WORKER) == 2 and workers_for(2, 336) == 2 and workers_for(1, 10_000) == 1
    assert workers_for(-1, 10 * TASKS_PER_WORKER) == min(os.cpu_count(), 10) and workers_for(None, 10_000) == 1
    r = evaluate(ds, 'gradcam', images=2, cache=HeatmapCache(tmp_path / 'cache'), progress=False, n_jobs=2)
    assert r.method['workers'] == 1 and len(r.records) < TASKS_PER_WORKER

# --- large photos run at their working image (#20 item 3) -------------------------------------------------------------

def _large_dataset(folder):
    "A dataset of one 4000×3000 flat photo with a red 600×600 square, the target."
    from PIL import Image
    img = np.full((3000, 4000, 3), 235, np.uint8); img[1000:1600, 2400:3000] = (220, 30, 30)
    folder.mkdir(parents=True, exist_ok=True); Image.fromarray(img).save(folder / 'large.png')
    (folder / 'annotations.json').write_text(json.dumps(dict(name='large', images=[dict(id='large', file='large.png', width=4000, height=3000, difficulty='easy')],
        targets=[dict(id='large/0', image='large', box=[2400, 1000, 3000, 1600], label='square', expressions=['the red square', 'the square on the right'])])))
    return load_dataset(folder)

def test_evaluate_large_photo_in_original_pixels(tmp_path):
    "The method runs on the 1024×768 working image; the records (and results.json) hold the boxes in the photo's pixels, with the S and IoU of the working image."
    from refexp_explain.data import WORKING_SIDE, working_image, to_original
    from refexp_explain.clusters import run_stages
    from refexp_explain import gradcam
    ds = _large_dataset(tmp_path / 'ds')
    seen = []
    def probe(image, samples, params, **ctx):
        seen.append(image.shape); return [Prediction([[0, 0, image.shape[1], image.shape[0]]]) for _ in samples]
    register_method('probe', probe)
    try: r = evaluate(ds, 'probe', progress=False).records[0]
    finally: METHODS.pop('probe')
    assert seen == [(768, 1024, 3)] and np.allclose(r['candidates'], [[0, 0, 4000, 3000]], rtol=0, atol=1e-9)
    cache = gradcam.HeatmapCache(tmp_path / 'cache')
    res = evaluate(ds, 'gradcam', cache=cache, progress=False, n_jobs=1)
    work, scale = working_image(ds.image('large'))
    assert max(work.shape[:2]) <= WORKING_SIDE and scale == (0.256, 0.256)
    target_w = [v * 0.256 for v in (2400, 1000, 3000, 1600)]
    for rec, cam in zip(res.records, gradcam.heatmaps(work, [s.expression for s in ds], cache=cache)):  # the entries evaluate stored
        boxes_w = [[float(v) for v in c.box] for c in run_stages(cam, Params(), image=work).candidates]
        assert boxes_w and np.allclose(rec['candidates'], to_original(boxes_w, scale), rtol=0, atol=1e-9)
        assert np.allclose(rec['scores'], np.atleast_1d(diou(boxes_w, target_w)), atol=1e-9)
        assert np.allclose(rec['ious'], np.atleast_1d(iou(boxes_w, target_w)), atol=1e-9)
        assert rec['pointing'] == pointing(cam, target_w)
        for x1, y1, x2, y2 in rec['candidates']: assert 0 <= x1 < x2 <= 4000 and 0 <= y1 < y2 <= 3000
    assert cache.hits == len(ds)
    save_results(res, tmp_path / 'out', dataset=ds)
    assert load_results(tmp_path / 'out').records == json.loads(json.dumps(ev._plain(res.records)))
    csv = pd.read_csv(tmp_path / 'out' / 'records.csv')
    assert [json.loads(c) for c in csv['candidates']] == [r['candidates'] for r in res.records]
