"""Grid search used to calibrate cohesion and separation (docs/calibration.md).

For each candidate (d, k1C, k1S) it sets cohesion.d_min = separation.d_max = d, the branch
switches one metre away (d_C = d + 1, d_S = d - 1), the smooth-join gains k2C = 2 k1C and
k2S = 4 k1S d_S^1.5, then runs shock50 (settled, frozen: nearest-neighbour statistics) and
evasion (compactness, distances) and prints one line per candidate.

    python scripts/calibration_grid.py 2.5,0.2,15 2.3,0.2,30 ...
"""

from __future__ import annotations

import sys

from scipy.spatial import cKDTree

from shoal.sim.scenario import load_scenario
from shoal.sim.simulate import run


def overrides(d: float, k1c: float, k1s: float) -> list[str]:
    ds = d - 1.0
    return [
        f"cohesion.d_min={d}",
        f"cohesion.d_c={d + 1}",
        f"cohesion.k1={k1c}",
        f"cohesion.k2={2 * k1c}",
        f"separation.d_max={d}",
        f"separation.d_s={ds}",
        f"separation.k1={k1s}",
        f"separation.k2={4 * k1s * (d - ds) * ds**1.5}",
    ]


def main(specs: list[str]) -> None:
    for spec in specs:
        d, k1c, k1s = map(float, spec.split(","))
        over = overrides(d, k1c, k1s)
        frozen = run(load_scenario("shock50", [*over, "duration=1"])).final_positions
        nn = cKDTree(frozen).query(frozen, k=2)[0][:, 1]
        ev = run(load_scenario("evasion", over)).metrics
        print(
            f"{spec}: shock50 NN mean {nn.mean():.3f} min {nn.min():.3f} max {nn.max():.3f} | "
            f"evasion groups {ev['max_groups']} min agent {ev['min_agent_distance']:.2f} m "
            f"min interferer {ev['min_interferer_distance']:.2f} m",
            flush=True,
        )


if __name__ == "__main__":
    main(sys.argv[1:] or ["2.5,0.2,15"])
