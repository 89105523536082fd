import json, shutil
from pathlib import Path
import pytest

ROOT = Path(__file__).resolve().parent.parent
DATA = ROOT / 'data' / 'refexp-real'

def subset_images(ds):
    "One image of each difficulty: the small subset of the bundled dataset that the sweep and browser tests share (and so share the heatmap cache)."
    from refexp_explain.data import DIFFICULTIES
    return [next(i for i, info in ds.images.items() if info.difficulty == d) for d in DIFFICULTIES]

@pytest.fixture
def ds_copy(tmp_path):
    "A writable copy of the bundled dataset; returns (folder, raw annotations, save)."
    d = tmp_path / 'ds'
    shutil.copytree(DATA, d)
    raw = json.loads((d / 'annotations.json').read_text())
    def save(r=None): (d / 'annotations.json').write_text(json.dumps(raw if r is None else r))
    return d, raw, save

def pytest_configure(config):
    config.addinivalue_line("markers", "browser: drives Debian's /usr/bin/chromium through Playwright (skipped without it)")
