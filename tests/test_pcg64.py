"""numpy's draws made inside kernels from a PCG64 generator's state (shoal.world.pcg64): the
values of numpy's own calls, and the generator left where those calls leave it."""

from __future__ import annotations

import ctypes

import numpy as np
import pytest

from shoal.jit import jit
from shoal.world import pcg64


@jit
def _draw(cur, inc, n, kind, out):
    """``n`` draws of one kind from the state ``cur[0]``: 0 raw words, 1 uniforms, 2 normals
    through :func:`pcg64.normal`, 3 normals spelled out as a hot loop does."""
    hi, lo = cur[0, 0], cur[0, 1]
    for k in range(n):
        if kind == 0:
            w, hi, lo = pcg64.word(hi, lo, inc)
            out[k] = np.float64(w >> np.uint64(11))
        elif kind == 1:
            out[k], hi, lo = pcg64.uniform(hi, lo, inc)
        elif kind == 2:
            out[k], hi, lo = pcg64.normal(hi, lo, inc)
        else:
            w, hi, lo = pcg64.word(hi, lo, inc)
            x, done, idx, rabs = pcg64.ziggurat(w)
            if not done:
                x, hi, lo = pcg64.normal_rest(hi, lo, inc, idx, rabs, x)
            out[k] = x
    cur[0, 0], cur[0, 1] = hi, lo


@jit
def _skip(cur, inc, delta):
    cur[0, 0], cur[0, 1] = pcg64.skip(cur[0, 0], cur[0, 1], inc, delta)


def _twins(seed: int) -> tuple[np.random.Generator, np.random.Generator]:
    return np.random.default_rng(seed), np.random.default_rng(seed)


@pytest.mark.parametrize("kind", [0, 1, 2, 3])
def test_kernel_draws_are_numpys_values_and_leave_the_generator_where_numpy_does(kind):
    mine, ref = _twins(41 + kind)
    ref.random(3)  # a generator part-way along its stream
    mine.random(3)
    for n in (0, 1, 7, 60_000):  # 60,000 normals reach the ziggurat's wedges and its tail
        state = pcg64.cursors(mine, 1)
        assert state is not None
        cur, inc = state
        out = np.empty(n)
        _draw(cur, inc, n, kind, out)
        pcg64.store(mine, cur, 0)
        if kind == 0:
            want = (ref.bit_generator.random_raw(n) >> np.uint64(11)).astype(np.float64)
        elif kind == 1:
            want = ref.random(n)
        else:
            want = ref.standard_normal(n)
        assert out.tobytes() == want.tobytes()
        assert mine.bit_generator.state == ref.bit_generator.state
    assert mine.standard_normal(5).tobytes() == ref.standard_normal(5).tobytes()


def test_the_tail_and_the_wedges_are_drawn():
    """The ziggurat's rare paths are really exercised by the draws above (|x| > 3.44 is the
    tail, layer 0)."""
    x = np.random.default_rng(43 + 2).standard_normal(60_003)
    assert np.count_nonzero(np.abs(x) > 3.442619855899) >= 5


@pytest.mark.parametrize("delta", [0, 1, 2, 1000, 123_456_789, 2**40 + 3])
def test_skip_is_pcg64_advance(delta):
    mine, ref = _twins(5)
    cur, inc = pcg64.cursors(mine, 1)
    _skip(cur, inc, delta)
    pcg64.store(mine, cur, 0)
    ref.bit_generator.advance(delta)
    assert mine.bit_generator.state["state"] == ref.bit_generator.state["state"]
    assert mine.random(4).tobytes() == ref.random(4).tobytes()


def test_only_a_numpy_generator_on_pcg64_gives_cursors():
    assert pcg64.cursors(np.random.Generator(np.random.MT19937(1)), 1) is None
    assert pcg64.cursors(np.random.RandomState(1), 1) is None
    assert pcg64.cursors(object(), 1) is None
    cur, inc = pcg64.cursors(np.random.default_rng(2), 3)
    assert cur.shape == (3, 2) and cur.dtype == np.uint64 and (cur == cur[0]).all()
    assert inc.shape == (2,) and inc[1] & np.uint64(1)  # PCG's increment is odd


def test_addresses_are_the_words_of_the_state_and_the_increment(monkeypatch):
    assert pcg64.addresses(np.random.Generator(np.random.MT19937(1))) is None
    assert pcg64.addresses(object()) is None
    rng = np.random.default_rng(4)
    rng.random(3)
    at = pcg64.addresses(rng)
    assert at.shape == (4,) and at.dtype == np.intp
    got = [int(np.ctypeslib.as_array((ctypes.c_uint64 * 1).from_address(int(a)))[0]) for a in at]
    st = rng.bit_generator.state["state"]
    assert (got[0] << 64) | got[1] == st["state"] and (got[2] << 64) | got[3] == st["inc"]
    monkeypatch.setattr(pcg64, "_LAYOUTS", ((np.array([3, 2]), np.array([1, 0])),))
    monkeypatch.setattr(pcg64, "_WORDS", {})
    assert pcg64.addresses(np.random.default_rng(4)) is None  # a layout that does not check out


def test_store_keeps_the_buffered_half_word():
    mine, ref = _twins(9)
    mine.integers(0, 2**32, dtype=np.uint32)  # leaves a buffered 32-bit half-word
    ref.integers(0, 2**32, dtype=np.uint32)
    cur, inc = pcg64.cursors(mine, 1)
    out = np.empty(10)
    _draw(cur, inc, 10, 1, out)
    pcg64.store(mine, cur, 0)
    assert out.tobytes() == ref.random(10).tobytes()
    assert mine.bit_generator.state == ref.bit_generator.state
    assert mine.integers(0, 2**32, dtype=np.uint32) == ref.integers(0, 2**32, dtype=np.uint32)


@pytest.mark.parametrize("layout_found", [True, False])
def test_cursors_and_store_read_and_set_what_the_state_dictionary_says(monkeypatch, layout_found):
    """Through the state's view in memory, or (a layout that does not check out) through
    ``bit_generator.state``: the same position, and a state set by numpy is read back."""
    if not layout_found:  # state and increment swapped: never what numpy reports
        monkeypatch.setattr(pcg64, "_LAYOUTS", ((np.array([3, 2]), np.array([1, 0])),))
        monkeypatch.setattr(pcg64, "_WORDS", {})
    mine, ref = _twins(17)
    words = pcg64._words(mine.bit_generator)[0]
    assert (words is not None) == layout_found
    for n in (0, 5, 1000):
        mine.random(n)
        ref.random(n)
        cur, inc = pcg64.cursors(mine, 2)
        st = ref.bit_generator.state["state"]
        assert (int(cur[1, 0]) << 64) | int(cur[1, 1]) == st["state"]
        assert (int(inc[0]) << 64) | int(inc[1]) == st["inc"]
        cur[1] = [np.uint64(n + 7), np.uint64(2**63 + n)]  # a position numpy never reached
        pcg64.store(mine, cur, 1)
        assert mine.bit_generator.state["state"]["state"] == ((n + 7) << 64) | (2**63 + n)
        assert mine.bit_generator.state["state"]["inc"] == st["inc"]
        mine.bit_generator.state = ref.bit_generator.state  # numpy sets it: read back
        assert pcg64.cursors(mine, 1)[0].tolist() == [cur[0].tolist()]
    assert mine.random(3).tobytes() == ref.random(3).tobytes()
