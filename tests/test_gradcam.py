"Tests of refexp_explain.gradcam: colormaps, Grad-CAM against captum (on the default scorer), heatmaps, the cache."
import cv2, matplotlib, numpy as np, pytest, torch
from refexp_explain.gradcam import (COLORMAPS, HeatmapCache, colormap, default_scorer, grad_cam, gradcam_cells, heatmap,
                                    heatmaps, upsample_cam)
from refexp_explain.concept import ConceptScorer, Design, preprocess
from refexp_explain.data import load_dataset
from conftest import DATA

# ---------------------------------------------------------------- colormaps
def _ref_gradcam(v):
    "ramprs/grad-cam utils.to_heatmap, written out per value."
    if v <= .25: return (0, 4 * v, 1)
    if v <= .5: return (0, 1, 2 - 4 * v)
    if v <= .75: return (4 * v - 2, 1, 0)
    return (1, 4 - 4 * v, 0)

def test_gradcam_colormap_formula():
    v = np.linspace(0, 1, 401)
    got = colormap(v[None], 'gradcam')[0]
    assert np.allclose(got, [_ref_gradcam(x) for x in v], atol=1e-6)
    assert colormap(np.zeros((2, 3))).shape == (2, 3, 3) and colormap(np.zeros((2, 3))).dtype == np.float32

def test_gradcam_colormap_bit_for_bit_at_the_knots():
    "Exactly the piecewise float32 values (the thresholds r, g > 0.9 and > 0.5 act on them), knots and their neighbours included."
    knots = np.float32([0, .25, .5, .75, 1])
    v = np.concatenate([np.random.default_rng(0).random(20000, np.float32), knots, np.nextafter(knots, 2), np.nextafter(knots, -1)])
    ref = np.array([_ref_gradcam(np.float32(x)) for x in np.clip(v, 0, 1)], np.float32)
    got = colormap(v[None], 'gradcam')[0]
    assert np.array_equal(got.view(np.uint32), ref.view(np.uint32))

def test_opencv_and_mpl_jets():
    v = np.linspace(0, 1, 256, dtype=np.float32)[None]
    ref = cv2.applyColorMap(np.rint(v * 255).astype(np.uint8), cv2.COLORMAP_JET)[..., ::-1] / 255
    assert np.allclose(colormap(v, 'opencv_jet'), ref, atol=1e-6)
    assert np.allclose(colormap(v, 'mpl_jet'), matplotlib.colormaps['jet'](v)[..., :3], atol=1e-6)
    assert set(COLORMAPS) == {'gradcam', 'opencv_jet', 'mpl_jet'}

def test_colormap_bad_input():
    with pytest.raises(ValueError, match='unknown colormap'): colormap(np.zeros((2, 2)), 'viridis')
    with pytest.raises(ValueError, match='H×W'): colormap(np.zeros((2, 2, 3)))
    assert colormap(np.array([[-1., 2.]])).min() >= 0  # clipped

# ---------------------------------------------------------------- Grad-CAM
def test_all_zero_cam_stays_zero():
    h = grad_cam(torch.zeros(2, 4, 3, 3), lambda a: a.sum((1, 2, 3)), (10, 12))
    assert h.shape == (2, 10, 12) and (h == 0).all() and not np.isnan(h).any()
    assert (upsample_cam(np.full((4, 4), 3.), (8, 8)) == 0).all()

def test_upsample_range():
    h = upsample_cam(np.random.default_rng(0).random((14, 14)), (57, 91))
    assert h.dtype == np.float32 and h.shape == (57, 91) and np.isclose(h.min(), 0) and np.isclose(h.max(), 1)

@pytest.fixture(scope='module')
def scorer(): return default_scorer()

@pytest.fixture(scope='module')
def ds(): return load_dataset(DATA)

@pytest.mark.parametrize('expr,design', [('the red bike leaning on the railing', Design()),
                                         ('dog on the left with its nose to the ground', Design(priors='add', combine='logmix')),
                                         ('the white truck on the right', Design(priors='and'))])
def test_matches_captum_layergradcam(scorer, ds, expr, design):
    "Our Grad-CAM equals captum's LayerGradCam on the same model, layer (the last conv block's output) and score."
    from captum.attr import LayerGradCam
    sc = scorer if design == scorer.design else ConceptScorer(design=design)
    img = ds.image('darknet_dog')
    model = sc.model
    class Wrapped(torch.nn.Module):
        def __init__(self):
            super().__init__(); self.layer = torch.nn.Identity()
        def forward(self, x):
            return sc.score(self.layer(model.extract_features(x)), [expr] * len(x), [img] * len(x))
    net = Wrapped()
    x = preprocess(img, sc.input_size)
    ref = LayerGradCam(net, net.layer).attribute(x, relu_attributions=True)[:, 0].detach()
    ours = gradcam_cells(sc.features([img]), lambda a: sc.score(a, [expr], [img]))
    assert ours.shape == ref.shape == (1, 14, 14)
    assert ref.abs().max() > 0
    assert torch.allclose(ours, ref, atol=1e-5, rtol=1e-5), float((ours - ref).abs().max())

# ---------------------------------------------------------------- heatmaps
def test_heatmap_shape_and_batch(scorer, ds):
    img = ds.image('darknet_dog')
    exprs = ['the red bike', 'the dog', 'THE DOG', 'the white truck']
    hs = heatmaps(img, exprs, scorer)
    assert len(hs) == 4 and all(h.shape == img.shape[:2] and h.dtype == np.float32 for h in hs)
    assert all(0 <= h.min() and h.max() <= 1 for h in hs)
    assert np.allclose(hs[1], hs[2], atol=1e-6)  # case does not matter
    assert np.allclose(heatmap(img, 'the white truck', scorer), hs[3], atol=1e-5)  # batched = one at a time
    assert not np.allclose(hs[0], hs[1])

@pytest.mark.parametrize('bad', ['', '   ', '\n\t '])
def test_empty_expression(scorer, bad):
    with pytest.raises(ValueError, match='empty expression'): heatmap(np.zeros((32, 32, 3), np.uint8), bad, scorer)
    with pytest.raises(ValueError, match=r'expressions\[1\]'): heatmaps(np.zeros((32, 32, 3), np.uint8), ['a cup', bad], scorer)

def test_long_non_ascii_unknown_expressions(scorer, ds):
    img = ds.image('darknet_dog')
    long = ('the red bike next to the dog and ' * 80)[:2000]
    assert len(long) == 2000
    for e in [long, 'le vélo rouge à côté du chien', '红色的自行车', 'zxqvb blorfish', '🚲 !!', '42']:
        h = heatmap(img, e, scorer)
        assert h.shape == img.shape[:2] and np.isfinite(h).all()

def test_grayscale_and_tiny_images(scorer, ds):
    gray = cv2.cvtColor(ds.image('darknet_dog'), cv2.COLOR_RGB2GRAY)
    h = heatmap(gray, 'the dog', scorer)
    assert h.shape == gray.shape and np.isfinite(h).all()
    tiny = np.random.default_rng(0).integers(0, 256, (16, 16, 3), dtype=np.uint8)
    h = heatmap(tiny, 'the red bike', scorer)
    assert h.shape == (16, 16) and np.isfinite(h).all()

# ---------------------------------------------------------------- cache
class Counting:
    "The real scorer, counting how often it runs the model."
    def __init__(self, s): self.s, self.calls = s, 0; self.name, self.version, self.input_size = s.name, s.version, s.input_size
    def features(self, images): self.calls += 1; return self.s.features(images)
    def score(self, A, e, i): return self.s.score(A, e, i)

def test_cache_hit_and_miss(scorer, ds, tmp_path):
    img = ds.image('darknet_dog')
    cache, sc = HeatmapCache(tmp_path), Counting(scorer)
    h1 = heatmap(img, 'the dog', sc, cache)
    assert sc.calls == 1 and cache.misses == 1 and cache.hits == 0 and len(cache) == 1
    h2 = heatmap(img, 'the dog', sc, cache)
    assert sc.calls == 1 and cache.hits == 1  # a hit does not run the model
    assert np.array_equal(h1, h2)  # and returns exactly what the miss computed
    hs = heatmaps(img, ['the dog', 'the red bike'], sc, cache)
    assert sc.calls == 2 and cache.hits == 2 and len(cache) == 2 and np.array_equal(hs[0], h1)
    heatmap(img[:, ::-1], 'the dog', sc, cache)  # other image content: a miss
    assert sc.calls == 3 and len(cache) == 3
    other = Counting(ConceptScorer(input_size=224))
    heatmap(img, 'the dog', other, cache)  # other input size: a miss
    assert other.calls == 1 and len(cache) == 4

def test_cache_root_from_env(tmp_path, monkeypatch):
    monkeypatch.setenv('REFEXP_CACHE', str(tmp_path / 'c'))
    assert HeatmapCache().root == tmp_path / 'c'
    monkeypatch.delenv('REFEXP_CACHE')
    assert HeatmapCache().root.name == 'refexp-explain'

def test_corrupt_cache_entry_is_a_miss(scorer, ds, tmp_path):
    img = ds.image('darknet_dog')
    cache = HeatmapCache(tmp_path)
    h = heatmap(img, 'the dog', scorer, cache)
    p = next((tmp_path / 'heatmaps').glob('*/*.npz')); p.write_bytes(b'garbage')
    assert np.array_equal(heatmap(img, 'the dog', scorer, cache), h)


def test_compiled_jet_is_the_numpy_expression_bit_for_bit():
    "The one-pass kernel for H×W maps gives the bits of the clipped-line NumPy expression (values outside [0, 1] and NaN included)."
    from refexp_explain.gradcam import gradcam_jet
    rng = np.random.default_rng(3)
    v = np.concatenate([rng.uniform(-0.2, 1.2, 20000), np.linspace(0, 1, 4097), [np.nan, -0.0, 0.125, 0.375, 0.625, 0.875]]).astype(np.float32)
    v4 = np.clip(v, 0, 1) * np.float32(4)
    ref = np.stack([np.clip(v4 - 2, 0, 1), np.clip(np.minimum(v4, 4 - v4), 0, 1), np.clip(2 - v4, 0, 1)], -1)
    got = gradcam_jet(v.reshape(1, -1))[0]
    assert got.dtype == np.float32 and np.array_equal(got.view(np.uint32), ref.view(np.uint32))
    w = v[:24102].reshape(2, -1)
    assert np.array_equal(gradcam_jet(w), gradcam_jet(w[None])[0], equal_nan=True)  # the NumPy path for other shapes


def test_torch_threads_sets_and_restores():
    import torch
    from refexp_explain.gradcam import torch_threads
    before = torch.get_num_threads()
    with torch_threads(1): assert torch.get_num_threads() == 1
    assert torch.get_num_threads() == before
    with torch_threads(None): assert torch.get_num_threads() == before
    with pytest.raises(RuntimeError):
        with torch_threads(1): raise RuntimeError('inside')
    assert torch.get_num_threads() == before


def test_upsample_is_pytorchs_interpolate_and_minmax():
    "The compiled upsampling and min–max give PyTorch's interpolate + (up − min) / (max − min) to the last bit or two (the bits themselves depend on PyTorch's code path and the CPU's fused multiply-add), and zeros for a map without contrast (a constant 0.7 interpolates to 0.7 and 0.70000005)."
    import torch.nn.functional as F
    def reference(c, size):
        up = F.interpolate(torch.as_tensor(c, dtype=torch.float32)[:, None], size=size, mode='bilinear', align_corners=False)[:, 0]
        lo, hi = up.amin(dim=(1, 2), keepdim=True), up.amax(dim=(1, 2), keepdim=True)
        ok = (hi - lo) > 1e-5 * hi.abs().clamp_min(1e-30)
        return torch.where(ok, (up - lo) / torch.where(ok, hi - lo, torch.ones_like(hi)), torch.zeros_like(up)).numpy()
    rng = np.random.default_rng(3)
    maps = np.stack([rng.random((14, 14)), rng.random((14, 14)) ** 4 * 1e-3, np.full((14, 14), 0.7), rng.random((14, 14)) * 1e-36]).astype(np.float32)
    # (a NaN is an error now, not a map of zeros: test_a_non_finite_cam_is_an_error_not_zeros)
    for size in ((480, 640), (37, 23), (14, 14), (20, 31)):
        out = upsample_cam(maps, size)
        assert out.dtype == np.float32 and out.shape == (4, *size) and np.abs(out - reference(maps, size)).max() <= 3e-7
        assert not out[2].any() and not out[3].any() and all(out[i].min() == 0 and out[i].max() == 1 for i in (0, 1))


def test_upsample_rejects_bad_shapes():
    "An empty or 1-D map, or a size that is not positive, is a ValueError that names it (not a crash in the compiled kernel)."
    for cells, size, word in [(np.zeros((0, 3)), (5, 5), 'cells'), (np.zeros(7), (5, 5), 'cells'), (np.ones((3, 3)), (0, 5), 'size')]:
        with pytest.raises(ValueError, match=word): upsample_cam(cells, size)

# ---------------------------------------------------------------- segment pooling (4.5)
# ---------------------------------------------------------------- a cache that cannot lie (#20 item 6), or cannot be written (item 8)
def _keys(cache, img, exprs, scorer):
    from refexp_explain.gradcam import image_digest
    return [cache.key(image_digest(img), e, scorer) for e in exprs]

def test_poisoned_cache_entries_are_detected_recomputed_and_rewritten(scorer, ds, tmp_path):
    "An entry of the wrong shape, one holding NaN, and another key's entry copied into place are each rejected, recomputed and rewritten: the maps equal the clean run's."
    import shutil
    from refexp_explain.gradcam import heatmap_cells, stored_shape
    img, exprs = ds.image('darknet_dog'), ['the dog', 'the bicycle']
    clean = [heatmap(img, e, scorer) for e in exprs]  # no cache at all (one expression a call: a batch of two adds in another order)
    cache = HeatmapCache(tmp_path)
    assert all(np.array_equal(heatmap(img, e, scorer, cache), c) for e, c in zip(exprs, clean))
    k_dog, k_bike = _keys(cache, img, exprs, scorer)
    shape = stored_shape(scorer, img.shape[:2])
    good = cache.get(k_dog, shape)
    nan = good.copy(); nan[3, 4] = np.nan
    for poison in (lambda: cache.put(k_dog, np.zeros((14, 14), np.float32)),  # the wrong shape (a raw CAM), stored with its own key and checksum
                   lambda: cache.put(k_dog, nan),  # one NaN cell
                   lambda: shutil.copyfile(cache.path(k_bike), cache.path(k_dog))):  # the bicycle's entry under the dog's key
        poison()
        before = cache.rejected
        got = heatmaps(img, exprs, scorer, cache)  # the bicycle's entry is read, the dog's recomputed alone
        assert cache.rejected == before + 1, cache.problems
        assert all(np.array_equal(a, b) for a, b in zip(got, clean))
        assert np.array_equal(cache.get(k_dog, shape), good)  # and the entry was rewritten
    assert [why.split(' ')[0] for _, why in cache.problems] == ['shape', '1', 'it']
    p = cache.path(k_dog); raw = bytearray(p.read_bytes()); raw[len(raw) // 2] ^= 0xFF; p.write_bytes(bytes(raw))  # a flipped bit in the map
    assert np.array_equal(heatmaps(img, exprs[:1], scorer, cache)[0], clean[0]) and cache.rejected == 4

def test_a_non_finite_cam_is_an_error_not_zeros():
    c = np.ones((14, 14), np.float32); c[2, 5] = np.nan; c[0, 0] = 2
    with pytest.raises(ValueError, match=r'non-finite.*row 2, column 5'): upsample_cam(c, (50, 60))
    c[2, 5] = np.inf
    with pytest.raises(ValueError, match='non-finite'): upsample_cam(np.stack([np.ones_like(c), c]), (50, 60))

def test_a_scorer_that_makes_a_nan_map_is_an_error_naming_it(scorer, ds, tmp_path):
    class NaNScorer(Counting):
        def score(self, A, e, i): return self.s.score(A, e, i) * float('nan')
    cache = HeatmapCache(tmp_path)
    with pytest.raises(ValueError, match="heatmap of 'the dog' has 196 non-finite"):
        heatmap(ds.image('darknet_dog'), 'the dog', NaNScorer(ConceptScorer(design=Design(segments=0))), cache)
    assert len(cache) == 0  # nothing stored

@pytest.mark.parametrize('how', ['file-as-folder', 'directory-as-entry', 'disk-full'])
def test_an_unwritable_cache_computes_without_storing_warns_once_and_leaves_no_temporary_files(scorer, ds, tmp_path, how):
    import os, warnings
    from refexp_explain.gradcam import CacheWriteWarning
    img, exprs = ds.image('darknet_dog'), ['the dog', 'the bicycle', 'the red car']
    clean = heatmaps(img, exprs, scorer)
    root = tmp_path / 'cache'
    if how == 'file-as-folder': root.write_text('not a folder')  # (root ignores chmod, so a read-only folder is simulated so)
    cache = HeatmapCache(root)
    for k in _keys(cache, img, exprs, scorer):
        if how == 'directory-as-entry': cache.path(k).mkdir(parents=True)
        if how == 'disk-full':  # the temporary file is /dev/full: every write fails with ENOSPC, as on a full disk
            cache.path(k).parent.mkdir(parents=True, exist_ok=True); os.symlink('/dev/full', cache.temporary(k))
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter('always')
        got = heatmaps(img, exprs, scorer, cache)
        again = heatmaps(img, exprs, scorer, cache)
    assert [type(x.message) for x in w] == [CacheWriteWarning], [str(x.message) for x in w]  # one warning for the cache, not one per entry
    assert 'cannot be written' in str(w[0].message) and str(root) in str(w[0].message)
    assert all(np.array_equal(a, b) for a, b in zip(got + again, clean + clean))
    assert cache.write_error and not [p for p in tmp_path.rglob('*.tmp') if not p.is_symlink()]  # no temporary file left behind
    if how == 'disk-full': assert not os.path.lexists(cache.temporary(_keys(cache, img, exprs, scorer)[0]))  # the one written to, removed

# ---------------------------------------------------------------- latency (#20 item 14): the segmentation, and the photo memo
