"The transformers scorers through the paths a user takes: the command line, `evaluate`, `explore`, worker processes, CUDA."
import json, os, subprocess, sys
from pathlib import Path

import numpy as np
import pytest
import torch

from conftest import DATA

os.environ['HF_HUB_OFFLINE'] = '1'  # never download; a model that is not on disk is an error
from refexp_explain.hf import tiny_model, hf_scorer, CaptionScorer

KINDS = ('hf-caption', 'hf-itm', 'hf-clip')

@pytest.fixture(scope='module')
def models(tmp_path_factory):
    "Tiny models of each family, saved as a user's folders are."
    root = tmp_path_factory.mktemp('models')
    return {k: tiny_model(k, root / k, seed=1) for k in (*KINDS, 'hf-siglip')}

@pytest.mark.parametrize('kind', KINDS)
def test_evaluate_command(models, kind, tmp_path, monkeypatch):
    "`refexp-explain evaluate --scorer hf-…:FOLDER` end to end on two images: every expression scored, the scorer recorded."
    from refexp_explain.cli import main
    monkeypatch.setenv('REFEXP_CACHE', str(tmp_path / 'cache'))
    out = tmp_path / 'res'
    code = main(['evaluate', str(DATA), '--scorer', f'{kind}:{models[kind]}', '--device', 'cpu', '--images', '2',
                 '--out', str(out), '--no-figures', '--quiet', '--jobs', '1'])
    assert code == 0
    res = json.loads((out / 'results.json').read_text())
    assert res['versions']['scorer']['name'] == f"{kind}:{kind}" and res['dataset']['images'] == 2
    assert res['dataset']['expressions'] == len(res['records']) > 0
    assert (tmp_path / 'cache' / 'heatmaps').is_dir()

def test_siglip_and_locate(models, tmp_path, capsys):
    "`locate` with a SigLIP model through hf-clip, and a layer chosen on the command line."
    from refexp_explain.cli import main
    img = sorted((DATA / 'images').iterdir())[0]
    code = main(['locate', str(img), 'the dog on the left', '--scorer', f"hf-clip:{models['hf-siglip']}", '--device', 'cpu',
                 '--layer', 'vision_model.encoder.layers.0.layer_norm1', '--no-cache', '--out', ''])
    assert code == 0
    assert json.loads(capsys.readouterr().out)['candidates']

def test_explore_and_workers(models, tmp_path):
    "The explorer opens with a transformers scorer; heatmaps computed on two worker processes equal those computed here."
    from refexp_explain.data import load_dataset
    from refexp_explain.gradcam import HeatmapCache
    from refexp_explain.sweep import explore, cache_heatmaps, Explorer
    ds = load_dataset(DATA)
    s = hf_scorer(f"hf-caption:{models['hf-caption']}", device='cpu')
    here = cache_heatmaps(ds, 2, s, False, n_jobs=1, progress=False)
    there = cache_heatmaps(ds, 2, s, False, n_jobs=2, progress=False)
    assert here.cells.keys() == there.cells.keys()
    gap = max(float(np.abs(here.cells[k] - there.cells[k]).max() / max(1e-30, np.abs(here.cells[k]).max())) for k in here.cells)
    assert gap <= 1e-4, gap  # (a worker's single torch thread sums in another order: float32 rounding)
    ex = explore(ds, images=2, scorer=s, cache=HeatmapCache(tmp_path / 'cache'), n_jobs=1, progress=False)
    assert isinstance(ex, Explorer) and len(ex.samples) == len(here.cells)
    ex.close()

def test_offline_and_absent_is_one_line():
    "The console script with a model that is not on disk, offline: one line naming the model and how to get it, status 1."
    exe = Path(sys.executable).with_name('refexp-explain')
    r = subprocess.run([str(exe), 'evaluate', '--scorer', 'hf-caption:Salesforce/blip-image-captioning-base', '--images', '1'],
                       capture_output=True, text=True, env={**os.environ, 'HF_HUB_OFFLINE': '1'}, timeout=300)
    assert r.returncode == 1 and r.stderr.count('\n') == 1 and 'Traceback' not in r.stderr
    assert "model 'Salesforce/blip-image-captioning-base' is not on disk" in r.stderr and 'hf download' in r.stderr

@pytest.mark.skipif(not torch.cuda.is_available(), reason='no CUDA device here: the CUDA path of the transformers scorers was not run')
def test_cuda(models):
    "On CUDA the maps equal the CPU's (to float32 rounding) and come back as NumPy arrays."
    from refexp_explain.synth import render, sample_scene
    img = render(sample_scene(np.random.default_rng(3)))[0]
    ex = ['the red bike on the left', 'a dog']
    for kind in KINDS:
        cpu, gpu = (hf_scorer(f"{kind}:{models[kind]}", device=d) for d in ('cpu', 'cuda'))
        assert gpu.device.type == 'cuda' and gpu.version == cpu.version
        a, b = cpu.cams(img, ex), gpu.cams(img, ex)
        assert isinstance(b, np.ndarray) and np.abs(a - b).max() <= 1e-3 * max(1e-30, float(np.abs(a).max()))
