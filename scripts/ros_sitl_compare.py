"""The same scenario in-process and software in the loop over ROS 1, side by side.

    python scripts/ros_sitl_compare.py [SCENARIO] [--duration S] [--out DIR]

Runs SCENARIO (default ``evasion``) with :func:`shoal.sim.simulate.run` (in-process) and with
``shoal ros launch`` (roscore, the world and one ``shoal ros node`` process per UAV), then
prints t_d, t_e, t_ed, the closest approaches (of the swarm, and per UAV to the interferer
and to its nearest neighbour), each UAV's mode sequence (mode@start time), the SITL run's
counters (``ros.json``) and the largest difference between the two runs' agent tables.
Needs ROS 1 (docs/ros.md).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from shoal.sim.recording import read_table
from shoal.sim.scenario import load_scenario
from shoal.sim.simulate import run

MODES = "NAP"  # Normal, Active, Passive


def _cols(folder: Path, name: str) -> dict[str, np.ndarray]:
    t = read_table(folder, name)
    return {c: t.column(c).to_numpy(zero_copy_only=False) for c in t.column_names}


def same_table(a, b) -> bool:
    """Equal schemas and values, NaN equal to NaN (``pyarrow.Table.equals`` says NaN != NaN)."""
    if not a.schema.equals(b.schema) or a.num_rows != b.num_rows:
        return False
    for c in a.column_names:
        x, y = (t.column(c).to_numpy(zero_copy_only=False) for t in (a, b))
        nan = x.dtype.kind == "f"
        if not np.array_equal(x, y, equal_nan=nan):
            return False
    return True


def facts(folder: Path) -> dict:
    """What the table compares, from one run folder."""
    m = json.loads((folder / "metrics.json").read_text())["metrics"]
    a, i = _cols(folder, "agents"), _cols(folder, "interferers")
    n = int(a["agent"].max()) + 1
    steps = len(a["x"]) // n
    pos = np.stack([a["x"], a["y"], a["z"]], axis=1).reshape(steps, n, 3)
    k = len(i["x"]) // steps if steps else 0
    ipos = np.stack([i["x"], i["y"], i["z"]], axis=1).reshape(steps, k, 3)
    modes = a["mode"].reshape(steps, n)
    times = a["time"].reshape(steps, n)[:, 0]
    out = {
        "t_d": m.get("t_d"), "t_e": m.get("t_e"), "t_ed": m.get("t_ed"),
        "min_interferer_distance": m.get("min_interferer_distance"),
        "min_agent_distance": m.get("min_agent_distance"), "uav": [], "pos": pos,
    }  # fmt: skip
    for j in range(n):
        d_int = np.linalg.norm(pos[:, j, None, :] - ipos, axis=2).min() if k else np.nan
        others = np.delete(pos, j, axis=1)
        d_nb = np.linalg.norm(others - pos[:, j, None, :], axis=2).min()
        change = np.flatnonzero(np.r_[True, modes[1:, j] != modes[:-1, j]])
        seq = " ".join(f"{MODES[modes[c, j]]}@{times[c]:.1f}" for c in change)
        out["uav"].append({"interferer": float(d_int), "neighbour": float(d_nb), "modes": seq})
    return out


def _f(v) -> str:
    return "-" if v is None else f"{v:.3f}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenario", nargs="?", default="evasion")
    ap.add_argument("--duration", type=float, default=None, help="simulated time [s]")
    ap.add_argument("--out", type=Path, default=Path("runs/ros-sitl-compare"))
    args = ap.parse_args()
    overrides = [f"duration={args.duration}"] if args.duration else []
    inproc, sitl = args.out / "in-process", args.out / "sitl"
    for d in (inproc, sitl):
        if d.exists() and any(d.iterdir()):
            sys.exit(f"{d}: not empty; choose another --out")
    run(load_scenario(args.scenario, overrides), inproc)
    cmd = [sys.executable, "-m", "shoal.cli", "ros", "launch", args.scenario, "--out", str(sitl)]
    if args.duration:
        cmd += ["--duration", str(args.duration)]
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    a, b = facts(inproc), facts(sitl)
    ros = json.loads((sitl / "ros.json").read_text())
    rows = [(k, _f(a[k]), _f(b[k])) for k in
            ("t_d", "t_e", "t_ed", "min_interferer_distance", "min_agent_distance")]  # fmt: skip
    for j, (ua, ub) in enumerate(zip(a["uav"], b["uav"], strict=True)):
        rows.append((f"uav{j} closest interferer [m]", _f(ua["interferer"]), _f(ub["interferer"])))
        rows.append((f"uav{j} closest neighbour [m]", _f(ua["neighbour"]), _f(ub["neighbour"])))
        rows.append((f"uav{j} modes", ua["modes"], ub["modes"]))
    w0 = max(len(r[0]) for r in rows)
    w1 = max(max(len(r[1]) for r in rows), len("in-process"))
    print(f"{args.scenario}: in-process vs SITL over ROS 1 ({ros['nodes']} nodes + world)")
    print(f"| {'quantity':<{w0}} | {'in-process':<{w1}} | SITL |")
    print(f"|{'-' * (w0 + 2)}|{'-' * (w1 + 2)}|------|")
    for name, x, y in rows:
        print(f"| {name:<{w0}} | {x:<{w1}} | {y} |")
    same = [
        name for name in ("agents", "interferers", "events", "timeseries")
        if (inproc / f"{name}.parquet").exists()
        and same_table(read_table(inproc, name), read_table(sitl, name))
    ]  # fmt: skip
    print(f"tables equal bit for bit: {', '.join(same) or 'none'}")
    diff = float(np.abs(a["pos"] - b["pos"]).max()) if a["pos"].shape == b["pos"].shape else None
    print(
        f"SITL: {ros['steps']} steps, {ros['reference_timeouts']} reference timeouts, "
        f"{ros['late']} late answers, {ros['dropped']} dropped; largest position difference "
        f"between the runs: {'n/a' if diff is None else f'{diff:.3g} m'}"
    )


if __name__ == "__main__":
    main()
