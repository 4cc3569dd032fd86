"""Ctrl-C and SIGTERM from the first instruction of the ``shoal`` command to its last.

The command line takes its signal handlers before it imports anything heavy (typer,
pydantic, numpy, numba: a second or two), in three phases:

* **starting** (imports, before a command runs) and **ending** (after it returned): nothing
  has been written or everything has; a signal prints ``interrupted`` and exits 130 at once
  (:func:`quit_now`);
* **running** (a command): SIGINT and SIGTERM raise ``KeyboardInterrupt`` where the program
  is, once (:func:`interrupt_once`; a second signal exits at once). The command's one
  handler turns it into ``interrupted`` and exit 130; a run turns it into its
  ``interrupted`` folder (:func:`shoal.sim.simulate.run` defers the signal to the end of the
  step under way and writes a checkpoint).

Only the process that runs the ``shoal`` command installs them (not a library user's
program). This module imports nothing but the standard library's ``os``, ``signal``,
``sys`` and ``threading``.
"""

from __future__ import annotations

import os
import signal
import sys
import threading
from typing import Any

__all__ = [
    "EXIT_INTERRUPTED",
    "DeferSignals",
    "alive",
    "catches",
    "descendants",
    "die_with_parent",
    "forget_handled_interrupt",
    "guard_worker",
    "hold_at_exit",
    "install",
    "interrupt_again",
    "interrupt_once",
    "is_command",
    "keep_late_stop",
    "leave_quietly",
    "quiet_after_interrupt",
    "quit_now",
    "take_late_stop",
    "take_signals",
]

EXIT_INTERRUPTED = 130
_SIGNALS = (signal.SIGINT, signal.SIGTERM)
#: signals this process was started ignoring (``nohup``, a background job): they stay ignored
_IGNORED = {s for s in _SIGNALS if signal.getsignal(s) is signal.SIG_IGN}


def quit_now(signum: int, frame: Any) -> None:
    """Say ``interrupted`` and exit 130 at once (nothing to save in this phase)."""
    try:
        os.write(2, b"interrupted\n")
    except OSError:
        pass
    os._exit(EXIT_INTERRUPTED)


#: The first signal a running command got (``SIGINT``, ``SIGTERM``), or None: a run checks
#: it between its steps too, so that a ``KeyboardInterrupt`` that some library swallowed
#: (a C extension clearing the error it got from a signal check) still stops the run.
requested: str | None = None


#: A signal that came while a run wrote its end (the run complete and kept whole, the signal
#: deferred there): a caller that would run more (a sweep's chunk) stops once it has stored
#: that run (:func:`take_late_stop`).
_late: str | None = None


def keep_late_stop(name: str | None) -> None:
    """Remember ``name`` (a signal's) as the late stop (None: forget any)."""
    global _late
    _late = name


def take_late_stop() -> str | None:
    """The late stop, once (then forgotten), or None."""
    global _late
    name, _late = _late, None
    return name


def interrupt_once(signum: int, frame: Any) -> None:
    """Raise ``KeyboardInterrupt`` (naming the signal) and remember it in :data:`requested`;
    later signals exit at once."""
    global requested
    requested = signal.Signals(signum).name
    install(quit_now)
    sys.unraisablehook = quiet_after_interrupt
    raise KeyboardInterrupt(requested)


def interrupt_again(signum: int, frame: Any) -> None:
    """A second signal while a command winds down work it asked to stop (a sweep waiting for
    its workers' last rows): raise ``KeyboardInterrupt`` again, so the command still ends as it
    says (its workers killed, its status written); a third exits at once."""
    install(quit_now)
    raise KeyboardInterrupt(signal.Signals(signum).name)


def quiet_after_interrupt(unraisable: Any) -> None:
    """``sys.unraisablehook`` once a signal handler raised ``KeyboardInterrupt``: an interrupt
    raised while a destructor ran (llvmlite's compiler output freed when the signal lands) is
    swallowed by Python, which would print it with its traceback, though the stop goes on from
    the kept signal (a run's SIGTERM, a pool worker's, the command's); and once the command
    was interrupted, any error a destructor raises belongs to an object the interrupt left
    half-built. Neither is printed, so the command ends in its one ``interrupted`` line;
    anything else goes to Python's own hook."""
    if requested is None and not isinstance(unraisable.exc_value, KeyboardInterrupt):
        sys.__unraisablehook__(unraisable)


def quiet_destructors() -> None:
    """Make :func:`quiet_after_interrupt` the process's ``sys.unraisablehook``, where it is
    Python's own (a hook the user or a test set is left as it is)."""
    if sys.unraisablehook is sys.__unraisablehook__:
        sys.unraisablehook = quiet_after_interrupt


def forget_handled_interrupt() -> None:
    """Keep the exit code the command chose (130 after ``interrupted``) once it handled a
    ``KeyboardInterrupt``: CPython marks its "unhandled KeyboardInterrupt" whenever one leaves
    an ``exec``/``eval`` of a string (a library building code while it is imported:
    dataclasses, pydantic), even one caught further up, and then ends the process by killing
    it with SIGINT instead of exiting with the code asked for. Running a string clears the
    mark (an interrupt that really leaves the command sets it again after this)."""
    exec("None")  # a constant string: the interpreter clears the mark first


def hold_at_exit() -> None:
    """From the interpreter's last ``atexit`` callback on, ignore SIGINT and SIGTERM, so
    that the command's exit code stands: the interpreter puts back the default action of a
    signal that has a Python handler while it tears its modules down (a second or more with
    numba and pyarrow loaded), and a signal then would kill the finished command (exit -2
    or -15, not a word said); an ignored one it leaves ignored. Call it first: ``atexit``
    runs its callbacks last-registered first."""
    import atexit

    atexit.register(install, signal.SIG_IGN)


def install(handler: Any) -> None:
    """``handler`` for SIGINT and SIGTERM (in the main thread; elsewhere nothing)."""
    try:
        for sig in _SIGNALS:
            if sig not in _IGNORED:
                signal.signal(sig, handler)
    except ValueError:  # not the main thread
        pass


def guard_worker() -> None:
    """In a process that multiprocessing spawned from the ``shoal`` command (it imports the
    command's module as its ``__mp_main__`` first thing): :func:`die_with_parent`, before
    the heavy imports, so that a worker killed with its parent during its start does not
    finish starting as an orphan."""
    if "__mp_main__" not in sys.modules:
        return
    parent = os.getppid()  # spawned: the parent forked and exec'd this process itself
    if parent == 1:  # already an orphan
        os._exit(1)
    die_with_parent(parent)


def die_with_parent(parent: int) -> None:
    """Let this process (a sweep's worker) be killed when its parent ``parent`` dies, however
    it dies (``kill -9`` included): Linux's ``PR_SET_PDEATHSIG`` with SIGKILL; exits at once
    when the parent is already gone. Elsewhere a no-op."""
    if sys.platform.startswith("linux"):
        try:
            import ctypes

            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(1, int(signal.SIGKILL), 0, 0, 0)  # PR_SET_PDEATHSIG = 1
        except (OSError, AttributeError):
            return
    if os.getppid() != parent:  # the parent died before the request took effect
        os._exit(1)


def is_command() -> bool:
    """Whether this process runs the ``shoal`` command (the console script, ``python -m
    shoal`` or ``python -m shoal.cli``), or is a worker multiprocessing spawned from it (it
    imports the command's module as its ``__mp_main__``)."""
    main = sys.modules.get("__main__")
    spec = getattr(main, "__spec__", None)
    return (
        os.path.basename(sys.argv[0] if sys.argv else "") == "shoal"
        or (spec is not None and spec.name in ("shoal.cli", "shoal.__main__"))
        or "__mp_main__" in sys.modules
    )


def take_signals() -> None:
    """The starting phase of the ``shoal`` command (:func:`quit_now`); in a worker it
    spawned, :func:`leave_quietly` and :func:`guard_worker` (the command says what happened,
    once)."""
    install(leave_quietly if "__mp_main__" in sys.modules else quit_now)
    guard_worker()


def leave_quietly(signum: int, frame: Any) -> None:
    """Exit 130 at once without a word: a sweep's worker stopped while it starts (its
    command prints the one ``interrupted`` line)."""
    os._exit(EXIT_INTERRUPTED)


class DeferSignals:
    """SIGINT and SIGTERM, inside the block, ask it to stop at its next :meth:`check` (they set
    :attr:`requested`): while a run steps, the loop raises ``KeyboardInterrupt`` between steps,
    so a step, a chunk of the tables or the final write is never cut in half, and a second
    signal during the final write waits for it; a sweep's part of rows is written whole. A
    flag, not a blocked signal: a signal may land on any thread of the process (numba's and
    pyarrow's workers), the handler always runs in the main thread. Outside the main thread
    (a thread of a pool) nothing is installed."""

    def __init__(self) -> None:
        self.requested: str | None = None
        #: a signal that a handler outside the block turned into a ``KeyboardInterrupt`` at
        #: once (:func:`shoal.sim.simulate.run` while it builds the simulation), or None
        self.raised: str | None = None
        self._old: dict[int, Any] = {}

    def _handler(self, signum: int, frame: Any) -> None:
        if self.requested is None:
            self.requested = signal.Signals(signum).name

    def __enter__(self) -> DeferSignals:
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                if signal.getsignal(sig) is not signal.SIG_IGN:  # ignored (nohup) stays so
                    self._old[sig] = signal.signal(sig, self._handler)
        return self

    def __exit__(self, *exc: object) -> None:
        for sig, old in self._old.items():
            signal.signal(sig, old)
        self._old.clear()

    def interrupted(self) -> str | None:
        """The signal whose ``KeyboardInterrupt`` was raised at once, outside the block: by a
        handler that marked :attr:`raised`, or by the command's own handler
        (:data:`requested`); None if none was. An error raised after it is the interrupt's,
        made into its own error by a library (pydantic-core building a schema catches the
        ``KeyboardInterrupt`` and raises a ``SchemaError``), not a failure of the work."""
        return self.raised if self.raised is not None else requested

    def check(self) -> None:
        """Raise ``KeyboardInterrupt`` if a stop was asked for (also one the command's own
        handler got earlier, whose exception a library may have swallowed:
        :data:`requested`)."""
        if self.requested is None:
            self.requested = requested
        if self.requested is not None:
            raise KeyboardInterrupt(self.requested)


# -- what the campaigns and tests look at (Linux /proc) ----------------------------------------


def catches(pid: int, sig: int = signal.SIGTERM) -> bool:
    """Whether process ``pid`` has a handler for ``sig`` (``SigCgt`` of ``/proc/<pid>/status``):
    for SIGTERM, whether ``shoal``'s first lines ran (the interpreter alone has none)."""
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("SigCgt:"):
                    return bool(int(line.split()[1], 16) >> (int(sig) - 1) & 1)
    except OSError:
        pass
    return False


def descendants(pid: int) -> set[int]:
    """Every process whose parent chain leads to ``pid`` (``/proc``)."""
    parents = {}
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                with open(f"/proc/{d}/stat") as f:
                    parents[int(d)] = int(f.read().rsplit(")", 1)[1].split()[1])
            except OSError:
                continue
    out, todo = set(), [pid]
    while todo:
        p = todo.pop()
        for child, parent in parents.items():
            if parent == p and child not in out:
                out.add(child)
                todo.append(child)
    return out


def alive(pid: int) -> bool:
    """Whether process ``pid`` exists and is no zombie."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False
