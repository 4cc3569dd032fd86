"""UVDAR's share of a control step: the sensor timed inside the simulation's step.

Builds one scenario (``open-flock`` as shipped by default: UVDAR on both sensors; ``--set``
overrides as in ``shoal run``) at ``--n`` agents with the benchmark's lean recording (states
every 10 control steps, no event log), runs ``--warm`` control steps untimed, then
``--steps`` steps with every :meth:`UvdarSensor.sense <shoal.world.sensors.uvdar.UvdarSensor.sense>`
and :meth:`~shoal.world.sensors.uvdar.UvdarSensor.publish` call timed (both sensors,
neighbours and interferer: the sensor's random draws happen inside ``sense``), and prints
per step the whole step, the sensor, its share, and the pairs it saw. Wall and CPU time
(``time.process_time``: on a shared machine the steadier measure). ``--threads`` as in
``shoal run`` (default 1: one core's work).

With ``--kernels`` it times the kernels alone instead: it records the arguments of every call
of :func:`~shoal.world.sensors.uvdar_kernels.sense_plain` (the usual one call of a sensor's
step), :func:`~shoal.world.sensors.uvdar_kernels.geometry`,
:func:`~shoal.world.sensors.uvdar_kernels.report` and
:func:`~shoal.world.sensors.uvdar_kernels.report_plain` made from Python in the step after the
``--warm`` ones (both sensors; a sensor without a pair in range calls none), calls each
recorded kernel ``--repeat`` times on copies of its arguments (``sense_plain`` and ``report``
step the generator state they are handed: each call gets the recorded one) and prints, per
call, the pairs, the CPU time (the minimum and the lower quartile) and whether every repeat
gave the simulation's own bits.

Usage::

    python benchmarks/uvdar.py                      # open-flock as shipped, N = 10,000
    python benchmarks/uvdar.py --n 1000 --steps 50
    python benchmarks/uvdar.py --kernels --warm 20  # the kernels alone, at step 20
"""

from __future__ import annotations

import argparse
import copy
import tempfile
import time
from pathlib import Path

import numpy as np


def _same(a: object, b: object) -> bool:
    """Whether two kernel results are the same bits (arrays, tuples of them, numbers)."""
    if isinstance(a, tuple):
        return isinstance(b, tuple) and len(a) == len(b) and all(map(_same, a, b))
    if isinstance(a, np.ndarray):
        return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()
    return bool(a == b)


def _kernels_alone(sc, args) -> None:  # type: ignore[no-untyped-def]
    """``--kernels``: the kernels timed alone on the arguments of one step (docstring)."""
    from shoal.sim.simulate import Simulation
    from shoal.world.sensors import uvdar_kernels as kernels

    recorded: list[tuple[str, tuple, object]] = []
    recording = [False]
    names = ("sense_plain", "geometry", "report", "report_plain")
    originals = {name: getattr(kernels, name) for name in names}

    def recorder(name: str):  # type: ignore[no-untyped-def]
        fn = originals[name]

        def call(*a):  # type: ignore[no-untyped-def]
            if not recording[0]:
                return fn(*a)
            before = copy.deepcopy(a)  # report steps the generator state in its arguments
            out = fn(*a)
            recorded.append((name, before, (copy.deepcopy(out), copy.deepcopy(a))))
            return out

        return call

    for name in originals:
        setattr(kernels, name, recorder(name))
    with tempfile.TemporaryDirectory() as out:
        sim = Simulation(sc, events=False, out_dir=Path(out))
        for _ in range(args.warm):
            sim.step()
        recording[0] = True
        sim.step()
        sim.recorder.close()
    for name, fn in originals.items():
        setattr(kernels, name, fn)
    print(f"{args.scenario} N = {args.n}, step {args.warm}, {args.repeat} calls each, CPU time:")
    for name, before, (want, after) in recorded:
        fn = originals[name]
        spent, same = [], True
        for _ in range(args.repeat):
            a = copy.deepcopy(before)
            t = time.process_time()
            got = fn(*a)
            spent.append(time.process_time() - t)
            same &= _same(got, want) and _same(tuple(a), after)
        ms = np.array(spent) * 1e3
        pairs = len(before[0])
        print(
            f"  {name:12s} {pairs:>9,} pairs: min {ms.min():.3f} ms, lower quartile "
            f"{np.percentile(ms, 25):.3f} ms ({np.percentile(ms, 25) / max(pairs, 1) * 1e6:.1f} "
            f"ns a pair); the simulation's bits: {'yes' if same else 'NO'}"
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("scenario", nargs="?", default="open-flock")
    ap.add_argument("--n", type=int, default=10_000)
    ap.add_argument("--steps", type=int, default=10, help="timed control steps")
    ap.add_argument("--warm", type=int, default=3, help="untimed control steps first")
    ap.add_argument("--threads", default="1", help="auto or a number (default 1)")
    ap.add_argument(
        "--set", action="append", metavar="FIELD=VALUE", help="a scenario override (repeatable)"
    )
    ap.add_argument("--kernels", action="store_true", help="time the kernels alone")
    ap.add_argument("--repeat", type=int, default=30, help="timed calls a kernel (--kernels)")
    args = ap.parse_args()

    from shoal.jit import set_threads
    from shoal.sim.scenario import load_scenario
    from shoal.sim.simulate import Simulation
    from shoal.world.sensors.uvdar import UvdarSensor

    set_threads("auto" if args.threads == "auto" else int(args.threads))
    sc = load_scenario(
        args.scenario,
        [f"swarm.n={args.n}", "record.every=10", "record.events=false", *(args.set or [])],
    )
    if args.kernels:
        _kernels_alone(sc, args)
        return
    spent = {"wall": 0.0, "cpu": 0.0, "pairs": 0}
    timing = [False]

    def timed(fn):  # type: ignore[no-untyped-def]
        def wrapper(self, *a, **k):  # type: ignore[no-untyped-def]
            if not timing[0]:
                return fn(self, *a, **k)
            w, c = time.perf_counter(), time.process_time()
            out = fn(self, *a, **k)
            spent["wall"] += time.perf_counter() - w
            spent["cpu"] += time.process_time() - c
            if fn.__name__ == "sense":
                spent["pairs"] += len(a[0])
            return out

        return wrapper

    UvdarSensor.sense = timed(UvdarSensor.sense)  # type: ignore[method-assign]
    UvdarSensor.publish = timed(UvdarSensor.publish)  # type: ignore[method-assign]
    with tempfile.TemporaryDirectory() as out:
        sim = Simulation(sc, events=False, out_dir=Path(out))
        for _ in range(args.warm):
            sim.step()
        timing[0] = True
        w, c = time.perf_counter(), time.process_time()
        for _ in range(args.steps):
            sim.step()
        wall, cpu = time.perf_counter() - w, time.process_time() - c
        sim.recorder.close()
    k = args.steps
    print(
        f"{args.scenario} N = {args.n}, {k} steps after {args.warm}, threads {args.threads}: "
        f"step {wall / k * 1e3:.2f} ms wall, {cpu / k * 1e3:.2f} ms CPU; "
        f"UVDAR {spent['wall'] / k * 1e3:.2f} ms wall, {spent['cpu'] / k * 1e3:.2f} ms CPU; "
        f"share {spent['wall'] / wall:.2f} wall, {spent['cpu'] / cpu:.2f} CPU; "
        f"{spent['pairs'] / k:,.0f} pairs a step"
    )


if __name__ == "__main__":
    main()
