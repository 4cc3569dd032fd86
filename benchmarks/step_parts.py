"""Where a control step's CPU time goes: by part of the loop, and inside the compiled kernels.

Builds one scenario (``open-flock`` as shipped by default, lean recording: states every 10th
step, no event log; the event log and the batch engine's protocol events with
``--set record.events=true``), steps it
``--warm`` control steps untimed, then ``--steps`` steps twice: once with a CPU clock
(``time.process_time_ns``) around the Python entry of each part of the loop (the phases, the
sensors, the batch engine's stages, the recorder), once with the same clock around every
call of a compiled kernel from Python (kernels called by other kernels count in their
caller). Prints microseconds of CPU per step, the share of the step, and calls per step.
The clocks cost 1 to 2 us a reading (``process_time_ns`` is a system call on a virtual
machine: 1.6 us on the 2-core machine of docs/performance.md), so the shares are what to
read. ``--calls`` adds a third pass under ``cProfile`` that counts, per step and phase, the
Python calls of shoal's functions, numpy's, the compiled kernels called from Python, the
arrays those kernels return (numba boxes each one: ``numba_unpickle``) and the rest (the
standard library, pyarrow), and names the most frequent shoal calls.

Usage::

    python benchmarks/step_parts.py --n 100 --warm 350 --steps 250   # during the alarm
    python benchmarks/step_parts.py --n 1000 --warm 5 --steps 200
    python benchmarks/step_parts.py --n 100 --set controller.preset=paper
    python benchmarks/step_parts.py --n 100 --steps 300 --calls        # and the calls per step
    python benchmarks/step_parts.py --n 100 --set record.every=1 --set record.events=true
                                                        # what a default `shoal run` records

Numbers depend on the machine and on what else runs on it: see docs/performance.md.
"""

from __future__ import annotations

import argparse
import collections
import functools
import importlib
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

#: (module, class or None, attribute, label) of each part timed in the first pass.
PARTS = [
    ("shoal.sim.simulate", "Simulation", "step", "step"),
    ("shoal.sim.simulate", "Simulation", "sense", "sense phase"),
    ("shoal.world.sensors.localization", "Sensing", "observe", "  sensing: observe"),
    ("shoal.world.neighbors", "CellListSearch", "pairs_relative", "    neighbour pairs"),
    ("shoal.world.sensors.uvdar", "UvdarSensor", "sense", "    UVDAR sense (both sensors)"),
    ("shoal.world.sensors.uvdar", "UvdarSensor", "publish", "    UVDAR publish"),
    ("shoal.sim.simulate", "SignalRecognition", "attach", "  signals recognised"),
    ("shoal.sim.simulate", "Simulation", "_reacting", "  reacting"),
    ("shoal.sim.simulate", "Simulation", "communicate", "communicate: deliver"),
    ("shoal.sim.simulate", "Simulation", "transmit", "communicate: send"),
    ("shoal.sim.simulate", "Simulation", "decide", "decide phase"),
    ("shoal.onboard.batch.engine", None, "observations_valid", "  input contract"),
    ("shoal.onboard.batch.estimation", "FilterBank", "update", "  filter bank"),
    ("shoal.onboard.batch.protocol", "BatchProtocol", "step", "  protocol"),
    ("shoal.onboard.batch.engine", None, "mode_forces", "  forces"),
    ("shoal.sim.simulate", "Simulation", "_record", "record phase"),
    ("shoal.sim.recording", "Recorder", "add", "  recorder"),
    ("shoal.sim.simulate", "Simulation", "act", "act phase"),
]


def _clocked(fn: Any, label: str, spent: dict, calls: collections.Counter) -> Any:
    @functools.wraps(fn)
    def timed(*args: Any, **kwargs: Any) -> Any:
        start = time.process_time_ns()
        try:
            return fn(*args, **kwargs)
        finally:
            spent[label] += time.process_time_ns() - start
            calls[label] += 1

    return timed


def _print(title: str, spent: dict, calls: collections.Counter, steps: int, total: float) -> None:
    """One line per entry of ``spent``, in its order."""
    print(title)
    for label, ns in spent.items() if total else []:
        print(
            f"  {label:34s} {ns / steps / 1e3:9.1f} us/step {ns / total:7.1%}"
            f"  calls/step {calls[label] / steps:5.1f}"
        )


#: The phases of a step as :meth:`Simulation.finish_step` and ``begin_step`` call them.
PHASE_METHODS = ("sense", "communicate", "decide", "transmit", "_record", "act")


def _kind(code: tuple[str, int, str], kernel_names: set[str]) -> str:
    """Which kind of call a ``cProfile`` entry is: kernel, boxed array, shoal, numpy, other."""
    file, _, name = code
    if name in kernel_names and "/shoal/" in file:
        return "kernel"
    if name == "_numba_unpickle":
        return "boxed"
    if "/shoal/" in file:
        return "shoal"
    if "numpy" in file or "numpy" in name:
        return "numpy"
    return "other"


def _count_calls(sim: Any, steps: int, kernel_names: set[str], first: int) -> None:
    """``steps`` more steps with a ``cProfile`` profiler on during each phase method: print
    the calls per step of each kind (:func:`_kind`) by phase, and the most frequent."""
    import cProfile
    import pstats

    from shoal.sim.simulate import Simulation

    profiles = {name: cProfile.Profile() for name in PHASE_METHODS}
    originals = {name: getattr(Simulation, name) for name in PHASE_METHODS}

    def profiled(name: str) -> Any:
        fn, prof = originals[name], profiles[name]

        @functools.wraps(fn)
        def run(*args: Any, **kwargs: Any) -> Any:
            prof.enable()
            try:
                return fn(*args, **kwargs)
            finally:
                prof.disable()

        return run

    for name in PHASE_METHODS:
        setattr(Simulation, name, profiled(name))
    try:
        for _ in range(steps):
            sim.step()
    finally:
        for name, fn in originals.items():
            setattr(Simulation, name, fn)
    kinds = ("shoal", "numpy", "kernel", "boxed", "other")
    print()
    print(f"steps {first} to {first + steps}: calls per step by phase (cProfile)")
    print(f"  {'phase':12s}" + "".join(f"{k:>9s}" for k in kinds))
    counts: collections.Counter = collections.Counter()
    for name, prof in profiles.items():
        row: collections.Counter = collections.Counter()
        for code, (_, calls, *_rest) in pstats.Stats(prof).stats.items():  # type: ignore[attr-defined]
            kind = _kind(code, kernel_names)
            row[kind] += calls
            if kind == "shoal":
                counts[f"{Path(code[0]).name}:{code[2]}"] += calls
        print(f"  {name.strip('_'):12s}" + "".join(f"{row[k] / steps:9.1f}" for k in kinds))
    print("  most frequent shoal calls per step: " + ", ".join(
        f"{label} {c / steps:.1f}" for label, c in counts.most_common(12)
    ))  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("scenario", nargs="?", default="open-flock")
    ap.add_argument("--n", type=int, default=100)
    ap.add_argument("--warm", type=int, default=5, help="untimed control steps first")
    ap.add_argument("--steps", type=int, default=250, help="timed control steps per pass")
    ap.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE")
    ap.add_argument("--calls", action="store_true", help="a third pass: the calls per step")
    args = ap.parse_args()

    from numba.core.registry import CPUDispatcher

    import shoal.jit
    from shoal.sim.scenario import load_scenario
    from shoal.sim.simulate import Simulation

    total_steps = args.warm + (3 if args.calls else 2) * args.steps + 1
    sc = load_scenario(args.scenario, [
        f"swarm.n={args.n}", f"duration={total_steps * 0.1}", "record.every=10",
        "record.events=false", *args.set,
    ])  # fmt: skip
    out = tempfile.TemporaryDirectory()
    sim = Simulation(sc, events=bool(sc.record.events), out_dir=Path(out.name))
    for _ in range(args.warm):
        sim.step()

    spent: dict[str, float] = collections.defaultdict(float)
    calls: collections.Counter = collections.Counter()
    originals = []
    for module, cls, attr, label in PARTS:
        owner = importlib.import_module(module)
        owner = getattr(owner, cls) if cls else owner
        originals.append((owner, attr, getattr(owner, attr)))
        setattr(owner, attr, _clocked(getattr(owner, attr), label, spent, calls))
    for _ in range(args.steps):
        sim.step()
    for owner, attr, fn in originals:
        setattr(owner, attr, fn)
    by_part = {label: spent[label] for *_, label in PARTS if calls[label]}
    _print(f"{args.scenario}, N = {args.n}, steps {args.warm} to {args.warm + args.steps}: "
           "CPU time by part", by_part, calls, args.steps, spent["step"])  # fmt: skip

    # every kernel a shoal module calls from Python, clocked (after the warm-up: compiled)
    kspent: dict[str, float] = collections.defaultdict(float)
    kcalls: collections.Counter = collections.Counter()
    clocks: dict[int, Any] = {}
    kernels = {
        (module, attr): value
        for name, module in list(sys.modules.items()) if name.startswith("shoal")
        for attr, value in list(vars(module).items())
        if isinstance(value, CPUDispatcher | shoal.jit._Dual)
    }  # fmt: skip
    # A kernel that another kernel calls stays unwrapped (it counts in its caller): one
    # compiled later would resolve it as the Python wrapper and fail to type.
    called = {name for value in kernels.values() for name in value.py_func.__code__.co_names}
    for (module, attr), value in kernels.items():
        if attr in called:
            continue
        if id(value) not in clocks:
            label = getattr(value, "__name__", attr)
            clocks[id(value)] = _clocked(value, label, kspent, kcalls)
        setattr(module, attr, clocks[id(value)])
    step = 0
    for _ in range(args.steps):
        start = time.process_time_ns()
        sim.step()
        step += time.process_time_ns() - start
    inside = sum(kspent.values())
    print()
    first, last = args.warm + args.steps, args.warm + 2 * args.steps
    print(
        f"steps {first} to {last}: {step / args.steps / 1e3:.1f} us of CPU per step, "
        f"{inside / step:.0%} inside compiled kernels "
        f"({sum(kcalls.values()) / args.steps:.1f} calls per step), the rest Python"
    )
    _print("kernels", dict(sorted(kspent.items(), key=lambda kv: -kv[1])[:20]), kcalls,
           args.steps, step)  # fmt: skip
    for (module, attr), value in kernels.items():
        setattr(module, attr, value)
    if args.calls:
        kernel_names = {value.py_func.__code__.co_name for value in kernels.values()}
        _count_calls(sim, args.steps, kernel_names, last)
    sim.recorder.close()
    out.cleanup()


if __name__ == "__main__":
    main()
