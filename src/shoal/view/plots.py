"""Figures of a run folder, in the style of the paper's section 5 (matplotlib, headless).

:func:`plot_run` reads a run folder written by :func:`shoal.sim.simulate.run` and draws:

* ``positions.png``: x-y paths of the swarm (blue) and the interferer(s) (red), with markers
  at regular times, as in the paper's position figures;
* ``interferer_distance.png``: distance of every agent to its nearest interferer, with the
  minimum and mean over agents, and the thresholds d_E1, d_E2;
* ``agent_distance.png``: distance of every pair of agents (for up to 12 agents), with the
  minimum and mean, and the collision distance;
* ``modes.png``: each agent's mode over time as a band (a group of agents per band beyond
  :data:`MODE_ROWS` agents), the share of each mode in a time bin stacked within the band,
  so that a flickering mode reads as a part of the band and not as a solid block; below it
  the number of agents in each mode (mean per time bin, stacked);
* ``shock_alarm.png`` / ``shock_clear.png``: four snapshots of the agents coloured by mode as
  the alarm (then the all-clear) spreads, as in the paper's shock-propagation figures (only
  when the run has an alarm episode).

:class:`FigureStyle` says how they are written: PNG, PDF or SVG, the dpi, the width, and a
``paper`` look (a two-column paper's 3.5 in column, 8 pt fonts, thin lines, tight margins,
no titles: the caption says it).

Everything is computed from the recorded Parquet files; nothing is stored twice.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = ["FORMATS", "FigureStyle", "load_run", "plot_run", "shock_snapshots"]

SWARM = "tab:blue"
INTERFERER = "tab:red"
OBSTACLE = "darkgray"
MODE_COLORS = {0: "tab:blue", 1: "tab:orange", 2: "black"}
MODE_NAMES = {0: "Normal", 1: "Active", 2: "Passive"}
MAX_PAIRS_AGENTS = 12
#: From this many agents positions.png shows a density and sampled tracks.
MANY_AGENTS = 50
SAMPLED_TRACKS = 30
#: Most bands of modes.png (beyond, each band is a group of agents) and most time bins.
MODE_ROWS = 50
MODE_BINS = 200
#: The file formats of :class:`FigureStyle`.
FORMATS = ("png", "pdf", "svg")
#: Widths of a two-column paper [in]: one column, the full text width.
COLUMN_WIDTH = 3.5
TEXT_WIDTH = 7.16
_PAPER_RC = {
    "font.family": "serif",
    "font.size": 8,
    "axes.titlesize": 8,
    "axes.labelsize": 8,
    "legend.fontsize": 6.5,
    "xtick.labelsize": 7,
    "ytick.labelsize": 7,
    "axes.linewidth": 0.6,
    "lines.linewidth": 1.0,
    "lines.markersize": 3,
    "grid.linewidth": 0.4,
    "legend.frameon": False,
    "pdf.fonttype": 42,  # TrueType in the PDF: the text stays text
    "svg.fonttype": "none",
}


@dataclass(frozen=True)
class FigureStyle:
    """How the figures are written.

    ``fmt``: ``png``, ``pdf`` or ``svg``; ``dpi``: dots per inch of a PNG (and of the
    rasters inside a PDF / SVG); ``width``: figure width [in] (None: each figure's own, or
    with ``paper`` a column, 3.5 in, and the text width, 7.16 in, for the shock figures);
    ``paper``: 8 pt serif fonts, thin lines, no titles, tight margins.
    """

    fmt: str = "png"
    dpi: int = 120
    width: float | None = None
    paper: bool = False

    def __post_init__(self) -> None:
        if self.fmt not in FORMATS:
            raise ValueError(f"format {self.fmt!r}: one of {', '.join(FORMATS)}")
        if not 20 <= self.dpi <= 1200:
            raise ValueError(f"dpi = {self.dpi}: must be from 20 to 1200")
        if self.width is not None and not 1.0 <= self.width <= 40.0:
            raise ValueError(f"width = {self.width:g}: must be from 1 to 40 in")

    def size(self, w: float, h: float, wide: bool = False) -> tuple[float, float]:
        """The figure size [in] of a figure designed at ``w`` x ``h`` in (height scaled)."""
        target = self.width or ((TEXT_WIDTH if wide else COLUMN_WIDTH) if self.paper else w)
        return target, h * target / w

    def rc(self) -> dict:
        return dict(_PAPER_RC) if self.paper else {}


def _save(plt, fig, path: Path, style: FigureStyle) -> None:
    """Write ``fig`` at ``path`` (tight margins) and close it."""
    fig.savefig(path, dpi=style.dpi, bbox_inches="tight", pad_inches=0.02 if style.paper else 0.05)
    plt.close(fig)


def _titled(title: str | None, text: str) -> str:
    return text if title is None else f"{title}: {text}"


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
    ``meta`` (the metrics document; empty when the folder has none), ``scenario_text`` and
    ``obstacles`` (the static obstacles of ``obstacles.json`` as a
    :class:`shoal.world.obstacles.ObstacleWorld`, or None).
    Columns are read as numpy arrays (no Python objects per row); ``log``, when given, gets
    a line saying what is read, for runs large enough to take a while.
    """
    from shoal.sim.recording import read_table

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
    metrics = run_dir / "metrics.json"  # a folder whose metrics went missing still plots
    meta = json.loads(metrics.read_text()) if metrics.is_file() else {}
    scen = (run_dir / "scenario.yaml").read_text() if (run_dir / "scenario.yaml").exists() else ""
    obstacles = None
    if (run_dir / "obstacles.json").is_file():
        from shoal.world.obstacles import ObstacleWorld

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


def _set_title(ax, title: str | None, text: str) -> None:
    """A title ``name: text``; none in the paper style (``title`` None: the caption says it)."""
    if title is not None:
        ax.set_title(f"{title}: {text}")


def _positions(plt, run: dict, title: str | None, path: Path, style: FigureStyle) -> None:
    """x-y paths: every agent's up to :data:`MANY_AGENTS` agents; beyond, where the swarm
    was (a log-scaled density of every recorded position) with :data:`SAMPLED_TRACKS`
    evenly chosen agents' paths on top. Markers every ~10 s."""
    from matplotlib.colors import LogNorm

    t, pos, ipos = run["times"], run["positions"], run["interferers"]
    n = pos.shape[1]
    many = n > MANY_AGENTS
    fig, ax = plt.subplots(figsize=style.size(6.5, 5.5), layout="constrained")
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
                ax.annotate(text, p, fontsize="x-small", xytext=(3, 3), textcoords="offset points")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_aspect("equal", adjustable="datalim")
    _set_title(
        ax, title,
        f"positions (markers every {every * (t[1] - t[0]) if len(t) > 1 else 0:.0f} s)",
    )  # fmt: skip
    ax.legend(loc="best", fontsize="small")
    ax.grid(alpha=0.3)
    _save(plt, fig, path, style)


def _bands(ax, t: np.ndarray, values: np.ndarray, color: str, what: str) -> None:
    """The spread of ``values`` (K, N) over its second axis at each time: min-max, 10-90 %
    and 25-75 % bands and the median (one line per agent is unreadable beyond a few)."""
    q = np.nanpercentile(values, [0, 10, 25, 50, 75, 90, 100], axis=1)
    ax.fill_between(t, q[0], q[6], color=color, alpha=0.12, lw=0, label=f"{what}: min-max")
    ax.fill_between(t, q[1], q[5], color=color, alpha=0.22, lw=0, label="10-90 %")
    ax.fill_between(t, q[2], q[4], color=color, alpha=0.4, lw=0, label="25-75 %")
    ax.plot(t, q[3], color=color, lw=1.0, label="median")


#: The summary lines of the distance figures: a style of their own, never a colour of the
#: per-agent or per-pair lines (those are muted, thin and never black).
SUMMARY_STYLES = {
    "minimum": {"color": "black", "ls": "-", "lw": 1.6},
    "mean": {"color": "black", "ls": (0, (4, 2)), "lw": 1.2},
}
#: The per-agent / per-pair lines: muted colours without black.
_MUTED = ["#7aa6c2", "#e6a26b", "#8fbf8f", "#c99ac9", "#b0a27c", "#9fb7d6"]


def _summary(ax, t, dmin, dmean) -> None:
    for name, values in (("minimum", dmin), ("mean", dmean)):
        ax.plot(t, values, label=name, zorder=4, **SUMMARY_STYLES[name])


def _interferer_distance(
    plt, run: dict, th: dict, title: str | None, path: Path, style: FigureStyle
) -> None:
    t, pos, ipos = run["times"], run["positions"], run["interferers"]
    if ipos.shape[1] == 0:
        return
    d = np.full(pos.shape[:2], np.inf)
    for r in range(ipos.shape[1]):  # one interferer at a time: memory (K, N), not (K, N, M, 3)
        d = np.minimum(d, np.linalg.norm(pos - ipos[:, None, r, :], axis=2))
    n = d.shape[1]
    fig, (top, bottom) = plt.subplots(
        2, 1, figsize=style.size(7, 6), sharex=True, layout="constrained"
    )
    if n <= MAX_PAIRS_AGENTS:
        for j in range(n):
            top.plot(t, d[:, j], lw=0.8, color=_MUTED[j % len(_MUTED)],
                     label=f"UAV {j}" if n <= 6 else None)  # fmt: skip
        _set_title(top, title, "distance of each swarm UAV to the nearest interferer")
    else:
        _bands(top, t, d, "tab:blue", f"{n} UAVs")
        _set_title(top, title, f"distance of the {n} swarm UAVs to the nearest interferer")
    _summary(bottom, t, d.min(axis=1), d.mean(axis=1))
    for ax in (top, bottom):
        if th["d_e1"] is not None:
            ax.axhline(th["d_e1"], color="gray", ls="--", lw=0.8, label="d_E1")
            ax.axhline(th["d_e2"], color="gray", ls=":", lw=0.8, label="d_E2")
        ax.set_ylabel("distance [m]")
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize="small", ncol=2 if n > MAX_PAIRS_AGENTS else 1)
    bottom.set_xlabel("time [s]")
    _save(plt, fig, path, style)


#: Up to this many agents the pair-distance figure draws one line per pair (6 pairs); beyond,
#: the spread over the pairs (up to MAX_PAIRS_AGENTS) or over each UAV's nearest neighbour.
PAIR_LINES_AGENTS = 4


def _agent_distance(
    plt, run: dict, th: dict, title: str | None, path: Path, style: FigureStyle
) -> None:
    t, pos = run["times"], run["positions"]
    n = pos.shape[1]
    if n < 2:
        return
    fig, ax = plt.subplots(figsize=style.size(7, 4), layout="constrained")
    if n <= MAX_PAIRS_AGENTS:
        iu, ju = np.triu_indices(n, 1)
        d = np.linalg.norm(pos[:, iu] - pos[:, ju], axis=2)
        if n <= PAIR_LINES_AGENTS:
            for p in range(d.shape[1]):
                ax.plot(t, d[:, p], lw=0.8, color=_MUTED[p % len(_MUTED)],
                        label=f"UAV {iu[p]}-{ju[p]}")  # fmt: skip
        else:
            _bands(ax, t, d, "tab:blue", f"{d.shape[1]} pairs")
        dmin, dmean = d.min(axis=1), d.mean(axis=1)
        kind = "every pair"
    else:
        from scipy.spatial import cKDTree

        nn = np.array([cKDTree(p).query(p, k=2)[0][:, 1] for p in pos])
        _bands(ax, t, nn, "tab:blue", f"{n} UAVs")
        dmin, dmean = nn.min(axis=1), nn.mean(axis=1)
        kind = "each UAV's nearest neighbour"
    _summary(ax, t, dmin, dmean)
    if th["body_radius"] is not None:
        ax.axhline(2 * th["body_radius"], color="tab:red", ls=":", lw=1.0, label="collision")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("distance [m]")
    _set_title(ax, title, f"distances between swarm UAVs ({kind})")
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize="small", ncol=2 if n > PAIR_LINES_AGENTS else 1)
    _save(plt, fig, path, style)


def mode_bands(
    modes: np.ndarray, rows: int = MODE_ROWS, bins: int = MODE_BINS
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The share of each mode per band and time bin, for ``modes.png``.

    ``modes`` (K, N) int8. Up to ``rows`` agents one band each, in id order; beyond, the
    agents sorted by their first alarm (first step not Normal; never alarmed last) and cut
    into ``rows`` groups of about equal size. Time is cut into at most ``bins`` bins of
    about equal length. Returns ``share`` (3, bands, bins) (Normal, Active, Passive: the
    share of the band's agent-steps in that mode, summing to 1), ``edges`` (bins + 1,) step
    indices of the bins, and ``order`` (N,) the agents in band order.
    """
    k, n = modes.shape
    if n <= rows:
        order = np.arange(n)
    else:
        alarmed = modes != 0
        first = np.where(alarmed.any(axis=0), alarmed.argmax(axis=0), k)
        order = np.argsort(first, kind="stable")
    groups = np.linspace(0, n, min(n, rows) + 1).round().astype(int)
    edges = np.linspace(0, k, min(k, bins) + 1).round().astype(int)
    m = modes[:, order]
    size = np.diff(edges)[None, :] * np.diff(groups)[:, None]
    share = np.empty((3, len(groups) - 1, len(edges) - 1))
    for mode in range(3):
        c = (m == mode).astype(np.int64)
        per = np.add.reduceat(np.add.reduceat(c, edges[:-1], axis=0), groups[:-1], axis=1)
        share[mode] = per.T / size
    return share, edges, order


def _modes(plt, run: dict, title: str | None, path: Path, style: FigureStyle) -> None:
    """A band per agent (or group) over time, each band stacked by the share of each mode in
    a time bin (:func:`mode_bands`); below, the agents per mode (mean per bin, stacked)."""
    from matplotlib.colors import to_rgb
    from matplotlib.patches import Patch

    t, modes = run["times"], run["modes"]
    k, n = modes.shape
    share, edges, _ = mode_bands(modes)
    bands, nbins = share.shape[1:]
    # pixel rows per band: the shares stacked in tenths, and (up to 20 bands) a white gap row
    gap = 1 if bands <= 20 else 0
    sub = 9 + gap
    frac = (np.arange(9) + 0.5) / 9
    cum = np.cumsum(share, axis=0)  # (3, bands, bins)
    which = (frac[None, :, None, None] > cum[:, None]).sum(axis=0)  # (9, bands, bins)
    rgb = np.array([to_rgb(MODE_COLORS[m]) for m in range(3)])
    image = np.ones((bands, sub, nbins, 3))
    image[:, :9] = rgb[np.clip(which, 0, 2)].transpose(1, 0, 2, 3)
    image = image.reshape(bands * sub, nbins, 3)
    tb = np.append(t, t[-1] + (t[-1] - t[-2] if k > 1 else 1.0))  # each step's start and end
    lo, hi = float(tb[0]), float(tb[-1])
    h_bands = min(4.0, 0.6 + 0.09 * bands)
    fig, (top, bottom) = plt.subplots(
        2, 1, figsize=style.size(7, h_bands + 1.8), sharex=True, layout="constrained",
        gridspec_kw={"height_ratios": [h_bands, 1.6]},
    )  # fmt: skip
    top.imshow(image, aspect="auto", interpolation="nearest", extent=(lo, hi, bands, 0))
    if n <= MODE_ROWS:
        top.set_ylabel("agent")
        ticks = np.arange(n) if n <= 12 else np.arange(0, n, 10 if n > 25 else 5)
        top.set_yticks(ticks + 0.45, [str(j) for j in ticks])
    else:
        top.set_ylabel(f"agents, {bands} groups\nby first alarm")
        top.set_yticks([0, bands], ["first", "last"])
    _set_title(top, title, "evasive modes (share of each mode per time bin)")
    centres = (tb[edges[:-1]] + tb[edges[1:]]) / 2
    counts = share.sum(axis=1) * n / bands if n > MODE_ROWS else share.sum(axis=1)
    bottom.stackplot(centres, counts, colors=[MODE_COLORS[m] for m in range(3)], step=None, lw=0)
    bottom.set_xlim(lo, hi)
    bottom.set_ylim(0, n)
    from matplotlib.ticker import MaxNLocator

    bottom.yaxis.set_major_locator(MaxNLocator(integer=True, nbins=4))
    bottom.set_ylabel("agents")
    bottom.set_xlabel("time [s]")
    bottom.grid(alpha=0.3)
    fig.legend(
        handles=[Patch(color=MODE_COLORS[m], label=MODE_NAMES[m]) for m in range(3)],
        loc="outside lower center", ncol=3, fontsize="small",
    )  # fmt: skip
    _save(plt, fig, path, style)


def _spread_frames(counts: np.ndarray, first: int, last: int, rising: bool) -> list[int]:
    """Snapshot steps from ``first`` to ``last`` (up to four): the two in between are the
    first where ``counts`` (alarmed agents per step) has gone a third and two thirds of its
    way (``rising``: up; else down), so each shows the spread under way, however long a lull
    lies between the start and the end."""
    c0, c1 = counts[first], counts[last]
    frames = [first]
    for j in (1, 2):
        goal = c0 + (c1 - c0) * j / 3
        seg = counts[first : last + 1]
        hit = np.nonzero(seg >= goal if rising else seg <= goal)[0]
        frames.append(first + int(hit[0]) if len(hit) else round(first + (last - first) * j / 3))
    frames.append(last)
    if len(set(frames)) < 4:  # a fast spread: fill in with steps while it is under way
        lo, hi = sorted((c0, c1))
        for k in np.linspace(first, last, 4).round().astype(int):
            if lo < counts[k] < hi and len(set(frames)) < 4:
                frames.append(int(k))
    return sorted(set(frames))


def shock_snapshots(run: dict) -> dict[str, list[int]]:
    """Indices of the four snapshots of the alarm and the all-clear episodes.

    Alarm: from the first step with an Active agent to the first step with every agent
    alarmed (Active or Passive; without one, the step with the most alarmed after it).
    Clear: from the first step after it with no Active agent to the first step with every
    agent Normal. The middle two snapshots are the first steps where the count of alarmed
    agents has gone a third and two thirds of its way (:func:`_spread_frames`), not evenly
    spaced times: an alarm that dies out and starts again (a forest's poles hiding the
    interferer) would put those in the lull, every agent Normal. Missing episodes give empty
    lists.
    """
    modes = run["modes"]
    out: dict[str, list[int]] = {"alarm": [], "clear": []}
    active = np.nonzero((modes == 1).any(axis=1))[0]
    if not len(active):
        return out
    k = len(modes)
    steps = np.arange(k)
    alarmed_count = (modes != 0).sum(axis=1)
    a0 = int(active[0])
    full = np.nonzero((alarmed_count == modes.shape[1]) & (steps >= a0))[0]
    a1 = int(full[0]) if len(full) else a0 + int(np.argmax(alarmed_count[a0:]))
    if a1 == a0:
        a1 = min(a0 + 3, k - 1)
    out["alarm"] = _spread_frames(alarmed_count, a0, a1, rising=True)
    calm = np.nonzero(~(modes == 1).any(axis=1) & (steps > a1))[0]
    if len(calm):
        c0 = int(calm[0])
        normal = np.nonzero((modes == 0).all(axis=1) & (steps >= c0))[0]
        c1 = int(normal[0]) if len(normal) else min(c0 + 3, k - 1)
        out["clear"] = _spread_frames(alarmed_count, c0, c1, rising=False)
    return out


def _shock(
    plt, run: dict, frames: list[int], what: str, title: str | None, path: Path,
    style: FigureStyle,
) -> None:  # fmt: skip
    """The snapshots coloured by mode: a top view (x-y); for a 3-D group (more than 1 m of
    altitude spread) also a side view (x-z) below it. Within a view the agents are drawn
    from the far side to the near one (depth order), with a dark rim, so a ball stays
    readable; the interferer is drawn on top. Each panel's height follows the extent it
    shows (equal axes), so the figure has no blank margins."""
    if not frames:
        return
    pos, modes, t, ipos = run["positions"], run["modes"], run["times"], run["interferers"]
    solid = np.ptp(pos[frames[0], :, 2]) > 1.0 if pos.shape[1] else False
    views = [(0, 1, 2, "y [m]"), (0, 2, 1, "z [m]")] if solid else [(0, 1, 2, "y [m]")]
    n = pos.shape[1]
    k0 = frames[0]
    every = np.concatenate([pos[frames].reshape(-1, 3), ipos[frames].reshape(-1, 3)])
    lo, hi = every.min(axis=0) - 2, every.max(axis=0) + 2
    panel = 3.0
    heights = [panel * float(np.clip((hi[b] - lo[b]) / (hi[a] - lo[a]), 0.25, 1.5))
               for a, b, _, _ in views]  # fmt: skip
    fig, axes = plt.subplots(
        len(views), len(frames),
        figsize=style.size(panel * len(frames) + 1.1, sum(heights) + 0.7, wide=True),
        squeeze=False, layout="constrained", gridspec_kw={"height_ratios": heights},
    )  # fmt: skip
    size = 22.0 if n <= 100 else max(1.5, 22.0 * (100 / n) ** 0.5)  # dots, not a blob
    if style.paper:
        size *= 0.4
    rim = 0.4 if n <= 100 else 0.0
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
                    s=50 if not style.paper else 20,
                    marker="x",
                    color=INTERFERER,
                    label="interferer" if (k == k0 and row == 0) else None,
                )
            ax.set_xlim(lo[a], hi[a])
            ax.set_ylim(lo[b], hi[b])
            ax.set_aspect("equal", adjustable="box")
            if row == 0:
                ax.set_title(f"step +{k - k0} (t = {t[k]:.1f} s)", fontsize="medium")
            if row == len(views) - 1:
                ax.set_xlabel("x [m]")
            ax.grid(alpha=0.3)
        view = "top view" if row == 0 else "side view"
        axes[row][0].set_ylabel(f"{view}: {ylabel}" if solid else ylabel)
    # outside the axes, at the right: it never covers a panel or an axis label
    fig.legend(loc="outside right upper", fontsize="small")
    if title is not None:
        fig.suptitle(f"{title}: shock propagation ({what})")
    _save(plt, fig, path, style)


#: The figures of :func:`plot_run`, in order.
FIGURES = (
    "positions",
    "interferer_distance",
    "agent_distance",
    "modes",
    "shock_alarm",
    "shock_clear",
)


def plot_run(
    run_dir: str | Path,
    out_dir: str | Path | None = None,
    log: Callable[[str], None] | None = None,
    style: FigureStyle | None = None,
) -> list[Path]:
    """Draw every figure of ``run_dir`` into ``out_dir`` (default: the run folder itself)
    in ``style`` (default: PNG at 120 dpi); ``log`` gets a line when a large run is read.
    The titles of a run that did not complete say how far it went
    (:func:`shoal.sim.runs.stop_note`). Returns the files written."""
    from shoal.sim.runs import stop_note

    style = style or FigureStyle()
    run_dir = Path(run_dir)
    out = Path(out_dir) if out_dir is not None else run_dir
    out.mkdir(parents=True, exist_ok=True)
    plt = _mpl()
    run = load_run(run_dir, log=log)
    th = _scenario_thresholds(run_dir)
    note = stop_note(run_dir)  # a stopped run's figures say so
    title = None if style.paper else th["name"] + ("" if note is None else f" ({note})")
    ext = f".{style.fmt}"
    written = []
    with plt.rc_context(style.rc()):
        _positions(plt, run, title, out / f"positions{ext}", style)
        _interferer_distance(plt, run, th, title, out / f"interferer_distance{ext}", style)
        _agent_distance(plt, run, th, title, out / f"agent_distance{ext}", style)
        _modes(plt, run, title, out / f"modes{ext}", style)
        frames = shock_snapshots(run)
        _shock(plt, run, frames["alarm"], "alarm", title, out / f"shock_alarm{ext}", style)
        _shock(plt, run, frames["clear"], "all-clear", title, out / f"shock_clear{ext}", style)
    for name in FIGURES:
        if (out / f"{name}{ext}").exists():
            written.append(out / f"{name}{ext}")
    return written
