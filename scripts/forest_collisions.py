"""Collisions with poles in the ``forest`` scenario over many seeds: one row per seed.

    python scripts/forest_collisions.py                  # seeds 0..19, the defaults
    python scripts/forest_collisions.py --seeds 5        # seeds 0..4
    python scripts/forest_collisions.py --set controller.static_obstacles=null
    python scripts/forest_collisions.py --mode repel     # controller.static_obstacles_mode

Each seed draws its own forest, swarm and sensing errors. Columns: the seed, the obstacle
contact onsets (``obstacle_collisions``), the agents that touched a pole, the smallest
clearance from a body's surface to a pole over the run (m), the agent-agent collisions, the
smallest agent-interferer distance (m), the captures and the swarm centroid's final x (m; it
starts at 0 and escapes towards +x). The last lines sum the collisions and give the rate per
agent and run, the captures and the range of the closest interferer approach.
"""

from __future__ import annotations

import argparse

from shoal.scenario import load_scenario
from shoal.simulate import run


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
        result = run(sc)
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
