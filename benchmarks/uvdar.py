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

Usage::

    python benchmarks/uvdar.py                      # open-flock as shipped, N = 10,000
    python benchmarks/uvdar.py --n 1000 --steps 50
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path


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
