"""Collisions with poles in the ``forest`` scenario over many seeds: one row per seed.

    python scripts/forest_collisions.py                  # seeds 0..19, the defaults
    python scripts/forest_collisions.py --seeds 5        # seeds 0..4
    python scripts/forest_collisions.py --set controller.static_obstacles=null

Each seed draws its own forest, swarm and sensing errors. Columns: the seed, the obstacle
contact onsets (``obstacle_collisions``), the agents that touched a pole, the smallest
clearance from a body's surface to a pole over the run (m), the agent-agent collisions, the
smallest agent-interferer distance (m) and the swarm centroid's final x (m; it starts at 0
and escapes towards +x). The last line sums the collisions and gives the rate per agent and run.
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
    args = ap.parse_args()
    head = (
        "seed",
        "pole_hits",
        "agents_hit",
        "clearance_m",
        "agent_hits",
        "min_intr_m",
        "final_x_m",
    )
    print(" ".join(f"{h:>11}" for h in head))
    hits = agents = 0
    n = None
    for seed in range(args.first, args.first + args.seeds):
        sc = load_scenario(args.scenario, [*args.set, f"seed={seed}"])
        result = run(sc)
        m = result.metrics
        n = len(result.final_positions)
        hits += m["obstacle_collisions"]
        agents += m["obstacle_contact_agents"]
        clear = m["obstacle_clearance_min"]
        row = (
            f"{seed:>11d}",
            f"{m['obstacle_collisions']:>11d}",
            f"{m['obstacle_contact_agents']:>11d}",
            f"{clear:>11.3f}" if clear is not None else f"{'-':>11}",
            f"{m['collisions']:>11d}",
            f"{m['min_interferer_distance']:>11.2f}",
            f"{result.final_positions[:, 0].mean():>11.1f}",
        )
        print(" ".join(row))
    runs = args.seeds
    print(
        f"total: {hits} pole collisions, {agents} agents hit, in {runs} runs of {n} agents "
        f"({hits / (runs * n):.3f} collisions per agent and run)"
    )


if __name__ == "__main__":
    main()
