import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from shoal.world import neighbors
from shoal.world.neighbors import (
    BruteForceSearch,
    CellListSearch,
    KDTreeSearch,
    cross_pairs,
    cross_pairs_relative,
    pair_distances,
    relative_vectors,
)


@settings(max_examples=60, deadline=None)
@given(
    n=st.integers(0, 60),
    radius=st.floats(0.1, 10.0),
    seed=st.integers(0, 2**31),
)
def test_kdtree_pairs_equal_brute_force(n, radius, seed):
    pts = np.random.default_rng(seed).uniform(-10, 10, size=(n, 3))
    a = KDTreeSearch().pairs(pts, radius)
    b = BruteForceSearch().pairs(pts, radius)
    assert np.array_equal(a[0], b[0])
    assert np.array_equal(a[1], b[1])


def test_pairs_are_symmetric_and_exclude_self():
    pts = np.array([[0, 0, 0], [1, 0, 0], [5, 0, 0]], dtype=float)
    i, j = KDTreeSearch().pairs(pts, 1.5)
    assert set(zip(i.tolist(), j.tolist(), strict=True)) == {(0, 1), (1, 0)}


def test_cross_pairs_match_brute_force():
    rng = np.random.default_rng(3)
    a = rng.uniform(-10, 10, size=(40, 3))
    b = rng.uniform(-10, 10, size=(4, 3))
    i, r = cross_pairs(a, b, 6.0)
    d = np.linalg.norm(a[:, None] - b[None], axis=2)
    ei, er = np.nonzero(d <= 6.0)
    assert np.array_equal(i, ei) and np.array_equal(r, er)
    assert cross_pairs(a, np.zeros((0, 3)), 6.0)[0].size == 0


@pytest.mark.parametrize("targets", [0, 1, 4, 70])  # 70: the k-d tree's side
def test_cross_pairs_relative_are_cross_pairs_and_their_relative_vectors(targets):
    rng = np.random.default_rng(5)
    a = rng.uniform(-10, 10, size=(60, 3))
    b = rng.uniform(-10, 10, size=(targets, 3))
    i, r = cross_pairs(a, b, 6.0)
    ci, cr, rel = cross_pairs_relative(a, b, 6.0)
    assert ci.dtype == i.dtype and cr.dtype == r.dtype
    assert np.array_equal(ci, i) and np.array_equal(cr, r)
    assert rel.shape == (len(i), 3)
    assert rel.tobytes() == relative_vectors(a, i, b, r).tobytes()
    assert len(i) > 0 or targets == 0
    assert cross_pairs_relative(np.zeros((0, 3)), b, 6.0)[2].shape == (0, 3)


@settings(max_examples=60, deadline=None)
@given(
    n=st.integers(0, 80),
    radius=st.floats(0.1, 12.0),
    planar=st.booleans(),
    seed=st.integers(0, 2**31),
)
def test_cell_list_pairs_equal_brute_force(n, radius, planar, seed):
    pts = np.random.default_rng(seed).uniform(-10, 10, size=(n, 3))
    if planar:
        pts[:, 2] = 3.0
    a = CellListSearch().pairs(pts, radius)
    b = BruteForceSearch().pairs(pts, radius)
    assert np.array_equal(a[0], b[0])
    assert np.array_equal(a[1], b[1])


@pytest.mark.parametrize("as_rows", [False, True])
def test_cell_list_cache_reuses_and_filters(as_rows, monkeypatch):
    # a small last answer is kept as its pairs, a large one as rows (ROWS_PAIRS: lowered here)
    if as_rows:
        monkeypatch.setattr(neighbors, "ROWS_PAIRS", 10)
    rng = np.random.default_rng(4)
    pts = rng.uniform(-20, 20, size=(300, 3))
    search = CellListSearch()
    big = search.pairs(pts, 8.0)
    fresh_queries = []
    answer = search._fresh
    search._fresh = lambda *a: fresh_queries.append(a) or answer(*a)  # type: ignore[method-assign]
    assert search._cached_as_rows is False  # the answer as its pairs until asked again
    again = search.pairs(pts.copy(), 8.0)
    assert fresh_queries == []  # same positions by value: the cached answer, itself
    assert again[0] is big[0] and again[1] is big[1]
    assert search._cached_as_rows is as_rows
    if as_rows:  # held as rows from now on, 12 B a pair (int64 offsets, int32 j)
        offsets, rows = search._cached
        assert rows.dtype == np.int32 and np.array_equal(rows, big[1])
        assert np.array_equal(np.diff(offsets), np.bincount(big[0], minlength=len(pts)))
    third = search.pairs(pts, 8.0)  # new arrays of the rows, or the pairs again
    assert fresh_queries == [] and (third[0] is big[0]) is not as_rows
    assert third[0].dtype == third[1].dtype == np.int32
    assert np.array_equal(third[0], big[0]) and np.array_equal(third[1], big[1])
    small = search.pairs(pts, 5.0)  # a smaller radius: filtered from the cache
    ref = BruteForceSearch().pairs(pts, 5.0)
    assert np.array_equal(small[0], ref[0]) and np.array_equal(small[1], ref[1])
    moved = pts.copy()
    moved[0, 0] += 1.0
    fresh = search.pairs(moved, 8.0)
    assert len(fresh_queries) == 1
    ref = BruteForceSearch().pairs(moved, 8.0)
    assert np.array_equal(fresh[0], ref[0]) and np.array_equal(fresh[1], ref[1])


def test_a_large_answers_first_repeated_query_at_a_smaller_radius_filters_its_rows(
    monkeypatch,
):
    monkeypatch.setattr(neighbors, "ROWS_PAIRS", 10)
    pts = np.random.default_rng(7).uniform(-20, 20, size=(300, 3))
    search = CellListSearch()
    search.pairs(pts, 8.0)
    small = search.pairs(pts, 5.0)
    assert search._cached_as_rows
    ref = BruteForceSearch().pairs(pts, 5.0)
    assert np.array_equal(small[0], ref[0]) and np.array_equal(small[1], ref[1])
    again = search.pairs(pts, 8.0)
    ref = BruteForceSearch().pairs(pts, 8.0)
    assert np.array_equal(again[0], ref[0]) and np.array_equal(again[1], ref[1])


def test_a_search_restored_from_an_older_checkpoint_answers_from_its_pairs():
    # an older checkpoint's search kept its last answer as (i, j), without the flag
    import pickle

    pts = np.random.default_rng(6).uniform(-20, 20, size=(200, 3))
    search = CellListSearch()
    want = search.pairs(pts, 8.0)
    state = search.__dict__.copy()
    del state["_cached_as_rows"]
    old = CellListSearch.__new__(CellListSearch)
    old.__setstate__(state)
    restored = pickle.loads(pickle.dumps(old))
    restored._fresh = None  # type: ignore[assignment]  # the cached answer, not a new search
    got = restored.pairs(pts, 8.0)
    assert np.array_equal(got[0], want[0]) and np.array_equal(got[1], want[1])
    small = restored.pairs(pts, 5.0)
    ref = BruteForceSearch().pairs(pts, 5.0)
    assert np.array_equal(small[0], ref[0]) and np.array_equal(small[1], ref[1])


def test_the_fresh_and_the_cached_filter_share_one_compiled_kernel():
    # The Verlet filter reads the search's 32-bit rows; a smaller radius of a cached answer
    # (and filter_pairs given 64-bit indices) passes its j as the same int32: one signature.
    from shoal.world.neighbors import _filtered_rows, filter_pairs

    rng = np.random.default_rng(5)
    pts = rng.uniform(-20, 20, size=(300, 3))
    search = CellListSearch()
    search.pairs(pts, 8.0)  # fresh: the Verlet list filtered
    small = search.pairs(pts, 5.0)  # filtered from the cached answer's 32-bit rows
    ref = BruteForceSearch().pairs(pts, 3.0)
    i, j = BruteForceSearch().pairs(pts, 8.0)
    direct = filter_pairs(pts, i.astype(np.intp), j.astype(np.int64), 3.0)
    assert np.array_equal(small[0], BruteForceSearch().pairs(pts, 5.0)[0])
    assert np.array_equal(direct[0], ref[0]) and np.array_equal(direct[1], ref[1])
    assert direct[1].dtype == np.int32
    (signature,) = _filtered_rows.serial.signatures
    assert signature[2].dtype.name == "int32"


def test_cell_list_falls_back_for_a_scattered_swarm():
    pts = np.array([[0.0, 0, 0], [1.0, 0, 0], [1e7, 0, 0], [1e7, 1e7, 0]])
    i, j = CellListSearch().pairs(pts, 2.0)
    assert set(zip(i.tolist(), j.tolist(), strict=True)) == {(0, 1), (1, 0)}


def test_pair_distances():
    pts = np.array([[0.0, 0, 0], [3.0, 4.0, 0]])
    assert pair_distances(pts, np.array([0]), np.array([1]))[0] == 5.0


@settings(max_examples=40, deadline=None)
@given(n=st.integers(2, 60), radius=st.floats(0.5, 5.0), seed=st.integers(0, 2**31))
def test_nearest_distance_matches_a_kdtree(n, radius, seed):
    from scipy.spatial import cKDTree

    pts = np.random.default_rng(seed).uniform(-30, 30, size=(n, 3))
    search = CellListSearch()
    search.pairs(pts, radius)
    rows = np.arange(n)
    want = cKDTree(pts).query(pts, k=2)[0][:, 1]
    np.testing.assert_allclose(search.nearest_distance(pts, rows), want, rtol=1e-12)


def test_verlet_reuse_gives_the_fresh_answer():
    rng = np.random.default_rng(8)
    pts = rng.uniform(-30, 30, size=(400, 3))
    pts[:, 2] = 1.0
    verlet, plain = CellListSearch(skin=1.0), CellListSearch(skin=0.0)
    for step in range(30):
        pts = pts + rng.normal(0, 0.12, pts.shape)  # some steps reuse, some rebuild
        for r in (8.0, 5.0):
            a, b = verlet.pairs(pts, r), plain.pairs(pts, r)
            ref = BruteForceSearch().pairs(pts, r)
            assert np.array_equal(a[0], ref[0]) and np.array_equal(a[1], ref[1]), step
            assert np.array_equal(b[0], ref[0]) and np.array_equal(b[1], ref[1]), step


def test_nearest_distance_after_moving():
    from scipy.spatial import cKDTree

    rng = np.random.default_rng(9)
    pts = rng.uniform(-60, 60, size=(300, 3))
    pts[:, 2] = 0.0
    search = CellListSearch()
    for _ in range(10):
        pts = pts + rng.normal(0, 0.1, pts.shape)
        search.pairs(pts, 4.0)
        want = cKDTree(pts).query(pts, k=2)[0][:, 1]
        got = search.nearest_distance(pts, np.arange(len(pts)))
        np.testing.assert_allclose(got, want, rtol=1e-12)


def _same_test_pairs(pts, radius):
    """All-pairs reference with the cell list's own test, ``dx*dx + dy*dy + dz*dz <= r*r``."""
    d = pts[None, :, :] - pts[:, None, :]
    d2 = d[..., 0] * d[..., 0] + d[..., 1] * d[..., 1] + d[..., 2] * d[..., 2]
    ok = d2 <= radius * radius
    np.fill_diagonal(ok, False)
    return np.nonzero(ok)


def test_cell_list_keeps_pairs_exactly_at_the_radius_across_rebuilds():
    # a lattice with spacing = radius, moved in steps of 0.25 m (exact in binary): many
    # pairs sit exactly on the radius, some steps filter the Verlet list, some search again
    rng = np.random.default_rng(11)
    for planar in (True, False):
        g = np.arange(12, dtype=float) * 4.0
        axes = (g, g, [3.0]) if planar else (g[:6], g[:6], g[:6])
        pts = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
        search = CellListSearch()
        for step in range(16):
            move = rng.integers(-1, 2, pts.shape) * 0.25 * (rng.random(pts.shape) < 0.3)
            if planar:
                move[:, 2] = 0.0
            pts = pts + move
            for r in (4.0, 4.0, 2.5):
                a = search.pairs(pts, r)
                want = _same_test_pairs(pts, r)
                assert np.array_equal(a[0], want[0]) and np.array_equal(a[1], want[1]), step
                assert a[0].dtype == np.int32 and a[1].dtype == np.int32


def test_cell_list_on_a_larger_clustered_swarm():
    rng = np.random.default_rng(12)
    for planar in (True, False):
        centres = rng.uniform(-60, 60, (8, 3))
        pts = centres[rng.integers(0, 8, 1500)] + rng.normal(0, 6.0, (1500, 3))
        if planar:
            pts[:, 2] = 2.0
        vel = rng.normal(0, 0.15, pts.shape)
        if planar:
            vel[:, 2] = 0.0
        search = CellListSearch()
        for step in range(12):
            a = search.pairs(pts, 8.0)
            want = _same_test_pairs(pts, 8.0)
            assert np.array_equal(a[0], want[0]) and np.array_equal(a[1], want[1]), step
            pts = pts + vel


@pytest.mark.parametrize("dims", [2, 3])
def test_pairs_relative_are_the_subtraction_of_the_pairs(dims):
    # the relative vectors a fresh Verlet filter hands out are pos[j] - pos[i] bit for bit,
    # on every path: rebuilds, filter steps, repeated and smaller-radius queries
    from shoal.world.neighbors import relative_vectors

    rng = np.random.default_rng(7)
    pos = rng.uniform(-20, 20, size=(400, 3))
    if dims == 2:
        pos[:, 2] = 1.5
    search = CellListSearch()
    for step in range(12):
        pos = pos + rng.normal(scale=0.4 if step % 5 else 3.0, size=pos.shape)
        if dims == 2:
            pos[:, 2] = 1.5
        for radius in (8.0, 8.0, 5.0):
            i, j, rel = search.pairs_relative(pos, radius)
            ei, ej = search.pairs(pos, radius)
            assert np.array_equal(i, ei) and np.array_equal(j, ej)
            assert rel.shape == (len(i), 3)
            assert np.array_equal(rel, relative_vectors(pos, i, pos, j))
            assert np.array_equal(np.signbit(rel), np.signbit(relative_vectors(pos, i, pos, j)))


@pytest.mark.parametrize("planar", [True, False])
def test_the_chunked_verlet_filter_gives_the_one_pass_answer(planar):
    # the filter on all cores (64 chunks, counted then written) against the one-core pass,
    # and both against the brute force: every pair, its order and its relative vector's bits
    from shoal.world.neighbors import _filtered_rows

    rng = np.random.default_rng(11)
    pts = rng.uniform(-40, 40, size=(3000, 3))
    if planar:
        pts[:, 2] = 2.0
    offsets, wide = CellListSearch()._search(pts, 9.0)
    assert wide.dtype == np.int32  # the kept list's indices are 32-bit
    # the parallel build directly: the dispatcher takes it only from 20,000 rows
    chunked = _filtered_rows.parallel(pts, offsets, wide, 6.0, True, True)
    alone = _filtered_rows.parallel(pts, offsets, wide, 6.0, False, True)
    serial = _filtered_rows.serial(pts, offsets, wide, 6.0, True, True)
    ref_i, ref_j = BruteForceSearch().pairs(pts, 6.0)
    for got in (chunked, alone, serial):
        i, j, rel = got
        assert i.dtype == np.int32 and j.dtype == np.int32
        assert np.array_equal(i, ref_i) and np.array_equal(j, ref_j)
        assert np.array_equal(rel, pts[j] - pts[i])
    assert np.array_equal(chunked[2], alone[2])
    # without the relative vectors: the same pairs, and no (P, 3) array
    for chunk in (True, False):
        i, j, rel = _filtered_rows.parallel(pts, offsets, wide, 6.0, chunk, False)
        assert np.array_equal(i, ref_i) and np.array_equal(j, ref_j) and rel.shape == (0, 3)
    assert len(_filtered_rows.parallel.overloads) >= 1


def test_a_repeated_query_gives_the_first_answers_bits_with_signed_zero_heights():
    # +0.0 and -0.0 compare equal: a flock "at one height" with both must not take the planar
    # shortcut, whose dz = +0.0 differs from the recomputed (-0.0) - (+0.0) = -0.0
    from shoal.world.neighbors import _flat, relative_vectors

    pts = np.array([[0.0, 0.0, -0.0], [1.0, 0.0, 0.0], [0.0, 1.5, 0.0]])
    assert not _flat(pts) and _flat(np.abs(pts))
    search = CellListSearch()
    i, j, rel = search.pairs_relative(pts, 3.0)
    again = search.pairs_relative(pts, 3.0)
    assert np.array_equal(np.signbit(rel), np.signbit(relative_vectors(pts, i, pts, j)))
    assert np.array_equal(np.signbit(rel), np.signbit(again[2]))


def test_the_cell_list_refuses_more_agents_than_its_int32_pairs_index(monkeypatch):
    monkeypatch.setattr(neighbors, "MAX_AGENTS", 3)
    search = CellListSearch()
    assert search.pairs(np.zeros((3, 3)), 1.0)[0].tolist() == [0, 0, 1, 1, 2, 2]
    with pytest.raises(ValueError, match=r"^CellListSearch: 4 agents, more than 3 \(its pairs"):
        search.pairs(np.zeros((4, 3)), 1.0)

