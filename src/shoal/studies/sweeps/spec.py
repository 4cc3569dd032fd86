"""Sweep specifications: which runs a study is made of.

A sweep spec (YAML, validated by :class:`SweepSpec`) names a base scenario (built-in or a
file), fixed ``set`` overrides (the CLI's ``--set`` strings), the ``vary`` fields and the
number of ``seeds`` per point. :meth:`SweepSpec.runs` expands it into :class:`RunSpec` s, one
per (point, seed), in a fixed order: the run with index ``point * seeds + k`` has seed
``seed + k``, so every point sees the same seeds (common random numbers: differences between
points are not seed noise).

Each ``vary`` entry has a scenario ``path`` (any ``--set`` path, list indices included, e.g.
``interferers.0.start``) and exactly one way to vary it:

* ``values: [...]``: the listed values (any YAML value: numbers, booleans, lists);
* ``grid: {low, high, num}``: ``num`` evenly spaced numbers from ``low`` to ``high``;
* ``uniform: {low, high}``: a random number (or, with lists of equal length, a random vector)
  within the bounds;
* ``direction: {radius, center}``: a random point on the horizontal circle of ``radius`` m
  about ``center`` (an approach direction drawn uniformly).

The points are the Cartesian product of the ``values`` / ``grid`` entries (in the order given;
the last varies fastest) with ``samples`` draws of the random entries whose ``per`` is
``point`` (drawn by ``sampler``: independent ``random`` draws or a Latin hypercube, ``lhs``,
over their components). A random entry with ``per: run`` is drawn anew for every run.
Every draw comes from generators seeded by ``draw_seed`` and the point / run index, so the
same spec always expands to the same runs.

A study grows: a spec that only adds seeds, points or values to another one
(:meth:`SweepSpec.reuse_from`) keeps every run they share, since a run is the same run
whatever its index (its varied values and its seed make it), and only the new ones run
(:mod:`shoal.studies.sweeps.store` renumbers the finished rows).
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, Self

import numpy as np
from pydantic import Field, ValidationError, model_validator

from shoal.config import ConfigModel
from shoal.inputs import load_yaml_file, packaged_files, short_repr
from shoal.onboard.params import ParamsError, format_validation_error

__all__ = ["MAX_RUNS", "RunSpec", "SweepSpec", "Varied", "builtin_sweeps", "load_sweep_spec"]

#: Fields a grown spec may change (with every finished run still among its runs).
GROWABLE = ("seeds", "seed", "samples", "vary")
#: Fields that change no result (left out of the fingerprint).
NO_RESULT = ("record", "chunk", "description", "ensemble")

#: Most runs one sweep (or one search, its evaluations times its seeds) may expand to: a
#: million runs of the smallest shipped scenario are about 14 hours of one core, and the
#: expanded list alone holds about 280 MB.
MAX_RUNS = 1_000_000


def check_runs(budget: int, seeds: int) -> None:
    """A search's runs, ``budget`` evaluations of ``seeds`` runs each, are at most
    :data:`MAX_RUNS` (a sweep's bound); raises ValueError (in a spec's validator) otherwise."""
    if budget * seeds > MAX_RUNS:
        raise ValueError(
            f"budget = {budget:,} evaluations x seeds = {seeds:,} is {budget * seeds:,} runs: "
            f"at most {MAX_RUNS:,}"
        )


_PATH = r"^[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z0-9_]+){0,15}$"


class _Model(ConfigModel):
    """Unknown keys, non-finite numbers and booleans for numbers are rejected (ConfigModel)."""


def check_span(low: Any, high: Any) -> None:
    """Refuse bounds whose difference overflows (each is finite, ``high - low`` is not):
    the values between them would not be numbers."""
    with np.errstate(over="ignore"):
        span = np.atleast_1d(np.asarray(high, dtype=float) - np.asarray(low, dtype=float))
    if not np.isfinite(span).all():
        raise ValueError(f"high - low = {high!r} - {low!r} overflows: choose closer bounds")


class GridRange(_Model):
    low: float = Field(description="first value")
    high: float = Field(description="last value")
    num: int = Field(ge=1, le=100_000, description="number of values, at most 100,000")

    @model_validator(mode="after")
    def _span(self) -> Self:
        check_span(self.low, self.high)
        return self


class UniformRange(_Model):
    low: float | list[float] = Field(description="lower bound (a number or a vector)")
    high: float | list[float] = Field(description="upper bound, same shape as low")

    @model_validator(mode="after")
    def _shapes(self) -> Self:
        lo, hi = np.atleast_1d(self.low), np.atleast_1d(self.high)
        if lo.shape != hi.shape or isinstance(self.low, list) != isinstance(self.high, list):
            raise ValueError(f"low {self.low!r} and high {self.high!r} must have the same shape")
        if len(lo) == 0 or len(lo) > 16:
            raise ValueError("a vector bound has 1 to 16 components")
        if np.any(lo > hi):
            raise ValueError(f"low {self.low!r} must not exceed high {self.high!r}")
        check_span(self.low, self.high)
        return self

    @property
    def dims(self) -> int:
        return len(np.atleast_1d(self.low))


class DirectionRange(_Model):
    radius: float = Field(gt=0, le=1e6, description="distance from the centre [m]")
    center: tuple[float, float, float] = Field(
        (0.0, 0.0, 0.0), description="centre of the circle [m]; z is kept"
    )


class Varied(_Model):
    """One varied scenario field (module docstring)."""

    path: str = Field(
        pattern=_PATH, max_length=400, description="scenario field, as a --set path [-]"
    )
    values: list[Any] | None = Field(None, min_length=1, max_length=100_000)
    grid: GridRange | None = None
    uniform: UniformRange | None = None
    direction: DirectionRange | None = None
    per: Literal["point", "run"] = Field(
        "point", description="random entries: drawn once per point, or anew for every run"
    )

    @model_validator(mode="after")
    def _one_way(self) -> Self:
        if self.path in ("seed", "run", "point"):
            raise ValueError(
                f"vary {self.path!r}: the runs' {self.path}s are the sweep's own (seed: its "
                "first seed, seeds: how many per point); it cannot be varied"
            )
        given = [k for k in ("values", "grid", "uniform", "direction") if getattr(self, k)]
        if len(given) != 1:
            raise ValueError(
                f"vary {self.path!r}: give exactly one of values, grid, uniform, direction "
                f"(got {', '.join(given) or 'none'})"
            )
        if self.per == "run" and not self.random:
            raise ValueError(f"vary {self.path!r}: per: run applies to uniform / direction only")
        return self

    @property
    def random(self) -> bool:
        return self.uniform is not None or self.direction is not None

    def levels(self) -> list[Any]:
        """The values of a ``values`` / ``grid`` entry."""
        if self.values is not None:
            return list(self.values)
        assert self.grid is not None
        return [float(x) for x in np.linspace(self.grid.low, self.grid.high, self.grid.num)]

    @property
    def dims(self) -> int:
        """Random components one draw needs (a direction: one angle)."""
        return self.uniform.dims if self.uniform is not None else 1

    def from_unit(self, u: np.ndarray) -> Any:
        """The value for unit-cube coordinates ``u`` (``dims``,) in [0, 1)."""
        if self.uniform is not None:
            lo, hi = np.atleast_1d(self.uniform.low), np.atleast_1d(self.uniform.high)
            x = lo + u * (hi - lo)
            return [float(v) for v in x] if isinstance(self.uniform.low, list) else float(x[0])
        assert self.direction is not None
        angle = 2 * math.pi * float(u[0])
        cx, cy, cz = self.direction.center
        r = self.direction.radius
        return [cx + r * math.cos(angle), cy + r * math.sin(angle), cz]


class SweepSpec(_Model):
    """A sweep: a base scenario, fixed overrides, varied fields, seeds (module docstring)."""

    name: str = Field("sweep", min_length=1, max_length=200, description="short name")
    description: str = Field("", max_length=100_000)
    scenario: str = Field(
        min_length=1, max_length=4096, description="built-in scenario name or YAML file"
    )
    set: list[str] = Field(
        default_factory=list, max_length=1000, description="fixed --set overrides"
    )
    vary: list[Varied] = Field(default_factory=list, max_length=64)
    seeds: int = Field(1, ge=1, le=MAX_RUNS, description="seeds per point")
    seed: int = Field(0, ge=0, le=2**62, description="first seed")
    samples: int = Field(1, ge=1, le=MAX_RUNS, description="draws of the per-point random entries")
    sampler: Literal["random", "lhs"] = Field("random", description="how points are drawn")
    draw_seed: int = Field(0, ge=0, le=2**62, description="seed of the random entries' draws")
    record: bool = Field(False, description="write a run folder per run (runs/<index>)")
    ensemble: bool = Field(
        True,
        description="step the runs of a task that share a shape together (shoal.sim.ensemble; "
        "the same metrics, bit for bit); false: one run after the other",
    )
    chunk: int | None = Field(
        None, ge=1, le=100_000, description="runs per task; None: chosen from the run count"
    )

    @model_validator(mode="after")
    def _size(self) -> Self:
        paths = [v.path for v in self.vary]
        if len(set(paths)) != len(paths):
            raise ValueError(f"vary names a path twice: {paths}")
        if self.n_runs > MAX_RUNS:
            raise ValueError(f"the sweep expands to {self.n_runs:,} runs: at most {MAX_RUNS:,}")
        return self

    @property
    def n_points(self) -> int:
        count = math.prod(len(v.levels()) for v in self.vary if not v.random)
        if any(v.random and v.per == "point" for v in self.vary):
            count *= self.samples
        return count

    @property
    def n_runs(self) -> int:
        return self.n_points * self.seeds

    def fingerprint(self) -> str:
        """SHA-256 of the canonical form: two specs with the same fingerprint expand to the
        same runs (``record``, ``chunk`` and ``ensemble`` excluded: they change no result)."""
        doc = self.model_dump(mode="json", exclude=set(NO_RESULT))
        return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()

    def points(self) -> list[dict[str, Any]]:
        """The varied values of each point, in order."""
        fixed = [v for v in self.vary if not v.random]
        drawn = [v for v in self.vary if v.random and v.per == "point"]
        grid = list(itertools.product(*(v.levels() for v in fixed))) or [()]
        draws: list[dict[str, Any]] = [{}]
        if drawn:
            dims = sum(v.dims for v in drawn)
            rng = np.random.default_rng([self.draw_seed, 0])
            if self.sampler == "lhs":
                from scipy.stats import qmc

                unit = qmc.LatinHypercube(d=dims, seed=rng).random(self.samples)
            else:
                unit = rng.random((self.samples, dims))
            draws = []
            for row in unit:
                at, point = 0, {}
                for v in drawn:
                    point[v.path] = v.from_unit(row[at : at + v.dims])
                    at += v.dims
                draws.append(point)
        out = []
        for combo in grid:
            base = {v.path: val for v, val in zip(fixed, combo, strict=True)}
            out.extend({**base, **d} for d in draws)
        return out

    def runs(self) -> list[RunSpec]:
        """Every run, in index order (module docstring)."""
        per_run = [v for v in self.vary if v.random and v.per == "run"]
        out = []
        for p, values in enumerate(self.points()):
            for k in range(self.seeds):
                index = p * self.seeds + k
                vals = dict(values)
                if per_run:
                    rng = np.random.default_rng([self.draw_seed, 1, index])
                    for v in per_run:
                        vals[v.path] = v.from_unit(rng.random(v.dims))
                out.append(RunSpec(index, p, self.seed + k, vals))
        return out

    def changed_fields(self, old: dict[str, Any]) -> list[str]:
        """The result-changing fields in which this spec differs from ``old`` (a dumped spec)."""
        mine = self.model_dump(mode="json")
        return [
            k
            for k in sorted(set(old) | set(mine))
            if k not in NO_RESULT and old.get(k) != mine.get(k)
        ]

    def reuse_from(self, old: SweepSpec) -> dict[int, RunSpec] | None:
        """The runs of ``old`` that this spec holds too, by ``old`` 's run index: the same
        base, fixed overrides and varied paths, only more seeds, points or values, so that
        every run of ``old`` is one of this spec's (its varied values and seed equal).

        Returns None when this spec is no growth of ``old`` (another field changed, or a run
        of ``old`` is not among this spec's runs).
        """
        if any(k not in GROWABLE for k in self.changed_fields(old.model_dump(mode="json"))):
            return None
        if sorted(v.path for v in self.vary) != sorted(v.path for v in old.vary):
            return None
        mine = {r.key(): r for r in self.runs()}
        out = {}
        for r in old.runs():
            new = mine.get(r.key())
            if new is None:
                return None
            out[r.index] = new
        return out


@dataclass(frozen=True)
class RunSpec:
    """One run of a sweep: its ``index``, ``point``, ``seed`` and varied ``values``."""

    index: int
    point: int
    seed: int
    values: dict[str, Any]

    def key(self) -> tuple[str, int]:
        """What makes the run: its varied values and its seed (not its index)."""
        return json.dumps(self.values, sort_keys=True), self.seed

    def overrides(self, fixed: list[str]) -> list[str]:
        """The --set overrides of this run: the fixed ones, the varied values, the seed."""
        varied = [f"{path}={json.dumps(value)}" for path, value in self.values.items()]
        return [*fixed, *varied, f"seed={self.seed}"]


def builtin_sweeps(kind: str = "") -> dict[str, Path]:
    """Names and files of the example specs shipped with shoal: sweeps (``kind=""``) or
    optimisations (``kind="optimize"``)."""
    return packaged_files("studies", "sweeps", "examples", *([kind] if kind else []))


def load_sweep_spec(path: str | Path) -> SweepSpec:
    """Read and validate a sweep spec file, or a shipped example by name
    (:func:`builtin_sweeps`); a relative ``scenario`` file is resolved against the spec's
    folder (a built-in scenario name stays a name).

    Raises
    ------
    ParamsError
        One line naming the file and the bad field.
    """
    from shoal.sim.scenario import builtin_scenarios

    p = builtin_sweeps().get(str(path), Path(path))
    try:
        p.stat()
    except OSError:
        raise ParamsError(
            f"sweep spec {short_repr(str(path), 120)}: no such file or shipped example "
            f"({', '.join(builtin_sweeps())})"
        ) from None
    data = load_yaml_file(p, "sweep spec") or {}
    if not isinstance(data, dict):
        raise ParamsError(f"{short_repr(str(p), 120)}: expected a mapping of sweep fields")
    scen = data.get("scenario")
    if isinstance(scen, str) and scen not in builtin_scenarios():
        candidate = Path(scen)
        if not candidate.is_absolute():
            data["scenario"] = str((p.parent / candidate).resolve())
    try:
        return SweepSpec.model_validate(data)
    except ValidationError as err:
        raise ParamsError(format_validation_error(err, p.name, SweepSpec)) from None
