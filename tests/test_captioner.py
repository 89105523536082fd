import json
import numpy as np
import pytest
import torch

from refexp_explain.captioner import (tokenize, build_vocab, Vocab, encode, nearest_word, SPECIALS, UNK, START, END,
                                      CaptionerConfig, CaptionHead, Captioner, save_checkpoint, load_head, weights_hash,
                                      train_captioner, load_captioner, read_coco_captions, shipped_models, ASSETS)
from refexp_explain.synth import make_dataset


def test_tokenize_case_and_punctuation():
    assert tokenize("The Small RED circle!") == ['the', 'small', 'red', 'circle']
    assert tokenize("left-of, the man's hat") == ['left', 'of', 'the', 'mans', 'hat']
    assert tokenize("  ...  ") == []
    with pytest.raises(TypeError): tokenize(None)


def test_vocab_min_count_specials_unk():
    v = build_vocab(["a red circle", "A red square.", "a blue circle"], min_count=2)
    assert v.itos[:4] == list(SPECIALS)
    assert set(v.words) == {'a', 'red', 'circle'}
    assert encode(v, "A BLUE circle", oov='unk') == [v.stoi['a'], v.stoi[UNK], v.stoi['circle']]
    assert Vocab.from_json(json.loads(json.dumps(v.to_json()))).itos == v.itos
    with pytest.raises(ValueError, match='words'): Vocab.from_json({'format': 'refexp-explain vocab', 'words': ['Red Circle']})
    with pytest.raises(ValueError): build_vocab(["x"], min_count=0)
    with pytest.raises(ValueError, match='oov'): encode(v, "a", oov='guess')


def test_oov_nearest_by_meaning():
    v = Vocab(['red', 'blue', 'circle', 'square', 'left', 'right'])
    assert nearest_word(v, 'crimson')[0] == 'red'
    assert nearest_word(v, 'leftmost')[0] == 'left'
    assert encode(v, 'the crimson circle', oov='nearest')[1:] == [v.stoi['red'], v.stoi['circle']]
    assert encode(v, 'crimson', oov='unk') == [v.stoi[UNK]]
    assert nearest_word(v, 'crimson', min_similarity=0.99)[0] == UNK


def _tiny(vocab_words=('the', 'red', 'blue', 'circle', 'square', 'left', 'of'), seed=0):
    torch.manual_seed(seed)
    v = Vocab(list(vocab_words))
    head = CaptionHead(CaptionerConfig(vocab_size=len(v), input_size=64, reduce_channels=4, embed_dim=16, hidden_dim=16))
    return Captioner(head, v, name='tiny', device='cpu')


def test_score_is_sum_of_word_log_probs():
    cap = _tiny()
    A = torch.rand(2, 4, 2, 2)  # conv maps of the head's last conv layer (reduce_channels=4, 2×2 grid)
    exprs = ["the red circle left of the blue square", "the blue circle"]
    s = cap.score(A, exprs).detach()
    # step by step through the decoder: START, then each word; END never enters
    for i, e in enumerate(exprs):
        ids = cap.encode(e)
        state = cap.head.start(A[i:i + 1])
        last, total = cap.vocab.stoi[START], 0.
        with torch.no_grad():
            for w in ids:
                lp, state = cap.head.step(torch.tensor([last]), state)
                total += float(lp[0, w]); last = w
        assert abs(total - float(s[i])) < 1e-4
        assert np.isclose(float(cap.word_log_probs(A[i:i + 1], [e])[0].sum().detach()), float(s[i]), atol=1e-5)
    assert (s < 0).all()


def test_score_is_differentiable_in_A():
    cap = _tiny()
    A = torch.rand(1, 4, 2, 2, requires_grad=True)
    cap.score(A, ["the red circle"]).sum().backward()
    assert A.grad is not None and A.grad.abs().sum() > 0
    with pytest.raises(ValueError, match='no words'): cap.score(A.detach(), ["?!"])
    with pytest.raises(ValueError, match='expressions'): cap.score(A.detach(), ["a", "b"])
    with pytest.raises(ValueError, match='conv maps'): cap.score(torch.rand(1, 1280, 2, 2), ["the red circle"])


def test_checkpoint_round_trip(tmp_path):
    cap = _tiny()
    save_checkpoint(tmp_path / 'ck', cap.head, cap.vocab)
    head, vocab = load_head(tmp_path / 'ck')
    assert vocab.itos == cap.vocab.itos and weights_hash(head) == weights_hash(cap.head)
    A = torch.rand(1, 4, 2, 2)
    again = Captioner(head, vocab, device='cpu')
    assert torch.allclose(again.score(A, ["the red circle"]), cap.score(A, ["the red circle"]))
    assert again.version == cap.version
    # float16 storage: loads back as float32, scores close
    save_checkpoint(tmp_path / 'half', cap.head, cap.vocab, half=True)
    h2, _ = load_head(tmp_path / 'half')
    assert next(h2.parameters()).dtype == torch.float32
    assert torch.allclose(Captioner(h2, vocab, device='cpu').score(A, ["the red circle"]), cap.score(A, ["the red circle"]), atol=1e-2)


def test_checkpoint_validation(tmp_path):
    cap = _tiny()
    d = save_checkpoint(tmp_path / 'ck', cap.head, cap.vocab)
    cfg = json.loads((d / 'config.json').read_text())
    (d / 'config.json').write_text(json.dumps({**cfg, 'hidden_dim': 'big'}))
    with pytest.raises(ValueError, match="hidden_dim"): load_head(d)
    (d / 'config.json').write_text(json.dumps({**cfg, 'colour': 1}))
    with pytest.raises(ValueError, match="unknown field"): load_head(d)
    (d / 'config.json').write_text(json.dumps({**cfg, 'hidden_dim': 32}))
    with pytest.raises(ValueError, match="shapes"): load_head(d)
    (d / 'config.json').write_text(json.dumps(cfg))
    (d / 'model.pt').write_bytes(b'not a checkpoint')
    with pytest.raises(ValueError, match="model.pt"): load_head(d)
    with pytest.raises(FileNotFoundError, match='neither'): load_captioner(str(tmp_path / 'nowhere'))


def test_coco_reader_names_problems(tmp_path):
    (tmp_path / 'c.json').write_text(json.dumps({'images': [{'id': 1, 'file_name': 'x.png'}],
                                                 'annotations': [{'image_id': 2, 'caption': 'a'}]}))
    with pytest.raises(ValueError) as e: read_coco_captions(tmp_path / 'c.json')
    assert 'x.png' in str(e.value) and "image_id" in str(e.value)


def test_tiny_training_lowers_loss_and_resumes(tmp_path):
    d = make_dataset(tmp_path / 'syn', 16, seed=0)
    kw = dict(val_fraction=0.25, batch_size=16, lr=5e-3, min_count=1, progress=False, input_size=64,
              reduce_channels=4, embed_dim=32, hidden_dim=32, dropout=0.0)
    full = train_captioner(d / 'captions.json', tmp_path / 'full', epochs=4, **kw)
    h = full['history']
    assert h[-1]['train_loss'] < h[0]['train_loss'] and h[-1]['val_loss'] < h[0]['val_loss']
    assert (tmp_path / 'full' / 'model.pt').is_file() and (tmp_path / 'full' / 'last.pt').is_file()
    # interrupted after 2 epochs, resumed to 4: the same history as the uninterrupted run
    train_captioner(d / 'captions.json', tmp_path / 'part', epochs=2, **kw)
    res = train_captioner(d / 'captions.json', tmp_path / 'part', epochs=4, **kw)
    assert [r['epoch'] for r in res['history']] == [1, 2, 3, 4]
    assert np.allclose([r['train_loss'] for r in res['history']], [r['train_loss'] for r in h], rtol=1e-4)
    with pytest.raises(ValueError, match='different config'):
        train_captioner(d / 'captions.json', tmp_path / 'part', epochs=5, **{**kw, 'hidden_dim': 16})
    cap = load_captioner(str(tmp_path / 'full'), device='cpu')
    assert cap.input_size == 64 and isinstance(cap.caption(d / 'images' / 'synth_00000.png', beam_size=2)[0], str)


def test_shipped_model():
    assert 'synth' in shipped_models()
    size = sum(p.stat().st_size for p in (ASSETS / 'captioner-synth').iterdir())
    assert size <= 20 * 2**20
    cap = load_captioner('synth', device='cpu')
    assert cap.name == 'captioner-synth' and cap.input_size == cap.cfg.input_size and len(cap.version) == 12


def test_counterfactual_pairs_and_contrastive_training(tmp_path):
    from refexp_explain.captioner import read_counterfactuals, _contrast_pairs, _words_score, _pad
    d = make_dataset(tmp_path / 'syn', 12, seed=0, counterfactuals=True)
    items, info = read_coco_captions(d / 'captions.json'), read_counterfactuals(d / 'captions.json')
    assert len(items) == len(info) and all(len(o) == len(cs) for (_, cs), (o, _) in zip(items, info))
    cpairs, paths = _contrast_pairs(info, offset=100)
    caps = json.loads((d / 'captions.json').read_text())['annotations']
    for a, cp in zip([a for a in caps if a['image_id'] in range(12)], cpairs):  # (annotations are written image by image)
        if a['kind'] == 'caption': assert cp is None; continue
        t, others = cp
        assert paths[t - 100].name == f"synth_{a['image_id']:05d}_without_{a['object']}.png"
        assert sorted(paths[q - 100].name for q in others) == sorted(
            f"synth_{a['image_id']:05d}_without_{j}.png" for j in range(len(info[a['image_id']][1])) if j != a['object'])
    kw = dict(val_fraction=0.25, batch_size=16, lr=5e-3, min_count=1, progress=False, input_size=64,
              reduce_channels=4, embed_dim=32, hidden_dim=32, dropout=0.0, contrast=1.0)
    full = train_captioner(d / 'captions.json', tmp_path / 'full', epochs=4, **kw)
    h = full['history']
    assert h[-1]['train_loss'] < h[0]['train_loss'] and h[-1]['contrast_loss'] < h[0]['contrast_loss']
    train_captioner(d / 'captions.json', tmp_path / 'part', epochs=2, **kw)  # resumable as plain training is
    res = train_captioner(d / 'captions.json', tmp_path / 'part', epochs=4, **kw)
    assert np.allclose([r['contrast_loss'] for r in res['history']], [r['contrast_loss'] for r in h], rtol=1e-4)
    # the training score is the scorer's score
    cap = load_captioner(str(tmp_path / 'full'), device='cpu')
    A = cap.features([d / 'images' / 'synth_00001.png'] * 2)
    ex = ['the red circle', 'a blue square and a green star']
    ids = [cap.encode(e) for e in ex]
    st, en = cap.vocab.stoi[START], cap.vocab.stoi[END]
    logits = cap.head.logits(A, _pad([[st] + s for s in ids]))
    got = _words_score(logits, _pad([s + [en] for s in ids]), en)
    assert torch.allclose(got, cap.score(A, ex), atol=1e-5)
    # bad input names what is wrong
    with pytest.raises(ValueError, match='contrast'): train_captioner(d / 'captions.json', tmp_path / 'x', epochs=1, **{**kw, 'contrast': -1})
    plain = make_dataset(tmp_path / 'plain', 3, seed=0)
    with pytest.raises(ValueError, match='no counterfactual images'): train_captioner(plain / 'captions.json', tmp_path / 'y', epochs=1, **kw)
    raw = json.loads((d / 'captions.json').read_text())
    raw['images'][-1]['counterfactual_of'] = 999
    (d / 'bad.json').write_text(json.dumps(raw))
    with pytest.raises(ValueError, match="counterfactual_of"): read_counterfactuals(d / 'bad.json')
    raw = json.loads((d / 'captions.json').read_text())
    raw['annotations'].append({'id': 10**6, 'image_id': raw['images'][-1]['id'], 'caption': 'a red circle'})
    (d / 'bad2.json').write_text(json.dumps(raw))
    with pytest.raises(ValueError, match="counterfactual image has captions"): read_counterfactuals(d / 'bad2.json')
    (d / 'bad3.json').write_text(json.dumps({'images': [{'file_name': 'x.png'}], 'annotations': []}))
    with pytest.raises(ValueError, match=r"images\[0\]"): read_counterfactuals(d / 'bad3.json')
