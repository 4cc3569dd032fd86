"""Parameter optimisation: CMA-ES or Optuna over named scenario fields, each evaluation an
ensemble of seeds, resumable; one objective or several (a Pareto front).

An optimize spec (:class:`OptimizeSpec`, YAML) names a base scenario and fixed ``set``
overrides like a sweep, the ``parameters`` to tune (a scenario path with ``low`` / ``high``
bounds; SwarmParams sections may be written short, ``escape.k``), the ``objective`` (or two
or more ``objectives``) and the ``seeds`` every evaluation runs. The ``searcher`` is CMA-ES
(the ``cma`` package; one objective), or Optuna's TPE or NSGA-II (one or more), in the unit
cube of the bounds, seeded by ``seed``.

The loop is :func:`search`, over a :class:`Problem` (the parameters, how a point becomes its
runs' overrides, how its runs' rows become scores): ``shoal optimize`` is one problem on it,
the adversary search (:mod:`shoal.studies.sweeps.adversary`) another.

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
one simulation (:func:`shoal.sim.simulate.run_replicas`), the candidates' parameter values per
replica.

The baseline is evaluated first on the same seeds: the scenario's own values (evaluation 0).
With one objective the result says whether the best beats it by more than the seed-to-seed
spread (twice the larger bootstrap standard deviation of the two objectives over the seeds).
With several, the result is the Pareto front of the evaluations (:func:`pareto`):
``pareto.csv``, ``pareto.md``, ``pareto.png`` (the baseline marked) and one scenario file per
front point, ``front/point-NN.yaml``.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, Self

import numpy as np
import yaml
from pydantic import Field, ValidationError, model_validator

from shoal.config import ConfigModel
from shoal.inputs import load_yaml_file, short_repr
from shoal.onboard.params import ParamsError, format_validation_error
from shoal.sim.recording import write_atomic
from shoal.studies.sweeps.execute import base_scenario, check_jobs, run_chunk, scenario_of
from shoal.studies.sweeps.spec import RunSpec, SweepSpec, check_runs, check_span
from shoal.studies.sweeps.store import damaged_part, write_part

__all__ = [
    "SEARCHERS",
    "Evaluation",
    "OptimizeSpec",
    "Problem",
    "load_optimize_spec",
    "objective",
    "optimize",
    "pareto",
    "search",
]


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
        check_span(self.low, self.high)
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


class Mark(_Model):
    """A labelled point of the parameters (the missing ones at the scenario's values)."""

    label: str = Field(min_length=1, max_length=200)
    values: dict[str, float] = Field(min_length=1, max_length=64)


class OptimizeSpec(_Model):
    name: str = Field("optimize", min_length=1, max_length=200)
    description: str = Field("", max_length=100_000)
    scenario: str = Field(min_length=1, max_length=4096)
    set: list[str] = Field(default_factory=list, max_length=1000)
    parameters: list[Parameter] = Field(min_length=1, max_length=64)
    objective: Objective | None = None
    objectives: list[Objective] | None = Field(
        None, min_length=2, max_length=8, description="several: a Pareto front (tpe, nsga2)"
    )
    searcher: Literal["cma", "tpe", "nsga2"] = Field(
        "cma", description="CMA-ES, or Optuna's TPE or NSGA-II (the optimize extra)"
    )
    seeds: int = Field(8, ge=2, le=100_000, description="runs per evaluation")
    seed: int = Field(0, ge=0, le=2**62, description="seed of the optimiser's draws")
    budget: int = Field(60, ge=1, le=100_000, description="evaluations, the baseline included")
    popsize: int | None = Field(None, ge=2, le=1000)
    sigma0: float = Field(0.25, gt=0, le=1, description="initial step, in units of the bounds")
    marks: list[Mark] = Field(
        default_factory=list, max_length=16,
        description="several objectives: points evaluated on the same seeds and marked on "
        "the front's figure (e.g. the paper's published values)",
    )

    @model_validator(mode="after")
    def _one_objective_field(self) -> Self:
        if (self.objective is None) == (self.objectives is None):
            raise ValueError("give exactly one of objective (one) and objectives (several)")
        if self.objectives is not None and self.searcher == "cma":
            raise ValueError(
                "several objectives need a multi-objective searcher: searcher: tpe or nsga2"
            )
        check_runs(self.budget, self.seeds)
        return self

    @model_validator(mode="after")
    def _marks_name_parameters(self) -> Self:
        names = {p.path for p in self.parameters}
        for m in self.marks:
            if unknown := set(m.values) - names:
                raise ValueError(f"mark {m.label!r}: {sorted(unknown)} are no parameters")
        return self

    def goals(self) -> list[Objective]:
        """The objectives: one (``objective``) or several (``objectives``)."""
        return [self.objective] if self.objective is not None else list(self.objectives or [])

    def fingerprint(self) -> str:
        # the marks are evaluated after the search, each stored with its own key
        doc = self.model_dump(mode="json", exclude={"description", "marks"})
        for key, default in (("objectives", None), ("searcher", "cma")):
            if doc.get(key) == default:  # the fields of one objective and CMA-ES: as before
                doc.pop(key)
        return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()

    def as_sweep(self) -> SweepSpec:
        """The folder bookkeeping of a sweep with this spec's base, set and seeds."""
        return SweepSpec(name=self.name, scenario=self.scenario, set=self.set, seeds=self.seeds)


def load_optimize_spec(path: str | Path) -> OptimizeSpec:
    """Read and validate an optimize spec file, or a shipped example by name."""
    from shoal.sim.scenario import builtin_scenarios
    from shoal.studies.sweeps.spec import builtin_sweeps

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


def statistic(values: np.ndarray, name: str) -> float:
    """``name`` (mean, median, min, max or pNN, a percentile) of ``values``."""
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
    value = statistic(vals, spec.statistic)
    cost = 0.0
    for pen in spec.penalties:
        m = np.array([r.get(pen.metric) or 0 for r in rows], dtype=float)
        cost += pen.weight * (float(np.mean(m > pen.above)) if pen.above is not None else
                              float(np.mean(m)))  # fmt: skip
    return value - cost if spec.goal == "maximize" else -(value + cost)


def _scores(
    objectives: list[Objective], rows: list[dict[str, Any]], names: list[str]
) -> tuple[float, ...]:
    """Each objective's score of an evaluation's rows; a ParamsError naming an objective's or
    penalty's metric that no finished run has (a run's row holds each of its metrics, None
    where it has no value: a metric absent from every row is none of shoal's)."""
    done = [r for r in rows if r.get("status") == "complete"]
    for name in [m for o in objectives for m in (o.metric, *(p.metric for p in o.penalties))]:
        if done and not any(name in r for r in done):
            known = [k for k in done[0] if k not in _ROW_KEYS and k not in names]
            raise ParamsError(
                f"metric {short_repr(name, 100)}: no run has it; the runs' metrics: "
                f"{', '.join(known)}"
            )
    return tuple(objective(o, rows) for o in objectives)


#: A row's keys that are no metric.
_ROW_KEYS = {"run", "point", "seed", "status", "error", "wall_time_s", "evaluation"}


def _bootstrap_sd(spec: Objective, rows: list[dict[str, Any]], seed: int, draws: int = 400):
    rng = np.random.default_rng([seed, 7])
    k = len(rows)
    vals = [objective(spec, [rows[i] for i in rng.integers(0, k, k)]) for _ in range(draws)]
    return float(np.nanstd(vals))


def _params_doc(spec: OptimizeSpec, values: dict[str, float]) -> dict[str, Any]:
    from shoal.onboard.params import SwarmParams
    from shoal.sim.scenario import Scenario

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
    process). With several ``objectives`` the result is the Pareto front (:func:`pareto`),
    written as ``pareto.csv``, ``pareto.md``, ``pareto.png`` (the plot extra) and one
    scenario file per front point (``front/point-NN.yaml``).
    """
    from shoal.sim.runs import hold_folder, refuse_foreign, refuse_inside

    check_jobs(jobs)
    folder = Path(folder)
    base = base_scenario(spec.as_sweep())
    refuse_inside(folder, short_repr(str(folder), 160))
    if force:  # checked before the lock: a refused folder keeps no lock file
        refuse_foreign(folder, short_repr(str(folder), 160))
    with hold_folder(folder, "study"):  # one writer per study folder, for the whole study
        check_folder(folder, spec, force)
        return _optimize(spec, folder, base, log, jobs)


def _optimize(spec: OptimizeSpec, folder: Path, base, log, jobs: int) -> dict[str, Any]:
    """:func:`optimize` in its prepared folder, whose lock it holds."""
    names = [p.path for p in spec.parameters]
    defaults = _defaults(base, spec)
    objectives = spec.goals()
    problem = Problem(
        base=base,
        fixed=spec.set,
        seeds=spec.seeds,
        names=names,
        low=np.array([p.low for p in spec.parameters]),
        high=np.array([p.high for p in spec.parameters]),
        start={n: defaults[n] for n in names if n in defaults},
        overrides=lambda values: dict(values or {}),
        scores=lambda rows: _scores(objectives, rows, names),
    )
    for u in (0.0, 1.0):  # every parameter at its low, then high bound: checked before any run
        values = problem.values(np.full(len(names), u))
        try:
            scenario_of(base, spec.set, RunSpec(0, 0, 0, problem.overrides(values)))
        except ParamsError as err:
            raise ParamsError(f"the parameters at {_describe(values)}: {err}") from None
    with worker_pool(jobs) as pool:
        evals = search(problem, folder, spec.searcher, spec.budget, spec.seed, log, pool, jobs,
                       popsize=spec.popsize, sigma0=spec.sigma0)  # fmt: skip
        marks = _marks(spec, problem, folder, pool, jobs, log) if len(objectives) > 1 else []
    if len(objectives) > 1:
        return _pareto_result(spec, folder, base, evals, defaults, marks)
    base_eval = evals[0]
    best = max(
        (e for e in evals if np.isfinite(e.scores[0])), key=lambda e: e.scores[0], default=None
    )
    if best is None or (np.isfinite(base_eval.scores[0]) and best.scores[0] <= base_eval.scores[0]):
        best = base_eval
    base_value, value = base_eval.scores[0], best.scores[0]
    values = best.values
    sd = max(_bootstrap_sd(spec.objective, base_eval.rows, spec.seed),
             _bootstrap_sd(spec.objective, best.rows, spec.seed))  # fmt: skip
    sign = 1 if spec.objective.goal == "maximize" else -1
    gain = value - base_value
    result = {
        "baseline": {"values": {n: defaults.get(n) for n in names}, "objective": sign * base_value},
        "best": {"values": values, "objective": sign * value},
        "improvement": gain,  # in score units: positive is better, whatever the goal
        "seed_spread": sd,
        "significant": bool(values is not None and gain > 2 * sd),
        "evaluations": len(evals),
    }
    write_atomic(folder / "result.json", (json.dumps(result, indent=2) + "\n").encode())
    doc = _params_doc(spec, values or {n: defaults.get(n) for n in names})
    write_atomic(folder / "best.yaml", (  # whole or none: a file to run, never cut short
        f"# shoal optimize {spec.name}: objective {sign * value:.6g} "
        f"(baseline {sign * base_value:.6g})\n" + yaml.safe_dump(doc, sort_keys=False)
    ).encode())  # fmt: skip
    return result


# -- the shared search loop ---------------------------------------------------------------------


@dataclass
class Problem:
    """What :func:`search` searches: named parameters in bounds, how a point becomes the
    overrides of its runs, and how its runs' rows become scores.

    ``base`` / ``fixed``: the base scenario (a raw mapping) and its fixed ``--set`` overrides;
    every evaluation runs ``seeds`` runs, seeds ``first_seed`` to ``first_seed + seeds - 1``.
    ``names``, ``low``, ``high``: the parameters and their bounds (the searchers work in the
    unit cube of the bounds). ``start``: the baseline's values (evaluation 0, the scenario's
    own values: ``values`` None), the missing ones the middle of the bounds; the search starts
    there. ``overrides(values)``: the run values (``--set`` path -> value) of a point (None:
    the baseline). ``scores(rows)``: one score per objective, larger is better (NaN: no
    value).
    """

    base: dict[str, Any]
    fixed: list[str]
    seeds: int
    names: list[str]
    low: np.ndarray
    high: np.ndarray
    start: dict[str, float]
    overrides: Callable[[dict[str, float] | None], dict[str, Any]]
    scores: Callable[[list[dict[str, Any]]], tuple[float, ...]]
    first_seed: int = 0

    def unit(self, values: dict[str, float]) -> np.ndarray:
        x = np.array([values.get(n, np.nan) for n in self.names], dtype=float)
        x = np.where(np.isfinite(x), x, (self.low + self.high) / 2)
        return np.clip((x - self.low) / (self.high - self.low), 0.0, 1.0)

    def values(self, u: Any) -> dict[str, float]:
        return {n: float(a + (b - a) * x) for n, a, b, x in zip(self.names, self.low, self.high,
                                                               u, strict=True)}  # fmt: skip


@dataclass
class Evaluation:
    """One evaluated point: its index, parameter values (None: the baseline), its runs'
    rows and its scores (larger is better)."""

    index: int
    values: dict[str, float] | None
    rows: list[dict[str, Any]]
    scores: tuple[float, ...]


#: The searchers of :func:`search`: CMA-ES (one objective), Optuna's TPE (one or more) and
#: NSGA-II (several).
SEARCHERS = ("cma", "tpe", "nsga2")


@contextmanager
def worker_pool(jobs: int) -> Iterator[Any]:
    """A spawned process pool of ``jobs`` workers (None for ``jobs = 1``: this process)."""
    check_jobs(jobs)
    if jobs == 1:
        yield None
        return
    from concurrent.futures import ProcessPoolExecutor
    from multiprocessing import get_context

    from shoal.studies.sweeps.execute import start_worker, stop_workers

    pool = ProcessPoolExecutor(
        max_workers=jobs, mp_context=get_context("spawn"), initializer=start_worker,
        initargs=(os.getpid(),),
    )  # fmt: skip
    with pool:
        try:
            yield pool
        except KeyboardInterrupt:  # the workers end their runs at the step (no orphan computes)
            for _ in stop_workers(pool):
                pass
            raise


def run_rows(
    base: dict[str, Any], fixed: list[str], runs: list[RunSpec], pool: Any = None, jobs: int = 1
) -> list[dict[str, Any]]:
    """The rows of ``runs`` (:func:`shoal.studies.sweeps.execute.run_chunk`), split over ``jobs``
    workers of ``pool`` (None: in this process)."""
    if pool is None:
        return run_chunk(base, fixed, runs)
    size = -(-len(runs) // jobs)
    parts = [runs[k : k + size] for k in range(0, len(runs), size)]
    futures = [pool.submit(run_chunk, base, fixed, part) for part in parts]
    return [row for fut in futures for row in fut.result()]


def search(
    problem: Problem,
    folder: Path,
    searcher: str,
    budget: int,
    seed: int,
    log: Callable[[str], None],
    pool: Any = None,
    jobs: int = 1,
    popsize: int | None = None,
    sigma0: float = 0.25,
) -> list[Evaluation]:
    """Evaluate the baseline, then ``budget - 1`` points the ``searcher`` asks for; every
    evaluation's rows go to ``folder/evaluations.parquet/`` as it finishes, and a re-run
    replays the searcher from the stored ones (the same draws, the same tells), computing
    only what is missing. The searcher's randomness comes from ``seed``.

    ``cma``: CMA-ES (the ``cma`` package) from the baseline with step ``sigma0`` and
    ``popsize`` (default: cma's), one objective. ``tpe`` / ``nsga2``: Optuna's samplers, one
    or more objectives (``popsize``: NSGA-II's population). A point whose score is NaN is told
    as the worst (CMA-ES) or a failed trial (Optuna).
    """
    (folder / "evaluations.parquet").mkdir(parents=True, exist_ok=True)
    done = _stored(folder)
    evals: list[Evaluation] = []

    def run(runs: list[RunSpec]) -> list[dict[str, Any]]:
        return run_rows(problem.base, problem.fixed, runs, pool, jobs)

    def evaluate(candidates: list[dict[str, float] | None]) -> list[Evaluation]:
        """Every candidate's evaluation (None: the baseline), in order; the runs of those not
        stored yet (a generation's population x seeds) go out as one batch: one simulation
        per scenario shape (:func:`shoal.studies.sweeps.execute.run_chunk`)."""
        plans: list[tuple[int, dict[str, float] | None, dict[str, Any] | None]] = []
        todo: list[RunSpec] = []
        for values in candidates:
            index = len(evals) + len(plans)
            if index in done:
                rows = done[index]
                stored = {n: rows[0].get(n) for n in (values or {})}
                if any(
                    not np.isclose(stored[n], v, rtol=1e-12, atol=0)
                    for n, v in (values or {}).items()
                ):
                    raise ParamsError(
                        f"{short_repr(str(folder), 160)}: stored evaluation {index} was made at "
                        f"{_describe(stored)}, the searcher now asks {_describe(values)} "
                        "(another cma or optuna version?); use --force to start over"
                    )
                plans.append((index, values, None))
                continue
            ov = problem.overrides(values)
            runs = [
                RunSpec(index * problem.seeds + k, index, problem.first_seed + k, ov)
                for k in range(problem.seeds)
            ]
            scenario_of(problem.base, problem.fixed, runs[0])  # a bad path fails here, one line
            plans.append((index, values, ov))
            todo.extend(runs)
        fresh: dict[int, list[dict[str, Any]]] = {}
        for row in run(todo) if todo else []:
            fresh.setdefault(row["point"], []).append(row)
        out = []
        for index, values, ov in plans:
            if ov is None:
                rows = done[index]
            else:
                rows = fresh[index]
                for row in rows:
                    for key in ov:
                        if key not in (values or {}):
                            row.pop(key, None)
                    row.update(values or {})
                    row["evaluation"] = index
                _write(folder, index, rows)
            ev = Evaluation(index, values, rows, tuple(float(v) for v in problem.scores(rows)))
            if ov is not None:
                log(f"evaluation {index}: {_describe(values)} -> "
                    + ", ".join(f"{v:.4g}" for v in ev.scores))  # fmt: skip
            evals.append(ev)
            out.append(ev)
        return out

    evaluate([None])
    if searcher == "cma":
        _cma_loop(problem, evaluate, evals, budget, seed, popsize, sigma0)
    elif searcher in ("tpe", "nsga2"):
        _optuna_loop(problem, evaluate, evals, budget, seed, popsize, searcher)
    else:
        raise ParamsError(f"searcher {searcher!r}: expected one of {', '.join(SEARCHERS)}")
    return evals


def _cma_loop(problem, evaluate, evals, budget, seed, popsize, sigma0) -> None:
    import cma

    rng = np.random.default_rng(seed)
    opts = {
        "bounds": [0.0, 1.0],
        "seed": float("nan"),
        "randn": lambda lam, n: rng.standard_normal((lam, n)),
        "verbose": -9,
        "maxfevals": max(1, budget - 1),
    }
    if popsize:
        opts["popsize"] = popsize
    es = cma.CMAEvolutionStrategy(list(problem.unit(problem.start)), sigma0, opts)
    while len(evals) < budget and not es.stop():
        xs = es.ask()
        xs = xs[: budget - len(evals)]
        losses = []
        for ev in evaluate([problem.values(x) for x in xs]):  # one generation, one batch
            value = ev.scores[0]
            losses.append(-value if np.isfinite(value) else 1e300)
        if len(losses) < es.popsize:
            break  # the budget ends inside a generation
        es.tell(xs, losses)


def _optuna_loop(problem, evaluate, evals, budget, seed, popsize, searcher) -> None:
    import optuna
    from optuna.distributions import FloatDistribution
    from optuna.trial import TrialState, create_trial

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    k = len(evals[0].scores)
    if searcher == "nsga2":
        sampler: Any = optuna.samplers.NSGAIISampler(seed=seed, population_size=popsize or 8)
    else:
        sampler = optuna.samplers.TPESampler(seed=seed, multivariate=True,
                                             n_startup_trials=min(10, max(2, budget // 4)))
    study = optuna.create_study(directions=["maximize"] * k, sampler=sampler)
    dists = {f"x{i}": FloatDistribution(0.0, 1.0) for i in range(len(problem.names))}

    def told(ev: Evaluation) -> tuple[Any, Any]:
        if all(np.isfinite(ev.scores)):
            return TrialState.COMPLETE, list(ev.scores)
        return TrialState.FAIL, None

    state, vals = told(evals[0])  # the baseline, at its point in the unit cube
    params = {f"x{i}": float(u) for i, u in enumerate(problem.unit(problem.start))}
    study.add_trial(create_trial(params=params, distributions=dists, state=state, values=vals))
    while len(evals) < budget:
        trial = study.ask(dists)
        u = [trial.params[f"x{i}"] for i in range(len(problem.names))]
        (ev,) = evaluate([problem.values(u)])
        state, vals = told(ev)
        study.tell(trial, vals, state=state)


def pareto(scores: np.ndarray) -> np.ndarray:
    """The non-dominated rows of ``scores`` (E, K), every column larger-is-better: a row is
    on the front when no other row is at least as good in every column and better in one.
    Rows with a NaN are never on it. Returns a bool mask (E,)."""
    s = np.asarray(scores, dtype=float)
    ok = np.all(np.isfinite(s), axis=1)
    front = ok.copy()
    for i in np.flatnonzero(ok):
        others = s[ok]
        dominated = np.any(np.all(others >= s[i], axis=1) & np.any(others > s[i], axis=1))
        front[i] = not dominated
    return front


def _marks(spec, problem: Problem, folder: Path, pool, jobs: int, log) -> list[Evaluation]:
    """Each mark evaluated on the search's seeds (``marks.parquet/``, reused on a re-run);
    the runs of the marks not stored go out as one batch, like a generation."""
    import pyarrow.parquet as pq

    where = folder / "marks.parquet"
    where.mkdir(exist_ok=True)
    keys = [json.dumps(m.model_dump(mode="json"), sort_keys=True) for m in spec.marks]
    found: dict[int, list[dict[str, Any]]] = {}
    todo: list[RunSpec] = []
    for k, mark in enumerate(spec.marks):
        part = where / f"part-{k:06d}.parquet"
        rows = pq.read_table(part).to_pylist() if part.exists() else []
        if rows and rows[0].get("mark") == keys[k]:
            found[k] = rows
            continue
        values = {**problem.start, **mark.values}
        todo.extend(RunSpec(k * problem.seeds + j, k, problem.first_seed + j, values)
                    for j in range(problem.seeds))  # fmt: skip
    fresh: dict[int, list[dict[str, Any]]] = {}
    for row in run_rows(problem.base, problem.fixed, todo, pool, jobs) if todo else []:
        fresh.setdefault(row["point"], []).append(row)
    out = []
    for k, mark in enumerate(spec.marks):
        if k not in found:
            found[k] = fresh[k]
            for row in found[k]:
                row["mark"] = keys[k]
            write_part(where / f"part-{k:06d}.parquet", found[k])
            log(f"mark {mark.label}: {_describe(mark.values)}")
        values = {**problem.start, **mark.values}
        out.append(Evaluation(k, values, found[k], problem.scores(found[k])))
    return out


def _pareto_result(spec, folder: Path, base, evals, defaults, marks) -> dict[str, Any]:
    objectives = spec.goals()
    signs = [1 if o.goal == "maximize" else -1 for o in objectives]
    labels = [f"{o.statistic}({o.metric})" for o in objectives]
    scores = np.array([e.scores for e in evals])
    front = pareto(scores)
    names = [p.path for p in spec.parameters]
    values = [e.values or {n: defaults.get(n) for n in names} for e in evals]
    shown = scores * np.array(signs)  # the objectives' own values (not negated)
    order = [int(i) for i in np.flatnonzero(front)]
    order.sort(key=lambda i: shown[i, 0])
    (folder / "front").mkdir(exist_ok=True)
    for old in (folder / "front").glob("point-*.yaml"):
        old.unlink()
    points = []
    for rank, i in enumerate(order):
        sc = scenario_of(base, spec.set, RunSpec(0, 0, 0, dict(values[i])))
        write_atomic(folder / "front" / f"point-{rank:02d}.yaml", (
            f"# shoal optimize {spec.name}: Pareto point {rank} (evaluation {i}): "
            + ", ".join(f"{lab} = {shown[i, k]:.6g}" for k, lab in enumerate(labels))
            + "\n" + sc.to_yaml()
        ).encode())  # fmt: skip
        objs = dict(zip(labels, shown[i].tolist(), strict=True))
        points.append({"evaluation": i, "values": values[i], "baseline": i == 0,
                       "objectives": objs})  # fmt: skip
    header = ["evaluation", *names, *labels, "front"]
    lines = [",".join(header)]
    table = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for i in range(len(evals)):
        cells = [str(i), *(f"{values[i].get(n, float('nan')):.6g}" for n in names),
                 *(f"{v:.6g}" for v in shown[i]), "yes" if front[i] else ""]  # fmt: skip
        lines.append(",".join(cells))
        if front[i]:
            table.append("| " + " | ".join(cells) + " |")
    (folder / "pareto.csv").write_text("\n".join(lines) + "\n")
    marked = [(m.label, np.array(e.scores) * np.array(signs))
              for m, e in zip(spec.marks, marks, strict=True)]  # fmt: skip
    for (label, v), e in zip(marked, marks, strict=True):
        cells = [f"{label} (mark)", *(f"{(e.values or {}).get(n, float('nan')):.6g}"
                                       for n in names), *(f"{x:.6g}" for x in v), ""]  # fmt: skip
        table.append("| " + " | ".join(cells) + " |")
    (folder / "pareto.md").write_text(
        f"# Pareto front of {spec.name}\n\n{len(order)} of {len(evals)} evaluations are on the "
        f"front (evaluation 0 is the scenario's own values: "
        f"{', '.join(f'{n} = {defaults.get(n)}' for n in names)}).\n\n" + "\n".join(table) + "\n"
    )
    figure = _pareto_figure(folder / "pareto.png", shown, front, labels, spec.name, marked)
    result = {
        "objectives": labels,
        "front": points,
        "baseline": {
            "values": {n: defaults.get(n) for n in names},
            "objectives": dict(zip(labels, shown[0].tolist(), strict=True)),
            "on_front": bool(front[0]),
        },
        "evaluations": len(evals),
        "figure": figure,
        "marks": [
            {
                "label": m.label,
                "values": e.values,
                "objectives": dict(zip(labels, v.tolist(), strict=True)),
            }
            for m, e, (_, v) in zip(spec.marks, marks, marked, strict=True)
        ],
    }
    write_atomic(
        folder / "result.json", (json.dumps(result, indent=2, default=_none) + "\n").encode()
    )
    return result


def _none(value: Any) -> Any:
    return None


def _pareto_figure(path: Path, shown, front, labels, title, marked=()) -> str | None:
    """The first two objectives of every evaluation, the front joined, the baseline (the
    scenario's own values, e.g. the paper's defaults) marked; None without matplotlib."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return None
    fig, ax = plt.subplots(figsize=(6.4, 4.8))
    ax.scatter(shown[:, 0], shown[:, 1], s=14, c="0.6", label="evaluations")
    idx = np.flatnonzero(front)
    idx = idx[np.argsort(shown[idx, 0])]
    ax.plot(shown[idx, 0], shown[idx, 1], "o-", c="C0", ms=6, label="Pareto front")
    ax.scatter(shown[:1, 0], shown[:1, 1], marker="*", s=220, c="C3", zorder=5,
               label="scenario's own values (evaluation 0)")  # fmt: skip
    for k, (label, v) in enumerate(marked):
        ax.scatter([v[0]], [v[1]], marker="D", s=70, c=f"C{k + 4}", zorder=5, label=label)
    ax.set_xlabel(labels[0])
    ax.set_ylabel(labels[1])
    ax.set_title(f"{title}: Pareto front")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return str(path.name)


def _describe(values: dict[str, float] | None) -> str:
    if not values:
        return "the scenario's own values"
    return ", ".join(f"{k}={v:.4g}" for k, v in values.items())


def _defaults(base: dict[str, Any], spec: OptimizeSpec) -> dict[str, float]:
    """The base scenario's value of each parameter (after the fixed overrides)."""
    sc = scenario_of(base, spec.set, RunSpec(0, 0, 0, {}))
    doc = sc.model_dump(mode="json")
    from shoal.onboard.params import SwarmParams
    from shoal.sim.scenario import Scenario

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


def check_folder(folder: Path, spec: Any, force: bool) -> None:
    """Prepare a study folder for ``spec`` (any spec with ``fingerprint``): emptied with
    ``force``; one that holds another spec is refused, naming the fields that changed."""
    from shoal.sim.runs import FOLDER_KINDS, clear_folder, folder_kind

    if folder.exists() and not folder.is_dir():
        raise ParamsError(f"{short_repr(str(folder), 160)}: exists and is no folder")
    kind = folder_kind(folder)
    if kind not in (None, "study"):  # --force or not: another command's results
        raise ParamsError(
            f"{short_repr(str(folder), 160)}: holds {FOLDER_KINDS[kind]}, not a study; choose "
            "another folder"
        )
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
        write_atomic(spec_file, yaml.safe_dump(doc, sort_keys=False).encode())  # whole or none


def _stored(folder: Path) -> dict[int, list[dict[str, Any]]]:
    """The stored evaluations: index -> its runs' rows."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    out: dict[int, list[dict[str, Any]]] = {}
    for part in sorted((folder / "evaluations.parquet").glob("part-*.parquet")):
        try:
            rows = pq.read_table(part).to_pylist()
        except (OSError, pa.ArrowException) as err:  # cut short, or no Parquet at all
            raise damaged_part(part, err) from None
        if rows:
            out[int(rows[0]["evaluation"])] = rows
    return out


def _write(folder: Path, index: int, rows: list[dict[str, Any]]) -> None:
    write_part(folder / "evaluations.parquet" / f"part-{index:06d}.parquet", rows)
