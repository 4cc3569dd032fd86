"""Adversary search: the interferer that breaks the evasion (``shoal adversary SPEC``).

A falsification study in the manner of S-TaLiRo or Breach: the search space is the
interferers' parameters, the objective the requirement's *robustness* (how far each run is
from violating it, negative when violated) as a statistic over the spec's seeds, and the
searcher drives it down. The search is :func:`shoal.studies.sweeps.optimize.search` (the loop of
``shoal optimize``: CMA-ES or Optuna's TPE, every evaluation an ensemble of seeds, resumable)
with this module's search space and objective.

Search space (:class:`Space`): for each of the ``interferers`` (M), its start direction
(``bearing``, degrees about the swarm centroid at t = 0, from +x towards +y), ``distance``
(m from the centroid) and ``height`` (m above it), its ``speed_ratio`` (at most 1: never
faster than the swarm), its ``start_time`` and, for the ``waypoints`` strategy, ``waypoints``
points each at a bearing and a radius about the centroid; shared by all M, the ``strategy``
(one of ``strategies``, a team flies one strategy) and, for ``pincer``, its ``standoff`` and
``close_time`` (the pincer's bearing is interferer 0's). Each field is a number (fixed) or
``{low, high}`` (searched). The strategy is searched as a number in [0, K) rounded down.

Requirements (``requirement``), robustness of one run, m (or groups):

* ``approach``: closest approach of any interferer to any agent minus the capture radius
  (``record.capture_radius``, default the safety distance l): negative is a capture;
* ``collision``: closest approach of two agents minus twice the body radius;
* ``split``: ``1.5 - max_groups``: +0.5 while the swarm stays one group, negative once it
  splits.

The search minimises ``statistic`` (``mean``, ``median``, ``min``, ``max``, ``pNN``) of the
robustness over the seeds ``0 .. seeds - 1``. Then the worst interferer found (the lowest
statistic) is run on ``held_out`` seeds that the search never saw, beside each ``compare``
strategy (the shipped strategies, from the spec's ``compare_start`` and from the worst's own
start, at the worst's speed ratio), and the folder gets

* ``evaluations.parquet/`` (the search, as ``shoal optimize``), ``spec.yaml``;
* ``worst.yaml``: the worst interferer as a scenario file (its worst held-out seed);
* ``heldout.parquet/``: one part per entry (the worst and each comparison), its rows;
* ``result.json`` and ``report/report.md``: the held-out robustness of each entry (mean,
  min, 5th percentile, share violated), figures (the held-out distributions, the search's
  progress, the worst run's paper-style figures) and an animation of the worst run (the plot
  and viz extras; without them the report says what is missing).

A re-run in the same folder replays the search from the stored evaluations and reuses the
stored held-out parts.
"""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path
from typing import Any, Literal, Self

import numpy as np
from pydantic import Field, ValidationError, model_validator

from shoal.config import MAX_COORDINATE, MAX_DURATION, ConfigModel
from shoal.inputs import load_yaml_file, short_repr
from shoal.onboard.params import ParamsError, format_validation_error
from shoal.sim.recording import write_atomic
from shoal.sim.runs import hold_folder, refuse_foreign, refuse_inside
from shoal.studies.sweeps.execute import base_scenario, check_jobs, scenario_of
from shoal.studies.sweeps.optimize import (
    Problem,
    check_folder,
    run_rows,
    search,
    statistic,
    worker_pool,
)
from shoal.studies.sweeps.spec import RunSpec, SweepSpec, check_runs
from shoal.studies.sweeps.store import write_part

__all__ = [
    "REQUIREMENTS",
    "STRATEGIES",
    "AdversarySpec",
    "Space",
    "adversary",
    "interferers_of",
    "load_adversary_spec",
    "robustness",
]

#: The strategies the search may fly (``approach`` stops short of the swarm by design).
STRATEGIES = ("pursue_nearest", "pursue_centroid", "intercept", "waypoints", "pincer")
#: The requirements whose robustness the search drives down.
REQUIREMENTS = ("approach", "collision", "split")


class _Model(ConfigModel):
    """Unknown keys, non-finite numbers and booleans for numbers are rejected (ConfigModel)."""


class Range(_Model):
    low: float
    high: float

    @model_validator(mode="after")
    def _order(self) -> Self:
        if not self.low < self.high:
            raise ValueError(f"low {self.low} must be below high {self.high}")
        return self


Bound = float | Range


def _bounds(value: Bound) -> tuple[float, float]:
    return (value.low, value.high) if isinstance(value, Range) else (float(value), float(value))


class Space(_Model):
    """The interferers' search space (module docstring); a number is fixed, a range searched."""

    strategies: list[Literal[STRATEGIES]] = Field(  # type: ignore[valid-type]
        ["pursue_nearest", "intercept"], min_length=1, max_length=len(STRATEGIES)
    )
    bearing: Bound = Field(Range(low=-180.0, high=180.0), description="start direction [deg]")
    distance: Bound = Field(40.0, description="start distance from the swarm centroid [m]")
    height: Bound = Field(0.0, description="start height above the swarm centroid [m]")
    speed_ratio: Bound = Field(0.9, description="speed / the swarm's max speed, at most 1 [-]")
    start_time: Bound = Field(0.0, description="hold at the start until then [s]")
    stop_time: float | None = Field(
        None, ge=0, le=MAX_DURATION, description="brake and hold from then [s]"
    )
    waypoints: int = Field(2, ge=1, le=8, description="waypoints of the waypoints strategy [-]")
    waypoint_radius: Bound = Field(
        Range(low=0.0, high=20.0), description="waypoint distance from the swarm centroid [m]"
    )
    standoff: Bound = Field(Range(low=3.0, high=25.0), description="pincer stations [m]")
    close_time: Bound = Field(Range(low=0.0, high=30.0), description="pincer close-in [s]")

    @model_validator(mode="after")
    def _limits(self) -> Self:
        lo, hi = _bounds(self.speed_ratio)
        if not 0 < lo <= hi <= 1:
            raise ValueError(f"speed_ratio {lo}..{hi}: must lie in (0, 1] (never faster)")
        for name in ("distance", "start_time", "waypoint_radius", "standoff", "close_time"):
            if _bounds(getattr(self, name))[0] < 0:
                raise ValueError(f"{name}: must not be negative")
        # the points become interferer entries: bounded as a scenario's positions and times
        for name in ("distance", "height", "waypoint_radius", "standoff"):
            lo, hi = _bounds(getattr(self, name))
            if max(abs(lo), abs(hi)) > MAX_COORDINATE:
                raise ValueError(f"{name} {lo:g}..{hi:g}: beyond {MAX_COORDINATE:g} m")
        for name in ("start_time", "close_time"):
            lo, hi = _bounds(getattr(self, name))
            if hi > MAX_DURATION:
                raise ValueError(f"{name} {lo:g}..{hi:g}: beyond {MAX_DURATION:g} s")
        if len(set(self.strategies)) != len(self.strategies):
            raise ValueError(f"strategies lists one twice: {self.strategies}")
        return self


class Compare(_Model):
    """The shipped strategies the worst case is compared with, on the held-out seeds."""

    strategies: list[Literal[STRATEGIES]] = Field(  # type: ignore[valid-type]
        ["pursue_nearest", "intercept"], max_length=len(STRATEGIES)
    )
    start: tuple[float, float, float] = Field(
        (-40.0, 1.0, 0.0), description="their start, offset from the swarm centroid [m]"
    )


class HeldOut(_Model):
    first: int = Field(1_000_000, ge=0, le=2**62, description="first held-out seed")
    count: int = Field(50, ge=1, le=100_000, description="held-out seeds")


class AdversarySpec(_Model):
    name: str = Field("adversary", min_length=1, max_length=200)
    description: str = Field("", max_length=100_000)
    scenario: str = Field(min_length=1, max_length=4096)
    set: list[str] = Field(default_factory=list, max_length=1000)
    interferers: int = Field(1, ge=1, le=16, description="M, the interferers searched")
    space: Space = Field(default_factory=Space)
    requirement: Literal[REQUIREMENTS] = "approach"  # type: ignore[valid-type]
    statistic: str = Field("mean", pattern=r"^(mean|median|min|max|p(\d{1,2}(\.\d+)?|100))$")
    seeds: int = Field(8, ge=1, le=100_000, description="runs per evaluation (seeds 0..)")
    held_out: HeldOut = Field(default_factory=HeldOut)
    compare: Compare = Field(default_factory=Compare)
    searcher: Literal["cma", "tpe"] = "cma"
    seed: int = Field(0, ge=0, le=2**62, description="seed of the searcher's draws")
    budget: int = Field(40, ge=2, le=100_000, description="evaluations, the baseline included")
    popsize: int | None = Field(None, ge=2, le=1000)
    sigma0: float = Field(0.3, gt=0, le=1)
    animate: bool = Field(True, description="an animation of the worst run in the report")

    @model_validator(mode="after")
    def _check(self) -> Self:
        if self.held_out.first < self.seeds:
            raise ValueError(
                f"held_out.first = {self.held_out.first}: the held-out seeds must not overlap "
                f"the search's seeds 0..{self.seeds - 1}"
            )
        if self.interferers < 2 and "pincer" in self.space.strategies:
            raise ValueError("space.strategies: pincer needs interferers: 2 or more")
        check_runs(self.budget, self.seeds)
        return self

    def fingerprint(self) -> str:
        doc = self.model_dump(mode="json", exclude={"description", "animate"})
        return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()


def load_adversary_spec(path: str | Path) -> AdversarySpec:
    """Read and validate an adversary spec file, or a shipped example by name."""
    from shoal.sim.scenario import builtin_scenarios
    from shoal.studies.sweeps.spec import builtin_sweeps

    shipped = builtin_sweeps("adversary")
    p = shipped.get(str(path), Path(path))
    try:
        p.stat()
    except OSError:
        raise ParamsError(
            f"adversary spec {short_repr(str(path), 120)}: no such file or shipped example "
            f"({', '.join(shipped)})"
        ) from None
    data = load_yaml_file(p, "adversary spec") or {}
    if not isinstance(data, dict):
        raise ParamsError(f"{short_repr(str(p), 120)}: expected a mapping of adversary fields")
    scen = data.get("scenario")
    if isinstance(scen, str) and scen not in builtin_scenarios() and not Path(scen).is_absolute():
        data["scenario"] = str((p.parent / scen).resolve())
    try:
        return AdversarySpec.model_validate(data)
    except ValidationError as err:
        raise ParamsError(format_validation_error(err, p.name)) from None


# -- the search space ---------------------------------------------------------------------------


def _parameters(spec: AdversarySpec) -> list[tuple[str, float, float]]:
    """Every field of the space: (name, low, high); low == high is fixed."""
    sp = spec.space
    out: list[tuple[str, float, float]] = []
    if len(sp.strategies) > 1:
        out.append(("strategy", 0.0, float(len(sp.strategies))))
    if "pincer" in sp.strategies:
        out += [
            ("pincer.standoff", *_bounds(sp.standoff)),
            ("pincer.close_time", *_bounds(sp.close_time)),
        ]
    for i in range(spec.interferers):
        for field in ("bearing", "distance", "height", "speed_ratio", "start_time"):
            out.append((f"i{i}.{field}", *_bounds(getattr(sp, field))))
        if "waypoints" in sp.strategies:
            for j in range(sp.waypoints):
                out.append((f"i{i}.wp{j}.bearing", -180.0, 180.0))
                out.append((f"i{i}.wp{j}.radius", *_bounds(sp.waypoint_radius)))
    return out


def _ring(bearing_deg: float, radius: float, height: float) -> list[float]:
    a = math.radians(bearing_deg)
    return [radius * math.cos(a), radius * math.sin(a), height]


def interferers_of(
    spec: AdversarySpec, values: dict[str, float], swarm_max_speed: float
) -> list[dict[str, Any]]:
    """The ``interferers`` entries of a point of the search space (fixed fields filled in);
    ``swarm_max_speed`` m/s turns the speed ratio into the waypoint strategy's speed."""
    sp = spec.space
    full = {name: values.get(name, lo) for name, lo, _ in _parameters(spec)}
    k = min(int(full.get("strategy", 0.0)), len(sp.strategies) - 1)
    strategy = sp.strategies[k]
    out = []
    for i in range(spec.interferers):
        v = {
            f: full[f"i{i}.{f}"]
            for f in ("bearing", "distance", "height", "speed_ratio", "start_time")
        }
        start = _ring(v["bearing"], v["distance"], v["height"])
        entry: dict[str, Any] = {
            "strategy": strategy,
            "frame": "swarm",
            "start": start,
            "start_time": v["start_time"],
        }
        if strategy == "waypoints":
            speed = v["speed_ratio"] * swarm_max_speed
            entry.update(
                speed=speed,
                max_speed=speed,
                waypoints=[
                    _ring(full[f"i{i}.wp{j}.bearing"], full[f"i{i}.wp{j}.radius"], v["height"])
                    for j in range(sp.waypoints)
                ],
            )
        else:
            entry.update(speed_ratio=v["speed_ratio"])
            if sp.stop_time is not None:
                entry["stop_time"] = max(sp.stop_time, v["start_time"])
        if strategy == "pincer":
            entry.update(
                count=spec.interferers,
                index=i,
                bearing=math.radians(full["i0.bearing"]),
                standoff=full["pincer.standoff"],
                close_time=max(full["pincer.close_time"], v["start_time"]),
            )
        out.append(entry)
    return out


def robustness(requirement: str, row: dict[str, Any], capture: float, body: float) -> float:
    """The robustness of one run's row (module docstring); NaN without the metric."""
    if requirement == "approach":
        v = row.get("min_interferer_distance")
        return float("nan") if v is None else float(v) - capture
    if requirement == "collision":
        v = row.get("min_agent_distance")
        return float("nan") if v is None else float(v) - 2.0 * body
    v = row.get("max_groups")
    return float("nan") if v is None else 1.5 - float(v)


def _stat(values: list[float], name: str) -> float:
    vals = np.array([v for v in values if np.isfinite(v)])
    return statistic(vals, name) if vals.size else float("nan")


# -- the study ----------------------------------------------------------------------------------


def adversary(
    spec: AdversarySpec, folder: str | Path, force: bool = False, log=print, jobs: int = 1
) -> dict[str, Any]:
    """Run (or resume) the adversary search, the held-out check and the report; return the
    result document (also ``result.json``)."""
    check_jobs(jobs)
    folder = Path(folder)
    sweep = SweepSpec(name=spec.name, scenario=spec.scenario, set=spec.set, seeds=spec.seeds)
    base = base_scenario(sweep)
    sc0 = scenario_of(base, spec.set, RunSpec(0, 0, 0, {}))
    capture = (
        sc0.params.safety_distance
        if sc0.record.capture_radius is None
        else sc0.record.capture_radius
    )
    refuse_inside(folder, short_repr(str(folder), 160))
    if force:  # checked before the lock: a refused folder keeps no lock file
        refuse_foreign(folder, short_repr(str(folder), 160))
    with hold_folder(folder, "study"):  # one writer per study folder, for the whole study
        check_folder(folder, spec, force)
        return _adversary(spec, folder, base, sc0, capture, log, jobs)


def _adversary(spec, folder: Path, base, sc0, capture: float, log, jobs: int) -> dict[str, Any]:
    """:func:`adversary` in its prepared folder, whose lock it holds."""
    body = sc0.swarm.body_radius
    vmax = sc0.swarm.vehicle.max_speed
    params = [(n, lo, hi) for n, lo, hi in _parameters(spec) if hi > lo]
    if not params:
        raise ParamsError(f"{spec.name}: the space has no range to search (every field fixed)")
    names = [n for n, _, _ in params]

    def rho(rows: list[dict[str, Any]]) -> list[float]:
        return [robustness(spec.requirement, r, capture, body) for r in rows]

    def overrides(values: dict[str, float] | None) -> dict[str, Any]:
        return {} if values is None else {"interferers": interferers_of(spec, values, vmax)}

    problem = Problem(
        base=base,
        fixed=spec.set,
        seeds=spec.seeds,
        names=names,
        low=np.array([p[1] for p in params]),
        high=np.array([p[2] for p in params]),
        start={},
        overrides=overrides,
        scores=lambda rows: (-_stat(rho(rows), spec.statistic),),
    )
    with worker_pool(jobs) as pool:
        evals = search(
            problem,
            folder,
            spec.searcher,
            spec.budget,
            spec.seed,
            log,
            pool,
            jobs,
            popsize=spec.popsize,
            sigma0=spec.sigma0,
        )
        found = [e for e in evals[1:] if np.isfinite(e.scores[0])]
        if not found:
            raise ParamsError(f"{spec.name}: no evaluation gave a robustness value")
        worst = max(found, key=lambda e: e.scores[0])
        assert worst.values is not None
        worst_ifs = interferers_of(spec, worst.values, vmax)
        entries = {"worst found": worst_ifs, "scenario's own": None}
        for s in spec.compare.strategies:
            entries[f"{s} (compare start)"] = _shipped(s, spec, list(spec.compare.start), worst_ifs)
            entries[f"{s} (worst's start)"] = _shipped(s, spec, None, worst_ifs)
        held = _held_out(spec, folder, base, entries, pool, jobs, log)
    table = {}
    worst_by_seed = dict(
        zip([r["seed"] for r in held["worst found"]], rho(held["worst found"]), strict=True)
    )
    for label, rows in held.items():
        r = rho(rows)
        diff = np.array(
            [
                worst_by_seed[row["seed"]] - x
                for row, x in zip(rows, r, strict=True)
                if row["seed"] in worst_by_seed
            ]
        )
        diff = diff[np.isfinite(diff)]
        half = 1.96 * float(np.std(diff, ddof=1)) / math.sqrt(diff.size) if diff.size > 1 else 0.0
        table[label] = {
            "mean": _stat(r, "mean"),
            "min": _stat(r, "min"),
            "p5": _stat(r, "p5"),
            "violated": float(np.mean(np.array(r) < 0)),
            "closest_mean": _stat([x + capture for x in r], "mean")
            if spec.requirement == "approach"
            else None,
            "captures": float(np.mean([(row.get("captures") or 0) > 0 for row in rows])),
            # the worst found minus this entry, paired over the same seeds, and its 95 % interval
            "worst_minus": float(np.mean(diff)) if diff.size else None,
            "worst_minus_ci95": half,
        }
    worst_rows = held["worst found"]
    r = rho(worst_rows)
    worst_seed = int(worst_rows[int(np.nanargmin(r))]["seed"])
    sc = scenario_of(base, spec.set, RunSpec(0, 0, worst_seed, {"interferers": worst_ifs}))
    write_atomic(folder / "worst.yaml", (  # whole or none: a file to run, never cut short
        f"# shoal adversary {spec.name}: the worst interferer found (evaluation "
        f"{worst.index}), at its worst held-out seed {worst_seed}; held-out robustness "
        f"({spec.requirement}) mean {table['worst found']['mean']:.4g}, "
        f"min {table['worst found']['min']:.4g}\n" + sc.to_yaml()
    ).encode())  # fmt: skip
    result = {
        "requirement": spec.requirement,
        "capture_radius": capture,
        "statistic": spec.statistic,
        "search": {
            "evaluations": len(evals),
            "worst_evaluation": worst.index,
            "worst_values": worst.values,
            "worst_statistic": -worst.scores[0],
            "baseline_statistic": -evals[0].scores[0],
        },
        "worst_interferers": worst_ifs,
        "held_out": {
            "first": spec.held_out.first,
            "count": spec.held_out.count,
            "worst_seed": worst_seed,
            "entries": table,
        },
    }
    write_atomic(
        folder / "result.json", (json.dumps(result, indent=2, default=_nan_none) + "\n").encode()
    )
    _report(spec, folder, sc, evals, held, rho, result, log)
    return result


def _nan_none(value: Any) -> Any:
    return None


def _shipped(strategy: str, spec: AdversarySpec, start: list[float] | None, like: list[dict]):
    """A shipped strategy at the space's highest speed ratio (the strongest it may fly), from
    ``start`` (one interferer) or from each worst interferer's own start (None)."""
    if strategy == "waypoints":
        return []  # no waypoints of its own: not a comparison
    ratio = max(_bounds(spec.space.speed_ratio))
    starts = (
        [list(start)]
        if start is not None and strategy != "pincer"
        else [list(start) if start is not None else w["start"] for w in like]
    )
    out = []
    for i, at in enumerate(starts):
        entry: dict[str, Any] = {
            "strategy": strategy,
            "frame": "swarm",
            "start": at,
            "speed_ratio": ratio,
        }
        if spec.space.stop_time is not None:
            entry["stop_time"] = spec.space.stop_time
        if strategy == "pincer":
            entry.update(count=len(starts), index=i)
        out.append(entry)
    return out


def _held_out(spec, folder: Path, base, entries, pool, jobs, log) -> dict[str, list[dict]]:
    """Each entry's rows on the held-out seeds, stored as one part each (reused on re-run);
    the runs of the entries not stored go out as one batch (one simulation per shape: the
    entries differ only in their interferers)."""
    import pyarrow.parquet as pq

    where = folder / "heldout.parquet"
    where.mkdir(exist_ok=True)
    count = spec.held_out.count
    found: dict[str, list[dict]] = {}
    todo: list[tuple[int, str, str]] = []
    runs: list[RunSpec] = []
    for k, (label, ifs) in enumerate(entries.items()):
        if ifs is not None and not ifs:
            continue
        part = where / f"part-{k:06d}.parquet"
        values = {} if ifs is None else {"interferers": ifs}
        key = json.dumps(values, sort_keys=True)
        if part.exists():
            rows = pq.read_table(part).to_pylist()
            if rows and rows[0].get("entry_key") == key:
                found[label] = rows
                continue
        todo.append((k, label, key))
        runs += [RunSpec(k * count + j, k, spec.held_out.first + j, values) for j in range(count)]
    fresh: dict[int, list[dict]] = {}
    for row in run_rows(base, spec.set, runs, pool, jobs) if runs else []:
        fresh.setdefault(row["point"], []).append(row)
    for k, label, key in todo:
        rows = fresh[k]
        for row in rows:
            row.pop("interferers", None)
            row.update(entry=label, entry_key=key)
        write_part(where / f"part-{k:06d}.parquet", rows)
        log(f"held out: {label}: {len(rows)} runs")
        found[label] = rows
    # in the entries' order
    return {label: found[label] for label in entries if label in found}


def _report(spec, folder: Path, worst_sc, evals, held, rho, result, log) -> None:
    """report/report.md with figures and the worst run's animation (where the extras are)."""
    from shoal.sim.simulate import finish_run

    rep = folder / "report"
    rep.mkdir(exist_ok=True)
    notes: list[str] = []
    figures: list[str] = []
    run_dir = rep / "worst-run"
    finish_run(worst_sc, run_dir, "the worst run", log, other="the worst interferer's")
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        from shoal.view.plots import plot_run

        fig, ax = plt.subplots(figsize=(7.0, 4.2))
        for label, rows in held.items():
            r = np.sort(np.array([x for x in rho(rows) if np.isfinite(x)]))
            ax.step(r, np.arange(1, r.size + 1) / r.size, where="post", label=label)
        ax.axvline(0.0, c="k", lw=0.8, ls="--")
        ax.set_xlabel(f"robustness ({spec.requirement}) on the held-out seeds")
        ax.set_ylabel("share of seeds")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
        fig.tight_layout()
        fig.savefig(rep / "heldout.png", dpi=120)
        plt.close(fig)
        fig, ax = plt.subplots(figsize=(6.0, 3.6))
        stat = [-e.scores[0] for e in evals]
        ax.plot(range(len(stat)), stat, "o", ms=3, c="0.5", label="evaluation")
        ax.plot(range(len(stat)), np.fmin.accumulate(stat), c="C3", label="lowest so far")
        ax.set_xlabel("evaluation (0: the scenario's own interferer)")
        ax.set_ylabel(f"{spec.statistic} robustness, search seeds")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(rep / "search.png", dpi=120)
        plt.close(fig)
        figures = ["heldout.png", "search.png"]
        figures += [f"worst-run/{p.name}" for p in plot_run(run_dir) if p.suffix == ".png"][:4]
    except ImportError as err:
        notes.append(f"no figures: the plot extra is missing (pip install 'shoal[plot]'; {err})")
    movie = None
    if spec.animate:
        try:
            from shoal.view.animate import animate_run, check_available

            check_available("mp4")
            animate_run(run_dir, rep / "worst-run.mp4")
            movie = "worst-run.mp4"
        except Exception as err:  # the viz extra missing, or ffmpeg
            notes.append(f"no animation ({type(err).__name__}: {err}; pip install 'shoal[viz]')")
    h = result["held_out"]
    lines = [
        f"# Adversary search: {spec.name}",
        "",
        spec.description.strip(),
        "",
        f"Requirement **{spec.requirement}** (robustness < 0: violated; capture radius "
        f"{result['capture_radius']} m). Search: {spec.searcher}, {len(evals)} evaluations of "
        f"{spec.seeds} seeds, {spec.statistic} robustness: scenario's own interferer "
        f"{result['search']['baseline_statistic']:.4g}, worst found "
        f"{result['search']['worst_statistic']:.4g} (evaluation "
        f"{result['search']['worst_evaluation']}).",
        "",
        f"## Held-out seeds ({h['count']} seeds from {h['first']})",
        "",
        "Robustness over the held-out seeds; the last column is the worst found minus the "
        "entry, paired seed by seed, with its 95 % interval (negative: the worst found comes "
        "closer to violating the requirement).",
        "",
        "| interferer | mean | min | p5 | share violated | closest approach, mean [m] "
        "| worst found minus it |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    for label, t in h["entries"].items():
        closest = "" if t["closest_mean"] is None else f"{t['closest_mean']:.3f}"
        paired = (
            ""
            if label == "worst found" or t["worst_minus"] is None
            else (f"{t['worst_minus']:+.3f} ± {t['worst_minus_ci95']:.3f}")
        )
        lines.append(
            f"| {label} | {t['mean']:.3f} | {t['min']:.3f} | {t['p5']:.3f} | "
            f"{t['violated']:.2f} | {closest} | {paired} |"
        )
    lines += [
        "",
        f"The worst interferer (``worst.yaml``, seed {h['worst_seed']}):",
        "",
        "```json",
        json.dumps(result["worst_interferers"], indent=1),
        "```",
        "",
    ]
    lines += [f"![{f}]({f})" for f in figures]
    if movie:
        lines += ["", f"Animation of the worst run: [{movie}]({movie})"]
    lines += [f"- {n}" for n in notes]
    (rep / "report.md").write_text("\n".join(lines) + "\n")
    for n in notes:
        log(n)
