"""Collisions with poles in the ``forest`` scenario over many seeds: one row per seed.

    python scripts/forest_collisions.py                  # seeds 0..19, the defaults
    python scripts/forest_collisions.py --seeds 5        # seeds 0..4
    python scripts/forest_collisions.py --set controller.static_obstacles=null
    python scripts/forest_collisions.py --mode repel     # controller.static_obstacles_mode
    python scripts/forest_collisions.py --seeds 1 --terms --mode repel   # the force terms

Each seed draws its own forest, swarm and sensing errors. Columns: the seed, the obstacle
contact onsets (``obstacle_collisions``), the agents that touched a pole, the smallest
clearance from a body's surface to a pole over the run (m), the agent-agent collisions, the
smallest agent-interferer distance (m), the captures and the swarm centroid's final x (m; it
starts at 0 and escapes towards +x). The last lines sum the collisions and give the rate per
agent and run, the captures and the range of the closest interferer approach.

``--terms`` records the force terms of every agent at every step (one
:class:`~shoal.onboard.controller.SwarmController` per agent, as the reference engine runs them) and
prints, per seed, how the static-obstacle term meets the escape: the Active agent-steps, those
with a pole in the term's range, those whose obstacle term points against the escape force
``E`` (its component along E negative) and those where that component outweighs ``|E|`` (the
agent is held back), with the medians of ``|E|`` and of the component.
"""

from __future__ import annotations

import argparse
from typing import Any

import numpy as np

from shoal.boundary import Mode
from shoal.onboard.controller import SwarmController
from shoal.sim.scenario import load_scenario
from shoal.sim.simulate import run


class _Recording(SwarmController):
    """The reference controller, keeping (mode, escape, obstacle term) of every step."""

    def __init__(self, *args: Any, log: list, **kw: Any) -> None:
        super().__init__(*args, **kw)
        self.log = log

    def step(self, odometry, perception, inbox):  # type: ignore[no-untyped-def]
        out = super().step(odometry, perception, inbox)
        zero = np.zeros(3)
        self.log.append(
            (out.mode, out.terms.get("escape", zero), out.terms.get("static_obstacles", zero))
        )
        return out


def _terms_line(log: list) -> str:
    """How the obstacle term met the escape over a run's recorded steps."""
    active = [(e, o) for mode, e, o in log if mode == Mode.ACTIVE]
    near = [(e, o) for e, o in active if np.any(o != 0.0)]
    size = np.array([np.linalg.norm(e) for e, _ in near])
    along = np.array([o @ e / max(np.linalg.norm(e), 1e-12) for e, o in near])
    against, held = int(np.sum(along < 0)), int(np.sum(along < -size))
    med = f"median |E| {np.median(size):.2f}, along {np.median(along):.2f}" if near else ""
    return (
        f"  Active agent-steps {len(active)}, a pole in range {len(near)}, the term against "
        f"the escape {against}, outweighing it {held}; {med}"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=20, help="run seeds 0 .. SEEDS-1 (default 20)")
    ap.add_argument("--first", type=int, default=0, help="first seed (default 0)")
    ap.add_argument("--scenario", default="forest", help="scenario name or file")
    ap.add_argument(
        "--set", action="append", default=[], metavar="KEY=VALUE", help="scenario override"
    )
    ap.add_argument(
        "--mode",
        choices=("repel", "slide"),
        help="controller.static_obstacles_mode (default: the scenario's)",
    )
    ap.add_argument(
        "--engine", choices=("batch", "reference"), help="engine (default: the scenario's)"
    )
    ap.add_argument(
        "--terms", action="store_true", help="record the force terms (per-agent controllers)"
    )
    args = ap.parse_args()
    over = list(args.set)
    if args.mode:
        over.append(f"controller.static_obstacles_mode={args.mode}")
    if args.engine:
        over.append(f"engine={args.engine}")
    head = (
        "seed",
        "pole_hits",
        "agents_hit",
        "clearance_m",
        "agent_hits",
        "min_intr_m",
        "captures",
        "final_x_m",
    )
    print(" ".join(f"{h:>11}" for h in head))
    hits = agents = bumps = captures = 0
    closest: list[float] = []
    n = None
    for seed in range(args.first, args.first + args.seeds):
        sc = load_scenario(args.scenario, [*over, f"seed={seed}"])
        log: list = []
        factory = None
        if args.terms:
            size = sc.swarm.n if sc.swarm.n is not None else len(sc.swarm.positions or [])

            def factory(k, params, config, log=log, size=size):  # type: ignore[no-untyped-def]
                return _Recording(k, params, config, n_agents=size, log=log)

        result = run(sc, controller=factory)
        m = result.metrics
        n = len(result.final_positions)
        hits += m["obstacle_collisions"]
        agents += m["obstacle_contact_agents"]
        clear = m["obstacle_clearance_min"]
        bumps += m["collisions"]
        captures += m["captures"]
        closest.append(m["min_interferer_distance"])
        row = (
            f"{seed:>11d}",
            f"{m['obstacle_collisions']:>11d}",
            f"{m['obstacle_contact_agents']:>11d}",
            f"{clear:>11.3f}" if clear is not None else f"{'-':>11}",
            f"{m['collisions']:>11d}",
            f"{m['min_interferer_distance']:>11.2f}",
            f"{m['captures']:>11d}",
            f"{result.final_positions[:, 0].mean():>11.1f}",
        )
        print(" ".join(row))
        if args.terms:
            print(_terms_line(log))
    runs = args.seeds
    print(
        f"total: {hits} pole collisions, {agents} agents hit, in {runs} runs of {n} agents "
        f"({hits / (runs * n):.3f} collisions per agent and run)"
    )
    print(
        f"agent-agent collisions {bumps}, captures {captures}, closest interferer "
        f"{min(closest):.2f} to {max(closest):.2f} m (median {sorted(closest)[runs // 2]:.2f})"
    )


if __name__ == "__main__":
    main()
