import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from shoal.neighbors import BruteForceSearch, KDTreeSearch, cross_pairs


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
