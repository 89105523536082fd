"Tests of refexp_explain.sweep: heatmaps read once, sweeps (deterministic, on joblib processes and on Dask), and the explorer's update logic."
import math, threading, time
import numpy as np, pandas as pd, pytest
from refexp_explain.data import load_dataset, DIFFICULTIES
from refexp_explain.regions import Params
from refexp_explain import gradcam
from refexp_explain.sweep import (step_key, cache_heatmaps, select_samples, sweep, sweep_records, summarise_sweep, grid_settings, one_at_a_time, sensitivity,
                                  plot_sensitivity, plot_map, score_cam, odd_kernel, tie_weights, LatestOnly, sample_view,
                                  render_sample, dataset_table, explore, staged, LabelMemo, labels_key)
from conftest import DATA, subset_images

@pytest.fixture(scope='session')
def cached(tmp_path_factory):
    "The bundled dataset, the subset's image ids and its heatmaps, in a temporary REFEXP_CACHE shared by this session."
    mp = pytest.MonkeyPatch()
    mp.setenv('REFEXP_CACHE', str(tmp_path_factory.getbasetemp() / 'refexp-cache'))
    ds = load_dataset(DATA)
    images = subset_images(ds)
    hm = cache_heatmaps(ds, images, progress=False)
    yield ds, images, hm
    mp.undo()

GRID = {'t_h': [0.7, 0.9], 'kernel': [5, 11]}  # small: every K-means is real work (about 0.3 s each on a quiet core)

@pytest.fixture(scope='module')
def records1(cached):
    "The GRID sweep's records on one worker (shared by the table and determinism tests)."
    ds, images, hm = cached
    return sweep_records(ds, GRID, heatmaps=hm, images=images[:2], n_jobs=1, progress=False)

def test_heatmaps_read_once(cached):
    ds, images, hm = cached
    samples = select_samples(ds, images)
    assert len(hm) == len(samples) and {s.difficulty for s in samples} == set(DIFFICULTIES)
    again = cache_heatmaps(ds, images, progress=False, n_jobs=2)
    assert again.misses == 0 and again.hits == len(samples)
    assert all(np.array_equal(hm.cells[s.id], again.cells[s.id]) for s in samples)
    s = samples[0]
    assert np.array_equal(hm.cam(s.id), gradcam.heatmaps(ds.image(s.image.id), [s.expression], cache=gradcam.HeatmapCache())[0])
    with pytest.raises(KeyError, match='no heatmap'): hm.cam('nowhere#0')

def test_sweep_table(cached, records1):
    ds, images, hm = cached
    tab = summarise_sweep(records1)
    assert len(tab) == 4 * 3 and list(tab.setting.unique()) == list(range(4)) and set(tab.difficulty) == {'all', 'easy', 'medium'}
    assert set(tab.columns) >= {'setting', 't_h', 'kernel', 'difficulty', 'n', 'hit@1', 'hit@3', 'none', 'mean_S', 'candidates'}
    a = tab[tab.difficulty == 'all']
    assert (a.n == len(select_samples(ds, images[:2]))).all() and ((a['hit@3'] + a['none'] - 1).abs() < 1e-12).all()
    assert (a['hit@1'] <= a['hit@3']).all() and (a.candidates >= 0).all()
    assert set(zip(a.t_h, a.kernel)) == {(t, k) for t in GRID['t_h'] for k in GRID['kernel']}
    assert len(records1) == 4 * len(select_samples(ds, images[:2])) and set(records1.columns) >= {'t_h', 'kernel', 'outcome', 'scores', 'n_candidates'}

def test_sweep_deterministic_whatever_the_workers(cached, records1):
    ds, images, hm = cached
    r2 = sweep_records(ds, GRID, heatmaps=hm, images=images[:2], n_jobs=2, progress=False)
    pd.testing.assert_frame_equal(records1.drop(columns='seconds'), r2.drop(columns='seconds'))
    pd.testing.assert_frame_equal(summarise_sweep(records1), summarise_sweep(r2))

def test_sweep_on_dask_localcluster(cached):
    joblib = pytest.importorskip('joblib')
    distributed = pytest.importorskip('distributed', reason='the optional [dask] extra (dask[distributed]) is not installed')
    ds, images, hm = cached
    grid = {'t_h': [0.7, 0.9], 'w_r': [0.5, 0.7]}
    ref = sweep(ds, grid, heatmaps=hm, images=images[:1], n_jobs=1, progress=False)
    with distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=False, dashboard_address=None) as cl, distributed.Client(cl) as client:
        with joblib.parallel_config(backend='dask'):
            got = sweep(ds, grid, heatmaps=hm, images=images[:1], progress=False)
            hm2 = cache_heatmaps(ds, images, progress=False)
        assert client.run_on_scheduler(lambda dask_scheduler: len(dask_scheduler.task_prefixes)) > 0  # tasks did go through the scheduler
    pd.testing.assert_frame_equal(ref, got)
    assert hm2.misses == 0 and all(np.array_equal(hm.cells[k], hm2.cells[k]) for k in hm.cells)

def test_sweep_matches_evaluate(cached):
    from refexp_explain.evaluation import evaluate
    ds, images, hm = cached
    base = sweep(ds, [{}], heatmaps=hm, images=images[:1], progress=False).set_index('difficulty')
    ev = evaluate(ds, 'gradcam', images=images[:1], cache=gradcam.HeatmapCache(), progress=False)
    for d, row in ev.summary.items():
        if not row['n']: continue
        for c in ('n', 'hit@1', 'hit@3', 'none', 'mean_S'):
            assert row[c] == base.loc[d, c] or (math.isnan(row[c]) and math.isnan(base.loc[d, c])), (d, c)
    recs = {r['sample']: r for r in ev.records}
    s = select_samples(ds, images)[0]
    r = score_cam(hm.cam(s.id), s, Params())
    assert r['candidates'] == recs[s.id]['candidates'] and r['scores'] == recs[s.id]['scores'] and r['outcome'] == recs[s.id]['outcome']

def test_sweep_needs_heatmaps(cached):
    ds, images, hm = cached
    other = [i for i in ds.images if i not in images][:1]
    with pytest.raises(ValueError, match='cache_heatmaps'): sweep(ds, [{}], heatmaps=hm, images=other, progress=False)

@pytest.mark.parametrize('grid, words', [({'kernel': [9, 10]}, ('kernel', '10', 'odd')), ({'colour': [1]}, ('colour',)),
                                          ({'t_h': []}, ('t_h', 'no values')), ({'t_m': [0.5, 1.5]}, ('t_m', '1.5')),
                                          ('t_h', ('grid must be',)), ([], ('no settings',))])
def test_bad_grids(grid, words):
    with pytest.raises(ValueError) as e: grid_settings(grid)
    assert all(w in str(e.value) for w in words), str(e.value)

def test_grid_settings():
    s = grid_settings({'t_h': [0.8, 0.9], 'colormap': ['gradcam', 'opencv_jet', 'mpl_jet']}, Params(kernel=7))
    assert len(s) == 6 and all(p.kernel == 7 for _, p in s) and s[0] == ({'t_h': 0.8, 'colormap': 'gradcam'}, Params(kernel=7, t_h=0.8))
    assert grid_settings({'t_h': 0.8})[0][1].t_h == 0.8 and grid_settings({'t_h': np.array([0.5, 0.6])})[1][1].t_h == 0.6
    assert one_at_a_time({'t_h': [0.8, 0.9], 'kernel': [5]}) == [{}, {'t_h': 0.8}, {'t_h': 0.9}, {'kernel': 5}]

def test_sensitivity_plots(cached):
    import matplotlib; matplotlib.use('Agg')
    ds, images, hm = cached
    sens = sensitivity(ds, {'t_h': [0.7, 0.9], 'w_r': [0.3, 0.7]}, heatmaps=hm, images=images[:1], progress=False)
    assert set(sens.varied) == {'', 't_h', 'w_r'} and sens.setting.nunique() == 5
    fig = plot_sensitivity(sens)
    assert [a.get_xlabel() for a in fig.axes] == ['t_h', 'w_r']
    fig2 = plot_map(sweep(ds, {'t_h': [0.7, 0.9], 'min_area': [50, 150]}, heatmaps=hm, images=images[:1], progress=False), 't_h', 'min_area')
    assert fig2.axes[0].get_images()[0].get_array().shape == (2, 2)
    with pytest.raises(ValueError, match='metric'): plot_sensitivity(sens, 'hit@9')

def test_label_memo_gives_find_candidates(cached):
    from refexp_explain.clusters import find_candidates
    ds, images, hm = cached
    memo = LabelMemo()
    grid = [p for _, p in grid_settings({'t_h': [0.8, 0.9], 'w_r': [0.5, 1.0], 'kernel': [7, 11]})]
    for s in select_samples(ds, images)[::15]:
        cam = hm.cam(s.id)
        for p in grid:
            a, b = find_candidates(cam, p), staged(cam, p, memo=memo, key=s.id, steps=True).candidates
            assert [(c.box, c.activation, c.area, c.cluster) for c in a] == [(c.box, c.activation, c.area, c.cluster) for c in b], (s.id, p.diff())
            assert all(np.array_equal(c.mask, d.mask) for c, d in zip(a, b))
    assert memo.hits >= memo.misses > 0  # w_r never changes K-means: at least half the settings share
    steps = [k[1][0] for k in memo._d if isinstance(k[1][0], str)]
    assert steps.count('H') == len(select_samples(ds, images)[::15]) and steps.count('H_g') == 2 * steps.count('H')  # one colour map per heatmap, one blur per kernel
    assert step_key(Params(t_h=0.5, w_r=0.1, kernel=7), 'H') == step_key(Params(), 'H') != step_key(Params(colormap='mpl_jet'), 'H')
    assert step_key(Params(t_h=0.5), 'H_g') == step_key(Params(), 'H_g') != step_key(Params(sigma=1.5), 'H_g')
    assert step_key(Params(t_m=0.4), 'regions') == step_key(Params(), 'regions') != step_key(Params(t_m=0.4), 'mask')
    assert labels_key(Params(t_h=0.5, w_r=0.1, min_area=9), 3) == labels_key(Params(), 3)
    assert len({labels_key(Params(), 4), labels_key(Params(), 3), labels_key(Params(kernel=7), 3), labels_key(Params(t_m=0.4), 3),
                labels_key(Params(colormap='mpl_jet'), 3), labels_key(Params(seed=1), 3)}) == 6
    small = LabelMemo(max_bytes=1000)
    small.put('a', np.zeros((20, 20), np.int32)); small.put('b', np.ones((20, 20), np.int32)); small.put('c', np.ones((20, 20), np.int32))
    assert len(small) == 2 and small.get('a') is None and small.get('c').dtype == np.uint8


def test_dataset_table_over_threads_is_the_one_threads(cached):
    "The dataset panel's threads (compiled kernels without the GIL, one shared memo) give the one-thread table; a stale request stops them."
    ds, images, hm = cached
    samples = select_samples(ds, images)
    one = dataset_table(samples, hm, Params(kernel=7), memo=LabelMemo(), threads=1)
    memo = LabelMemo()
    two = dataset_table(samples, hm, Params(kernel=7), memo=memo, threads=2)
    assert two.equals(one) and memo.misses == len(samples)  # every sample's K-means once, from two threads
    assert dataset_table(samples, hm, Params(kernel=7, w_r=0.4, w_g=0.6), memo=memo, threads=2).equals(
        dataset_table(samples, hm, Params(kernel=7, w_r=0.4, w_g=0.6), memo=LabelMemo(), threads=1))
    assert memo.hits >= len(samples)  # the weights do not change K-means: all shared
    calls = []
    def stale(): calls.append(1); return len(calls) > 2
    assert dataset_table(samples, hm, Params(kernel=9), memo=LabelMemo(), threads=2, stale=stale) is None


def test_dataset_table_reports_progress(cached):
    "done(n, total) after each image, in this thread and over worker processes: n rises to the number of samples."
    ds, images, hm = cached
    samples = select_samples(ds, images)
    for kw in (dict(memo=LabelMemo(), threads=2), dict(n_jobs=2)):
        seen = []
        dataset_table(samples, hm, Params(), done=lambda n, total: seen.append((n, total)), **kw)
        ns = [n for n, _ in seen]
        assert len(seen) == len({s.image.id for s in samples}) and ns == sorted(ns) and seen[-1] == (len(samples), len(samples)), seen


# --- the explorer's update logic

def test_odd_kernel_and_tied_weights():
    assert [odd_kernel(k) for k in (1, 2, 3, 10, 11, 0, -4, 200)] == [1, 3, 3, 11, 11, 1, 1, 99]
    assert odd_kernel(50, 1, 51) == 51 and odd_kernel(52, 1, 51) == 51
    assert tie_weights('w_r', 0.6, 0.3, True) == (0.6, 0.4) and tie_weights('w_g', 0.7, 0.25, True) == (0.75, 0.25)
    assert tie_weights('w_r', 0.6, 0.3, False) == (0.6, 0.3)
    with pytest.raises(ValueError, match='w_b'): tie_weights('w_b', 0.1, 0.2, True)

def test_latest_only_drops_stale_work():
    shown, calls = [], []
    def slow(req, stale): calls.append(req); time.sleep(0.03); return req * 2
    w = LatestOnly(slow, lambda req, res: shown.append((req, res)), delay=0.02)
    try:
        for i in range(100): w.submit(i); time.sleep(0.002)
        assert w.wait(10)
        assert shown[-1] == (99, 198) and len(calls) <= 5 and w.published == len(shown)
    finally: w.close()
    shown2 = []
    w2 = LatestOnly(slow, lambda req, res: shown2.append(req), delay=0)
    try:
        for i in range(40): w2.submit(i); time.sleep(0.005)
        assert w2.wait(10) and shown2[-1] == 39 and w2.started < 40 and shown2 == sorted(shown2)
        assert w2.started == w2.published + w2.dropped + w2.failed
    finally: w2.close()

def test_latest_only_stops_a_stale_computation_early():
    started, finished = threading.Event(), []
    def long(req, stale):
        started.set()
        for _ in range(500):
            if stale(): finished.append((req, 'stopped')); return None
            time.sleep(0.01)
        finished.append((req, 'done')); return req
    shown = []
    w = LatestOnly(long, lambda req, res: shown.append(req), delay=0)
    try:
        w.submit('first'); assert started.wait(5)
        w.submit('second')
        assert w.wait(20)
        assert finished[0] == ('first', 'stopped') and shown == ['second'] and w.dropped == 1
    finally: w.close()

def test_latest_only_reports_errors():
    errors = []
    def bad(req, stale): raise ValueError(f"bad {req}")
    w = LatestOnly(bad, lambda req, res: None, delay=0, on_error=lambda req, e: errors.append(str(e)))
    try:
        w.submit(1); assert w.wait(5) and errors == ['bad 1'] and w.failed == 1
    finally: w.close()

def test_sample_view_and_panels(cached):
    ds, images, hm = cached
    s = select_samples(ds, images)[0]
    v = sample_view(hm.cam(s.id), s, Params())
    r = score_cam(hm.cam(s.id), s, Params())
    assert v.scores == r['scores'] and v.outcome == r['outcome'] and len(v.candidates) == r['n_candidates']
    assert v.stages.H.shape == (s.image.height, s.image.width, 3) and v.stages.regions.mask.shape == v.stages.H.shape[:2]
    assert v.stages.labels.shape == v.stages.H.shape[:2]
    pngs = render_sample(v, ds.image(s.image.id), width=200)
    assert set(pngs) == {'heatmap', 'active', 'clusters', 'boxes'} and all(p.startswith(b'\x89PNG') for p in pngs.values())

def test_explorer_update_logic(cached):
    ds, images, hm = cached
    images = images[:2]
    samples = select_samples(ds, images)
    ex = explore(ds, images=images, heatmaps=hm, progress=False)
    try:
        assert ex.wait(120) and ex.view is not None and ex.table.equals(dataset_table(samples, hm, Params()))
        ex.set(t_h=0.6); assert ex.wait(120)
        assert ex.params == Params(t_h=0.6) and ex.view.params.t_h == 0.6 and ex.table.equals(dataset_table(samples, hm, Params(t_h=0.6), memo=ex.memo))
        ex.set(kernel=8); assert ex.wait(120)
        assert ex.params.kernel == 9 and ex.controls['kernel'].value == 9 and ex.view.params.kernel == 9
        ex.set(tie=True, w_r=0.6); assert ex.wait(120)
        assert (ex.params.w_r, ex.params.w_g) == (0.6, 0.4) and ex.controls['w_g'].value == 0.4
        ex.set(w_g=0.25); assert ex.wait(120) and (ex.params.w_r, ex.params.w_g) == (0.75, 0.25)
        ex.set(tie=False, w_g=0.5); assert ex.wait(120) and (ex.params.w_r, ex.params.w_g) == (0.75, 0.5)
        ex.set(sample=len(samples) - 1); assert ex.wait(120) and ex.view.sample == samples[-1]
        n0, m0 = ex.dataset_worker.started, ex.sample_worker.started
        for v in np.linspace(50, 600, 30): ex.set(min_area=int(v)); time.sleep(0.01)
        assert ex.wait(120) and ex.params.min_area == 600 and ex.view.params.min_area == 600
        assert ex.table.equals(dataset_table(samples, hm, ex.params, memo=ex.memo))
        assert ex.dataset_worker.started - n0 < 10 and ex.sample_worker.started - m0 < 30
        with pytest.raises(ValueError, match='unknown control'): ex.set(t_x=1)
    finally: ex.close()

def test_cache_heatmaps_on_an_unwritable_cache_warns_once_for_all_workers(tmp_path):
    "A cache folder that cannot be written (a file stands where it should be): the maps are computed, with one CacheWriteWarning for the call, not one per worker or image (#20 item 8)."
    import warnings
    ds = load_dataset(DATA)
    images = list(ds.images)[:2]
    blocked = tmp_path / 'cache'; blocked.write_text('not a folder')
    cache = gradcam.HeatmapCache(blocked)
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter('always')
        hm = cache_heatmaps(ds, images, cache=cache, n_jobs=2, progress=False)
    assert [type(x.message) for x in w] == [gradcam.CacheWriteWarning] and cache.write_error
    assert len(hm) == len(select_samples(ds, images)) and hm.misses == len(hm)
    assert not list(tmp_path.rglob('*.tmp'))

def test_sweep_on_a_large_photo_is_evaluate_on_its_working_image(tmp_path):
    "cache_heatmaps keeps the working image's maps (its size in `sizes`), and the sweep's records at Params() are evaluate's: boxes in the photo's pixels."
    import json
    from PIL import Image
    from refexp_explain.evaluation import evaluate
    img = np.full((3000, 4000, 3), 235, np.uint8); img[1000:1600, 2400:3000] = (220, 30, 30)
    Image.fromarray(img).save(tmp_path / 'large.png')
    (tmp_path / 'annotations.json').write_text(json.dumps(dict(name='large', images=[dict(id='large', file='large.png', width=4000, height=3000, difficulty='easy')],
        targets=[dict(id='large/0', image='large', box=[2400, 1000, 3000, 1600], label='square', expressions=['the red square'])])))
    ds, cache = load_dataset(tmp_path), gradcam.HeatmapCache(tmp_path / 'cache')
    hm = cache_heatmaps(ds, cache=cache, progress=False)
    assert list(hm.sizes.values()) == [(768, 1024)] and hm.cam('large/0#0').shape == (768, 1024)
    rec = sweep_records(ds, [{}], heatmaps=hm, n_jobs=1, progress=False).iloc[0]
    ev = evaluate(ds, 'gradcam', cache=cache, progress=False, n_jobs=1).records[0]
    assert cache.hits == 1 and rec['candidates'] == ev['candidates'] and rec['scores'] == ev['scores'] and rec['outcome'] == ev['outcome']
    for x1, y1, x2, y2 in rec['candidates']: assert 0 <= x1 < x2 <= 4000 and 0 <= y1 < y2 <= 3000
    v = sample_view(hm.cam('large/0#0'), select_samples(ds)[0], Params())
    assert v.boxes == ev['candidates'] and v.scores == ev['scores']
    assert set(render_sample(v, np.zeros((768, 1024, 3), np.uint8))) == {'heatmap', 'active', 'clusters', 'boxes'}
