"""The expression reader: its lexicons come from the named resources (not from the benchmark), and it reads as documented."""
import json, subprocess, sys
from pathlib import Path

import pytest

from refexp_explain import language as L

ROOT = Path(__file__).resolve().parents[1]
SPATIAL = json.loads((ROOT / 'tools/resources/spatial_terms.json').read_text())
WORDNET = Path('/usr/share/wordnet')


def test_constants_are_the_asset():
    lex = L.lexicon()
    assert L.COLOURS == lex['colours'] and set(L.BASIC_COLOURS) == set(lex['basic_colours'])
    assert set(L.LOCATIONS) == {w for ws in lex['locations'].values() for w in ws}
    assert set(L.SIZES) == {w for ws in lex['sizes'].values() for w in ws}
    assert set(L.RELATIONS) == {p for ps in lex['relations'].values() for p in ps}


def test_colours_come_from_berlin_kay_and_the_xkcd_survey():
    from matplotlib._color_data import XKCD_COLORS
    basic = {'black', 'white', 'red', 'green', 'yellow', 'blue', 'brown', 'purple', 'pink', 'orange', 'grey'}  # B&K
    assert set(L.BASIC_COLOURS) == basic and set(L.COLOURS.values()) == basic
    survey = {k[5:] for k in XKCD_COLORS}
    ish = {f for b in basic | {'gray'} for f in (b + 'ish', b[:-1] + 'ish', b + b[-1] + 'ish')}
    assert set(L.COLOURS) <= survey | basic | {'gray'} | ish
    assert L.COLOUR_MODIFIERS <= {w for k in survey for w in k.split()[:1]}


def test_spatial_terms_come_from_the_cited_list():
    assert set(L.LOCATIONS) == {w for ws in SPATIAL['locations'].values() for w in ws}
    assert L.AXES == {k: tuple(v) for k, v in SPATIAL['axes'].items()}
    assert set(L.RELATIONS) == {p for ps in SPATIAL['relations'].values() for p in ps}
    assert L.EMPHASIS == set(SPATIAL['emphatic']) and L.FRAME == set(SPATIAL['frame'])
    assert L.ATTRIBUTE_MARKERS == set(SPATIAL['attribute_markers']) and L.CLAUSE_MARKERS == set(SPATIAL['clause_markers'])
    bases = {w for ws in SPATIAL['sizes'].values() for w in ws}
    assert bases <= set(L.SIZES) and all(any(w.startswith(b[:3]) for b in bases) for w in L.SIZES)


def test_stop_words_are_scikit_learns():
    from sklearn.feature_extraction.text import ENGLISH_STOP_WORDS
    assert L.STOP <= set(ENGLISH_STOP_WORDS) | {"it's", "that's", 'thats', 'ones'}


@pytest.mark.skipif(not (WORDNET / 'data.noun').is_file(), reason='needs WordNet 3.0: apt-get install wordnet-base')
def test_asset_is_derived_from_the_resources(tmp_path):
    "Re-deriving from WordNet, the synset list, the xkcd survey and the spatial list gives the shipped asset exactly."
    out = tmp_path / 'lexicon.json'
    subprocess.run([sys.executable, str(ROOT / 'tools/derive_lexicon.py'), '--wordnet', str(WORDNET), '--out', str(out)],
                   check=True, capture_output=True)
    assert json.loads(out.read_text()) == L.lexicon()


@pytest.mark.skipif(not (WORDNET / 'index.noun').is_file(), reason='needs WordNet 3.0: apt-get install wordnet-base')
def test_word_classes_are_wordnets():
    lemmas = lambda pos: {l.split()[0] for l in (WORDNET / f'index.{pos}').read_text(encoding='latin-1').splitlines()
                          if not l.startswith('  ')}
    nouns = lemmas('noun')
    assert {c.replace(' ', '_') for c in L.lexicon()['concepts']} <= nouns
    assert L.THING_ING <= nouns and L.COLLECTIVE <= nouns and L.VERBS == {v for v in lemmas('verb') if '_' not in v}


def test_imagenet_classes_are_wordnet_synsets():
    wnids = L.lexicon()['imagenet_wnids']
    assert len(wnids) == 1000 and wnids == sorted(wnids) and all(w[0] == 'n' and len(w) == 9 for w in wnids)
    assert wnids == (ROOT / 'tools/resources/imagenet_synsets.txt').read_text().split()


def test_broader_nouns_cover_their_classes():
    from refexp_explain.concept import imagenet_classes
    names = [c[0] for c in imagenet_classes()]
    cov = L.lexicon()['concepts']
    assert {'broccoli', 'cauliflower'} <= {names[i] for i in cov['vegetable']}
    assert {'studio couch', 'dining table'} <= {names[i] for i in cov['furniture']}
    assert 100 < len(cov['dog']) < 130 and 'tabby' in {names[i] for i in cov['cat']}


def test_parse_reads_as_documented():
    p = L.parse('the big white vehicle next to the small trash bin')
    assert (p.noun, p.colours, p.sizes, p.relations) == ('vehicle', ('white',), ('big',), (('near', 'bin', ()),))
    p = L.parse('the white pickup truck parked on the street')
    assert p.head == ('the', 'white', 'pickup', 'truck') and p.noun == 'truck' and p.relations == (('above', 'street', ()),)
    assert L.parse('the beige sofa').colours == ('brown',) and L.parse('the navy cushion').colours == ('blue',)
    assert L.parse('the farthest left cup').locations == ('left',) and L.parse('the farthest left cup').emphatic
    assert L.parse('the second one from the right, not the top one').locations == ('right', 'bottom')
    assert L.parse('the oil painting above the sofa').noun == 'painting'
    assert L.parse('a woman wearing a hat').noun == 'woman' and L.parse('a woman wearing a red hat').colours == ('red',)
    assert L.parse('the lamp next to the man in the green shirt').colours == ()


def test_one_reader_in_the_package():
    from refexp_explain import baseline
    assert baseline.parse is L.parse and baseline.sentence_encoder is L.sentence_encoder
    for name in ('parse_expression', 'COLOUR_WORDS', 'LOCATION_WORDS', 'CUT_WORDS', 'RELATION_CUES', 'QUANTIFIERS'):
        assert not hasattr(baseline, name)
