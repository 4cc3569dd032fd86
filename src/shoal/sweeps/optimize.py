"""Parameter optimisation: CMA-ES over named scenario fields, each evaluation an ensemble of
seeds, resumable.

An optimize spec (:class:`OptimizeSpec`, YAML) names a base scenario and fixed ``set``
overrides like a sweep, the ``parameters`` to tune (a scenario path with ``low`` / ``high``
bounds; SwarmParams sections may be written short, ``escape.k``), the ``objective`` and the
``seeds`` every evaluation runs. The optimiser is CMA-ES (the ``cma`` package) in the unit
cube of the bounds, its normal draws taken from a ``numpy.random.Generator`` seeded by
``seed``.

Objective of one evaluation (its K runs): the ``statistic`` (``mean``, ``median``, ``min``,
``max`` or ``pNN``, the NN-th percentile) over the seeds of ``objective.metric``, then for each
penalty ``weight * mean_over_seeds(metric)`` or, with ``above: x``, ``weight * share of seeds
with metric > x``, subtracted when the goal is to maximise (added when minimising). A run
without a value for the metric (e.g. no interferer ever came near) counts as ``missing``
(default: the worst value among the seeds).

Folder ``OUT``: ``spec.yaml`` (the spec and its fingerprint; another spec is refused),
``evaluations.parquet/`` (one part per evaluation: its runs' rows, with ``evaluation`` and the
parameter values), ``best.yaml`` (the best parameters, as a ``params:`` mapping for a
scenario, plus any non-params paths as ``set`` overrides) and ``result.json``. A re-run replays
the optimiser's generations from the stored evaluations (the same draws, the same tells) and
computes only what is missing, so a stop loses at most the generation in progress. The runs of
a generation (population x seeds) go out together: every run of one scenario shape steps in
one simulation (:func:`shoal.simulate.run_replicas`), the candidates' parameter values per
replica.

The baseline is evaluated first on the same seeds: the scenario's own values (evaluation 0).
The result says whether the best beats it by more than the seed-to-seed spread (twice the
larger bootstrap standard deviation of the two objectives over the seeds).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any, Literal, Self

import numpy as np
import yaml
from pydantic import Field, ValidationError, model_validator

from shoal.config import ConfigModel
from shoal.inputs import load_yaml_file, short_repr
from shoal.params import ParamsError, format_validation_error
from shoal.sweeps.execute import base_scenario, run_chunk, scenario_of
from shoal.sweeps.spec import RunSpec, SweepSpec
from shoal.sweeps.store import write_part

__all__ = ["OptimizeSpec", "load_optimize_spec", "objective", "optimize"]


class _Model(ConfigModel):
    """Unknown keys, non-finite numbers and booleans for numbers are rejected (ConfigModel)."""


class Parameter(_Model):
    path: str = Field(pattern=r"^[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z0-9_]+){0,15}$")
    low: float
    high: float

    @model_validator(mode="after")
    def _order(self) -> Self:
        if not self.low < self.high:
            raise ValueError(f"{self.path}: low {self.low} must be below high {self.high}")
        return self


class Penalty(_Model):
    metric: str = Field(min_length=1, max_length=100)
    weight: float = Field(ge=0, le=1e9)
    above: float | None = Field(None, description="count the share of seeds above this")


class Objective(_Model):
    metric: str = Field(min_length=1, max_length=100)
    statistic: str = Field("mean", pattern=r"^(mean|median|min|max|p(\d{1,2}(\.\d+)?|100))$")
    goal: Literal["maximize", "minimize"] = "maximize"
    penalties: list[Penalty] = Field(default_factory=list, max_length=32)
    missing: Literal["worst", "drop"] = Field(
        "worst",
        description="a run without the metric: the worst value among the seeds, or left out",
    )


class OptimizeSpec(_Model):
    name: str = Field("optimize", min_length=1, max_length=200)
    description: str = Field("", max_length=100_000)
    scenario: str = Field(min_length=1, max_length=4096)
    set: list[str] = Field(default_factory=list, max_length=1000)
    parameters: list[Parameter] = Field(min_length=1, max_length=64)
    objective: Objective
    seeds: int = Field(8, ge=2, le=100_000, description="runs per evaluation")
    seed: int = Field(0, ge=0, le=2**62, description="seed of the optimiser's draws")
    budget: int = Field(60, ge=1, le=100_000, description="evaluations, the baseline included")
    popsize: int | None = Field(None, ge=2, le=1000)
    sigma0: float = Field(0.25, gt=0, le=1, description="initial step, in units of the bounds")

    def fingerprint(self) -> str:
        doc = self.model_dump(mode="json", exclude={"description"})
        return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()

    def as_sweep(self) -> SweepSpec:
        """The folder bookkeeping of a sweep with this spec's base, set and seeds."""
        return SweepSpec(name=self.name, scenario=self.scenario, set=self.set, seeds=self.seeds)


def load_optimize_spec(path: str | Path) -> OptimizeSpec:
    """Read and validate an optimize spec file, or a shipped example by name."""
    from shoal.scenario import builtin_scenarios
    from shoal.sweeps.spec import builtin_sweeps

    p = builtin_sweeps("optimize").get(str(path), Path(path))
    try:
        p.stat()
    except OSError:
        raise ParamsError(f"optimize spec {short_repr(str(path), 120)}: no such file") from None
    data = load_yaml_file(p, "optimize spec") or {}
    if not isinstance(data, dict):
        raise ParamsError(f"{short_repr(str(p), 120)}: expected a mapping of optimize fields")
    scen = data.get("scenario")
    if isinstance(scen, str) and scen not in builtin_scenarios() and not Path(scen).is_absolute():
        data["scenario"] = str((p.parent / scen).resolve())
    try:
        return OptimizeSpec.model_validate(data)
    except ValidationError as err:
        raise ParamsError(format_validation_error(err, p.name)) from None


def _statistic(values: np.ndarray, name: str) -> float:
    if name == "mean":
        return float(np.mean(values))
    if name == "median":
        return float(np.median(values))
    if name == "min":
        return float(np.min(values))
    if name == "max":
        return float(np.max(values))
    return float(np.percentile(values, float(name[1:])))


def objective(spec: Objective, rows: list[dict[str, Any]]) -> float:
    """The score of one evaluation from its runs' rows (module docstring), larger is better:
    the statistic minus the penalties when maximising, minus (the statistic plus the
    penalties) when minimising. NaN when no run has the metric."""
    raw = [r.get(spec.metric) for r in rows]
    vals = np.array([v for v in raw if v is not None], dtype=float)
    if vals.size == 0:
        return float("nan")
    if spec.missing == "worst" and vals.size < len(raw):
        worst = vals.min() if spec.goal == "maximize" else vals.max()
        vals = np.concatenate([vals, np.full(len(raw) - vals.size, worst)])
    value = _statistic(vals, spec.statistic)
    cost = 0.0
    for pen in spec.penalties:
        m = np.array([r.get(pen.metric) or 0 for r in rows], dtype=float)
        cost += pen.weight * (float(np.mean(m > pen.above)) if pen.above is not None else
                              float(np.mean(m)))  # fmt: skip
    return value - cost if spec.goal == "maximize" else -(value + cost)


def _bootstrap_sd(spec: Objective, rows: list[dict[str, Any]], seed: int, draws: int = 400):
    rng = np.random.default_rng([seed, 7])
    k = len(rows)
    vals = [objective(spec, [rows[i] for i in rng.integers(0, k, k)]) for _ in range(draws)]
    return float(np.nanstd(vals))


def _params_doc(spec: OptimizeSpec, values: dict[str, float]) -> dict[str, Any]:
    from shoal.params import SwarmParams
    from shoal.scenario import Scenario

    short = set(SwarmParams.model_fields) - set(Scenario.model_fields)
    params: dict[str, Any] = {}
    other = []
    for path, value in values.items():
        parts = path.split(".")
        if parts[0] == "params":
            parts = parts[1:]
        elif parts[0] not in short:
            other.append(f"{path}={json.dumps(value)}")
            continue
        node = params
        for key in parts[:-1]:
            node = node.setdefault(key, {})
        node[parts[-1]] = value
    return {"params": params, **({"set": other} if other else {})}


def optimize(
    spec: OptimizeSpec,
    folder: str | Path,
    force: bool = False,
    log=print,
    jobs: int = 1,
) -> dict[str, Any]:
    """Run (or resume) the optimisation; return the result document (also ``result.json``).

    ``jobs``: worker processes over which each evaluation's seeds are split (1: this
    process).
    """
    if jobs < 1:
        raise ParamsError(f"--jobs {jobs}: must be at least 1")
    if jobs == 1:
        return _optimize(spec, folder, force, log, None, 1)
    from concurrent.futures import ProcessPoolExecutor
    from multiprocessing import get_context

    with ProcessPoolExecutor(max_workers=jobs, mp_context=get_context("spawn")) as pool:
        return _optimize(spec, folder, force, log, pool, jobs)


def _optimize(spec, folder, force, log, pool, jobs: int) -> dict[str, Any]:
    import cma

    folder = Path(folder)
    base = base_scenario(spec.as_sweep())
    _check_folder(folder, spec, force)
    (folder / "evaluations.parquet").mkdir(parents=True, exist_ok=True)
    done = _stored(folder)
    names = [p.path for p in spec.parameters]
    lo = np.array([p.low for p in spec.parameters])
    hi = np.array([p.high for p in spec.parameters])
    defaults = _defaults(base, spec)
    start = np.array([defaults.get(n, np.nan) for n in names])
    start = np.where(np.isfinite(start), start, (lo + hi) / 2)
    x0 = np.clip((start - lo) / (hi - lo), 0.0, 1.0)

    def run(runs: list[RunSpec]) -> list[dict[str, Any]]:
        if pool is None:
            return run_chunk(base, spec.set, runs)
        size = -(-len(runs) // jobs)
        parts = [runs[k : k + size] for k in range(0, len(runs), size)]
        futures = [pool.submit(run_chunk, base, spec.set, part) for part in parts]
        return [row for fut in futures for row in fut.result()]

    counter = {"next": 0}

    def evaluate(candidates: list[dict[str, float] | None]) -> list[tuple[float, list]]:
        """Every candidate's objective and rows; the runs of those not stored yet (a
        generation's population x seeds) go out as one batch, one simulation per shape."""
        plans: list[tuple[int, dict[str, float] | None, list | None]] = []
        todo: list[RunSpec] = []
        for values in candidates:
            index = counter["next"]
            counter["next"] += 1
            if index in done:
                rows = done[index]
                stored = {n: rows[0].get(n) for n in (values or {})}
                if any(
                    not np.isclose(stored[n], v, rtol=1e-12, atol=0)
                    for n, v in (values or {}).items()
                ):
                    raise ParamsError(
                        f"{short_repr(str(folder), 160)}: stored evaluation {index} was made at "
                        f"{_describe(stored)}, the optimiser now asks {_describe(values)} "
                        "(another cma version?); use --force to start over"
                    )
                plans.append((index, values, rows))
                continue
            runs = [
                RunSpec(index * spec.seeds + k, index, k, dict(values or {}))
                for k in range(spec.seeds)
            ]
            scenario_of(base, spec.set, runs[0])  # a bad path fails here, one line
            plans.append((index, values, None))
            todo.extend(runs)
        fresh: dict[int, list[dict[str, Any]]] = {}
        for row in run(todo) if todo else []:
            fresh.setdefault(row["point"], []).append(row)
        out = []
        for index, values, rows in plans:
            if rows is None:
                rows = fresh[index]
                for row in rows:
                    row["evaluation"] = index
                _write(folder, index, rows)
                log(f"evaluation {index}: {_describe(values)} -> "
                    f"{objective(spec.objective, rows):.4g}")  # fmt: skip
            out.append((objective(spec.objective, rows), rows))
        return out

    ((base_value, base_rows),) = evaluate([None])
    rng = np.random.default_rng(spec.seed)
    opts = {
        "bounds": [0.0, 1.0],
        "seed": float("nan"),
        "randn": lambda lam, n: rng.standard_normal((lam, n)),
        "verbose": -9,
        "maxfevals": max(1, spec.budget - 1),
    }
    if spec.popsize:
        opts["popsize"] = spec.popsize
    es = cma.CMAEvolutionStrategy(list(x0), spec.sigma0, opts)
    best = (base_value, None, base_rows)
    while counter["next"] < spec.budget and not es.stop():
        xs = es.ask()
        xs = xs[: spec.budget - counter["next"]]
        losses = []
        population = [
            {n: float(a + (b - a) * u) for n, a, b, u in zip(names, lo, hi, x, strict=True)}
            for x in xs
        ]
        for values, (value, rows) in zip(population, evaluate(population), strict=True):
            losses.append(-value if np.isfinite(value) else 1e300)
            if np.isfinite(value) and (not np.isfinite(best[0]) or value > best[0]):
                best = (value, values, rows)
        if len(losses) < es.popsize:
            break  # the budget ends inside a generation
        es.tell(xs, losses)
    value, values, rows = best
    sd = max(_bootstrap_sd(spec.objective, base_rows, spec.seed),
             _bootstrap_sd(spec.objective, rows, spec.seed))  # fmt: skip
    sign = 1 if spec.objective.goal == "maximize" else -1
    gain = value - base_value
    result = {
        "baseline": {"values": {n: defaults.get(n) for n in names}, "objective": sign * base_value},
        "best": {"values": values, "objective": sign * value},
        "improvement": gain,  # in score units: positive is better, whatever the goal
        "seed_spread": sd,
        "significant": bool(values is not None and gain > 2 * sd),
        "evaluations": counter["next"],
    }
    (folder / "result.json").write_text(json.dumps(result, indent=2) + "\n")
    doc = _params_doc(spec, values or {n: defaults.get(n) for n in names})
    (folder / "best.yaml").write_text(
        f"# shoal optimize {spec.name}: objective {sign * value:.6g} "
        f"(baseline {sign * base_value:.6g})\n" + yaml.safe_dump(doc, sort_keys=False)
    )
    return result


def _describe(values: dict[str, float] | None) -> str:
    if not values:
        return "the scenario's own values"
    return ", ".join(f"{k}={v:.4g}" for k, v in values.items())


def _defaults(base: dict[str, Any], spec: OptimizeSpec) -> dict[str, float]:
    """The base scenario's value of each parameter (after the fixed overrides)."""
    sc = scenario_of(base, spec.set, RunSpec(0, 0, 0, {}))
    doc = sc.model_dump(mode="json")
    from shoal.params import SwarmParams
    from shoal.scenario import Scenario

    short = set(SwarmParams.model_fields) - set(Scenario.model_fields)
    out = {}
    for p in spec.parameters:
        parts = p.path.split(".")
        if parts[0] in short:
            parts = ["params", *parts]
        node: Any = doc
        for key in parts:
            node = node[int(key)] if isinstance(node, list) else (node or {}).get(key)
        if isinstance(node, int | float) and not isinstance(node, bool):
            out[p.path] = float(node)
    return out


def _check_folder(folder: Path, spec: OptimizeSpec, force: bool) -> None:
    from shoal.runs import clear_folder

    if folder.exists() and not folder.is_dir():
        raise ParamsError(f"{short_repr(str(folder), 160)}: exists and is no folder")
    if force:
        clear_folder(folder)
    folder.mkdir(parents=True, exist_ok=True)
    spec_file = folder / "spec.yaml"
    if spec_file.exists() or spec_file.is_symlink():
        from shoal.inputs import load_yaml_file

        old = load_yaml_file(spec_file, "optimisation folder's spec") or {}  # bounded, regular
        if not isinstance(old, dict) or not isinstance(old.get("spec") or {}, dict):
            raise ParamsError(f"{short_repr(str(spec_file), 160)}: not an optimisation's spec")
        if old.get("fingerprint") != spec.fingerprint():
            prev, mine = old.get("spec") or {}, spec.model_dump(mode="json")
            changed = [k for k in sorted(set(prev) | set(mine)) if prev.get(k) != mine.get(k)]
            raise ParamsError(
                f"{short_repr(str(folder), 160)} holds another optimisation; changed: "
                f"{', '.join(changed) or 'the spec'}; use another folder, or --force"
            )
    else:
        doc = {"fingerprint": spec.fingerprint(), "spec": spec.model_dump(mode="json")}
        spec_file.write_text(yaml.safe_dump(doc, sort_keys=False))


def _stored(folder: Path) -> dict[int, list[dict[str, Any]]]:
    """The stored evaluations: index -> its runs' rows."""
    import pyarrow.parquet as pq

    out: dict[int, list[dict[str, Any]]] = {}
    for part in sorted((folder / "evaluations.parquet").glob("part-*.parquet")):
        rows = pq.read_table(part).to_pylist()
        if rows:
            out[int(rows[0]["evaluation"])] = rows
    return out


def _write(folder: Path, index: int, rows: list[dict[str, Any]]) -> None:
    write_part(folder / "evaluations.parquet" / f"part-{index:06d}.parquet", rows)
