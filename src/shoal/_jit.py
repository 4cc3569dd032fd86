"""How shoal compiles its array kernels (numba), in one place.

Every kernel is compiled ahead of its first call with the same settings:

* ``cache=True``: the machine code is kept in ``__pycache__`` so a warm start loads it instead
  of compiling (the first run on a machine compiles, once);
* ``error_model="numpy"``: a division by zero gives inf/nan as in numpy, without the per-division
  checks of Python's error model;
* never ``fastmath``: kernels must give the same bits as the numpy code they replace or share
  arithmetic with (no reassociation, no fused multiply-add).

``parallel=True`` kernels split their outer ``prange`` loop over the cores; each iteration only
writes its own outputs, so results do not depend on the number of threads. Such a kernel is
compiled twice, parallel and serial, and a call runs the serial one when its ``size_arg``-th
argument has fewer than :data:`PARALLEL_MIN` rows: starting threads costs more than it saves
on small swarms. Idle OpenMP threads sleep (``OMP_WAIT_POLICY=passive`` unless set): spinning
ones take the core from the main thread whenever the machine has other work.

This module is not a place for kernels; it only holds the decorator.
"""

from __future__ import annotations

import os
import types
from collections.abc import Callable
from typing import Any

os.environ.setdefault("OMP_WAIT_POLICY", "passive")

import numba

__all__ = ["PARALLEL_MIN", "jit", "prange"]

prange = numba.prange

#: Rows of the sizing argument from which a parallel kernel runs on all cores.
PARALLEL_MIN = 20_000


def _njit(fn: Callable[..., Any], parallel: bool, **options: Any) -> Any:
    return numba.njit(cache=True, nogil=True, error_model="numpy", parallel=parallel, **options)(fn)


class _Dual:
    """A kernel compiled serial and parallel; the call picks by problem size."""

    def __init__(self, fn: Callable[..., Any], size_arg: int) -> None:
        self.py_func = fn
        self.serial = _njit(fn, parallel=False)
        # A copy under another name: numba's on-disk cache is keyed by the function's name,
        # not by its options, and would hand one variant's machine code to the other.
        twin = types.FunctionType(
            fn.__code__, fn.__globals__, fn.__name__ + "_parallel", fn.__defaults__, fn.__closure__
        )
        twin.__qualname__ = fn.__qualname__ + "_parallel"
        self.parallel = _njit(twin, parallel=True)
        self.size_arg = size_arg
        self.__doc__ = fn.__doc__
        self.__name__ = fn.__name__

    def __call__(self, *args: Any) -> Any:
        if len(args[self.size_arg]) >= PARALLEL_MIN:
            return self.parallel(*args)
        return self.serial(*args)


def jit(
    fn: Callable[..., Any] | None = None,
    *,
    parallel: bool = False,
    size_arg: int = 0,
    inline: str = "never",
) -> Any:
    """``numba.njit`` with shoal's settings (see the module docstring).

    With ``parallel=True`` the result is called from Python only (not from other kernels),
    and ``args[size_arg]`` sizes the problem.
    """

    def deco(f: Callable[..., Any]) -> Any:
        return _Dual(f, size_arg) if parallel else _njit(f, parallel=False, inline=inline)

    return deco if fn is None else deco(fn)
