"""Where a run's memory goes: the simulation's arrays by owner, and the peak resident memory.

Builds one scenario (``open-flock`` as shipped by default, ``--set`` overrides as in
``shoal run``) with the benchmark's lean recording (states every ``--record-every`` control
steps, no event log), runs ``--steps`` control steps and prints every numpy array reachable
from the :class:`~shoal.sim.simulate.Simulation` object, grouped by the attribute path that
owns it (largest first), with the total, the resident memory before the run, its peak, and
:meth:`Scenario.memory_estimate <shoal.sim.scenario.Scenario.memory_estimate>` with its
parts (:meth:`~shoal.sim.scenario.Scenario.memory_parts`). Arrays a step
allocates and drops again (neighbour pairs, observations, messages) are not among the held
arrays; they show as the difference between the peak and the held total plus the runtime.

Usage::

    python benchmarks/memory.py --n 100000 --steps 20
    python benchmarks/memory.py --n 1000000 --steps 5 --top 30
    python benchmarks/memory.py --n 1000000 --steps 5 --phases   # the peak of each phase

``--phases`` (Linux) resets the process's peak resident memory before each phase of a step
(``Simulation.timed``: sense, communicate, decide, record, act; ``/proc/self/clear_refs``) and
reads it after (``VmHWM``), and prints the highest per phase (the resets lower ``ru_maxrss``
too: the peak printed is then the highest phase's, the building of the simulation not
included).
"""

from __future__ import annotations

import argparse
import resource
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

import numpy as np


def _rss_mb() -> float:
    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[1]) * resource.getpagesize() / 2**20


def _hwm_mb() -> float:
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024
    raise RuntimeError("no VmHWM in /proc/self/status")


def watch_phases(simulation_class: type) -> dict[str, float]:
    """Per phase, the highest resident memory (MB) of any call of ``Simulation.timed`` from
    now on: the peak counter reset before each call, read after it."""
    peaks: dict[str, float] = defaultdict(float)
    timed = simulation_class.timed

    def watched(self, phase, fn, *args):  # type: ignore[no-untyped-def]
        with open("/proc/self/clear_refs", "w") as fh:
            fh.write("5")  # resets VmHWM to the current resident size
        try:
            return timed(self, phase, fn, *args)
        finally:
            peaks[phase] = max(peaks[phase], _hwm_mb())

    simulation_class.timed = watched  # type: ignore[method-assign]
    return peaks


def held_arrays(root: object, name: str = "sim", depth: int = 8) -> dict[str, int]:
    """Bytes of the numpy arrays reachable from ``root`` through attributes, named tuples,
    lists, tuples and dicts, by the path of their first owner (each array counted once; views
    count their base's bytes once, under the first path that reaches the base; an array whose
    memory lies within a larger one's, as a view a compiled kernel returned without its base,
    is not counted again)."""
    found: list[tuple[str, int, int]] = []  # path, address, bytes
    seen: set[int] = set()

    def walk(obj: object, path: str, d: int) -> None:
        if id(obj) in seen or d < 0:
            return
        seen.add(id(obj))
        if isinstance(obj, np.ndarray):
            base = obj
            while isinstance(base.base, np.ndarray):
                base = base.base
            if base is not obj:
                if id(base) in seen:
                    return
                seen.add(id(base))
            found.append((path, base.__array_interface__["data"][0], base.nbytes))
            return
        if isinstance(obj, (str, bytes, int, float, bool, type(None), type)) or callable(obj):
            return
        if isinstance(obj, dict):
            items = [(f"{path}[{k!r}]", v) for k, v in list(obj.items())[:10_000]]
        elif isinstance(obj, (list, tuple)):
            fields = getattr(obj, "_fields", None)
            if fields:
                items = [(f"{path}.{f}", v) for f, v in zip(fields, obj, strict=False)]
            else:
                items = [(f"{path}[{i}]", v) for i, v in enumerate(obj[:10_000])]
        else:
            attrs = getattr(obj, "__dict__", None)
            slots = getattr(type(obj), "__slots__", ())
            items = [(f"{path}.{k}", v) for k, v in (attrs or {}).items()]
            items += [(f"{path}.{s}", getattr(obj, s)) for s in slots if hasattr(obj, s)]
        for p, v in items:
            walk(v, p, d - 1)

    walk(root, name, depth)
    out: dict[str, int] = defaultdict(int)
    counted: list[tuple[int, int]] = []  # the larger arrays first: the views within them after
    for path, at, nbytes in sorted(found, key=lambda f: -f[2]):
        if nbytes and any(lo <= at and at + nbytes <= hi for lo, hi in counted):
            continue
        counted.append((at, at + nbytes))
        out[path] += nbytes
    return dict(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("scenario", nargs="?", default="open-flock")
    ap.add_argument("--n", type=int, default=100_000)
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--record-every", type=int, default=10)
    ap.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE")
    ap.add_argument("--top", type=int, default=25, help="owners listed")
    ap.add_argument("--group", type=int, default=3, help="path components an owner keeps")
    ap.add_argument("--phases", action="store_true", help="the peak of each phase (Linux)")
    args = ap.parse_args()
    if args.phases and not Path("/proc/self/clear_refs").exists():
        ap.error("--phases needs Linux's /proc/self/clear_refs")

    from shoal.sim.scenario import load_scenario
    from shoal.sim.simulate import Simulation

    probe = load_scenario(args.scenario, args.set)
    sc = load_scenario(args.scenario, [
        f"swarm.n={args.n}", f"duration={args.steps * probe.timing.control_dt}",
        f"record.every={args.record_every}", "record.events=false", *args.set,
    ])  # fmt: skip
    rss0 = _rss_mb()
    phase_peaks = watch_phases(Simulation) if args.phases else None
    with tempfile.TemporaryDirectory() as out:
        sim = Simulation(sc, events=False, out_dir=Path(out))
        built = _rss_mb()
        t0 = time.perf_counter()
        for _ in range(args.steps):
            sim.step()
        wall = time.perf_counter() - t0
        held = held_arrays(sim)
        sim.recorder.close()
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    if phase_peaks:  # each reset also lowered ru_maxrss: the peak is the highest phase's
        peak = max(peak, *phase_peaks.values())
    grouped: dict[str, int] = defaultdict(int)
    for path, nbytes in held.items():
        parts = path.replace("[", ".[").split(".")
        grouped[".".join(parts[: args.group + 1]).replace(".[", "[")] += nbytes
    total = sum(held.values())
    print(f"{args.scenario} N = {args.n}, {args.steps} steps in {wall:.1f} s "
          f"({args.steps * sc.timing.control_dt / wall:.2f}x real time)")  # fmt: skip
    print(f"{'owner':60} {'MB':>9}")
    for path, nbytes in sorted(grouped.items(), key=lambda kv: -kv[1])[: args.top]:
        print(f"{path[:60]:60} {nbytes / 2**20:>9.1f}")
    print(f"{'held arrays, total':60} {total / 2**20:>9.1f}")
    print(f"resident: at start {rss0:.0f} MB, built {built:.0f} MB, now {_rss_mb():.0f} MB, "
          f"peak {peak:.0f} MB; estimate {sc.memory_estimate() / 2**20:.0f} MB")  # fmt: skip
    parts = ", ".join(f"{k} {v / 2**20:.0f}" for k, v in sc.memory_parts().items())
    print(f"estimate by part, MB: {parts}")
    if phase_peaks is not None:
        print("peak by phase, MB: " + ", ".join(f"{k} {v:.0f}" for k, v in phase_peaks.items()))
    sys.stdout.flush()


if __name__ == "__main__":
    main()
