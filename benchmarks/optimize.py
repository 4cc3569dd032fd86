"""``shoal optimize`` with a generation per simulation against an evaluation per simulation.

Runs a shipped optimisation twice in this process, one compute thread: as shipped (a
generation's population x seeds go out as one batch: one simulation per scenario shape) and
with each evaluation's seeds as a batch of their own (one simulation per evaluation), then
checks that both wrote the same ``result.json``. Prints one JSON line.

    python benchmarks/optimize.py [evasion-gains] [--out /tmp/optimize-bench]
"""

from __future__ import annotations

import argparse
import json
import shutil
import time
from pathlib import Path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("spec", nargs="?", default="evasion-gains")
    parser.add_argument("--out", default="/tmp/optimize-bench")
    args = parser.parse_args()
    from shoal.jit import set_threads
    from shoal.sim.scenario import load_scenario
    from shoal.sim.simulate import run, run_replicas
    from shoal.studies.sweeps import optimize as opt

    set_threads(1)
    spec = opt.load_optimize_spec(args.spec)
    out = Path(args.out)
    shipped = opt.run_rows

    def per_evaluation(base, fixed, runs, pool=None, jobs=1):
        points: dict[int, list] = {}
        for r in runs:
            points.setdefault(r.point, []).append(r)
        return [row for part in points.values() for row in shipped(base, fixed, part, pool, jobs)]

    warm = load_scenario(spec.scenario, [*spec.set, "duration=0.3"])
    run(warm)  # load the kernels: a first compile is no one's cost
    run_replicas([warm, warm.model_copy(update={"seed": 1})])
    times, results = {}, {}
    for mode, rows in (("generation", shipped), ("evaluation", per_evaluation)):
        opt.run_rows = rows
        folder = out / mode
        shutil.rmtree(folder, ignore_errors=True)
        start = time.perf_counter()
        opt.optimize(spec, folder, log=lambda _: None)
        times[mode] = time.perf_counter() - start
        results[mode] = json.loads((folder / "result.json").read_text())
    opt.run_rows = shipped
    print(json.dumps({
        "spec": args.spec, "generation_s": round(times["generation"], 1),
        "evaluation_s": round(times["evaluation"], 1),
        "ratio": round(times["evaluation"] / times["generation"], 2),
        "same_result": results["generation"] == results["evaluation"],
    }), flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
