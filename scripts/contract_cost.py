"""The cost of the onboard input contract in the batch engine's step.

Runs ``open-flock`` with ``--n`` agents (random disc start) for ``--steps`` control steps
and measures the time spent in the contract's checks (``shoal.onboard.contract.check_observations``
and ``clean_observations``, called at the start of every ``BatchController.step``) against
the whole decide phase (``Simulation.phase_seconds["decide"]``), in the same run::

    python scripts/contract_cost.py --n 1000 --steps 200

Prints both and their ratio (after 20 steps of warm-up, kernels compiled).
"""

from __future__ import annotations

import argparse
import time


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=1000)
    ap.add_argument("--steps", type=int, default=200)
    args = ap.parse_args()

    import shoal.onboard.batch.engine as engine
    from shoal.sim.scenario import load_scenario
    from shoal.sim.simulate import Simulation

    spent = [0.0]
    check, clean = engine.check_observations, engine.clean_observations

    def timed(fn):
        def wrapper(*a):
            t0 = time.perf_counter()
            try:
                return fn(*a)
            finally:
                spent[0] += time.perf_counter() - t0

        return wrapper

    engine.check_observations, engine.clean_observations = timed(check), timed(clean)
    sc = load_scenario(
        "open-flock", [f"swarm.n={args.n}", "swarm.generator.kind=disc", "duration=600"]
    )
    sim = Simulation(sc, events=False)
    for _ in range(20):
        sim.step()
    spent[0] = 0.0
    decide0 = sim.phase_seconds["decide"]
    for _ in range(args.steps):
        sim.step()
    decide = sim.phase_seconds["decide"] - decide0
    print(
        f"N = {args.n}, {args.steps} steps: the contract's checks {1e6 * spent[0] / args.steps:.0f}"
        f" us per step of a decide phase of {1e3 * decide / args.steps:.2f} ms per step: "
        f"{100 * spent[0] / decide:.1f} %"
    )


if __name__ == "__main__":
    main()
