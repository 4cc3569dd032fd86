"""Ensembles of replicas against a loop of single in-process runs, in one sitting.

Each study runs its scenarios as ensembles (``shoal.sim.simulate.run_replicas`` in this process,
or ``shoal.sim.ensemble.run_ensemble`` over ``--jobs`` processes), then the first ``--sample``
of them one after the other with ``shoal.sim.simulate.run`` (each checked equal to its replica,
key by key, wall time aside); the loop's time is extrapolated to every run. One compute
thread per process. Prints one JSON line per study: wall times and their ratio and, in one
process (``--jobs 1``), the ratio of the CPU times (``cpu_ratio``), which moves less with
what else runs on the machine.

    python benchmarks/replicas.py [evasion] [intercept] [shock50] [openflock] [forest]
                                  [--jobs 2] [--sample 3] [--record]

``--record`` (one process): every run writes its run folder (a temporary one), the ensemble's
from the one simulation, as a sweep with ``record: true`` does; ``--runs K`` keeps the first K
runs of the study.

* ``evasion``: the shipped scenario (waypoints), 1,000 seeds x 60 s;
* ``intercept``: ``evasion`` chased by ``intercept`` from random directions with 30 % radio
  loss, 3 speed ratios x evasion on/off x 170 seeds (1,020 runs);
* ``shock50``: 64 seeds of ``shock50``;
* ``openflock``: 16 seeds of ``open-flock`` at N = 1,000, 4 s each;
* ``forest``: 16 seeds of ``forest``, 15 s each.
"""

from __future__ import annotations

import argparse
import json
import math
import time

import numpy as np


def _study(name: str) -> list:
    from shoal.sim.scenario import load_scenario

    if name == "evasion":
        return [load_scenario("evasion", [f"seed={k}"]) for k in range(1000)]
    if name == "intercept":
        rng = np.random.default_rng(0)
        out = []
        for ratio in (0.8, 0.9, 1.0):
            for evasion in ("true", "false"):
                for k in range(170):
                    a = rng.uniform(0, 2 * np.pi)
                    cfg = {"strategy": "intercept", "frame": "swarm", "speed_ratio": ratio,
                           "start": [40 * np.cos(a), 40 * np.sin(a), 0.0]}  # fmt: skip
                    out.append(load_scenario("evasion", [
                        f"seed={k}", f"interferers.0={json.dumps(cfg)}",
                        "radio.drop_probability=0.3", f"controller.evasion={evasion}",
                    ]))  # fmt: skip
        return out
    if name == "shock50":
        return [load_scenario("shock50", [f"seed={k}"]) for k in range(64)]
    if name == "openflock":
        over = ["swarm.n=1000", "duration=4"]
        return [load_scenario("open-flock", [f"seed={k}", *over]) for k in range(16)]
    if name == "forest":
        return [load_scenario("forest", [f"seed={k}", "duration=15"]) for k in range(16)]
    raise SystemExit(f"unknown study {name!r}")


def _same(a: dict, b: dict) -> bool:
    def eq(x, y):
        return x == y or (isinstance(x, float) and math.isnan(x) and math.isnan(y))

    return all(eq(a[k], b[k]) for k in a if k != "wall_time_s")


def measure(name: str, jobs: int, sample: int, record: bool = False, runs: int = 0) -> dict:
    import tempfile
    from pathlib import Path

    from shoal.sim.ensemble import run_ensemble
    from shoal.sim.simulate import run, run_replicas

    scenarios = _study(name)[: runs or None]
    if record and jobs != 1:
        raise SystemExit("--record measures one process: --jobs 1")
    tmp = Path(tempfile.mkdtemp(prefix="shoal-replicas-")) if record else None

    def folder(kind: str, k: int) -> Path | None:
        return None if tmp is None else tmp / f"{kind}-{k}"

    warm = scenarios[0].model_copy(update={"duration": 0.3})
    run(warm)  # load the kernels: a first compile is no one's cost
    run_replicas([warm, warm.model_copy(update={"seed": 1})])
    start, cpu = time.perf_counter(), time.process_time()
    if jobs > 1:
        got = run_ensemble(scenarios, jobs=jobs)
    else:
        outs = [folder("replica", k) for k in range(len(scenarios))]
        got = [r.metrics for r in run_replicas(scenarios, outs)]
    ensemble, ensemble_cpu = time.perf_counter() - start, time.process_time() - cpu
    start, cpu = time.perf_counter(), time.process_time()
    for k in range(sample):
        if not _same(run(scenarios[k], folder("single", k)).metrics, got[k]):
            raise SystemExit(f"{name}: run {k} differs from its replica")
    single = (time.perf_counter() - start) / sample
    single_cpu = (time.process_time() - cpu) / sample
    if tmp is not None:
        import shutil

        shutil.rmtree(tmp, ignore_errors=True)
    out = {
        "study": name, "runs": len(scenarios), "jobs": jobs, "record": record,
        "ensemble_s": round(ensemble, 2),
        "single_s_per_run": round(single, 3), "loop_s": round(single * len(scenarios), 1),
        "ratio": round(single * len(scenarios) / ensemble, 1),
    }  # fmt: skip
    if jobs == 1:  # the CPU time of this process (the other sessions' load aside)
        out["cpu_ratio"] = round(single_cpu * len(scenarios) / ensemble_cpu, 1)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("studies", nargs="*", default=["evasion", "intercept"])
    parser.add_argument("--jobs", type=int, default=1)
    parser.add_argument("--sample", type=int, default=3)
    parser.add_argument("--record", action="store_true", help="every run writes its run folder")
    parser.add_argument("--runs", type=int, default=0, help="the first K runs of each study")
    args = parser.parse_args()
    from shoal.jit import set_threads

    set_threads(1)
    for name in args.studies:
        print(json.dumps(measure(name, args.jobs, args.sample, args.record, args.runs)), flush=True)


if __name__ == "__main__":
    main()
