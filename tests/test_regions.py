import json
import numpy as np
import pytest

from refexp_explain.regions import Params, PRESETS, FIELDS, check_cam, heatmap_colours, active_regions, num_clusters, warm_mask


def blob(shape, cy, cx, s, peak):
    y, x = np.mgrid[:shape[0], :shape[1]]
    return peak * np.exp(-((x - cx) ** 2 + (y - cy) ** 2) / (2 * s ** 2))


def test_paper_defaults():
    p = Params()
    assert (p.t_h, p.t_m, p.min_area, p.kernel, p.sigma, p.w_r, p.w_g) == (0.9, 0.5, 150, 11, 0.0, 0.7, 0.3)
    assert (p.max_iter, p.init, p.n_init, p.colormap, p.features, p.background_candidate, p.path) == (300, 'random', 10, 'gradcam', 'heatmap', False, 'exact')
    assert Params.preset('paper') == p and Params.preset() == p


def test_frozen_and_hashable():
    p = Params()
    with pytest.raises(Exception): p.kernel = 5
    assert len({p, p.replace(kernel=13), Params()}) == 2


def test_json_round_trip_every_preset():
    for name in PRESETS:
        p = Params.preset(name)
        assert Params.from_dict(json.loads(json.dumps(p.to_dict()))) == p
        assert Params.from_json(p.to_json()) == p


def test_replace_parses_strings():
    q = Params().replace(kernel='15', t_m='0.4', background_candidate='true', features='image', seed='7')
    assert (q.kernel, q.t_m, q.background_candidate, q.features, q.seed) == (15, 0.4, True, 'image', 7)
    assert isinstance(q.kernel, int) and isinstance(q.t_m, float)
    assert Params.parse('background_candidate', 'No') is False and Params.parse('min_area', '2e2') == 200
    assert Params().replace(sigma=1).sigma == 1.0 and isinstance(Params().replace(sigma=1).sigma, float)


@pytest.mark.parametrize('changes, words', [
    (dict(kernel=10), ['kernel', 'odd']), (dict(kernel=0), ['kernel']), (dict(t_h=1.5), ['t_h', '[0, 1]']),
    (dict(t_m=-0.1), ['t_m']), (dict(min_area=0), ['min_area']), (dict(n_init=0), ['n_init']),
    (dict(w_r=-1), ['w_r']), (dict(sigma=float('nan')), ['sigma', 'finite']), (dict(init='kmeans'), ['init', 'random']),
    (dict(colormap='viridis'), ['colormap', 'gradcam']), (dict(path='fast'), ['path']), (dict(connectivity=6), ['connectivity']),
    (dict(kernel='abc'), ['kernel', 'abc']), (dict(min_area=2.5), ['min_area', 'integer']), (dict(background_candidate=1), ['background_candidate']),
    (dict(bogus=1), ['bogus']), (dict(features=3), ['features']),
])
def test_bad_values_name_the_field(changes, words):
    with pytest.raises(ValueError) as e: Params().replace(**changes)
    assert all(w in str(e.value) for w in words), str(e.value)


def test_from_dict_rejects_unknown_and_non_dict():
    with pytest.raises(ValueError, match='nope'): Params.from_dict({'nope': 1})
    with pytest.raises(ValueError): Params.from_dict([('kernel', 11)])
    with pytest.raises(ValueError, match='preset'): Params.preset('x')


def test_fields_cover_every_parameter():
    assert set(FIELDS) == set(Params().to_dict())


def test_check_cam_errors():
    for bad, word in [(np.array([[0.1, np.nan]]), 'NaN'), (np.array([[0.1, np.inf]]), 'NaN or infinite'), (np.array([[0.0, 1.01]]), 'outside [0, 1]'),
                      (np.array([[-0.01, 0.5]]), 'outside [0, 1]'), (np.zeros((3, 3, 3)), 'H×W'), (np.zeros((0, 3)), 'empty'), (np.array([['a']]), 'dtype')]:
        with pytest.raises(ValueError, match=word.replace('[', r'\[').replace(']', r'\]')): check_cam(bad)
    assert check_cam(np.ones((2, 2), np.float64)).dtype == np.float32


def test_active_regions_and_k():
    shape = (120, 160)
    cam = np.clip(blob(shape, 40, 40, 12, 1.0) + blob(shape, 80, 115, 10, 0.6) + blob(shape, 100, 20, 2.5, 0.7), 0, 1)
    R = active_regions(heatmap_colours(cam))
    assert R.n_components == 3 and R.k == 3 and len(R.kept) == 2
    assert R.mask.sum() == R.areas.sum() and (R.labels > 0).sum() == R.mask.sum()
    assert num_clusters(heatmap_colours(cam), Params().replace(min_area=1)) == 4
    assert num_clusters(heatmap_colours(cam), Params().replace(k_background=False)) == 2
    # 4-connectivity splits diagonal neighbours
    H = np.zeros((4, 4, 3), np.float32); H[0, 0, 0] = H[1, 1, 0] = 1
    assert active_regions(H, Params().replace(min_area=1)).n_components == 1
    assert active_regions(H, Params().replace(min_area=1, connectivity=4)).n_components == 2


def test_u_uses_red_or_green_strictly():
    H = np.zeros((1, 4, 3), np.float32); H[0, 0, 0] = 0.95; H[0, 1, 1] = 0.95; H[0, 2, 2] = 1.0; H[0, 3, :2] = 0.9
    assert warm_mask(H, 0.9).tolist() == [[True, True, False, False]]


def test_edge_cases_of_k():
    assert num_clusters(heatmap_colours(np.zeros((30, 40)))) == 1
    assert num_clusters(heatmap_colours(np.full((30, 40), 0.5))) == 2
    assert num_clusters(heatmap_colours(np.full((5, 5), 0.5))) == 1


def test_warm_mask_is_strict_at_the_float32_threshold():
    "A channel equal to the threshold (as float32) is not warm; the next float32 above it is."
    H = np.zeros((2, 3, 3), np.float32)
    for t in (0.1, 0.5, 0.9, 0.7):
        H[0, :, 0] = np.float32(t)
        H[1, :, 1] = np.nextafter(np.float32(t), np.float32(1))
        assert warm_mask(H, t).tolist() == [[False] * 3, [True] * 3]


def test_components_on_the_bounding_box_are_the_whole_images():
    "Labels (their numbering too) and stats equal OpenCV's on the whole mask, for blobs at odd and even offsets, both connectivities."
    import cv2
    from refexp_explain.regions import components
    rng = np.random.default_rng(3)
    for i in range(40):
        m = np.zeros((97, 131), bool)
        y, x = rng.integers(0, 60, 2); m[y:y + 30, x:x + 60] = rng.random((30, 60)) < 0.45  # many small touching parts
        for conn in (4, 8):
            _, ref_l, ref_s, _ = cv2.connectedComponentsWithStats(m.astype(np.uint8), connectivity=conn, ltype=cv2.CV_32S)
            l, s = components(m, conn)
            assert np.array_equal(l, ref_l) and np.array_equal(s, ref_s[1:])
    l, s = components(np.zeros((8, 9), bool))
    assert not l.any() and l.dtype == np.int32 and s.shape == (0, 5)


@pytest.mark.parametrize('changes, words', [
    (dict(max_iter=100_000_000), ['max_iter=100000000', '[1, 10000]']), (dict(n_init=100_000), ['n_init=100000', '[1, 1000]']),
    (dict(seed=2**32), ['seed=4294967296']), (dict(seed=10**400), ['seed']), (dict(kernel=257), ['kernel=257', '[1, 255]']),
    (dict(w_r=2.0), ['w_r=2.0', '[0, 1]']), (dict(sigma=1e9), ['sigma']), (dict(tol=5.0), ['tol']), (dict(xy_weight=1e6), ['xy_weight']),
    (dict(reduced_side=100_000), ['reduced_side']), (dict(min_area=10**9), ['min_area']),
])
def test_values_outside_the_range_that_can_run(changes, words):
    "Values that passed validation and then died (MemoryError), ran without end, or failed deep inside NumPy (a seed ≥ 2³²)."
    with pytest.raises(ValueError) as e: Params().replace(**changes)
    assert all(w in str(e.value) for w in words), str(e.value)
    with pytest.raises(ValueError): Params().replace(**{k: str(v) for k, v in changes.items()})  # as --set gives them


def test_every_range_end_runs():
    from refexp_explain.regions import RANGES
    for name, (lo, hi) in RANGES.items():
        for v in (lo, hi):
            if name == 'kernel' and v % 2 == 0: continue
            assert getattr(Params().replace(**{name: v}), name) == v, name
