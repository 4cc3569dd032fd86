"""Figures of a run folder, in the style of the paper's section 5 (matplotlib, headless).

:func:`plot_run` reads a run folder written by :func:`shoal.simulate.run` and draws:

* ``positions.png``: x-y paths of the swarm (blue) and the interferer(s) (red), with markers
  at regular times, as in the paper's position figures;
* ``interferer_distance.png``: distance of every agent to its nearest interferer, with the
  minimum and mean over agents, and the thresholds d_E1, d_E2;
* ``agent_distance.png``: distance of every pair of agents (for up to 12 agents), with the
  minimum and mean, and the collision distance;
* ``modes.png``: number of agents in Normal, Active and Passive mode over time;
* ``shock_alarm.png`` / ``shock_clear.png``: four snapshots of the agents coloured by mode as
  the alarm (then the all-clear) spreads, as in the paper's shock-propagation figures (only
  when the run has an alarm episode).

Everything is computed from the recorded Parquet files; nothing is stored twice.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import numpy as np

__all__ = ["load_run", "plot_run"]

SWARM = "tab:blue"
INTERFERER = "tab:red"
OBSTACLE = "darkgray"
MODE_COLORS = {0: "tab:blue", 1: "tab:orange", 2: "black"}
MODE_NAMES = {0: "Normal", 1: "Active", 2: "Passive"}
MAX_PAIRS_AGENTS = 12
#: From this many agents positions.png shows a density and sampled tracks.
MANY_AGENTS = 50
SAMPLED_TRACKS = 30


def _mpl():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _grid(table, cols: tuple[str, ...], k: int, count: int) -> np.ndarray:
    """Columns ``cols`` of a table of ``k * count`` rows (step-major) as (k, count, len(cols))."""
    out = np.empty((k * count, len(cols)))
    for i, c in enumerate(cols):
        out[:, i] = table.column(c).to_numpy()
    return out.reshape(k, count, len(cols))


def load_run(run_dir: str | Path, log: Callable[[str], None] | None = None) -> dict:
    """Arrays of a run folder.

    Returns a dict with ``times`` (K,) s, ``steps`` (K,), ``positions`` (K, N, 3) m,
    ``velocities`` (K, N, 3) m/s, ``modes`` (K, N) int8, ``interferers`` (K, M, 3) m,
    ``meta`` (the metrics document), ``scenario_text`` and ``obstacles`` (the static
    obstacles of ``obstacles.json`` as a :class:`shoal.obstacles.ObstacleWorld`, or None).
    Columns are read as numpy arrays (no Python objects per row); ``log``, when given, gets
    a line saying what is read, for runs large enough to take a while.
    """
    from shoal.recording import read_table

    run_dir = Path(run_dir)
    a = read_table(run_dir, "agents")
    if log is not None and a.num_rows >= 1_000_000:
        log(f"reading {a.num_rows:,} agent rows of {run_dir}")
    if a.num_rows == 0:
        raise ValueError("agents.parquet holds no recorded step (nothing to plot)")
    step_col = a.column("step").to_numpy()
    steps = np.unique(step_col)
    k = len(steps)
    n = a.num_rows // k
    if n * k != a.num_rows:
        raise ValueError(f"agents.parquet: {a.num_rows} rows are not {k} steps of equal size")
    pos = _grid(a, ("x", "y", "z"), k, n)
    vel = _grid(a, ("vx", "vy", "vz"), k, n)
    modes = a.column("mode").to_numpy().astype(np.int8).reshape(k, n)
    times = a.column("time").to_numpy()[::n].astype(float)
    it = read_table(run_dir, "interferers")
    m = it.num_rows // k if it.num_rows else 0
    ipos = _grid(it, ("x", "y", "z"), k, m) if m else np.zeros((k, 0, 3))
    meta = json.loads((run_dir / "metrics.json").read_text())
    scen = (run_dir / "scenario.yaml").read_text() if (run_dir / "scenario.yaml").exists() else ""
    obstacles = None
    if (run_dir / "obstacles.json").is_file():
        from shoal.obstacles import ObstacleWorld

        try:
            obstacles = ObstacleWorld.from_doc(json.loads((run_dir / "obstacles.json").read_text()))
        except (ValueError, KeyError, TypeError) as exc:
            raise ValueError(
                f"{run_dir / 'obstacles.json'}: not an obstacle document ({exc})"
            ) from None
    return {
        "times": times,
        "steps": steps,
        "positions": pos,
        "velocities": vel,
        "modes": modes,
        "interferers": ipos,
        "meta": meta,
        "scenario_text": scen,
        "obstacles": obstacles,
    }


def _scenario_thresholds(run_dir: Path) -> dict:
    from shoal.inputs import flat, load_yaml_file

    try:
        doc = load_yaml_file(run_dir / "scenario.yaml", "scenario")
        esc = doc["params"]["escape"]
        return {
            "d_e1": float(esc["d_e1"]),
            "d_e2": float(esc["d_e2"]),
            "body_radius": float(doc["swarm"]["body_radius"]),
            # a title: one short line, no mathtext
            "name": flat(str(doc.get("name", run_dir.name)), 80).replace("$", r"\$"),
        }
    except (ValueError, KeyError, TypeError, AttributeError):  # ParamsError is a ValueError
        name = run_dir.name.replace("$", r"\$")
        return {"d_e1": None, "d_e2": None, "body_radius": None, "name": name}


def _time_labels(points: np.ndarray, times: np.ndarray, min_gap: float) -> list[tuple]:
    """Labels ``t=... s`` for markers at ``points`` (P, 2) m and ``times`` (P,) s; markers
    closer than ``min_gap`` m to the previous label's point share it (``t=30-60 s``), so
    that labels of a stopped interferer do not print over each other."""
    out: list[list] = []
    for p, t in zip(points, times, strict=True):
        if out and np.hypot(*(p - out[-1][0])) < min_gap:
            out[-1][2] = t
        else:
            out.append([p, t, t])
    return [(p, f"t={t0:.0f} s" if t1 == t0 else f"t={t0:.0f}-{t1:.0f} s") for p, t0, t1 in out]


def _draw_obstacles(ax, world) -> None:
    """The static obstacles seen from above: poles as discs, boxes and walls as polygons."""
    if world is None or not (len(world.cylinders) or len(world.boxes)):
        return
    from matplotlib.collections import PatchCollection
    from matplotlib.patches import Circle, Polygon

    patches = [Circle((x, y), r) for x, y, r in world.cylinders[:, :3]]
    patches += [Polygon(c, closed=True) for c in world.box_corners()]
    ax.add_collection(
        PatchCollection(patches, facecolor=OBSTACLE, edgecolor="dimgray", lw=0.5, zorder=1)
    )
    ax.plot([], [], "s", color=OBSTACLE, label="obstacles")


def _positions(plt, run: dict, title: str, path: Path) -> None:
    """x-y paths: every agent's up to :data:`MANY_AGENTS` agents; beyond, where the swarm
    was (a log-scaled density of every recorded position) with :data:`SAMPLED_TRACKS`
    evenly chosen agents' paths on top. Markers every ~10 s."""
    from matplotlib.colors import LogNorm

    t, pos, ipos = run["times"], run["positions"], run["interferers"]
    n = pos.shape[1]
    many = n > MANY_AGENTS
    fig, ax = plt.subplots(figsize=(6.5, 5.5), layout="constrained")
    tracks = np.linspace(0, n - 1, SAMPLED_TRACKS).round().astype(int) if many else range(n)
    if many:
        flat = pos[:, :, :2].reshape(-1, 2)
        _, _, _, image = ax.hist2d(
            flat[:, 0], flat[:, 1], bins=160, cmap="Blues", norm=LogNorm(), cmin=1
        )
        fig.colorbar(image, ax=ax, label="agent-steps per cell", shrink=0.8)
    _draw_obstacles(ax, run.get("obstacles"))
    for i, j in enumerate(tracks):
        ax.plot(
            pos[:, j, 0], pos[:, j, 1], color="navy" if many else SWARM,
            lw=0.7 if many else 1.0, alpha=0.8,
            label=(f"{SAMPLED_TRACKS} of the {n} UAVs" if many else "swarm UAVs") if i == 0
            else None,
        )  # fmt: skip
    for r in range(ipos.shape[1]):
        ax.plot(
            ipos[:, r, 0],
            ipos[:, r, 1],
            color=INTERFERER,
            lw=1.5,
            label="interferer" if r == 0 else None,
        )
    # markers every ~10 s
    every = max(1, round(10.0 / max(t[1] - t[0], 1e-9))) if len(t) > 1 else 1
    marks = np.arange(0, len(t), every)
    for k in marks:
        ax.scatter(pos[k, tracks, 0], pos[k, tracks, 1], s=8 if many else 14,
                   color="navy" if many else SWARM, zorder=3)  # fmt: skip
    if ipos.shape[1]:
        span = max(np.ptp(pos[..., :2].reshape(-1, 2), axis=0).max(), 1.0)
        for r in range(ipos.shape[1]):
            ax.scatter(ipos[marks, r, 0], ipos[marks, r, 1], s=18, color=INTERFERER, zorder=3)
            for p, text in _time_labels(ipos[marks, r, :2], t[marks], 0.03 * span):
                ax.annotate(text, p, fontsize=7, xytext=(3, 3), textcoords="offset points")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title(
        f"{title}: positions (markers every {every * (t[1] - t[0]) if len(t) > 1 else 0:.0f} s)"
    )
    ax.legend(loc="best", fontsize=8)
    ax.grid(alpha=0.3)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _bands(ax, t: np.ndarray, values: np.ndarray, color: str, what: str) -> None:
    """The spread of ``values`` (K, N) over its second axis at each time: min-max, 10-90 %
    and 25-75 % bands and the median (one line per agent is unreadable beyond a few)."""
    q = np.nanpercentile(values, [0, 10, 25, 50, 75, 90, 100], axis=1)
    ax.fill_between(t, q[0], q[6], color=color, alpha=0.12, lw=0, label=f"{what}: min-max")
    ax.fill_between(t, q[1], q[5], color=color, alpha=0.22, lw=0, label="10-90 %")
    ax.fill_between(t, q[2], q[4], color=color, alpha=0.4, lw=0, label="25-75 %")
    ax.plot(t, q[3], color=color, lw=1.2, label="median")


def _interferer_distance(plt, run: dict, th: dict, title: str, path: Path) -> None:
    t, pos, ipos = run["times"], run["positions"], run["interferers"]
    if ipos.shape[1] == 0:
        return
    d = np.full(pos.shape[:2], np.inf)
    for r in range(ipos.shape[1]):  # one interferer at a time: memory (K, N), not (K, N, M, 3)
        d = np.minimum(d, np.linalg.norm(pos - ipos[:, None, r, :], axis=2))
    n = d.shape[1]
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(7, 6), sharex=True, layout="constrained")
    if n <= MAX_PAIRS_AGENTS:
        for j in range(n):
            top.plot(t, d[:, j], lw=0.8, label=f"UAV {j}" if n <= 6 else None)
        top.set_title(f"{title}: distance of each swarm UAV to the nearest interferer")
    else:
        _bands(top, t, d, "tab:blue", f"{n} UAVs")
        top.set_title(f"{title}: distance of the {n} swarm UAVs to the nearest interferer")
    bottom.plot(t, d.min(axis=1), color="tab:red", label="minimum")
    bottom.plot(t, d.mean(axis=1), color="tab:green", label="mean")
    for ax in (top, bottom):
        if th["d_e1"] is not None:
            ax.axhline(th["d_e1"], color="gray", ls="--", lw=0.8, label="d_E1")
            ax.axhline(th["d_e2"], color="gray", ls=":", lw=0.8, label="d_E2")
        ax.set_ylabel("distance [m]")
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize=8, ncol=2 if n > MAX_PAIRS_AGENTS else 1)
    bottom.set_xlabel("time [s]")
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _agent_distance(plt, run: dict, th: dict, title: str, path: Path) -> None:
    t, pos = run["times"], run["positions"]
    n = pos.shape[1]
    if n < 2:
        return
    fig, ax = plt.subplots(figsize=(7, 4), layout="constrained")
    if n <= MAX_PAIRS_AGENTS:
        iu, ju = np.triu_indices(n, 1)
        d = np.linalg.norm(pos[:, iu] - pos[:, ju], axis=2)
        for p in range(d.shape[1]):
            ax.plot(t, d[:, p], lw=0.8, alpha=0.7, label=f"UAV {iu[p]}-{ju[p]}" if n <= 4 else None)
        dmin, dmean = d.min(axis=1), d.mean(axis=1)
        kind = "every pair"
    else:
        from scipy.spatial import cKDTree

        nn = np.array([cKDTree(p).query(p, k=2)[0][:, 1] for p in pos])
        _bands(ax, t, nn, "tab:blue", f"{n} UAVs")
        dmin, dmean = nn.min(axis=1), nn.mean(axis=1)
        kind = "each UAV's nearest neighbour"
    ax.plot(t, dmin, color="tab:red", lw=1.6, label="minimum")
    ax.plot(t, dmean, color="tab:green", lw=1.6, label="mean")
    if th["body_radius"] is not None:
        ax.axhline(2 * th["body_radius"], color="black", ls="--", lw=0.8, label="collision")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("distance [m]")
    ax.set_title(f"{title}: distances between swarm UAVs ({kind})")
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8, ncol=2 if n > MAX_PAIRS_AGENTS else 1)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _modes(plt, run: dict, title: str, path: Path) -> None:
    t, modes = run["times"], run["modes"]
    from matplotlib.ticker import MaxNLocator

    fig, ax = plt.subplots(figsize=(7, 3), layout="constrained")
    for m, name in MODE_NAMES.items():
        ax.plot(t, (modes == m).sum(axis=1), color=MODE_COLORS[m], label=name)
    ax.yaxis.set_major_locator(MaxNLocator(integer=True))  # agents are counted whole
    ax.set_ylim(bottom=0)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("agents")
    ax.set_title(f"{title}: evasive modes")
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def shock_snapshots(run: dict) -> dict[str, list[int]]:
    """Indices of the four snapshots of the alarm and the all-clear episodes.

    Alarm: the first step with an Active agent, then evenly to the first step with every
    agent alarmed. Clear: the first step after it with no Active agent, then evenly to the
    first step with every agent Normal. Missing episodes give empty lists.
    """
    modes = run["modes"]
    out: dict[str, list[int]] = {"alarm": [], "clear": []}
    active = np.nonzero((modes == 1).any(axis=1))[0]
    if not len(active):
        return out
    a0 = int(active[0])
    alarmed = np.nonzero((modes != 0).all(axis=1) & (np.arange(len(modes)) >= a0))[0]
    a1 = int(alarmed[0]) if len(alarmed) else min(a0 + 3, len(modes) - 1)
    out["alarm"] = sorted({round(x) for x in np.linspace(a0, a1, 4)})
    calm = np.nonzero(~(modes == 1).any(axis=1) & (np.arange(len(modes)) > a1))[0]
    if len(calm):
        c0 = int(calm[0])
        normal = np.nonzero((modes == 0).all(axis=1) & (np.arange(len(modes)) >= c0))[0]
        c1 = int(normal[0]) if len(normal) else min(c0 + 3, len(modes) - 1)
        out["clear"] = sorted({round(x) for x in np.linspace(c0, c1, 4)})
    return out


def _shock(plt, run: dict, frames: list[int], what: str, title: str, path: Path) -> None:
    """The snapshots coloured by mode: a top view (x-y); for a 3-D group (more than 1 m of
    altitude spread) also a side view (x-z) below it. Within a view the agents are drawn
    from the far side to the near one (depth order), with a dark rim, so a ball stays
    readable; the interferer is drawn on top."""
    if not frames:
        return
    pos, modes, t, ipos = run["positions"], run["modes"], run["times"], run["interferers"]
    solid = np.ptp(pos[frames[0], :, 2]) > 1.0 if pos.shape[1] else False
    views = [(0, 1, 2, "y [m]"), (0, 2, 1, "z [m]")] if solid else [(0, 1, 2, "y [m]")]
    fig, axes = plt.subplots(
        len(views), len(frames), figsize=(3.2 * len(frames), 3.2 * len(views) + 0.6),
        squeeze=False, layout="constrained",
    )  # fmt: skip
    n = pos.shape[1]
    size = 22.0 if n <= 100 else max(1.5, 22.0 * (100 / n) ** 0.5)  # dots, not a blob
    rim = 0.4 if n <= 100 else 0.0
    k0 = frames[0]
    every = np.concatenate([pos[frames].reshape(-1, 3), ipos[frames].reshape(-1, 3)])
    lo, hi = every.min(axis=0) - 2, every.max(axis=0) + 2
    for row, (a, b, depth, ylabel) in enumerate(views):
        for ax, k in zip(axes[row], frames, strict=True):
            # far side first: lowest z under a top view, largest y behind a side view
            order = np.argsort(pos[k, :, depth] * (1 if depth == 2 else -1))
            colors = np.array([MODE_COLORS[int(m)] for m in modes[k]], dtype=object)
            ax.scatter(
                pos[k, order, a], pos[k, order, b], s=size, c=list(colors[order]),
                edgecolors="black", linewidths=rim,
            )  # fmt: skip
            if row == 0 and k == k0:
                for m, name in MODE_NAMES.items():
                    ax.scatter([], [], s=22, color=MODE_COLORS[m], label=name)
            if ipos.shape[1]:
                ax.scatter(
                    ipos[k, :, a],
                    ipos[k, :, b],
                    s=50,
                    marker="x",
                    color=INTERFERER,
                    label="interferer" if (k == k0 and row == 0) else None,
                )
            ax.set_xlim(lo[a], hi[a])
            ax.set_ylim(lo[b], hi[b])
            ax.set_aspect("equal", adjustable="box")
            if row == 0:
                ax.set_title(f"step +{k - k0} (t = {t[k]:.1f} s)", fontsize=9)
            ax.set_xlabel("x [m]")
            ax.grid(alpha=0.3)
        view = "top view" if row == 0 else "side view"
        axes[row][0].set_ylabel(f"{view}: {ylabel}" if solid else ylabel)
    # outside the axes: a legend never covers an axis label (constrained layout makes room)
    fig.legend(loc="outside lower center", ncol=4, fontsize=8)
    fig.suptitle(f"{title}: shock propagation ({what})", fontsize=10)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_run(
    run_dir: str | Path,
    out_dir: str | Path | None = None,
    log: Callable[[str], None] | None = None,
) -> list[Path]:
    """Draw every figure of ``run_dir`` into ``out_dir`` (default: the run folder itself);
    ``log`` gets a line when a large run is read."""
    run_dir = Path(run_dir)
    out = Path(out_dir) if out_dir is not None else run_dir
    out.mkdir(parents=True, exist_ok=True)
    plt = _mpl()
    run = load_run(run_dir, log=log)
    th = _scenario_thresholds(run_dir)
    title = th["name"]
    _positions(plt, run, title, out / "positions.png")
    _interferer_distance(plt, run, th, title, out / "interferer_distance.png")
    _agent_distance(plt, run, th, title, out / "agent_distance.png")
    _modes(plt, run, title, out / "modes.png")
    frames = shock_snapshots(run)
    _shock(plt, run, frames["alarm"], "alarm", title, out / "shock_alarm.png")
    _shock(plt, run, frames["clear"], "all-clear", title, out / "shock_clear.png")
    names = [
        "positions",
        "interferer_distance",
        "agent_distance",
        "modes",
        "shock_alarm",
        "shock_clear",
    ]
    return [out / f"{n}.png" for n in names if (out / f"{n}.png").exists()]
