"""``shoal reproduce``: every experiment of the paper's section 5, side by side with the paper.

For each experiment it runs the shipped scenario over K seeds (``--seeds``), draws the
paper-style figures of the first seed (:mod:`shoal.plots`), and writes ``report.md`` and
``report.html``: for each experiment, a description of the paper's figure beside shoal's, and a
table of every published number beside shoal's mean and spread over the seeds; then the timing
table t_s, t_d, t_e, t_ed, t_ds of the three Gazebo-like cases.

Every number in the report is computed from the runs made here; nothing is stored.

The shipped Gazebo-like scenarios are noise-free and start from fixed positions, so their seeds
give identical runs (spread 0); the extra experiment ``evasion-uvdar`` repeats ``evasion`` with
UVDAR-like sensing errors (range 10 %, lateral 1.2 %, 5 % dropout), where the seeds
matter.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from shoal.plots import load_run, plot_run, shock_snapshots
from shoal.runs import completed_run
from shoal.scenario import load_scenario
from shoal.simulate import run

__all__ = ["EXPERIMENTS", "Experiment", "derived_quantities", "reproduce"]

UVDAR_NOISE = [
    "sensing.neighbors.noise.range_fraction=0.1",
    "sensing.neighbors.noise.lateral_fraction=0.012",
    "sensing.neighbors.dropout=0.05",
    "sensing.interferers.noise.range_fraction=0.1",
    "sensing.interferers.noise.lateral_fraction=0.012",
    "sensing.interferers.dropout=0.05",
    "controller.estimator.measurement_noise=0.3",
    "controller.estimator.process_noise=0.5",
]


@dataclass(frozen=True)
class Experiment:
    key: str
    scenario: str
    title: str
    section: str
    paper_figure: str
    #: (label, paper value or None, key in derived_quantities, unit)
    rows: list[tuple[str, float | str | None, str, str]]
    overrides: list[str] = field(default_factory=list)


_TIMING = [
    ("t_s", None, "t_s", "s"),
    ("t_d", None, "t_d", "s"),
    ("t_e", None, "t_e", "s"),
    ("t_ed", None, "t_ed", "s"),
    ("t_ds", None, "t_ds", "s"),
]


_SHOCK_ROWS: list[tuple[str, float | str | None, str, str]] = [
    ("mean nearest-neighbour distance", 2.89, "nn_mean", "m"),
    ("minimum nearest-neighbour distance", 2.45, "nn_min", "m"),
    ("maximum nearest-neighbour distance", 3.46, "nn_max", "m"),
    (
        "steps until all agents are alarmed: hops after the detection step",
        5,
        "alarm_steps",
        "steps",
    ),
    (
        "steps until all agents are alarmed: detection step counted",
        5,
        "alarm_steps_inclusive",
        "steps",
    ),
    ("steps until all are Normal again: hops after the first all-clear", 5, "clear_steps", "steps"),
    (
        "steps until all are Normal again: first all-clear step counted",
        5,
        "clear_steps_inclusive",
        "steps",
    ),
    ("radio-graph eccentricity of the first detector", None, "origin_hops", "hops"),
    ("lowest agent altitude (settled, frozen)", None, "min_altitude", "m"),
]


def _timing(values: dict[str, float | None]) -> list[tuple[str, float | str | None, str, str]]:
    return [(k, values.get(k, "X"), key, u) for k, _, key, u in _TIMING]


EXPERIMENTS: list[Experiment] = [
    Experiment(
        key="shock50",
        scenario="shock50",
        title="Kinematic simulation: shock propagation in 50 agents",
        section="5.1 (Matlab simulations), figures shockProp and shockBackProp",
        paper_figure=(
            "Four snapshots of 50 frozen agents that settled into a shape similar to a sphere: "
            "the alarm spreads from the agent that detects the interferer, one hop (neighbours "
            "within 5 m) per simulation step, and all are alarmed after 5 steps; once the "
            "interferer is at a safe distance, the all-clear spreads the same way and all are "
            "Normal after 5 steps."
        ),
        rows=_SHOCK_ROWS,
    ),
    Experiment(
        key="shock50-planar",
        scenario="shock50-planar",
        title="Kinematic simulation: shock propagation in 50 agents in the plane (variant)",
        section="5.1, the same experiment with the group settled in a plane",
        paper_figure=(
            "Not in the paper as such: its group is a ball (experiment shock50); here the "
            "same 50 agents settle into a disc, so the far side is more hops away."
        ),
        rows=_SHOCK_ROWS,
    ),
    Experiment(
        key="no-evasion",
        scenario="no-evasion",
        title="Gazebo-like simulation without evasive behaviour",
        section="5.2, figures withoutEvasiveBehavior*",
        paper_figure=(
            "The swarm flocks around the interferer, which acts like another swarm member; the "
            "swarm-interferer distance first diminishes, then stabilises at about 3 m; the "
            "minimum distance between UAVs drops to about 1 m."
        ),
        rows=[
            *_timing({"t_s": 11.352, "t_d": 14.268, "t_ds": 2.916}),
            ("settled swarm-interferer distance (mean, last 10 s)", 3.0, "settled_mean", "m"),
            ("minimum inter-UAV distance", 1.0, "min_agent_distance", "m"),
            ("swarm escapes (mean distance at end > d_E1)", "no", "escaped", ""),
            ("interferer between two UAVs (share of time)", None, "between_share", ""),
            ("largest inter-UAV distance", None, "max_agent_distance", "m"),
        ],
    ),
    Experiment(
        key="enlarged-detection",
        scenario="enlarged-detection",
        title="Gazebo-like simulation without evasion, enlarged detection range",
        section="5.3, figures withoutEvasiveBehavior*EnlargedDetectionRange",
        paper_figure=(
            "Movement similar to the previous case, with larger distances to the interferer, "
            "but no escape; the distances between UAVs grow because the interferer divides "
            "the swarm into two subgroups (figure at t = 30 s)."
        ),
        rows=[
            *_timing({"t_s": 11.768, "t_d": 13.640, "t_ds": 1.872}),
            ("settled swarm-interferer distance (mean, last 10 s)", "> 3", "settled_mean", "m"),
            ("swarm escapes (mean distance at end > d_E1)", "no", "escaped", ""),
            ("interferer between two UAVs (share of time)", "> 0", "between_share", ""),
            ("subgroups (most at any time, cuts removed)", ">= 2", "max_subgroups", ""),
            ("first time the swarm is split", "30 (figure)", "split_start", "s"),
            ("largest inter-UAV distance", "grows", "max_agent_distance", "m"),
        ],
    ),
    Experiment(
        key="evasion",
        scenario="evasion",
        title="Gazebo-like simulation with fast collective evasion",
        section="5.4, figures withEvasiveBehavior*",
        paper_figure=(
            "The swarm escapes from the interferer in a compact formation; the swarm-interferer "
            "distance first slightly diminishes, then stays above 5 m, and once the interferer "
            "stops it grows again and stabilises above d_E1; inter-UAV distances stay safe."
        ),
        rows=[
            *_timing({"t_s": 20.700, "t_d": 21.600, "t_e": 21.752, "t_ed": 0.152, "t_ds": 0.900}),
            ("minimum swarm-interferer distance", "> 5", "min_interferer_distance", "m"),
            ("settled swarm-interferer distance (mean, last 10 s)", "> 8", "settled_mean", "m"),
            ("minimum inter-UAV distance", "> 2", "min_agent_distance", "m"),
            ("connected groups (most at any time)", 1, "max_groups", ""),
        ],
    ),
    Experiment(
        key="evasion-uvdar",
        scenario="evasion",
        title="Evasion with UVDAR-like sensing errors (shoal addition)",
        section="5.4 conditions with the UVDAR sensor errors of docs/open-points.md",
        paper_figure=(
            "Not in the paper as such: its Gazebo runs used the simulated UVDAR; this repeats "
            "the evasion case with range 10 %, lateral 1.2 % errors and 5 % dropout."
        ),
        rows=[
            *_timing({"t_s": 20.700, "t_d": 21.600, "t_e": 21.752, "t_ed": 0.152, "t_ds": 0.900}),
            ("minimum swarm-interferer distance", "> 5", "min_interferer_distance", "m"),
            ("minimum inter-UAV distance", "> 2", "min_agent_distance", "m"),
            ("connected groups (most at any time)", 1, "max_groups", ""),
        ],
        overrides=UVDAR_NOISE,
    ),
]


def between_share(pos: np.ndarray, ipos: np.ndarray, reach: float) -> float:
    """Share of recorded steps at which an interferer stands between two agents.

    "Between" is the Gabriel-graph test: the interferer lies inside the circle (x-y) whose
    diameter is the segment joining two agents closer than ``reach`` (m) to each other, so
    it cuts the link between them. ``pos`` (K, N, 3), ``ipos`` (K, M, 3).
    """
    n = pos.shape[1]
    if n < 2 or ipos.shape[1] == 0:
        return 0.0
    iu, ju = np.triu_indices(n, 1)
    a, b = pos[:, iu, :2], pos[:, ju, :2]  # (K, P, 2)
    mid, half = (a + b) / 2, np.linalg.norm(a - b, axis=2) / 2
    d = np.linalg.norm(mid[:, :, None, :] - ipos[:, None, :, :2], axis=3).min(axis=2)
    cut = (d < half) & (2 * half < reach)
    return float(cut.any(axis=1).mean())


def subgroups(pos: np.ndarray, ipos: np.ndarray, reach: float) -> np.ndarray:
    """Number of subgroups of the swarm at each recorded step, the interferers' cuts removed.

    The agents are linked when closer than ``reach`` (m, the neighbour radius) and no
    interferer stands between them (the Gabriel test of :func:`between_share`: it lies inside
    the x-y circle whose diameter is the pair's segment); a subgroup is a connected component
    of that graph, an isolated agent one of its own. Without interferers this is the
    ``groups`` series of the run metrics. ``pos`` (K, N, 3) m, ``ipos`` (K, M, 3) m; returns
    (K,) int.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    k, n = pos.shape[:2]
    out = np.ones(k, dtype=np.int64) if n else np.zeros(k, dtype=np.int64)
    if n < 2:
        return out
    iu, ju = np.triu_indices(n, 1)
    for step in range(k):
        a, b = pos[step, iu], pos[step, ju]
        link = np.linalg.norm(a - b, axis=1) < reach
        if ipos.shape[1]:
            mid, half = (a[:, :2] + b[:, :2]) / 2, np.linalg.norm(a[:, :2] - b[:, :2], axis=1) / 2
            d = np.linalg.norm(mid[:, None, :] - ipos[step, None, :, :2], axis=2).min(axis=1)
            link &= ~(d < half)
        graph = coo_matrix((np.ones(int(link.sum())), (iu[link], ju[link])), shape=(n, n))
        out[step] = connected_components(graph, directed=False)[0]
    return out


def derived_quantities(
    run_dir: Path, metrics: dict[str, Any], d_e1: float, reach: float = 8.0
) -> dict[str, Any]:
    """The quantities the report compares, from one run folder and its metrics.

    ``d_e1`` (m) decides "escaped"; ``reach`` (m, the neighbour radius) which agent pairs are
    linked for :func:`between_share`.
    """
    data = load_run(run_dir)
    pos, ipos, t, modes = data["positions"], data["interferers"], data["times"], data["modes"]
    out = dict(metrics)
    n = pos.shape[1]
    if n >= 2:
        from scipy.spatial import cKDTree

        nn = cKDTree(pos[0]).query(pos[0], k=2)[0][:, 1]
        out.update(nn_mean=float(nn.mean()), nn_min=float(nn.min()), nn_max=float(nn.max()))
        out["min_altitude"] = float(pos[0, :, 2].min())
        iu, ju = np.triu_indices(n, 1)
        if n <= 60:
            out["max_agent_distance"] = float(np.linalg.norm(pos[:, iu] - pos[:, ju], axis=2).max())
    if ipos.shape[1]:
        d = np.linalg.norm(pos[:, :, None] - ipos[:, None], axis=3).min(axis=2)
        last = t >= t[-1] - 10.0
        out["settled_mean"] = float(d[last].mean())
        out["escaped"] = "yes" if out["settled_mean"] > d_e1 else "no"
        out["between_share"] = between_share(pos, ipos, reach)
        if n <= 60:
            groups = subgroups(pos, ipos, reach)
            out["max_subgroups"] = int(groups.max())
            split = np.nonzero(groups >= 2)[0]
            out["split_start"] = float(t[split[0]]) if len(split) else None
            out["split_seconds"] = float(len(split) * (t[1] - t[0])) if len(t) > 1 else 0.0
    frames = shock_snapshots(data)
    if frames["alarm"]:
        import yaml
        from scipy.sparse.csgraph import shortest_path
        from scipy.spatial import distance_matrix

        radio = (
            yaml.safe_load(data["scenario_text"]).get("radio", {}) if data["scenario_text"] else {}
        )
        rng = radio.get("range") or 8.0
        k0 = frames["alarm"][0]
        adj = distance_matrix(pos[k0], pos[k0]) <= rng
        np.fill_diagonal(adj, False)
        hops = shortest_path(adj.astype(float), unweighted=True)
        origins = np.nonzero(modes[k0] == 1)[0]
        ecc = hops[origins].min(axis=0).max()
        out["origin_hops"] = None if math.isinf(ecc) else int(ecc)
    return out


def _stats(values: list[Any]) -> str:
    nums = [v for v in values if isinstance(v, int | float) and not isinstance(v, bool)]
    nums = [v for v in nums if v is not None and math.isfinite(v)]
    if not values or all(v is None for v in values):
        return "-"
    if not nums:
        uniq = sorted({str(v) for v in values})
        return "/".join(uniq)
    mean = float(np.mean(nums))
    missing = len(values) - len(nums)
    ints = all(isinstance(v, int) for v in nums)
    fmt = (lambda x: f"{x:.1f}") if ints else (lambda x: f"{x:.3f}")
    text = fmt(mean) if len(set(nums)) == 1 else f"{fmt(mean)} ± {fmt(float(np.std(nums)))}"
    return text + (f" ({missing} undefined)" if missing else "")


def _paper(value: float | str | None) -> str:
    if value is None:
        return "-"
    return str(value)


def reproduce(
    out_dir: str | Path,
    seeds: int = 3,
    duration_scale: float = 1.0,
    experiments: list[str] | None = None,
    log: Callable[[str], None] = print,
) -> Path:
    """Run the experiments and write the report folder; returns the path of report.md.

    ``duration_scale`` < 1 shortens every run (for smoke tests); ``experiments`` picks a
    subset by key. A re-run reuses the run folders that finished (``metrics.json`` with
    ``status: complete`` for the same resolved scenario), so an interrupted reproduction
    resumes where it stopped.
    """
    if seeds < 1:
        raise ValueError(f"--seeds = {seeds}: must be >= 1")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    chosen = [e for e in EXPERIMENTS if experiments is None or e.key in experiments]
    unknown = set(experiments or []) - {e.key for e in EXPERIMENTS}
    if unknown:
        raise ValueError(
            f"unknown experiment(s) {sorted(unknown)}; known: {[e.key for e in EXPERIMENTS]}"
        )
    results: dict[str, list[dict[str, Any]]] = {}
    figures: dict[str, list[Path]] = {}
    for exp in chosen:
        results[exp.key] = []
        for seed in range(seeds):
            base = load_scenario(exp.scenario, exp.overrides)
            over = [*exp.overrides, f"seed={seed}"]
            if duration_scale != 1.0:
                over.append(f"duration={base.duration * duration_scale:g}")
                if base.swarm.settle:
                    over.append(f"swarm.settle={base.swarm.settle * duration_scale:g}")
            sc = load_scenario(exp.scenario, over)
            run_dir = out / exp.key / f"seed-{seed}"
            metrics = completed_run(run_dir, sc)
            if metrics is None:
                log(f"running {exp.key} seed {seed} ...")
                metrics = run(sc, run_dir).metrics
            results[exp.key].append(
                derived_quantities(
                    run_dir, metrics, sc.params.escape.d_e1, sc.params.neighbor_radius
                )
            )
        figures[exp.key] = plot_run(out / exp.key / "seed-0", out / exp.key)
    path = out / "report.md"
    path.write_text(_report(chosen, results, figures, out, seeds))
    _html(path)
    log(f"report: {path}")
    return path


def _report(chosen, results, figures, out: Path, seeds: int) -> str:
    from shoal import __version__

    lines = [
        "# shoal reproduction of Novák et al. (2021), section 5",
        "",
        f"shoal {__version__}; {seeds} seed(s) per experiment; every shoal number below is "
        "computed from the runs in this folder (mean ± standard deviation over the seeds).",
        "",
    ]
    for exp in chosen:
        res = results[exp.key]
        lines += [f"## {exp.title}", "", f"Paper: section {exp.section}.", ""]
        lines += [f"**Paper's figure.** {exp.paper_figure}", ""]
        lines += ["**shoal's figures** (seed 0):", ""]
        for fig in figures[exp.key]:
            lines.append(f"![{fig.stem}]({fig.relative_to(out).as_posix()})")
            lines.append("")
        lines += ["| quantity | paper | shoal | unit |", "|---|---|---|---|"]
        for label, paper, key, unit in exp.rows:
            lines.append(
                f"| {label} | {_paper(paper)} | {_stats([r.get(key) for r in res])} | {unit} |"
            )
        lines.append("")
    gazebo = [e for e in chosen if e.key in ("no-evasion", "enlarged-detection", "evasion")]
    if gazebo:
        lines += ["## Timing table (paper table GazeboSimulationsTimes)", ""]
        lines += ["| case | | t_s [s] | t_d [s] | t_e [s] | t_ed [s] | t_ds [s] |"]
        lines += ["|---|---|---|---|---|---|---|"]
        for exp in gazebo:
            paper = {k: p for k, p, _, _ in exp.rows if k in ("t_s", "t_d", "t_e", "t_ed", "t_ds")}
            res = results[exp.key]
            lines.append(
                f"| {exp.key} | paper | "
                + " | ".join(_paper(paper[k]) for k in ("t_s", "t_d", "t_e", "t_ed", "t_ds"))
                + " |"
            )
            lines.append(
                f"| {exp.key} | shoal | "
                + " | ".join(
                    _stats([r.get(k) for r in res]) for k in ("t_s", "t_d", "t_e", "t_ed", "t_ds")
                )
                + " |"
            )
        lines += [
            "",
            "t_s: interferer first within d_E1 of any member (ground truth); t_d: first "
            "control step at which a member's sensing reacts (evasion: perceives it inside "
            "d_E1; baselines: it enters a member's separation force); t_e: all members Active "
            "or Passive; t_ed = t_e - t_d; t_ds = t_d - t_s. Absolute times depend on where "
            "the interferer starts, which the paper does not give; compare t_ed and t_ds.",
            "",
        ]
    return "\n".join(lines)


def _html(md_path: Path) -> None:
    import markdown

    body = markdown.markdown(md_path.read_text(), extensions=["tables"])
    style = (
        "body{font-family:sans-serif;max-width:60em;margin:2em auto;line-height:1.4}"
        "table{border-collapse:collapse}td,th{border:1px solid #999;padding:.2em .5em}"
        "img{max-width:100%}"
    )
    md_path.with_suffix(".html").write_text(
        f"<!doctype html><html><head><meta charset='utf-8'><title>shoal reproduction</title>"
        f"<style>{style}</style></head><body>{body}</body></html>\n"
    )
