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
compiled twice, parallel and serial, and a call runs the parallel one when its ``size_arg``-th
argument has at least :data:`PARALLEL_MIN` rows and shoal may use more than one thread
(:func:`set_threads`; default ``"auto"``, below).

Threads cost more than they save on small problems (waking a thread takes longer than the
kernel), hence the threshold. A parallel kernel waits for its slowest thread, and threads that
spin while they wait take the cores from everything else: next to one busy process, OpenMP's
default policy (spin after each parallel region) made a step several times slower than on one
thread. So before numba starts, this module sets the threading configuration
(:func:`configure_threading`): idle OpenMP threads sleep at once (``OMP_WAIT_POLICY=PASSIVE``);
numba picks its layer as usual (``tbb`` where the ``tbb`` package is installed and loadable,
else ``omp``); and ``threads = "auto"`` (the default, ``shoal run --threads auto``) is every
core (or ``NUMBA_NUM_THREADS``) on a layer whose idle threads sleep, one thread on numba's
``workqueue`` layer (its threads spin-wait; measured slower than one thread under load). A
user's own ``NUMBA_THREADING_LAYER``, ``OMP_WAIT_POLICY``, ``GOMP_SPINCOUNT`` or
``NUMBA_NUM_THREADS`` is kept as it is. Under ``"auto"`` a simulation large enough for the
parallel kernels measures the choice as it runs (:class:`ThreadTuner`: every 50 control
steps, two steps on one thread against two on every thread, the faster for the rest), so
beside a busy process it goes on one thread and on a quiet machine on every core. When
several simulations run at once (a sweep, one process per core), give each one thread:
``shoal run --threads 1``, :func:`set_threads` or ``NUMBA_NUM_THREADS=1`` (the sweep and
ensemble workers do). The measurements behind these choices are in ``docs/performance.md``.

The first run on a machine (or after an upgrade) compiles the kernels it calls, which takes a
while:
the first compilation of a shoal kernel in a process prints one notice on stderr
(``compiling kernels (first run only, about a minute)``). Where numba cannot write its cache
(a read-only installation and no writable user cache folder), the kernels are compiled
without it on every start, and one message says so with the fix: set ``NUMBA_CACHE_DIR``
to a writable folder.

A kernel is compiled once for each signature it is called with, and numba types some values
apart that a caller may not think of as different: a constant argument in a kernel's call
(``f(a, 0)``, ``f(a, True)``: ``Literal[int](0)``, ``Literal[bool](True)``, each a signature of
its own besides ``int64`` and ``bool``), a ``prange`` loop's index (unsigned: a body that the
parallel variant's loop calls would compile again for ``uint64``), an ``int32`` where other
callers pass ``int64``. So the calls between kernels pass such values as ``np.int64(...)`` or
``np.bool_(...)``, and the bodies of parallel loops take ``np.int64(index)``;
``benchmarks/compile_profile.py`` lists the kernels a test run compiled for several
signatures.

This module is not a place for kernels; it only holds the decorator.
"""

from __future__ import annotations

import importlib
import inspect
import os
import sys
import types
from collections.abc import Callable, MutableMapping
from typing import Any

#: The OpenMP wait policy shoal sets when the user set none: idle threads sleep at once.
WAIT_POLICY = "PASSIVE"


def configure_threading(environ: MutableMapping[str, str] = os.environ) -> dict[str, str]:
    """Set the threading configuration before numba's first parallel launch; return what it
    set. ``OMP_WAIT_POLICY=PASSIVE`` unless the user chose a policy (``OMP_WAIT_POLICY`` or
    libgomp's ``GOMP_SPINCOUNT``); nothing else is touched (``NUMBA_THREADING_LAYER`` and
    ``NUMBA_NUM_THREADS`` stay the user's). The variable is inherited by child processes (the
    sweep workers), and libgomp reads it when numba first loads it, at the first parallel call.
    """
    chosen: dict[str, str] = {}
    if "OMP_WAIT_POLICY" not in environ and "GOMP_SPINCOUNT" not in environ:
        environ["OMP_WAIT_POLICY"] = chosen["OMP_WAIT_POLICY"] = WAIT_POLICY
    return chosen


configure_threading()

import numba  # noqa: E402  (after the configuration above)
from numba.core import event as _event  # noqa: E402
from numba.core.compiler_lock import global_compiler_lock as _compiler_lock  # noqa: E402

__all__ = [
    "PARALLEL_MIN",
    "ThreadTuner",
    "auto_threads",
    "configure_threading",
    "jit",
    "parallel_for",
    "prange",
    "set_threads",
    "thread_setting",
    "threads",
]

prange = numba.prange

#: Rows of the sizing argument from which a parallel kernel runs on all cores.
PARALLEL_MIN = 500

#: numba's threading layers whose idle threads sleep (given the wait policy above).
_SLEEPING_LAYERS = {"tbb": "numba.np.ufunc.tbbpool", "omp": "numba.np.ufunc.omppool"}


def _layer_loads(layer: str) -> bool:
    try:
        importlib.import_module(_SLEEPING_LAYERS[layer])
    except (ImportError, OSError):  # the layer's library (libtbb, libgomp) is missing
        return False
    return True


def auto_threads() -> int:
    """The ``"auto"`` thread count: every thread numba has (the cores, or
    ``NUMBA_NUM_THREADS``) when the layer numba will use lets idle threads sleep (``tbb``,
    ``omp``; or any layer the user named in ``NUMBA_THREADING_LAYER``), else 1 (only the
    spinning ``workqueue`` layer is available)."""
    top = int(numba.config.NUMBA_NUM_THREADS)
    layer = str(numba.config.THREADING_LAYER)
    if layer in _SLEEPING_LAYERS or os.environ.get("NUMBA_THREADING_LAYER"):
        return top
    if layer in ("default", "safe", "threadsafe"):
        candidates = ["tbb"] if layer == "safe" else ["tbb", "omp"]
        if any(_layer_loads(name) for name in candidates):
            return top
    return 1


_THREADS = auto_threads()  # what set_threads (or a ThreadTuner) last set
_AUTO = True  # whether the user's choice is "auto" (set_threads)


def threads() -> int:
    """How many threads shoal's parallel kernels use."""
    return _THREADS


def thread_setting() -> int | str:
    """What :func:`set_threads` was last given: ``"auto"`` (the default) or a number."""
    return "auto" if _AUTO else _THREADS


def set_threads(n: int | str) -> None:
    """Let shoal's parallel kernels use ``n`` threads (1: every kernel serial; ``"auto"``: the
    default, :func:`auto_threads`).

    Raises ``ValueError`` naming the allowed values (``auto`` or 1 to ``NUMBA_NUM_THREADS``,
    by default the number of cores) for anything else.
    """
    global _AUTO
    top = int(numba.config.NUMBA_NUM_THREADS)
    auto = n == "auto"
    if auto:
        n = auto_threads()
    if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= top:
        raise ValueError(f"threads = {n!r}: must be auto or an integer from 1 to {top} (the cores)")
    _use(n)
    _AUTO = auto


def _use(n: int) -> None:
    global _THREADS
    numba.set_num_threads(n)
    _THREADS = n


class ThreadTuner:
    """``"auto"`` threads chosen by measuring the run itself, for a simulation large enough to
    run parallel kernels (:data:`PARALLEL_MIN` rows). After ``warm`` control steps, every
    ``period`` steps it times ``probe`` steps on one thread and ``probe`` steps on every
    thread :func:`auto_threads` allows, and runs the rest of the period on whichever was
    faster. A quiet machine keeps every core; beside a busy process, where a parallel kernel
    waits for a thread the other process holds off its core, the run goes on one thread. No
    result depends on the choice (each parallel iteration writes only its own outputs).

    :meth:`for_run` gives ``None`` where there is nothing to choose (the user set a number,
    one thread is all there is, or the problem stays below the parallel size)."""

    def __init__(self, top: int, period: int = 50, probe: int = 2, warm: int = 5) -> None:
        if not (top > 1 and probe >= 1 and period >= 2 * probe and warm >= 0):
            raise ValueError(
                f"ThreadTuner: top {top}, period {period}, probe {probe}, warm {warm}: need "
                "top > 1, probe >= 1, period >= 2 probe, warm >= 0"
            )
        self.top, self.period, self.probe, self.warm = top, period, probe, warm
        self.chosen = top  # the count the unprobed steps use
        self.step = 0
        self._seconds = [0.0, 0.0]  # this period's probe time: one thread, every thread
        self.choices: list[int] = []  # the count chosen after each probe (for reports)

    @classmethod
    def for_run(cls, rows: int) -> ThreadTuner | None:
        top = auto_threads()
        if not _AUTO or top <= 1 or rows < PARALLEL_MIN:
            return None
        return cls(top)

    def _phase(self) -> int:
        """-1 outside the probes, 0 on a one-thread probe step, 1 on an every-thread one."""
        k = self.step - self.warm
        if k < 0:
            return -1
        p = k % self.period
        return 0 if p < self.probe else 1 if p < 2 * self.probe else -1

    def before(self) -> None:
        """Set the thread count for the coming control step (:meth:`after` sets it back)."""
        phase = self._phase()
        n = self.chosen if phase < 0 else 1 if phase == 0 else self.top
        if n != _THREADS:
            _use(n)

    def after(self, seconds: float) -> None:
        """The step just run took ``seconds`` of wall time."""
        phase = self._phase()
        if phase >= 0:
            self._seconds[phase] += seconds
            last = (self.step - self.warm) % self.period == 2 * self.probe - 1
            if last:
                one, every = self._seconds
                self.chosen = 1 if one < every else self.top
                self.choices.append(self.chosen)
                self._seconds = [0.0, 0.0]
        self.step += 1
        if _THREADS != self.top:  # outside a step, "auto" means every thread
            _use(self.top)


def parallel_for(rows: int, scale: int = 1) -> bool:
    """Whether a problem of ``rows`` rows runs a kernel's parallel variant: from
    ``scale * PARALLEL_MIN`` rows (``scale`` > 1 for kernels whose work per row is too small to
    share out at the default size), with more than one thread."""
    return _THREADS > 1 and rows >= scale * PARALLEL_MIN


#: The notice printed before the first kernel compiles (cache misses only).
COMPILE_NOTICE = "shoal: compiling kernels (first run only, about a minute)"
#: The message printed when numba's cache cannot be written.
NO_CACHE_NOTICE = (
    "shoal: numba cannot write its kernel cache here (the installation is read-only and "
    "there is no writable user cache folder): kernels compile on every start (about a minute). "
    "Fix: set NUMBA_CACHE_DIR to a writable folder, e.g. export NUMBA_CACHE_DIR=$HOME/.cache/"
    "numba (or /tmp/numba-cache)"
)
_said: set[str] = set()


def _say_once(text: str) -> None:
    if text not in _said:
        _said.add(text)
        print(text, file=sys.stderr, flush=True)


class _CompileNotice(_event.Listener):
    """Says :data:`COMPILE_NOTICE` once per process when a shoal kernel is compiled (numba
    sends ``numba:compile`` only on a cache miss, never for a kernel loaded from the cache)."""

    def on_start(self, event: Any) -> None:
        dispatcher = (event.data or {}).get("dispatcher")
        module = getattr(getattr(dispatcher, "py_func", None), "__module__", "") or ""
        if module.startswith("shoal"):
            _say_once(COMPILE_NOTICE)

    def on_end(self, event: Any) -> None:
        pass


_event.register("numba:compile", _CompileNotice())


def _njit(fn: Callable[..., Any], parallel: bool | dict[str, bool], **options: Any) -> Any:
    settings = dict(nogil=True, error_model="numpy", parallel=parallel, **options)
    try:
        return numba.njit(cache=True, **settings)(fn)
    except RuntimeError as err:  # numba found no place to write the cache
        if "no locator available" not in str(err):
            raise
        _say_once(NO_CACHE_NOTICE)
        return numba.njit(cache=False, **settings)(fn)


class _Dual:
    """A kernel compiled serial and parallel; the call picks by problem size."""

    def __init__(self, fn: Callable[..., Any], size_arg: int, scale: int) -> None:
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
        self.scale = scale
        self.__doc__ = fn.__doc__
        self.__name__ = fn.__name__
        self._twin = False  # whether the serial twin of a parallel call is loaded

    def __call__(self, *args: Any) -> Any:
        if _THREADS > 1 and len(args[self.size_arg]) >= self.scale * PARALLEL_MIN:
            if not self._twin:
                self._load_twin(args)
            return self.parallel(*args)  # parallel_for, inlined: this runs on every call
        return self.serial(*args)

    def _load_twin(self, args: tuple) -> None:
        """At the first parallel call: :func:`load_twin` of the serial variant."""
        self._twin = True
        load_twin(self.serial, *args)


def load_twin(serial: Any, *args: Any) -> None:
    """Beside a parallel kernel's first call with ``args``: load its serial twin for the same
    types where it is cached, when a :class:`ThreadTuner` may run (``"auto"`` threads): the
    tuner's one-thread probe steps call it mid-run."""
    if _AUTO:
        load_cached(serial, *args)


def load_cached(kernel: Any, *args: Any) -> bool:
    """Load ``kernel``'s machine code for the types of ``args`` from numba's on-disk cache,
    compiling nothing and running nothing; True when it is loaded (now or before).

    For kernels a run may first need mid-run (a table that fills, the first alarm): a warm
    start loads them up front (milliseconds) so that the loop does not stall on a load, while
    a first run compiles only the kernels it calls, when it first calls them. ``kernel`` is a
    :func:`jit` kernel (of a parallel one, its ``.serial`` or ``.parallel`` variant).
    """
    types_ = tuple(kernel.typeof_pyval(a) for a in args)
    if kernel.py_func.__code__.co_flags & inspect.CO_VARARGS:  # f(*args): typed as a tuple
        types_ = (numba.types.Tuple(types_),)
    if types_ in kernel.overloads:
        return True
    cache = getattr(kernel, "_cache", None)
    if cache is None:
        return False
    cres = cache.load_overload(types_, kernel.targetctx)
    if cres is None:
        return False  # not compiled on this machine yet: its first call compiles it
    _register(kernel, types_, cres)
    return True


def _register(kernel: Any, types_: tuple, cres: Any) -> None:
    """Add the machine code ``cres`` that ``kernel``'s cache gave for ``types_`` to the kernel,
    as numba's ``Dispatcher.compile`` does with what it loads from the cache: loaded once, not
    loaded again by a ``compile`` call (reading a kernel from the cache costs milliseconds)."""
    with _compiler_lock:
        if types_ in kernel.overloads:
            return
        kernel._cache_hits[types_] += 1
        if not cres.objectmode:
            kernel.targetctx.insert_user_function(cres.entry_point, cres.fndesc, [cres.library])
        kernel.add_overload(cres)


def jit(
    fn: Callable[..., Any] | None = None,
    *,
    parallel: bool = False,
    size_arg: int = 0,
    scale: int = 1,
    inline: str = "never",
    simplify: bool = False,
) -> Any:
    """``numba.njit`` with shoal's settings (see the module docstring).

    With ``parallel=True`` the result is called from Python only (not from other kernels),
    ``args[size_arg]`` sizes the problem and the parallel variant runs from ``scale *``
    :data:`PARALLEL_MIN` rows (:func:`parallel_for`).

    ``simplify=True`` (a serial kernel, without ``prange``): compiled through numba's
    parallel pipeline with every conversion to parallel code off (:func:`_simplify_only`:
    nothing becomes a parallel region), for the pipeline's simplification of the typed code
    (copy propagation, dead-code removal) before it is lowered. Each array argument of a helper
    that numba inlines (``inline="always"``) is a copy of the caller's variable, and each
    copy adds an increment and a decrement of the array's reference count (two atomic
    operations) at every call of the helper, which LLVM's reference-count pruning leaves
    where the helper branches; the simplification removes the copies. For a kernel whose
    loop calls such helpers with many arrays (the protocol's agents,
    :mod:`shoal.onboard.batch.protocol`) those operations were most of its time. The
    arithmetic is the same, bit for bit; numba's warning that such a kernel has nothing to
    run in parallel is turned off while it compiles (:class:`_QuietSimplified`)."""

    def deco(f: Callable[..., Any]) -> Any:
        if parallel:
            return _Dual(f, size_arg, scale)
        if not simplify:
            return _njit(f, parallel=False, inline=inline)
        _SIMPLIFIED.add(f)
        return _njit(f, parallel=_simplify_only(), inline=inline)

    return deco if fn is None else deco(fn)


def _simplify_only() -> dict[str, bool]:
    """numba's ``parallel`` options with every conversion to parallel code off (no loop,
    array expression, reduction or assignment becomes a parallel region): the pipeline's
    simplification of the typed code only. A new dict each time (numba empties it)."""
    keys = ("comprehension", "reduction", "inplace_binop", "setitem", "numpy", "stencil",
            "fusion", "prange")  # fmt: skip
    return dict.fromkeys(keys, False)


#: The ``simplify`` kernels' Python functions (:func:`jit`).
_SIMPLIFIED: set[Callable[..., Any]] = set()


class _QuietSimplified(_event.Listener):
    """Turns numba's performance warnings off while a ``simplify`` kernel compiles (and back
    after): numba's parallel pipeline warns that it found nothing to run in parallel, which
    such a kernel has by design. numba compiles one kernel at a time (its compiler lock), a
    kernel called by another inside the caller's compilation, hence the stack."""

    def __init__(self) -> None:
        self._saved: list[int] = []

    def _ours(self, event: Any) -> bool:
        dispatcher = (event.data or {}).get("dispatcher")
        return getattr(dispatcher, "py_func", None) in _SIMPLIFIED

    def on_start(self, event: Any) -> None:
        if self._ours(event):
            self._saved.append(numba.config.DISABLE_PERFORMANCE_WARNINGS)
            numba.config.DISABLE_PERFORMANCE_WARNINGS = 1

    def on_end(self, event: Any) -> None:
        if self._ours(event) and self._saved:
            numba.config.DISABLE_PERFORMANCE_WARNINGS = self._saved.pop()


_event.register("numba:compile", _QuietSimplified())
