import json
import numpy as np
import pytest

from refexp_explain.data import load_dataset, DIFFICULTIES
from refexp_explain.synth import (make_dataset, make_scene, sample_scene, render, denotation, phrase,
                                  referring_descriptions, captions, Obj, COLORS)


def test_same_seed_same_files(tmp_path):
    a = make_dataset(tmp_path / 'a', 9, seed=5, name='t')
    b = make_dataset(tmp_path / 'b', 9, seed=5, name='t')
    assert (a / 'annotations.json').read_text() == (b / 'annotations.json').read_text()
    assert (a / 'captions.json').read_text() == (b / 'captions.json').read_text()
    da, db = load_dataset(a), load_dataset(b)
    for i in da.images: assert np.array_equal(da.image(i), db.image(i))


def test_other_seed_differs_and_prefix_stable(tmp_path):
    a = json.loads((make_dataset(tmp_path / 'a', 6, seed=5, name='t') / 'annotations.json').read_text())
    c = json.loads((make_dataset(tmp_path / 'c', 6, seed=6, name='t') / 'annotations.json').read_text())
    assert a['targets'] != c['targets']
    longer = json.loads((make_dataset(tmp_path / 'l', 9, seed=5, name='t') / 'annotations.json').read_text())
    assert longer['targets'][:len(a['targets'])] == a['targets']  # image i does not depend on n_images


def test_loads_with_load_dataset(tmp_path):
    ds = load_dataset(make_dataset(tmp_path / 'd', 12, seed=0))
    assert len(ds.images) == 12 and len(ds) > 12
    assert {i.difficulty for i in ds.images.values()} == set(DIFFICULTIES)
    for s in ds:
        x1, y1, x2, y2 = s.target.box
        assert 0 <= x1 < x2 <= s.image.width and 0 <= y1 < y2 <= s.image.height
        assert s.expression.startswith('the ') and s.target.label in s.expression


def test_coco_captions(tmp_path):
    d = make_dataset(tmp_path / 'd', 4, seed=0)
    cap = json.loads((d / 'captions.json').read_text())
    assert [i['id'] for i in cap['images']] == [0, 1, 2, 3]
    assert all((d / i['file_name']).is_file() for i in cap['images'])
    kinds = {a['kind'] for a in cap['annotations']}
    assert kinds == {'caption', 'expression'}
    assert len({a['id'] for a in cap['annotations']}) == len(cap['annotations'])
    d2 = make_dataset(tmp_path / 'e', 4, seed=0, expressions_as_captions=False)
    assert {a['kind'] for a in json.loads((d2 / 'captions.json').read_text())['annotations']} == {'caption'}


def test_expressions_are_unique_and_difficulty_rule():
    for k in range(90):
        d = DIFFICULTIES[k % 3]
        _, objs, descs, caps = make_scene(3, k, d)
        for i, ds_ in enumerate(descs):
            assert ds_ and all(denotation(x, objs) == [i] for x in ds_)
        most = max(sum(o.shape == p.shape for p in objs) for o in objs)
        assert (most == 1) if d == 'easy' else (most == 2) if d == 'medium' else (most >= 3)
        assert len(caps) == 3 and all(o.shape in caps[0] for o in objs)


def test_boxes_match_pixels():
    img, objs = render(sample_scene(np.random.default_rng(1), 'medium'))
    for o in objs:
        x1, y1, x2, y2 = o.box
        patch = img[y1:y2, x1:x2].astype(int)
        assert patch.shape[0] == y2 - y1 and patch.shape[1] == x2 - x1
        # the object's own colour is drawn inside its box
        assert (np.abs(patch - np.array(COLORS[o.color])).max(-1) < 60).any()


def test_position_and_relation_semantics():
    a = Obj('circle', 'red', 'small', 'plain', 40, 100, 15, box=(25, 85, 56, 116))
    b = Obj('circle', 'red', 'small', 'plain', 200, 100, 15, box=(185, 85, 216, 116))
    c = Obj('square', 'blue', 'big', 'plain', 120, 100, 30, box=(90, 70, 151, 131))
    objs = [a, b, c]
    assert denotation({'shape': 'circle', 'color': 'red'}, objs) == [0, 1]
    assert denotation({'shape': 'circle', 'position': 'left'}, objs) == [0]
    assert denotation({'shape': 'circle', 'relation': ('right of', {'shape': 'square', 'color': 'blue'})}, objs) == [1]
    assert phrase({'shape': 'circle', 'color': 'red', 'size': 'small', 'relation': ('left of', {'shape': 'square', 'color': 'blue'})}) \
        == 'the small red circle left of the blue square'
    assert denotation({'shape': 'circle', 'position': 'top'}, objs) == []  # same height: "at the top" is not true of either


def test_bad_arguments(tmp_path):
    with pytest.raises(ValueError, match='difficulty'): sample_scene(np.random.default_rng(0), 'impossible')
    with pytest.raises(ValueError, match='n_images'): make_dataset(tmp_path / 'x', 0)
    with pytest.raises(ValueError, match='difficulties'): make_dataset(tmp_path / 'x', 3, difficulties=('easy', 'weird'))
