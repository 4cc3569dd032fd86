"""Animation benchmark: how long ``shoal animate`` takes for a 60 s run of 1,000 agents.

The run is ``open-flock`` at N = 1,000 (60 s, default recording: every control step), made
once into ``--run`` (or reused when that folder holds it). Then the MP4 (20 fps, 800 px,
1,200 frames) and the GIF (10 fps, 560 px, 600 frames) are written, each timed from the
call (reading the tables included) to the file closed; the points style, then the density
style. Printed: wall time, frames, frames per second of rendering, file size. The target is
under a minute for each.

Usage::

    python benchmarks/animate.py                      # run (if needed) and time
    python benchmarks/animate.py --run runs/flock1000 --n 1000 --json out.json

Numbers depend on the machine and on what else runs on it.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", type=Path, default=Path("runs/bench-animate"), help="run folder")
    ap.add_argument("--n", type=int, default=1000, help="agents")
    ap.add_argument("--duration", type=float, default=60.0, help="simulated time [s]")
    ap.add_argument("--json", type=Path, default=None, help="also write the results here")
    args = ap.parse_args()

    from shoal.sim.runs import completed_run
    from shoal.sim.scenario import load_scenario
    from shoal.sim.simulate import run
    from shoal.view.animate import animate_run

    sc = load_scenario("open-flock", [f"swarm.n={args.n}", f"duration={args.duration}"])
    if completed_run(args.run, sc) is None:
        print(f"simulating open-flock, N = {args.n}, {args.duration:g} s into {args.run} ...")
        start = time.perf_counter()
        run(sc, args.run)
        print(f"  {time.perf_counter() - start:.1f} s")
    results = []
    for style in ("points", "density"):
        for suffix in ("mp4", "gif"):
            out = args.run / f"bench-{style}.{suffix}"
            start = time.perf_counter()
            info = animate_run(args.run, out, style=style)
            wall = time.perf_counter() - start
            row = {
                "style": style,
                "format": suffix,
                "frames": info.frames,
                "size_px": f"{info.width}x{info.height}",
                "wall_s": round(wall, 2),
                "frames_per_s": round(info.frames / wall, 1),
                "file_mb": round(out.stat().st_size / 1e6, 2),
                "under_a_minute": wall < 60.0,
            }
            results.append(row)
            print(
                f"{style:8s} {suffix}: {wall:6.1f} s for {info.frames} frames "
                f"({row['frames_per_s']} frames/s, {row['size_px']} px, {row['file_mb']} MB)"
            )
    if args.json:
        args.json.write_text(json.dumps({"n": args.n, "results": results}, indent=2) + "\n")


if __name__ == "__main__":
    main()
