"""Whether a run, or a sweep, was unsafe: the one line that says so.

A run is unsafe when two agents touched (``collisions`` > 0, contact onsets at two body
radii) or came closer than the safety distance l (``min_agent_distance`` < l), or when the
interferer caught an agent (``captures`` > 0). :func:`run_warning` turns a run's summary into
one line (how many, the closest pair and when, where to read more) or None when the run was
safe; :func:`sweep_warning` does the same over the runs of a sweep. ``shoal run`` prints the
line after its metrics table and a sweep's report carries it (docs/metrics.md).
:func:`health_warnings` and :func:`sweep_health` give the lines of runs that went wrong
without a contact: an interferer that never came near, an alarm that did not clear, a split.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "closest_pair",
    "health_warnings",
    "never_near",
    "run_warning",
    "stuck_after",
    "sweep_health",
    "sweep_warning",
    "unsafe",
]

#: The metrics documentation, where every quantity of the line is defined.
DOC = "docs/metrics.md"


def unsafe(metrics: dict[str, Any], safety_distance: float) -> bool:
    """Whether the run summary ``metrics`` shows a collision, a pair closer than
    ``safety_distance`` (l, m) or a capture."""
    closest = metrics.get("min_agent_distance")
    return bool(
        (metrics.get("collisions") or 0) > 0
        or (metrics.get("captures") or 0) > 0
        or (closest is not None and closest < safety_distance)
    )


def closest_pair(folder: str | Path | None, timeseries: dict | None = None) -> dict[str, Any]:
    """When (and, where the run folder has the step's states, between which agents) the
    closest pair of a run occurred.

    ``timeseries``: the run's per-step series (``time``, ``step``, ``min_agent_distance``),
    or None to read ``folder/timeseries.parquet``. Returns ``{"time": s, "step": k}`` and,
    when ``folder/agents.parquet`` holds that step, ``"agents": (i, j)``; ``{}`` when
    neither is available.
    """
    import pyarrow.parquet as pq

    series = timeseries
    if series is None and folder is not None and (Path(folder) / "timeseries.parquet").exists():
        table = pq.read_table(
            Path(folder) / "timeseries.parquet", columns=["time", "step", "min_agent_distance"]
        )
        series = {name: table.column(name).to_numpy() for name in table.column_names}
    if series is None or "min_agent_distance" not in series:
        return {}
    d = np.asarray(series["min_agent_distance"], dtype=float)
    if d.size == 0 or np.all(np.isnan(d)):
        return {}
    k = int(np.nanargmin(d))
    out: dict[str, Any] = {"time": float(series["time"][k]), "step": int(series["step"][k])}
    agents = None if folder is None else Path(folder) / "agents.parquet"
    if agents is not None and agents.exists():
        import pyarrow.dataset as ds

        rows = ds.dataset(agents, format="parquet").to_table(
            columns=["agent", "x", "y", "z"], filter=ds.field("step") == out["step"]
        )
        if rows.num_rows >= 2:
            from scipy.spatial import cKDTree

            pos = np.column_stack([rows.column(c).to_numpy() for c in ("x", "y", "z")])
            dist, idx = cKDTree(pos).query(pos, k=2)
            a = int(np.argmin(dist[:, 1]))
            ids = rows.column("agent").to_numpy()
            out["agents"] = tuple(sorted((int(ids[a]), int(ids[idx[a, 1]]))))
    return out


def _count(n: int, what: str) -> str:
    return f"{n:,} {what}{'' if n == 1 else 's'}"


def _capture_detail(metrics: dict[str, Any]) -> str:
    """`` (first at 19.4 s, closest approach 0.62 m)``: when the interferer first caught an
    agent and how close it came, from the run summary; empty when neither is known."""
    first, closest = metrics.get("t_capture"), metrics.get("min_interferer_distance")
    what = [f"first at {first:.1f} s"] if first is not None else []
    what += [f"closest approach {closest:.2f} m"] if closest is not None else []
    return f" ({', '.join(what)})" if what else ""


def run_warning(
    metrics: dict[str, Any],
    safety_distance: float,
    folder: str | Path | None = None,
    timeseries: dict | None = None,
) -> str | None:
    """One line saying that the run was unsafe, or None when it was not (:func:`unsafe`).

    ``metrics``: the run summary; ``safety_distance``: l, m; ``folder``: the run folder
    (named in the line, and read for the closest pair's time and agents); ``timeseries``:
    the per-step series when the run is still in memory. Example::

        UNSAFE: 2,208 collisions, 5,120 pairs inside l = 1 m; closest pair 0.00 m (agents 17
        and 18) at 93.4 s; the per-step series: runs/x/timeseries.parquet (docs/metrics.md)
    """
    if not unsafe(metrics, safety_distance):
        return None
    parts = []
    collisions = int(metrics.get("collisions") or 0)
    parts.append(_count(collisions, "collision") if collisions else "no collision")
    near = metrics.get("near_contacts")
    if near:
        parts.append(f"{_count(int(near), 'pair')} inside l = {safety_distance:g} m")
    captures = int(metrics.get("captures") or 0)
    if captures:
        parts.append(f"{_count(captures, 'capture')} by the interferer{_capture_detail(metrics)}")
    head = "UNSAFE: " + ", ".join(parts)
    closest = metrics.get("min_agent_distance")
    if closest is not None:
        where = closest_pair(folder, timeseries)
        ids = where.get("agents")
        pair = f" (agents {ids[0]} and {ids[1]})" if ids else ""
        when = f" at {where['time']:.1f} s" if "time" in where else ""
        inside = f", inside l = {safety_distance:g} m" if closest < safety_distance else ""
        head += f"; closest pair {closest:.2f} m{pair}{when}{inside}"
    more = (
        f"the per-step series: {Path(folder) / 'timeseries.parquet'} ({DOC})"
        if folder is not None
        else f"see {DOC}"
    )
    return f"{head}; {more}"


def stuck_after(origin_expiry: float) -> float:
    """Seconds of Passive agents without any Active one after which a run's alarm counts as
    stuck: twice ``protocol.origin_expiry``. The protocol's expiry releases a Passive agent at
    most ``origin_expiry`` after the last alarm it heard (docs/protocol.md, rule 8), so a
    swarm that stays Passive twice as long with no detector left has an alarm that did not
    clear (a lost clear under the paper's rules, which have no expiry; forged alarms)."""
    return 2.0 * origin_expiry


def never_near(metrics: dict[str, Any]) -> bool:
    """Whether the run summary ``metrics`` is of a run with an interferer that never came
    within d_E1 of an agent (``t_s`` undefined, ``min_interferer_distance`` defined): its
    evasion metrics measure nothing."""
    return metrics.get("min_interferer_distance") is not None and metrics.get("t_s") is None


def _no_expiry(rules: str | None) -> str:
    """What a stuck alarm's line adds under the ``paper`` protocol rules: they have no expiry."""
    if rules != "paper":
        return ""
    return (
        ", under the paper's protocol rules, which never expire an alarm "
        "(--set protocol.rules=robust adds the expiry)"
    )


def health_warnings(
    metrics: dict[str, Any],
    stuck: float,
    group_radius: float,
    folder: str | Path | None = None,
    d_e1: float | None = None,
    rules: str | None = None,
) -> list[str]:
    """The lines that say a run went wrong without a contact (:func:`run_warning` says
    that): an interferer that never came within d_E1 (``d_e1``, m) of an agent
    (:func:`never_near`), an alarm that did not clear (``passive_without_active_s`` above
    ``stuck`` s; under the ``paper`` protocol ``rules`` the line says that they never expire
    an alarm) and a swarm that ended in more connected groups than it started with (agents
    linked within ``group_radius``, r_B). Each line names its quantity and where its
    per-step series is; an empty list when none happened."""
    where = (
        f"{Path(folder) / 'timeseries.parquet'} ({DOC})" if folder is not None else f"see {DOC}"
    )
    lines = []
    if never_near(metrics):
        radius = f" = {d_e1:g} m" if d_e1 is not None else ""
        lines.append(
            f"NO ENCOUNTER: the interferer never came within d_E1{radius} of an agent (closest "
            f"{metrics['min_interferer_distance']:.2f} m), so t_s is undefined and the evasion "
            f"was not tested (a run too short for it to arrive? --duration); the per-step "
            f"series min_interferer_distance: {where}"
        )
    passive = metrics.get("passive_without_active_s") or 0.0
    if passive > stuck:
        lines.append(
            f"ALARM STUCK: agents stayed Passive for {passive:.1f} s with no agent Active "
            f"(an alarm clears within {stuck:g} s){_no_expiry(rules)}; the per-step series "
            f"n_active, n_passive: {where}"
        )
    start, end = metrics.get("initial_groups"), metrics.get("final_groups")
    if start is not None and end is not None and end > start:
        lines.append(
            f"SPLIT: the swarm ended in {end:,} connected groups ({start:,} at the start; "
            f"agents linked within {group_radius:g} m); the per-step series groups: {where}"
        )
    return lines


#: Most runs a sweep's line names one by one.
NAMED_RUNS = 10


def _which(rows: list[dict[str, Any]]) -> str:
    """``runs 2, 5 and 9``: the runs of ``rows`` a sweep's line is about, the first
    :data:`NAMED_RUNS` named and the rest counted."""
    runs = sorted(r.get("run") for r in rows if r.get("run") is not None)
    if not runs:
        return ""
    named = [str(k) for k in runs[:NAMED_RUNS]]
    rest = len(runs) - len(named)
    if rest:
        return f"; runs {', '.join(named)} and {rest:,} more"
    head = f"{', '.join(named[:-1])} and {named[-1]}" if len(named) > 1 else named[0]
    return f"; run{'s' if len(named) > 1 else ''} {head}"


def sweep_health(rows: list[dict[str, Any]], stuck: float) -> list[str]:
    """The lines of :func:`health_warnings` over the complete runs ``rows`` of a sweep (each
    with ``run``, ``seed`` and the run summary's metrics): in how many runs the interferer
    never came within d_E1 of an agent (:func:`never_near`), how many had an alarm that did
    not clear (``passive_without_active_s`` above ``stuck`` s) and how many ended in more
    connected groups than they started with, each with its worst run and the runs it is
    about."""
    lines = []
    far = [r for r in rows if never_near(r)]
    if far:
        worst = max(far, key=lambda r: r["min_interferer_distance"])
        lines.append(
            f"NO ENCOUNTER: in {len(far)} of {len(rows)} runs the interferer never came within "
            f"d_E1 of an agent; it stayed farthest, no closer than "
            f"{worst['min_interferer_distance']:.2f} m, in run {worst.get('run')} "
            f"(seed {worst.get('seed')}){_which(far)}; each run's "
            f"metrics: runs.parquet ({DOC})"
        )
    stuck_runs = [r for r in rows if (r.get("passive_without_active_s") or 0.0) > stuck]
    if stuck_runs:
        worst = max(stuck_runs, key=lambda r: r["passive_without_active_s"])
        longest = worst["passive_without_active_s"]
        lines.append(
            f"ALARM STUCK: {len(stuck_runs)} of {len(rows)} runs kept agents Passive with no "
            f"agent Active for more than {stuck:g} s; longest {longest:.1f} s in run "
            f"{worst.get('run')} (seed {worst.get('seed')}){_which(stuck_runs)}; each run's "
            f"metrics: runs.parquet ({DOC})"
        )
    split = [
        r for r in rows
        if r.get("initial_groups") is not None and r.get("final_groups") is not None
        and r["final_groups"] > r["initial_groups"]
    ]  # fmt: skip
    if split:
        worst = max(split, key=lambda r: r["final_groups"] - r["initial_groups"])
        lines.append(
            f"SPLIT: {len(split)} of {len(rows)} runs ended in more connected groups than they "
            f"started with; most {worst['final_groups']:,} (from {worst['initial_groups']:,}) in "
            f"run {worst.get('run')} (seed {worst.get('seed')}){_which(split)}; each run's "
            f"metrics: runs.parquet ({DOC})"
        )
    return lines


def sweep_warning(rows: list[dict[str, Any]], safety_distance: float) -> str | None:
    """One line over the complete runs ``rows`` of a sweep (each with ``run``, ``seed`` and
    the run summary's metrics): how many were unsafe (:func:`unsafe`), their collisions, the
    closest pair over all runs and in which run, and which runs were unsafe; None when every
    run was safe."""
    bad = [r for r in rows if unsafe(r, safety_distance)]
    if not bad:
        return None
    collisions = sum(int(r.get("collisions") or 0) for r in bad)
    captures = sum(int(r.get("captures") or 0) for r in bad)
    known = [r for r in bad if r.get("min_agent_distance") is not None]
    line = f"UNSAFE: {len(bad)} of {len(rows)} runs; {_count(collisions, 'collision')} in all" + (
        f", {_count(captures, 'capture')}" if captures else ""
    )
    if known:
        worst = min(known, key=lambda r: r["min_agent_distance"])
        line += (
            f"; closest pair {worst['min_agent_distance']:.2f} m in run {worst.get('run')} "
            f"(seed {worst.get('seed')})"
        )
    return (
        f"{line}; l = {safety_distance:g} m{_which(bad)}; each run's metrics: runs.parquet "
        f"({DOC})"
    )
