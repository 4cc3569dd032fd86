"""numpy's random draws inside compiled kernels, on a PCG64 generator's own state.

A kernel that needs many draws from a :class:`numpy.random.Generator` gets the generator's
128-bit PCG64 state (:func:`cursors`), steps it itself and hands the final state back
(:func:`store`): the values are those numpy's ``Generator.random`` and
``Generator.standard_normal`` give (PCG64's XSL-RR output of the 128-bit LCG, numpy's
``next_double`` and its ziggurat, with numpy's own tables), and the generator ends where
numpy's calls would have left it, so the stream goes on as if numpy had drawn. It saves numpy's
per-value call through the bit generator's function pointer, and it lets a kernel draw only the
values it uses: a block of draws whose values do not matter is skipped in O(log n) steps
(:func:`skip`, PCG's jump-ahead, as ``PCG64.advance``).

Inside a kernel a stream position is a pair of uint64 values ``(hi, lo)``, the state, kept in
local variables (:func:`word`, :func:`uniform`, :func:`normal` and :func:`skip` return the
state after them); ``inc`` (2,) is the stream's increment (high, low). Several positions of one
stream at once are positions of consecutive blocks of draws (one drawing the first block while
another is skipped past it). Between Python and a kernel the state travels as a row
``(hi, lo)`` of a uint64 array (:func:`cursors`, :func:`store`), read from and written to
the generator's state in memory (numpy's ``bit_generator.ctypes.state_address``; its layout
checked once per generator against ``bit_generator.state``, whose dictionary is the fallback
where it does not match). Only
:class:`numpy.random.PCG64` (``numpy.random.default_rng``'s) qualifies: any other generator
gets ``None`` from :func:`cursors`, and its caller draws through numpy.
"""

from __future__ import annotations

import ctypes
import importlib

import numpy as np
from llvmlite import ir
from numba import types
from numba.extending import intrinsic

from shoal.jit import jit

__all__ = [
    "addresses",
    "cursors",
    "normal",
    "normal_rest",
    "skip",
    "store",
    "uniform",
    "word",
    "ziggurat",
]

_MASK = (1 << 64) - 1
#: PCG64's LCG multiplier (PCG_DEFAULT_MULTIPLIER_128), high and low words
_MULT = 0x2360ED051FC65DA44385DF649FCCF645
_MULT_HI, _MULT_LO = np.uint64(_MULT >> 64), np.uint64(_MULT & _MASK)
_ONE, _ZERO = np.uint64(1), np.uint64(0)

#: numpy's ziggurat tables of ``Generator.standard_normal`` (numba carries numpy's copy; imported
#: after :mod:`shoal.jit` has configured numba)
_zig = importlib.import_module("numba.np.random._constants")
WI, KI, FI = (np.asarray(t) for t in (_zig.wi_double, _zig.ki_double, _zig.fi_double))
NOR_R, NOR_INV_R = float(_zig.ziggurat_nor_r), float(_zig.ziggurat_nor_inv_r)
TO_DOUBLE = 1.0 / 9007199254740992.0  # 2^-53: numpy's next_double from 64 raw bits


@intrinsic
def _muladd(typingctx, ah, al, bh, bl, ch, cl):  # type: ignore[no-untyped-def]
    """``(a * b + c) mod 2^128`` of 128-bit numbers given as (high, low) uint64 words."""
    u64 = types.uint64
    sig = types.UniTuple(u64, 2)(u64, u64, u64, u64, u64, u64)

    def codegen(context, builder, signature, args):  # type: ignore[no-untyped-def]
        i128, i64 = ir.IntType(128), ir.IntType(64)
        wide = [builder.zext(x, i128) for x in args]
        sixty_four = ir.Constant(i128, 64)
        a, b, c = (builder.or_(builder.shl(wide[k], sixty_four), wide[k + 1]) for k in (0, 2, 4))
        r = builder.add(builder.mul(a, b), c)
        high = builder.trunc(builder.lshr(r, sixty_four), i64)
        return context.make_tuple(builder, signature.return_type, [high, builder.trunc(r, i64)])

    return sig, codegen


@jit(inline="always")
def word(hi, lo, inc):
    """``(w, hi, lo)``: the next 64-bit output ``w`` of the stream at state ``(hi, lo)``
    (``PCG64.random_raw``) and the state after it."""
    hi, lo = _muladd(hi, lo, _MULT_HI, _MULT_LO, inc[0], inc[1])
    x = hi ^ lo
    rot = hi >> np.uint64(58)
    return (x >> rot) | (x << ((np.uint64(64) - rot) & np.uint64(63))), hi, lo


@jit(inline="always")
def uniform(hi, lo, inc):
    """``(u, hi, lo)``: the next ``Generator.random`` value (one word) and the state after it."""
    w, hi, lo = word(hi, lo, inc)
    return np.float64(w >> np.uint64(11)) * TO_DOUBLE, hi, lo


@jit(inline="always")
def ziggurat(w):
    """``(x, done, idx, rabs)``: the first try of numpy's ziggurat on the word ``w``: the value
    ``x`` where ``done`` (about 98.8 % of the draws), else what :func:`normal_rest` goes on
    from (the layer ``idx`` and magnitude bits ``rabs``).

    A kernel's hot loop spells a normal draw out as ``w, hi, lo = word(hi, lo, inc)``,
    ``x, done, idx, rabs = ziggurat(w)`` and, where not ``done``,
    ``x, hi, lo = normal_rest(hi, lo, inc, idx, rabs, x)``: measured 3.4 ns a draw, where the
    same steps behind one call (:func:`normal`) took 6 ns."""
    idx = np.intp(w & np.uint64(0xFF))
    rabs = (w >> np.uint64(9)) & np.uint64(0x000FFFFFFFFFFFFF)
    # the sign without a branch (a random one mispredicts half the time): x * -1.0 is -x
    x = (np.float64(rabs) * WI[idx]) * (1.0 - 2.0 * np.float64((w >> np.uint64(8)) & _ONE))
    return x, rabs < KI[idx], idx, rabs


@jit
def normal(hi, lo, inc):
    """``(x, hi, lo)``: the next ``Generator.standard_normal`` value (numpy's ziggurat: one
    word, more in about 1.2 % of the draws) and the state after it."""
    w, hi, lo = word(hi, lo, inc)
    x, done, idx, rabs = ziggurat(w)
    if not done:
        x, hi, lo = normal_rest(hi, lo, inc, idx, rabs, x)
    return x, hi, lo


@jit
def normal_rest(hi, lo, inc, idx, rabs, x):
    """``(x, hi, lo)``: the ziggurat's rare cases after a first try (:func:`ziggurat`) outside
    its rectangle: the tail, the wedge test, or a new try."""
    while True:
        if idx == 0:
            while True:
                u, hi, lo = uniform(hi, lo, inc)
                v, hi, lo = uniform(hi, lo, inc)
                xx = -NOR_INV_R * np.log1p(-u)
                yy = -np.log1p(-v)
                if yy + yy > xx * xx:
                    if (rabs >> np.uint64(8)) & _ONE:
                        return -(NOR_R + xx), hi, lo
                    return NOR_R + xx, hi, lo
        u, hi, lo = uniform(hi, lo, inc)
        if (FI[idx - 1] - FI[idx]) * u + FI[idx] < np.exp(-0.5 * x * x):
            return x, hi, lo
        w, hi, lo = word(hi, lo, inc)
        x, done, idx, rabs = ziggurat(w)
        if done:
            return x, hi, lo


@jit
def skip(hi, lo, inc, delta):
    """The state ``(hi, lo)`` moved ``delta`` >= 0 words on, in O(log delta) steps (PCG's
    jump-ahead: ``PCG64.advance(delta)``)."""
    acc_h, acc_l = _ZERO, _ONE  # the multiplier and the increment of the jump so far
    pls_h, pls_l = _ZERO, _ZERO
    m_h, m_l = _MULT_HI, _MULT_LO  # those of a jump of 2^k words
    p_h, p_l = inc[0], inc[1]
    d = np.uint64(delta)
    while d > _ZERO:
        if d & _ONE:
            acc_h, acc_l = _muladd(acc_h, acc_l, m_h, m_l, _ZERO, _ZERO)
            pls_h, pls_l = _muladd(pls_h, pls_l, m_h, m_l, p_h, p_l)
        p_h, p_l = _muladd(m_h, m_l, p_h, p_l, p_h, p_l)  # (m + 1) p
        m_h, m_l = _muladd(m_h, m_l, m_h, m_l, _ZERO, _ZERO)
        d = d >> _ONE
    return _muladd(acc_h, acc_l, hi, lo, pls_h, pls_l)


#: per bit generator (by id, the generator held so the id stays its own): a uint64 view of its
#: 128-bit state and increment in memory and the positions of (state hi, lo) and (inc hi, lo)
#: in it, or None where the layout read back is not the one ``bg.state`` reports
_WORDS: dict[int, tuple[np.random.PCG64, np.ndarray | None, np.ndarray, np.ndarray]] = {}
#: the generators remembered at most (the oldest half forgotten past it)
_WORDS_MAX = 64
#: the two layouts of numpy's ``pcg128_t``: a native 128-bit integer (little-endian: low word
#: first) or its emulation ``{high, low}``
_LAYOUTS = ((np.array([1, 0]), np.array([3, 2])), (np.array([0, 1]), np.array([2, 3])))


def _words(bg: np.random.PCG64) -> tuple[np.ndarray | None, np.ndarray, np.ndarray]:
    """The in-memory view of ``bg``'s state (numpy's ``pcg64_state`` through
    ``bg.ctypes.state_address``): reading and writing it is reading and setting ``bg.state``'s
    state, without building its dictionary. The layout is checked once against ``bg.state``."""
    entry = _WORDS.get(id(bg))
    if entry is not None and entry[0] is bg:
        return entry[1], entry[2], entry[3]
    st = bg.state["state"]
    want = [int(st["state"]) >> 64, int(st["state"]) & _MASK, int(st["inc"]) >> 64]
    want.append(int(st["inc"]) & _MASK)
    pointer = ctypes.c_void_p.from_address(bg.ctypes.state_address).value
    view: np.ndarray | None = None
    s_at, i_at = _LAYOUTS[0]
    if pointer:
        words = np.ctypeslib.as_array((ctypes.c_uint64 * 4).from_address(pointer))
        for s_at, i_at in _LAYOUTS:
            if [int(words[k]) for k in (*s_at, *i_at)] == want:
                view = words
                break
    if len(_WORDS) >= _WORDS_MAX:
        for key in list(_WORDS)[: _WORDS_MAX // 2]:
            del _WORDS[key]
    _WORDS[id(bg)] = (bg, view, s_at, i_at)
    return view, s_at, i_at


def cursors(rng: object, count: int) -> tuple[np.ndarray, np.ndarray] | None:
    """``count`` cursors at ``rng``'s current position and the stream's increment, or None
    when ``rng`` is not a numpy Generator on PCG64."""
    bg = getattr(rng, "bit_generator", None)
    if not isinstance(rng, np.random.Generator) or type(bg) is not np.random.PCG64:
        return None
    words, s_at, i_at = _words(bg)
    cur = np.empty((count, 2), dtype=np.uint64)
    if words is not None:
        cur[:] = words[s_at]
        return cur, words[i_at]
    st = bg.state["state"]
    s, inc = int(st["state"]), int(st["inc"])
    cur[:, 0], cur[:, 1] = s >> 64, s & _MASK
    return cur, np.array([inc >> 64, inc & _MASK], dtype=np.uint64)


def addresses(rng: np.random.Generator) -> np.ndarray | None:
    """The memory addresses of ``rng``'s state words (high, low) and increment words (high,
    low), (4,) intp, valid while ``rng`` lives: a kernel that reads and writes them steps the
    generator itself. None when ``rng`` is not on PCG64 or its layout is not one known."""
    bg = getattr(rng, "bit_generator", None)
    if not isinstance(rng, np.random.Generator) or type(bg) is not np.random.PCG64:
        return None
    words, s_at, i_at = _words(bg)
    if words is None:
        return None
    return words.ctypes.data + 8 * np.concatenate([s_at, i_at]).astype(np.intp)


def store(rng: np.random.Generator, cur: np.ndarray, c: int) -> None:
    """``rng``'s state set to cursor ``c`` (its buffered 32-bit half-word kept)."""
    bg = rng.bit_generator
    words, s_at, _ = _words(bg)
    if words is not None:
        words[s_at] = cur[c]
        return
    state = bg.state
    state["state"]["state"] = (int(cur[c, 0]) << 64) | int(cur[c, 1])
    bg.state = state
