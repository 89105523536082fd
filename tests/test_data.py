"Tests of refexp_explain.data: the bundled dataset, every bad-input case, and image loading."
import io, json, shutil
from pathlib import Path
import numpy as np, pytest
from PIL import Image
from refexp_explain.data import load_dataset, load_image, DatasetError, ImageError, Sample, DIFFICULTIES
from conftest import DATA

def test_bundled_dataset_loads():
    ds = load_dataset(DATA)
    assert (len(ds.images), len(ds.targets), len(ds)) == (35, 56, 336)
    s = next(iter(ds))
    assert isinstance(s, Sample) and s.image.id == s.target.image and s.expression in s.target.expressions
    summ = ds.summary()
    assert summ.loc['all', 'expressions'] == 336 and summ.loc[list(DIFFICULTIES), 'images'].sum() == 35

def _err(d):
    with pytest.raises(DatasetError) as e: load_dataset(d)
    return str(e.value)

def test_malformed_json(ds_copy):
    d, raw, save = ds_copy
    (d / 'annotations.json').write_text('{"images": [1, 2,')
    msg = _err(d)
    assert 'annotations.json' in msg and 'malformed JSON' in msg and 'line 1' in msg

def test_missing_annotations(tmp_path):
    assert 'no such annotations file' in _err(tmp_path)

def test_missing_image_file(ds_copy):
    d, raw, save = ds_copy
    (d / raw['images'][3]['file']).unlink()
    msg = _err(d)
    assert f"images[3] (id '{raw['images'][3]['id']}')" in msg and "'file'" in msg and 'not found' in msg

def test_image_size_mismatch(ds_copy):
    d, raw, save = ds_copy
    raw['images'][0]['width'] += 1; save()
    msg = _err(d)
    assert "'width/height'" in msg and 'darknet_dog' in msg and '769×576' in msg and '768×576' in msg

@pytest.mark.parametrize('box,word', [([-1, 10, 50, 50], 'outside'), ([10, 10, 10000, 50], 'outside'),
                                       ([50, 10, 40, 60], 'degenerate'), ([10, 10, 10, 60], 'degenerate'),
                                       ([1, 2, 3], '4 finite numbers'), ([1, 2, 'x', 4], '4 finite numbers')])
def test_bad_box(ds_copy, box, word):
    d, raw, save = ds_copy
    raw['targets'][5]['box'] = box; save()
    msg = _err(d)
    assert f"targets[5] (id '{raw['targets'][5]['id']}')" in msg and "'box'" in msg and word in msg

def test_unknown_difficulty(ds_copy):
    d, raw, save = ds_copy
    raw['images'][2]['difficulty'] = 'very hard'; save()
    msg = _err(d)
    assert "'difficulty'" in msg and "'very hard'" in msg

def test_duplicate_ids(ds_copy):
    d, raw, save = ds_copy
    raw['images'][1]['id'] = raw['images'][0]['id']
    raw['targets'][1]['id'] = raw['targets'][0]['id']; save()
    with pytest.raises(DatasetError) as e: load_dataset(d)
    assert any('duplicate image id' in p for p in e.value.problems)
    assert any('duplicate target id' in p for p in e.value.problems)

def test_unknown_image(ds_copy):
    d, raw, save = ds_copy
    raw['targets'][0]['image'] = 'no_such_image'; save()
    msg = _err(d)
    assert "'image'" in msg and "unknown image id 'no_such_image'" in msg

@pytest.mark.parametrize('exprs,field', [([], "'expressions'"), (None, "'expressions'"), (['ok', ''], "'expressions[1]'"), (['   '], "'expressions[0]'")])
def test_empty_expressions(ds_copy, exprs, field):
    d, raw, save = ds_copy
    raw['targets'][4]['expressions'] = exprs; save()
    msg = _err(d)
    assert field in msg and raw['targets'][4]['id'] in msg

def test_all_problems_reported_and_original_untouched(ds_copy):
    d, raw, save = ds_copy
    raw['images'][0]['difficulty'] = 'x'; raw['targets'][3]['box'] = [5, 5, 1, 1]; save()
    before = (d / 'annotations.json').read_bytes()
    with pytest.raises(DatasetError) as e: load_dataset(d)
    assert len(e.value.problems) >= 2 and (d / 'annotations.json').read_bytes() == before

# ---- images

def _save(tmp_path, im, name, **kw):
    p = tmp_path / name; im.save(p, **kw); return p

def test_grayscale_and_16bit(tmp_path):
    g = load_image(_save(tmp_path, Image.fromarray(np.full((4, 5), 77, np.uint8)), 'g.png'))
    assert g.shape == (4, 5, 3) and g.dtype == np.uint8 and (g == 77).all()
    a16 = np.full((3, 3), 65535, np.uint16); a16[0, 0] = 257 * 10
    p = _save(tmp_path, Image.fromarray(a16), 'g16.png')
    x = load_image(p)
    assert x.dtype == np.uint8 and x[1, 1, 0] == 255 and x[0, 0, 0] == 10

def test_alpha_composited_over_white(tmp_path):
    a = np.zeros((2, 2, 4), np.uint8); a[0, 0] = (0, 0, 255, 255)
    x = load_image(_save(tmp_path, Image.fromarray(a, 'RGBA'), 'a.png'))
    assert x[0, 0].tolist() == [0, 0, 255] and x[1, 1].tolist() == [255, 255, 255]
    la = Image.fromarray(np.stack([np.zeros((2, 2), np.uint8), np.full((2, 2), 0, np.uint8)], -1), 'LA')
    assert (load_image(_save(tmp_path, la, 'la.png')) == 255).all()

def test_palette_and_cmyk(tmp_path):
    p = Image.fromarray(np.array([[[255, 0, 0], [0, 255, 0]]], np.uint8)).convert('P')
    assert load_image(_save(tmp_path, p, 'p.png')).tolist() == [[[255, 0, 0], [0, 255, 0]]]
    c = Image.new('CMYK', (3, 2), (0, 255, 255, 0))  # pure red in CMYK
    x = load_image(_save(tmp_path, c, 'c.jpg', quality=100))
    assert x.shape == (2, 3, 3) and x[0, 0, 0] > 200 and x[0, 0, 1] < 60

def test_exif_orientation(tmp_path):
    im = Image.fromarray(np.zeros((2, 4, 3), np.uint8))
    ex = Image.Exif(); ex[0x0112] = 6  # rotate 90°
    p = tmp_path / 'o.jpg'; im.save(p, exif=ex)
    assert load_image(p).shape == (4, 2, 3)

def test_bad_files(tmp_path):
    (tmp_path / 'empty.jpg').write_bytes(b'')
    (tmp_path / 'text.png').write_text('not an image at all')
    good = io.BytesIO(); Image.fromarray(np.random.default_rng(0).integers(0, 255, (64, 64, 3), np.uint8)).save(good, 'JPEG')
    (tmp_path / 'trunc.jpg').write_bytes(good.getvalue()[:300])
    (tmp_path / 'corrupt.png').write_bytes(b'\x89PNG\r\n\x1a\n' + b'\x00' * 50)
    for name, word in [('empty.jpg', 'empty'), ('text.png', 'not an image'), ('trunc.jpg', 'truncated'),
                       ('corrupt.png', ''), ('missing.png', 'no such image')]:
        with pytest.raises(ImageError) as e: load_image(tmp_path / name)
        assert name in str(e.value) and word in str(e.value)

def test_decompression_bomb(tmp_path):
    p = _save(tmp_path, Image.new('L', (400, 300)), 'big.png')
    with pytest.raises(ImageError, match='over the limit'): load_image(p, max_pixels=100_000)
    assert load_image(p, max_pixels=120_000).shape == (300, 400, 3)

def test_arrays():
    assert load_image(np.zeros((3, 3, 1), np.float32)).shape == (3, 3, 3)
    with pytest.raises(ImageError, match='shape'): load_image(np.zeros((3, 3, 5), np.uint8))
    with pytest.raises(ImageError, match='NaN'): load_image(np.full((2, 2), np.nan))

# ---- image files confined to the dataset folder (or to an explicit image root)

@pytest.fixture
def outside(tmp_path):
    "A real photo outside the dataset folder (a sibling folder of the copy `ds_copy` makes)."
    d = tmp_path / 'elsewhere'; d.mkdir()
    shutil.copy(DATA / 'images' / 'darknet_dog.jpg', d / 'photo.jpg')
    return d / 'photo.jpg'

def _opened(monkeypatch):
    "The paths Pillow is asked to open from now on."
    seen, real = [], Image.open
    def spy(fp, *a, **kw): seen.append(Path(fp).resolve() if isinstance(fp, (str, Path)) else fp); return real(fp, *a, **kw)
    monkeypatch.setattr(Image, 'open', spy)
    return seen

@pytest.mark.parametrize('how', ['dotdot', 'absolute', 'symlink', 'symlinked_folder', 'not_an_image'])
def test_image_path_outside_the_folder_refused(ds_copy, outside, monkeypatch, how):
    d, raw, save = ds_copy
    f = {'dotdot': '../elsewhere/photo.jpg', 'absolute': str(outside), 'not_an_image': '/etc/passwd',
         'symlink': 'images/link.jpg', 'symlinked_folder': 'out/photo.jpg'}[how]
    if how == 'symlink': (d / 'images' / 'link.jpg').symlink_to(outside)
    if how == 'symlinked_folder': (d / 'out').symlink_to(outside.parent, target_is_directory=True)
    raw['images'][0]['file'] = f; save()
    opened = _opened(monkeypatch)
    with pytest.raises(DatasetError) as e: load_dataset(d)
    bad = [p for p in e.value.problems if 'images[0]' in p]
    assert len(bad) == 1 and "images[0] (id 'darknet_dog'), field 'file'" in bad[0] and f in bad[0], e.value.problems
    assert not any(str(p).startswith(str(outside.parent)) or str(p) == '/etc/passwd' for p in opened), opened  # never opened

def test_symlink_inside_the_folder_allowed(ds_copy):
    d, raw, save = ds_copy
    (d / 'images' / 'alias.jpg').symlink_to(d / raw['images'][0]['file'])
    raw['images'][0]['file'] = 'images/alias.jpg'; save()
    assert load_dataset(d).images['darknet_dog'].path == (d / 'images' / 'darknet_dog.jpg').resolve()

def test_image_root_opt_in(tmp_path, outside):
    ann = tmp_path / 'annotations-only'; ann.mkdir()
    raw = json.loads((DATA / 'annotations.json').read_text())
    raw['images'] = [dict(raw['images'][0], file='photo.jpg')]
    raw['targets'] = [t for t in raw['targets'] if t['image'] == 'darknet_dog']
    (ann / 'annotations.json').write_text(json.dumps(raw))
    with pytest.raises(DatasetError, match='not found'): load_dataset(ann)  # without the opt-in, files are looked for in the dataset folder
    ds = load_dataset(ann, image_root=outside.parent)
    assert ds.images['darknet_dog'].path == outside.resolve() and ds.image_root == outside.parent.resolve()
    assert ds.image('darknet_dog').shape == (576, 768, 3)
    for f in ('../annotations-only/annotations.json', str(outside)):  # confined to the root as well
        raw['images'][0]['file'] = f; (ann / 'annotations.json').write_text(json.dumps(raw))
        with pytest.raises(DatasetError, match='image root'): load_dataset(ann, image_root=outside.parent)
    with pytest.raises(DatasetError, match='no such folder'): load_dataset(ann, image_root=tmp_path / 'nowhere')

# ---- text that is not Unicode

def test_lone_surrogate_expression_refused(ds_copy):
    d, raw, save = ds_copy
    raw['targets'][2]['expressions'][1] = 'the giraffe \ud83d'  # json.dumps writes the escape "\ud83d": valid JSON, not valid text
    raw['targets'][3]['label'] = 'dog \udcff'; save()
    with pytest.raises(DatasetError) as e: load_dataset(d)
    p = e.value.problems
    assert len(p) == 2 and f"targets[2] (id '{raw['targets'][2]['id']}'), field 'expressions[1]'" in p[0] and '\\ud83d' in p[0] and 'UTF-8' in p[0]
    assert "field 'label'" in p[1] and '\\xff' in p[1]
    str(e.value).encode('utf-8')  # the message itself can be printed

# --- the working image (#20 item 3) ------------------------------------------------------------------------------------

def test_working_image_bounds_the_side_and_maps_boxes_back():
    from refexp_explain.data import WORKING_SIDE, working_image, working_size, to_original
    big = np.zeros((3000, 4000, 3), np.uint8); big[1000:1600, 2400:3000] = (220, 30, 30)
    w, s = working_image(big)
    assert w.shape == (768, 1024, 3) and max(w.shape[:2]) == WORKING_SIDE and s == (0.256, 0.256)
    assert np.array_equal(working_image(big)[0], w)  # the same photo, the same working image
    assert (w[1300 * 768 // 3000, 2700 * 1024 // 4000] == (220, 30, 30)).all()  # INTER_AREA: the square where it was
    assert np.allclose(to_original([[614.4, 256, 768, 409.6]], s), [[2400, 1000, 3000, 1600]], rtol=0, atol=1e-9)
    w2, s2 = working_image(np.zeros((3000, 4001, 3), np.uint8))  # rounded size: each axis its own factor
    assert w2.shape == (768, 1024, 3) and np.allclose(to_original([[0, 0, 1024, 768]], s2), [[0, 0, 4001, 3000]], rtol=0, atol=1e-9)
    assert working_size(7900, 7900) == (1024, 1024) and working_size(10, 5000, 100) == (1, 100)
    small = np.zeros((683, 1024, 3), np.uint8)
    assert working_image(small)[0] is small and working_image(small)[1] == (1.0, 1.0)
    with pytest.raises(ValueError, match='max_side'): working_size(10, 10, 0)

def test_every_bundled_photo_is_its_own_working_image():
    from refexp_explain.data import working_size
    ds = load_dataset(DATA)
    assert all(working_size(i.width, i.height) == (i.width, i.height) for i in ds.images.values())
