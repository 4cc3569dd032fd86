"""Scaling benchmark: shipped scenarios, as shipped, from N = 100 to N = 1,000,000 agents.

By default the scenario is ``open-flock`` as shipped (its settled lattice start, one
interferer pursuing the nearest agent, evasion on, 10 Hz control, 100 Hz physics, the default
vehicle model, noise-free) with ``swarm.n=N``; name other scenarios (built-in names or YAML
files) as arguments and change any field with ``--set`` (applied after the benchmark's own
``swarm.n``, ``engine``, ``duration`` and recording settings, so it can override them). Each
(scenario, engine, N) runs in a fresh Python process, so that its peak memory is its own and the
compiled kernels are loaded from the on-disk cache as at any start. A run records what a user
run records: agent and interferer states every ``--record-every`` control steps to Parquet
(streamed), the metrics every step; the event log only with ``--events`` (it has one row per
message copy, millions per step at N = 100,000).

Printed per run: wall and CPU time per control step (``cpu ms``: the process's CPU time, all
its threads; on a shared machine the fairer measure of one thread's work, as wall time
includes the waits for a core), agent-steps per second, real-time factor (simulated / wall
time), peak resident memory, start-up (interpreter start to the end of the first control
step: imports, loading or compiling the kernels, building the swarm), the share of the
stepping time per phase (sense, communicate, decide, act, record), and the mean number of
neighbours per agent at the end. ``--steps 600`` times the whole 60 s of ``open-flock`` (the
interferer's arrival and the alarms included). With ``--reference-max`` the per-agent
reference engine runs too, for N up to that, with ``--reference-steps`` steps, and the table
gives batch / reference speed at the same N.

``--busy K`` starts K competing busy processes (``while True: pass``) for the whole
measurement and stops them afterwards: the machine a user shares with other work.
``--threads`` is the kernels' thread count (``auto``, the default of ``shoal run``, or a
number).

Usage::

    python benchmarks/scaling.py                                  # open-flock, N = 100 .. 10^6
    python benchmarks/scaling.py --sizes 1000 --steps 300 --engine batch --json out.json
    python benchmarks/scaling.py --sizes 1000 --repeat 5 --reference-max 0  # median of 5
    python benchmarks/scaling.py --sizes 1000 100000 --busy 1 --threads 1  # beside a busy process
    python benchmarks/scaling.py open-flock forest --sizes 1000 --set swarm.generator.kind=disc

Numbers depend on the machine and on what else runs on it: see docs/performance.md.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

_START = time.perf_counter()


def _child(job: dict) -> dict:
    import resource

    import numpy as np

    from shoal.jit import set_threads, threads
    from shoal.sim.scenario import load_scenario
    from shoal.sim.simulate import PHASES, Simulation

    n, steps, engine, events = job["n"], job["steps"], job["engine"], job["events"]
    set_threads(job["threads"])
    imported = time.perf_counter()
    probe = load_scenario(job["scenario"], job["overrides"])
    sc = load_scenario(
        job["scenario"],
        [
            f"swarm.n={n}",
            f"engine={engine}",
            f"duration={steps * probe.timing.control_dt}",
            f"record.every={job['record_every']}",
            f"record.events={str(events).lower()}",
            *job["overrides"],
        ],
    )
    with tempfile.TemporaryDirectory() as out:
        built0 = time.perf_counter()
        sim = Simulation(sc, events=events, out_dir=__import__("pathlib").Path(out))
        built = time.perf_counter() - built0
        first0 = time.perf_counter()
        sim.step()  # loads (or compiles) the kernels
        first = time.perf_counter() - first0
        startup = time.perf_counter() - _START
        for key in sim.phase_seconds:
            sim.phase_seconds[key] = 0.0
        t0, c0 = time.perf_counter(), time.process_time()
        for _ in range(steps - 1):
            sim.step()
        sim.recorder.close()
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    timed = steps - 1
    phases = dict(sim.phase_seconds)
    total = sum(phases.values())
    i, _ = sim.search.pairs(sim.state.position, sc.params.neighbor_radius)
    peak_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return {
        "scenario": job["scenario"],
        "overrides": job["overrides"],
        "threads": threads(),
        "engine": engine,
        "n": n,
        "steps": timed,
        "wall_s": wall,
        "step_ms": wall / timed * 1e3,
        "cpu_ms": cpu / timed * 1e3,
        "agent_steps_per_s": n * timed / wall,
        "real_time_factor": timed * sc.timing.control_dt / wall,
        "peak_rss_mb": peak_kb / 1024,
        "startup_s": startup,
        "import_s": imported - _START,
        "build_s": built,
        "first_step_s": first,
        "phase_share": {p: phases[p] / total for p in PHASES},
        "neighbours": len(i) / n,
        "alarmed": int(np.count_nonzero(sim.modes)),
    }


def _run(job: dict) -> dict:
    cmd = [sys.executable, __file__, "--child", json.dumps(job)]
    env = dict(os.environ)
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, check=False)
    if proc.returncode != 0:
        raise RuntimeError(f"{job['scenario']} N={job['n']} {job['engine']}: {proc.stderr[-2000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _repeated(
    repeat: int, scenario: str, n: int, steps: int, engine: str, args: argparse.Namespace
) -> dict:
    """``repeat`` fresh runs of one (scenario, engine, N); the run of median wall time, with
    the spread of all of them (``step_ms_all``): the machine is shared, so single runs vary."""
    job = {
        "scenario": scenario,
        "n": n,
        "steps": steps,
        "engine": engine,
        "record_every": args.record_every,
        "events": args.events,
        "overrides": list(args.set or []),
        "threads": args.threads,
    }
    runs = [_run(job) for _ in range(repeat)]
    runs.sort(key=lambda r: r["wall_s"])
    mid = dict(runs[(len(runs) - 1) // 2])
    mid["step_ms_all"] = [r["step_ms"] for r in runs]
    return mid


def _table(rows: list[dict]) -> str:
    head = (
        f"{'scenario':14} {'engine':9} {'N':>7} {'steps':>5} {'ms/step':>9} {'cpu ms':>7} "
        f"{'agent-steps/s':>13} "
        f"{'x real time':>11} {'peak MB':>8} {'start s':>7} {'nbrs':>5} "
        f"{'sense':>5} {'comm':>5} {'decide':>6} {'act':>5} {'record':>6}"
    )
    lines = [head, "-" * len(head)]
    for r in rows:
        sh = r["phase_share"]
        lines.append(
            f"{r['scenario'][:14]:14} {r['engine']:9} {r['n']:>7} {r['steps']:>5} "
            f"{r['step_ms']:>9.2f} {r['cpu_ms']:>7.2f} "
            f"{r['agent_steps_per_s']:>13,.0f} {r['real_time_factor']:>11.2f} "
            f"{r['peak_rss_mb']:>8.0f} {r['startup_s']:>7.2f} {r['neighbours']:>5.1f} "
            f"{sh['sense']:>5.0%} {sh['communicate']:>5.0%} {sh['decide']:>6.0%} "
            f"{sh['act']:>5.0%} {sh['record']:>6.0%}"
        )
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument(
        "scenarios", nargs="*", default=["open-flock"], help="built-in names or YAML files"
    )
    ap.add_argument("--sizes", type=int, nargs="+", default=[100, 1000, 10_000, 100_000, 1_000_000])
    ap.add_argument(
        "--set", action="append", metavar="FIELD=VALUE", help="a scenario override (repeatable)"
    )
    ap.add_argument("--threads", default="auto", help="auto (the default) or a number")
    ap.add_argument(
        "--busy", type=int, default=0, help="competing busy processes during the measurement"
    )
    ap.add_argument("--steps", type=int, default=200, help="control steps per run")
    ap.add_argument("--engine", choices=["batch", "reference"], default="batch")
    ap.add_argument(
        "--reference-max",
        type=int,
        default=1000,
        help="also run the reference engine for N up to this (0: never)",
    )
    ap.add_argument("--reference-steps", type=int, default=30)
    ap.add_argument(
        "--repeat",
        type=int,
        default=1,
        help="runs per (engine, N); the median run is reported, with the min-max of all",
    )
    ap.add_argument("--record-every", type=int, default=10)
    ap.add_argument("--events", action="store_true", help="also write the event log")
    ap.add_argument("--json", help="write the results to this file")
    ap.add_argument("--child", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        job = json.loads(args.child)
        if job["threads"] != "auto":
            job["threads"] = int(job["threads"])
        print(json.dumps(_child(job)))
        return

    hogs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(args.busy)]
    try:
        rows = _series(args)
    finally:
        for hog in hogs:
            hog.kill()
            hog.wait()
    if args.busy:
        print(f"(beside {args.busy} competing busy process(es); threads = {args.threads})")
    _report(rows, args)


def _series(args: argparse.Namespace) -> list[dict]:
    rows: list[dict] = []
    for scenario in args.scenarios:
        for n in args.sizes:
            rows.append(_repeated(args.repeat, scenario, n, args.steps, args.engine, args))
            print(_table(rows[-1:]).splitlines()[-1], file=sys.stderr, flush=True)
            if args.engine == "batch" and n <= args.reference_max:
                rows.append(
                    _repeated(args.repeat, scenario, n, args.reference_steps, "reference", args)
                )
                print(_table(rows[-1:]).splitlines()[-1], file=sys.stderr, flush=True)
    return rows


def _report(rows: list[dict], args: argparse.Namespace) -> None:
    print(_table(rows))
    if args.repeat > 1:
        print()
        for r in rows:
            all_ms = r["step_ms_all"]
            print(
                f"{r['scenario']} {r['engine']} N = {r['n']}: ms/step over {len(all_ms)} runs "
                f"min {min(all_ms):.2f}, median {r['step_ms']:.2f}, max {max(all_ms):.2f}"
            )
    ratios = []
    for r in rows:
        if r["engine"] != "reference":
            continue
        b = next(
            x
            for x in rows
            if x["engine"] == "batch" and x["n"] == r["n"] and x["scenario"] == r["scenario"]
        )
        ratios.append((r["scenario"], r["n"], b["agent_steps_per_s"] / r["agent_steps_per_s"]))
    if ratios:
        print()
        for scenario, n, ratio in ratios:
            print(f"{scenario}: batch / reference at N = {n}: {ratio:,.0f}x")
    for scenario in args.scenarios:
        _growth([r for r in rows if r["engine"] == "batch" and r["scenario"] == scenario])
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(rows, fh, indent=2)


def _growth(big: list[dict]) -> None:
    if len(big) >= 2:
        lo = min(big, key=lambda r: r["n"] if r["n"] >= 1000 else 10**12)
        hi = max(big, key=lambda r: r["n"])
        if lo is not hi:
            growth = (hi["wall_s"] / (hi["n"] * hi["steps"])) / (
                lo["wall_s"] / (lo["n"] * lo["steps"])
            )
            print(
                f"{hi['scenario']}: cost per agent-step, N = {hi['n']} vs N = {lo['n']}: "
                f"{growth:.2f}x ({hi['neighbours']:.1f} vs {lo['neighbours']:.1f} neighbours "
                "per agent)"
            )


if __name__ == "__main__":
    main()
