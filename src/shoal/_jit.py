"""How shoal compiles its array kernels (numba), in one place.

Every kernel is compiled ahead of its first call with the same settings:

* ``cache=True``: the machine code is kept in ``__pycache__`` so a warm start loads it instead
  of compiling (the first run on a machine compiles, once);
* ``error_model="numpy"``: a division by zero gives inf/nan as in numpy, without the per-division
  checks of Python's error model;
* never ``fastmath``: kernels must give the same bits as the numpy code they replace or share
  arithmetic with (no reassociation, no fused multiply-add).

``parallel=True`` kernels split their outer ``prange`` loop over the cores; each iteration only
writes its own outputs, so results do not depend on the number of threads.

This module is not a place for kernels; it only holds the decorator.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numba

__all__ = ["jit", "prange"]

prange = numba.prange


def jit(fn: Callable[..., Any] | None = None, *, parallel: bool = False) -> Any:
    """``numba.njit`` with shoal's settings (see the module docstring)."""
    deco = numba.njit(cache=True, nogil=True, error_model="numpy", parallel=parallel)
    return deco if fn is None else deco(fn)
