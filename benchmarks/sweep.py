"""A seed sweep three ways: a process per run, single runs in one process, the ensemble engine.

The question of a sweep: many runs of one scenario that differ only in their seed (here
``evasion``, 3 UAVs with the UVDAR sensor model, 60 s). Each way runs on ``--jobs``
processes:

(a) ``python -m shoal.cli run evasion --seed k --duration D --out DIR``, one process per run
    (what a shell loop over seeds does), ``--jobs`` at a time, for a sample of seeds;
(b) ``shoal.sim.simulate.run`` in a loop, one worker process per job, for a sample of seeds;
(c) ``shoal.sim.ensemble.run_ensemble``: all seeds, split into ``--jobs`` halves, one ensemble
    per process (every seed measured, nothing extrapolated).

(a) and (b) are extrapolated from their samples to all seeds (their cost per run does not
depend on the seed count). The benchmark also checks that the ensemble's metrics of the
sampled seeds equal those of their single runs in (b), key by key (wall time aside).

    python benchmarks/sweep.py [--seeds 1000] [--duration 60] [--jobs 2]
                               [--process-sample 6] [--single-sample 24]
"""

from __future__ import annotations

import argparse
import math
import os
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from shoal.sim.ensemble import run_ensemble
from shoal.sim.scenario import load_scenario

SCENARIO = "evasion"


def _scenario(seed: int, duration: float):
    return load_scenario(SCENARIO, [f"duration={duration}", f"seed={seed}"])


def _singles(seeds: list[int], duration: float) -> list[dict]:
    from shoal.jit import set_threads
    from shoal.sim.simulate import run

    set_threads(1)
    return [run(_scenario(s, duration)).metrics for s in seeds]


def _processes(seeds: list[int], duration: float, jobs: int) -> float:
    """Wall time of one CLI process per seed, ``jobs`` at a time, s."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        for k in range(0, len(seeds), jobs):
            procs = [
                subprocess.Popen(
                    [
                        sys.executable,
                        "-m",
                        "shoal.cli",
                        "run",
                        SCENARIO,
                        "--seed",
                        str(s),
                        "--duration",
                        str(duration),
                        "--out",
                        str(Path(tmp) / f"seed-{s}"),
                    ],
                    env=env,
                    stdout=subprocess.DEVNULL,
                    stderr=subprocess.DEVNULL,
                )
                for s in seeds[k : k + jobs]
            ]
            for p in procs:
                if p.wait() != 0:
                    raise RuntimeError(f"shoal run failed: {p.args}")
        return time.perf_counter() - start


def _same(a, b) -> bool:
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return a == b


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, default=1000)
    ap.add_argument("--duration", type=float, default=60.0, help="simulated seconds per run")
    ap.add_argument("--jobs", type=int, default=2, help="processes")
    ap.add_argument("--process-sample", type=int, default=6, help="seeds run by (a)")
    ap.add_argument("--single-sample", type=int, default=24, help="seeds run by (b)")
    args = ap.parse_args()
    n, jobs, dur = args.seeds, args.jobs, args.duration
    print(f"{SCENARIO}: {n} seeds x {dur:g} s, {jobs} processes, {os.cpu_count()} CPUs")

    # warm the numba cache in this tree (a first compile is not a sweep's cost)
    _singles([0], 1.0)
    run_ensemble([_scenario(s, 1.0) for s in range(2)])

    sample_a = list(range(args.process_sample))
    wall_a = _processes(sample_a, dur, jobs) * n / len(sample_a)

    sample_b = list(range(args.single_sample))
    per_job = [sample_b[k::jobs] for k in range(jobs)]
    start = time.perf_counter()
    with ProcessPoolExecutor(max_workers=jobs) as pool:
        parts = list(pool.map(_singles, per_job, [dur] * jobs))
    wall_b = (time.perf_counter() - start) * n / len(sample_b)
    singles = {
        s: m
        for seeds, ms in zip(per_job, parts, strict=True)
        for s, m in zip(seeds, ms, strict=True)
    }

    start = time.perf_counter()
    ensemble = run_ensemble([_scenario(s, dur) for s in range(n)], jobs=jobs)
    wall_c = time.perf_counter() - start

    # (d) the whole study as one `shoal sweep` (spec, folder, process pool, ensembles, rows)
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        spec = Path(tmp) / "spec.yaml"
        spec.write_text(
            f"name: bench\nscenario: {SCENARIO}\nset: ['duration={dur:g}']\nseeds: {n}\n"
        )
        start = time.perf_counter()
        subprocess.run(
            [sys.executable, "-m", "shoal.cli", "sweep", str(spec), "--out", f"{tmp}/sweep",
             "--jobs", str(jobs), "--no-report"],
            check=True, stdout=subprocess.DEVNULL,
        )  # fmt: skip
        wall_d = time.perf_counter() - start

    mismatched = [
        s for s, m in singles.items() if s < n
        and any(not _same(m[k], ensemble[s].get(k)) for k in m if k != "wall_time_s")
    ]  # fmt: skip
    steps = round(dur / 0.1)
    rows = [
        (f"(a) process per run ({len(sample_a)} run, extrapolated)", wall_a),
        (f"(b) single runs in-process ({len(sample_b)} run, extrapolated)", wall_b),
        (f"(c) ensemble ({n} run)", wall_c),
        (f"(d) shoal sweep, the whole study ({n} run)", wall_d),
    ]
    print(f"\n{'method':<52} {'wall s':>9} {'runs/s':>8} {'vs (c)':>7} {'CPU us/replica-step':>20}")
    for name, wall in rows:
        cpu = wall * jobs / (n * steps) * 1e6
        print(f"{name:<52} {wall:9.1f} {n / wall:8.1f} {wall / wall_c:7.1f} {cpu:20.1f}")
    checked = len([s for s in singles if s < n])
    print(f"\nensemble metrics equal to single runs for {checked - len(mismatched)} of {checked} "
          "sampled seeds" + (f"; MISMATCH: {mismatched}" if mismatched else ""))  # fmt: skip
    if mismatched:
        sys.exit(1)


if __name__ == "__main__":
    main()
