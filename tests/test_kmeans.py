"The K-means engine (refexp_explain.kmeans): the grid K-means against scikit-learn's, and its kernels against brute force."
import numpy as np
import pytest
from sklearn.cluster import KMeans

from refexp_explain.regions import Params
from refexp_explain.kmeans import (GridKMeans, features, xy_scale, kmeans_exact, kmeans_literal, uniform_choice, random_pixels,
                                   _farthest, _same_clustering, _quadtree_index)
from refexp_explain.clusters import run_stages  # (the stages make realistic inputs: colours and mask of a heatmap)


def blob(shape, cy, cx, s, peak):
    y, x = np.mgrid[:shape[0], :shape[1]]
    return peak * np.exp(-((x - cx) ** 2 + (y - cy) ** 2) / (2 * s ** 2))


def synth(*blobs, shape=(120, 160)):
    return np.clip(sum(blob(shape, *b) for b in blobs), 0, 1).astype(np.float32)


TWO = synth((40, 40, 12, 1.0), (80, 118, 10, 0.6))
TOUCH = synth((60, 58, 10, 1.0), (60, 102, 10, 0.9))


@pytest.mark.parametrize('cam', [TWO, TOUCH])
def test_exact_equals_literal_from_same_init(cam):
    st = run_stages(cam)
    G = GridKMeans(st.colours, st.mask, *xy_scale(st.mask.shape))
    init = G.random_init(st.k, 3, 5)
    cen, inertia, iters = G.fit(init)
    X = features(st.colours, st.mask).reshape(-1, 5)
    for i in range(3):
        km = KMeans(st.k, init=init[i], n_init=1, max_iter=300, tol=1e-4).fit(X)
        assert (G.labels(cen[i]).ravel() == km.labels_).all() and iters[i] == km.n_iter_
        assert inertia[i] == pytest.approx(km.inertia_, rel=1e-9)


def test_exact_non_multiple_of_block_and_isotropic():
    cam = synth((30, 20, 6, 1.0), (50, 70, 7, 0.7), shape=(77, 93))
    p = Params().replace(scaling='isotropic', min_area=20)
    st = run_stages(cam, p)
    G = GridKMeans(st.colours, st.mask, *xy_scale(st.mask.shape, p))
    init = G.random_init(st.k, 2, 0)
    cen, inertia, _ = G.fit(init)
    X = features(st.colours, st.mask, p).reshape(-1, 5)
    for i in range(2):
        km = KMeans(st.k, init=init[i], n_init=1).fit(X)
        assert (G.labels(cen[i]).ravel() == km.labels_).all()


def test_same_seed_same_init_as_scikit_learn():
    "The fast path draws the literal version's starting pixels: KMeans with the same seed gives the same result."
    st = run_stages(TOUCH)
    G = GridKMeans(st.colours, st.mask, *xy_scale(st.mask.shape))
    X = features(st.colours, st.mask).reshape(-1, 5)
    for seed in (0, 1, 2):
        init = G.random_init(st.k, 10, seed)
        rs = np.random.RandomState(seed)
        ref = np.stack([X[rs.choice(len(X), st.k, replace=False, p=np.ones(len(X)) / len(X))] for _ in range(10)])
        assert np.array_equal(init, ref)
        p = Params().replace(seed=seed)
        assert (kmeans_exact(st.colours, st.mask, st.k, p) == kmeans_literal(features(st.colours, st.mask), st.k, p)).all()


def test_uniform_choice_is_numpys_draw_bit_for_bit():
    "The cached-CDF draw advances the generator exactly as RandomState.choice(p=1/n), repeats included."
    for n, k in [(1, 1), (2, 2), (7, 5), (1000, 3), (480 * 640, 6)]:
        for seed in range(40):
            a, b = np.random.RandomState(seed), np.random.RandomState(seed)
            for _ in range(3):
                assert np.array_equal(uniform_choice(a, n, k), b.choice(n, size=k, replace=False, p=np.ones(n) / n))
            assert a.rand() == b.rand()


def test_block_bounds_contain_every_active_pixel():
    "The block test is a proof only if every block's box holds all its active pixels' features."
    st = run_stages(synth((30, 50, 15, 1.0), (90, 20, 9, 0.7), shape=(101, 133)))  # not a multiple of the blocks
    G = GridKMeans(st.colours, st.mask, *xy_scale(st.mask.shape))
    X, _ = G.points()
    X = X[:-1]  # active pixels (the zero point last)
    rr, cc = np.nonzero(st.mask)
    for L in G.levels:
        s = L['size']
        # quadtree index of each pixel's block at this level
        grid = np.empty((G.hp // 4, G.wp // 4), int); grid[G.r4 // 4, G.c4 // 4] = np.arange(len(G.r4))
        blk = grid[(rr - G.y0) // 4, (cc - G.x0) // 4] // ((s // 4) ** 2)  # the blocks cover the mask's bounding box
        assert (L['lo'][blk] <= X + 1e-12).all() and (X <= L['hi'][blk] + 1e-12).all()
        assert L['n'].sum() == st.mask.sum()


def test_block_counts_and_sums_are_their_pixels():
    "Every level's per-block count, feature sums and Σ |f|² (`_level_sums` adds a parent's 16 children) are those of the block's active pixels."
    st = run_stages(synth((30, 50, 15, 1.0), (90, 20, 9, 0.7), shape=(101, 133)))
    G = GridKMeans(st.colours, st.mask, *xy_scale(st.mask.shape))
    X = G.points()[0][:-1]
    rr, cc = np.nonzero(st.mask)
    grid = np.empty((G.hp // 4, G.wp // 4), int); grid[G.r4 // 4, G.c4 // 4] = np.arange(len(G.r4))
    for L in G.levels:
        blk = grid[(rr - G.y0) // 4, (cc - G.x0) // 4] // ((L['size'] // 4) ** 2)
        nb = len(L['n'])
        assert np.array_equal(L['n'], np.bincount(blk, minlength=nb))  # counts exactly
        S = np.stack([np.bincount(blk, X[:, d], minlength=nb) for d in range(5)], 1)
        assert np.allclose(L['S'], S, rtol=1e-12, atol=1e-9) and np.allclose(L['Q'], np.bincount(blk, (X ** 2).sum(1), minlength=nb), rtol=1e-12, atol=1e-9)


def test_farthest_is_the_brute_force_farthest():
    st = run_stages(TWO)
    G = GridKMeans(st.colours, st.mask, *xy_scale(st.mask.shape))
    X, _ = G.points()
    rng = np.random.default_rng(0)
    for _ in range(5):
        c = X[rng.choice(len(X), 3, replace=False)] + rng.normal(0, 0.05, (3, 5))
        d = ((X[:, None] - c[None]) ** 2).sum(-1)
        order = np.argsort(-d.min(1), kind='stable')[:2]
        F, lab = G.farthest(c, 2)
        assert np.allclose(F, X[order]) and (lab == d.argmin(1)[order]).all()



def test_farthest_reads_only_blocks_that_can_hold_them_and_keeps_the_tie_order():
    "On a large grid with many equal distances, the bounded search returns the brute force's m farthest, the first in block order among equals."
    rng = np.random.default_rng(1)
    colours = (rng.integers(0, 4, (300, 420, 3)) / 3).astype(np.float32)  # 64 colours: many ties
    mask = np.zeros((300, 420), bool); mask[20:290, 35:400] = rng.random((270, 365)) < 0.7
    G = GridKMeans(colours, mask, *xy_scale(mask.shape))
    rr, cc = np.nonzero(mask[G.y0:G.y0 + G.hc, G.x0:G.x0 + G.wc])  # the active pixels (rows and columns in their bounding box)
    blk = np.empty((G.hp // 4, G.wp // 4), int); blk[G.r4 // 4, G.c4 // 4] = np.arange(len(G.r4))
    o = np.lexsort(((rr % 4) * 4 + cc % 4, blk[rr // 4, cc // 4])); rr, cc = rr[o], cc[o]  # the kernel's order: 4×4 blocks in quadtree order, then row-major inside
    X = np.concatenate([np.stack([(cc + G.x0) * G.sx, (rr + G.y0) * G.sy], 1), colours[rr + G.y0, cc + G.x0].astype(np.float64)], 1)
    assert np.array_equal(G.X, X) and np.array_equal(G.PR, rr) and np.array_equal(G.PC, cc)  # the grid's pixel array is exactly that
    for _ in range(4):
        c = X[rng.choice(len(X), 5, replace=False)]
        d = ((X[:, None] - c[None]) ** 2).sum(-1).min(1)
        for m in (1, 3, 6):
            D, F, _ = _farthest(c, m, *G._grid[:1], *G._grid[3:6], *G._grid[7:9])  # the kernel (G.farthest adds the zero point)
            top = np.argsort(-d, kind='stable')[:m]
            assert np.allclose(D, d[top], atol=1e-12, rtol=0) and np.array_equal(F, X[top])

def test_duplicate_runs_are_followed_not_repeated():
    "Runs that start (or become) equal end equal; the result per run is the one each would have alone."
    st = run_stages(TOUCH)
    G = GridKMeans(st.colours, st.mask, *xy_scale(st.mask.shape))
    init = G.random_init(st.k, 3, 0)
    c3, i3, n3 = G.fit(init)
    c6, i6, n6 = G.fit(np.concatenate([init, init[::-1]]))
    assert np.allclose(c6[:3], c3) and np.allclose(c6[3:], c3[::-1]) and np.allclose(i6, np.concatenate([i3, i3[::-1]]))
    X = features(st.colours, st.mask).reshape(-1, 5)
    for i in range(3):
        km = KMeans(st.k, init=init[i], n_init=1, max_iter=300, tol=1e-4).fit(X)
        assert np.allclose(np.sort(c6[i], 0), np.sort(km.cluster_centers_, 0), atol=1e-9)


def test_duplicate_zero_centres_relocate_like_scikit_learn():
    "Two inactive starting pixels give two zero centres: one cluster is empty and takes the farthest point, as in scikit-learn."
    st = run_stages(TWO)
    G = GridKMeans(st.colours, st.mask, *xy_scale(st.mask.shape))
    X = features(st.colours, st.mask).reshape(-1, 5)
    k = st.k + 1
    init = np.zeros((1, k, 5)); init[0, -1] = X[np.flatnonzero(st.mask.ravel())[0]]
    c, inertia, n = G.fit(init)
    km = KMeans(k, init=init[0], n_init=1, max_iter=300, tol=1e-4).fit(X)
    assert (G.labels(c[0]).ravel() == km.labels_).all() and n[0] == km.n_iter_
    assert inertia[0] == pytest.approx(km.inertia_, rel=1e-9)


@pytest.mark.parametrize('k', [3, 4])
def test_several_empty_clusters_relocate_like_scikit_learn(k):
    "K copies of one active pixel: all clusters but one are empty at once and are refilled in one step, as scikit-learn does."
    st = run_stages(TWO)
    G = GridKMeans(st.colours, st.mask, *xy_scale(st.mask.shape))
    X = features(st.colours, st.mask).reshape(-1, 5)
    act = np.flatnonzero(st.mask.ravel())
    init = np.repeat(X[act[np.argmax((X[act] ** 2).sum(1))]][None], k, 0)[None]
    c, inertia, n = G.fit(init)
    km = KMeans(k, init=init[0], n_init=1, max_iter=300, tol=1e-4).fit(X)
    assert (G.labels(c[0]).ravel() == km.labels_).all() and n[0] == km.n_iter_
    assert inertia[0] == pytest.approx(km.inertia_, rel=1e-9)


def test_same_clustering_on_the_crop_is_the_whole_images():
    "best_run's comparison of two labellings on the active pixels' crop (plus one pixel outside it) answers as on every pixel."
    st = run_stages(TWO)
    G = GridKMeans(st.colours, st.mask, *xy_scale(st.mask.shape))
    assert G.hc * G.wc < st.mask.size  # the crop leaves pixels out
    c, _, _ = G.fit(G.random_init(st.k, 6, 0))
    labs = [G.labels(x) for x in c] + [G.labels(c[0][::-1])]  # the last: run 0's clustering, renumbered
    for a in labs:
        for b in labs:
            assert _same_clustering(a, b, st.k, G) == _same_clustering(a, b, st.k)
    assert _same_clustering(labs[0], labs[-1], st.k, G)
    moved = labs[0].copy(); moved[0, 0] = (moved[0, 0] + 1) % st.k  # a change outside the crop only
    assert _same_clustering(moved, labs[0], st.k, G) == _same_clustering(moved, labs[0], st.k)


def test_quadtree_index_numbers_every_block_once_and_keeps_children_together():
    "4×4 blocks in quadtree order: each block once, its index map inverts the order, and every 16 (256) consecutive blocks tile one 16×16 (64×64) square."
    ni, nj = 2, 3
    r4, c4, qidx = _quadtree_index(ni, nj, 3)
    assert sorted(zip(r4.tolist(), c4.tolist())) == [(r, c) for r in range(0, 64 * ni, 4) for c in range(0, 64 * nj, 4)]
    assert (qidx[r4 // 4, c4 // 4] == np.arange(len(r4))).all()
    for group, side in ((16, 16), (256, 64)):
        r, c = r4.reshape(-1, group), c4.reshape(-1, group)
        assert (r.min(1) % side == 0).all() and (c.min(1) % side == 0).all()
        assert (r.max(1) - r.min(1) == side - 4).all() and (c.max(1) - c.min(1) == side - 4).all()
    assert (r4[:256].max() < 64) and (c4[256:512].min() == 64)  # top blocks in image order: row 0, then column 1


def test_random_pixels_is_scikit_learns_draw_memoised_read_only():
    rs = np.random.RandomState(7)
    ref = np.stack([rs.choice(5000, 4, replace=False, p=np.ones(5000) / 5000) for _ in range(3)])
    a = random_pixels(5000, 4, 3, 7)
    assert np.array_equal(a, ref) and not a.flags.writeable and random_pixels(5000, 4, 3, 7) is a
    assert not np.array_equal(random_pixels(5000, 4, 3, 8), a)


def test_run_history_allocated_as_used():
    "Lloyd's kernel keeps each run's past states: a huge max_iter (which Params no longer allows, but the kernel takes) is not allocated up front (it was: MemoryError), and the history, grown as runs need it, follows equal runs as before."
    st = run_stages(TOUCH)
    G = GridKMeans(st.colours, st.mask, *xy_scale(st.mask.shape))
    init = G.random_init(10, 10, 0)  # K = 10, tol 0: runs of 28–137 iterations, past the 64 states first allocated
    c, inertia, iters = G.fit(init, 100_000_000, 0.0)
    assert iters.max() > 64
    for i in range(len(init)):  # each run alone (nothing to follow) ends where it ended among the others
        c1, in1, it1 = G.fit(init[i:i + 1], 100_000_000, 0.0)
        assert it1[0] == iters[i] and in1[0] == pytest.approx(inertia[i], rel=1e-12)
    ref = G.fit(init, 300, 1e-4)
    for got, want in zip(G.fit(init, 100_000_000, 1e-4), ref): assert np.array_equal(got, want)
