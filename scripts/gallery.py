"""The figure gallery of docs/visualisation.md: every figure kind of ``shoal plot`` at 3, 50
and 1,000 agents.

    python scripts/gallery.py                   # runs in /tmp/shoal-gallery, PNGs in docs/figures
    python scripts/gallery.py --work runs/gallery --dpi 60

Each size is one run of ``open-flock`` (a flock of N agents in open space, evasion on) with
``swarm.n`` set, seed 0, 60 s, its pursuer replaced by an interferer that flies straight
through the swarm and on (:data:`FLY_THROUGH`), so that the alarm spreads and then clears
and every figure kind is drawn; a run folder already complete in ``--work`` is not run
again. The figures are written by :func:`shoal.view.plots.plot_run` at ``--dpi`` (default
60: small files, a few hundred kB for the whole gallery) into ``--out/n<N>/``, and the
Markdown table that docs/visualisation.md holds is printed.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from shoal.sim.runs import completed_run
from shoal.sim.scenario import load_scenario
from shoal.sim.simulate import run
from shoal.view.plots import FIGURES, FigureStyle, plot_run

SIZES = (3, 50, 1000)
#: The interferer of the gallery: from 60 m to the side of the swarm's centroid straight
#: across it (4 m off the centroid) at 3 m/s, and away.
FLY_THROUGH = (
    "interferers=[{strategy: waypoints, frame: swarm, start: [4, -60, 0], "
    "waypoints: [[4, 300, 0]], speed: 3.0}]"
)
ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--work", type=Path, default=Path("/tmp/shoal-gallery"), help="run folders")
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "figures" / "gallery")
    ap.add_argument("--dpi", type=int, default=60)
    ap.add_argument("--duration", type=float, default=60.0, help="simulated time [s]")
    args = ap.parse_args()
    written: dict[int, set[str]] = {}
    for n in SIZES:
        sc = load_scenario(
            "open-flock", [f"swarm.n={n}", f"duration={args.duration}", "seed=0", FLY_THROUGH]
        )
        folder = args.work / f"open-flock-n{n}"
        if completed_run(folder, sc) is None:
            print(f"running open-flock with {n} agents into {folder}", flush=True)
            run(sc, folder)
        out = args.out / f"n{n}"
        for old in out.glob("*.png"):
            old.unlink()
        paths = plot_run(folder, out, style=FigureStyle(dpi=args.dpi))
        written[n] = {p.stem for p in paths}
        print(f"{n} agents: {', '.join(p.name for p in paths)}", flush=True)
    rel = (
        args.out.relative_to(ROOT / "docs") if args.out.is_relative_to(ROOT / "docs") else args.out
    )
    print("\n| figure | " + " | ".join(f"{n:,} agents" for n in SIZES) + " |")
    print("|---|" + "---|" * len(SIZES))
    for name in FIGURES:
        cells = [
            f"![{name}, {n} agents]({rel}/n{n}/{name}.png)" if name in written[n] else "(none)"
            for n in SIZES
        ]
        print(f"| `{name}` | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
