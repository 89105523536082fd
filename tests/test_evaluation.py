"Tests of refexp_explain.evaluation: scores, statistics against R, methods, the evaluation run, saving and loading."
import os
import itertools, json, math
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
