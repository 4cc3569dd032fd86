"""Scenarios: a validated description of one experiment, loaded from YAML.

A scenario says who flies (``swarm``), with which model (``params``, a
:class:`~shoal.params.SwarmParams`; ``controller``), what they sense (``sensing``) and how they
talk (``radio``), who chases them (``interferers``), for how long and how finely
(``duration``, ``timing``), and what is recorded (``record``). Built-in scenarios ship in
``shoal/scenarios/*.yaml`` (``shoal scenarios`` lists them); any file with the same schema
works too.

Overrides ``path.to.field=value`` (the CLI's ``--set``) are applied to the raw mapping before
validation, values parsed as YAML. Paths that start with a :class:`SwarmParams` section
(``escape.k=12``, ``cohesion.d_min=2.5``) are shorthand for ``params.<...>``.

Validation errors name the field, the value and what is allowed
(:class:`~shoal.params.ParamsError`).
"""

from __future__ import annotations

import copy
from importlib import resources
from pathlib import Path
from typing import Any, Literal, Self

import yaml
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    field_validator,
    model_validator,
)

from shoal.controller import ControllerConfig
from shoal.hostile import HostileConfig
from shoal.interferers import InterfererConfig
from shoal.params import ParamsError, SwarmParams, format_validation_error
from shoal.radio import RadioConfig
from shoal.sensors import SensingConfig
from shoal.vehicles import TrackerConfig, VehicleConfig

__all__ = [
    "GeneratorConfig",
    "RecordConfig",
    "Scenario",
    "SwarmConfig",
    "TimingConfig",
    "apply_overrides",
    "builtin_scenarios",
    "load_scenario",
    "parse_override",
]

Vec3 = tuple[float, float, float]


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class TimingConfig(_Model):
    physics_dt: float = Field(0.01, gt=0, description="physics step [s] (100 Hz)")
    control_dt: float = Field(
        0.1, gt=0, description="control step [s] (10 Hz, the localisation rate)"
    )

    @model_validator(mode="after")
    def _multiple(self) -> Self:
        ratio = self.control_dt / self.physics_dt
        if ratio < 1 - 1e-9 or abs(ratio - round(ratio)) > 1e-6:
            raise ValueError(
                f"control_dt = {self.control_dt} must be a whole multiple (>= 1) of "
                f"physics_dt = {self.physics_dt}"
            )
        return self

    @property
    def substeps(self) -> int:
        return round(self.control_dt / self.physics_dt)


class GeneratorConfig(_Model):
    """Initial positions drawn at random or on a lattice, centred on ``center``."""

    kind: Literal["disc", "ball", "lattice"] = Field(
        "disc", description="'disc' (2-D), 'ball' (3-D) uniform with min spacing, or 'lattice'"
    )
    radius: float | None = Field(
        None, gt=0, description="radius of the disc/ball [m]; None: sized to the spacing"
    )
    min_spacing: float = Field(2.5, gt=0, description="minimum distance between agents [m]")
    spacing: float = Field(3.0, gt=0, description="lattice constant [m] (lattice only)")
    center: Vec3 = Field((0.0, 0.0, 0.0), description="centre [m]; z is the altitude in 2-D")


class SwarmConfig(_Model):
    n: int | None = Field(None, ge=1, description="number of agents (default: len(positions))")
    positions: list[Vec3] | None = Field(None, description="explicit initial positions [m]")
    generator: GeneratorConfig | None = Field(None, description="or: how to draw them")
    velocities: list[Vec3] | None = Field(None, description="initial velocities [m/s]")
    frozen: bool = Field(False, description="agents hold still; sensing and protocol still run")
    settle: float = Field(
        0.0, ge=0, description="flock this long without interferers before t = 0 [s]"
    )
    body_radius: float = Field(0.3, gt=0, description="UAV radius [m] (diameter < 0.6 m)")
    vehicle: VehicleConfig = TrackerConfig()

    @model_validator(mode="after")
    def _positions(self) -> Self:
        if self.positions is None and self.generator is None:
            raise ValueError("give swarm.positions or swarm.generator")
        if self.positions is not None and self.generator is not None:
            raise ValueError("give swarm.positions or swarm.generator, not both")
        if self.positions is not None and self.n is not None and self.n != len(self.positions):
            raise ValueError(
                f"n = {self.n} does not match the {len(self.positions)} positions given"
            )
        if self.generator is not None and self.n is None:
            raise ValueError("swarm.n is required with swarm.generator")
        if self.velocities is not None and len(self.velocities) != self.count:
            raise ValueError(
                f"velocities has {len(self.velocities)} entries, expected {self.count} (one "
                "per agent)"
            )
        return self

    @property
    def count(self) -> int:
        return self.n if self.n is not None else len(self.positions or [])


class RecordConfig(_Model):
    every: int = Field(1, ge=1, description="record agent states every k-th control step")
    events: bool = Field(True, description="write the event log (messages, mode changes)")
    batch_rows: int = Field(
        200_000, ge=1000, description="rows buffered before a part of the tables is written"
    )
    chunk_steps: int = Field(
        100,
        ge=1,
        description="control steps between two parts of the tables: what a killed run can "
        "lose at most",
    )
    checkpoint_seconds: float = Field(
        60.0,
        gt=0,
        description="wall time between two checkpoints a stopped run resumes from [s]",
    )
    metrics: list[str] = Field(
        default_factory=list,
        description="plug-in metrics to compute, by name (shoal.metrics.METRICS)",
    )

    @field_validator("metrics")
    @classmethod
    def _known_metrics(cls, names: list[str]) -> list[str]:
        from shoal.metrics import METRICS

        unknown = [n for n in names if n not in METRICS]
        if unknown:
            raise ValueError(
                f"unknown metric(s) {', '.join(map(repr, unknown))}: the plug-in metrics are "
                f"{', '.join(METRICS) or 'none'}"
            )
        if len(set(names)) != len(names):
            raise ValueError(f"metrics {names!r} names a metric twice")
        return names


class Scenario(_Model):
    name: str = Field("custom", description="short name")
    description: str = ""
    seed: int = Field(0, ge=0, description="seed of every random draw")
    duration: float = Field(60.0, gt=0, description="simulated time [s]")
    dimensions: Literal[2, 3] = Field(
        2, description="2: altitude fixed at the initial z (the paper's experiments); 3: free"
    )
    timing: TimingConfig = TimingConfig()
    swarm: SwarmConfig
    params: SwarmParams = SwarmParams()
    controller: ControllerConfig = ControllerConfig()
    sensing: SensingConfig = SensingConfig()
    radio: RadioConfig = RadioConfig()
    interferers: list[InterfererConfig] = Field(default_factory=list)
    hostile: list[HostileConfig] = Field(
        default_factory=list, description="hostile transmitters attacking the protocol"
    )
    record: RecordConfig = RecordConfig()
    engine: Literal["reference", "batch"] = Field(
        "batch",
        description="'batch': all onboard controllers in one compiled step (shoal.batch); "
        "'reference': one SwarmController per agent (the specification, slow)",
    )

    @model_validator(mode="after")
    def _consistent(self) -> Self:
        if abs(self.controller.control_period - self.timing.control_dt) > 1e-12:
            raise ValueError(
                f"controller.control_period = {self.controller.control_period} must equal "
                f"timing.control_dt = {self.timing.control_dt} (leave it unset: it follows "
                "timing.control_dt)"
            )
        return self

    @classmethod
    def from_dict(cls, data: dict[str, Any], source: str = "scenario") -> Scenario:
        data = copy.deepcopy(data)
        # the controller's period is the control step unless the user says otherwise
        timing = data.get("timing") or {}
        ctrl = data.setdefault("controller", {}) or {}
        if isinstance(ctrl, dict) and isinstance(timing, dict) and "control_dt" in timing:
            ctrl.setdefault("control_period", timing["control_dt"])
            data["controller"] = ctrl
        try:
            return cls.model_validate(data)
        except ValidationError as err:
            raise ParamsError(format_validation_error(err, source)) from None

    def to_yaml(self) -> str:
        return yaml.safe_dump(self.model_dump(mode="json"), sort_keys=False)


def builtin_scenarios() -> dict[str, Path]:
    """Names and files of the scenarios shipped with shoal."""
    root = resources.files("shoal") / "scenarios"
    return {
        Path(str(f)).stem: Path(str(f))
        for f in sorted(root.iterdir(), key=lambda p: p.name)
        if f.name.endswith(".yaml")
    }


def parse_override(text: str) -> tuple[list[str], Any]:
    """``"a.b=1.5"`` -> (["a", "b"], 1.5), the value parsed as YAML."""
    if "=" not in text:
        raise ParamsError(f"--set {text!r}: expected KEY=VALUE, e.g. escape.k=12")
    key, raw = text.split("=", 1)
    parts = [p for p in key.strip().split(".") if p]
    if not parts:
        raise ParamsError(f"--set {text!r}: empty key")
    try:
        value = yaml.safe_load(raw) if raw.strip() else None
    except yaml.YAMLError as err:
        raise ParamsError(f"--set {text!r}: cannot parse the value: {err}") from None
    return parts, value


_PARAM_SECTIONS = set(SwarmParams.model_fields) - set(Scenario.model_fields)


def apply_overrides(data: dict[str, Any], overrides: list[str]) -> dict[str, Any]:
    """Apply ``--set`` overrides to a raw scenario mapping (returns a new mapping)."""
    data = copy.deepcopy(data)
    for text in overrides:
        parts, value = parse_override(text)
        if parts[0] in _PARAM_SECTIONS:
            parts = ["params", *parts]
        node = data
        for k in parts[:-1]:
            child = node.get(k) if isinstance(node, dict) else None
            if child is None:
                child = {}
                node[k] = child
            if not isinstance(child, dict):
                raise ParamsError(
                    f"--set {text!r}: {k!r} is a value ({child!r}), not a section with fields"
                )
            node = child
        node[parts[-1]] = value
    return data


def load_scenario(spec: str | Path | None = None, overrides: list[str] | None = None) -> Scenario:
    """Load a built-in scenario by name, or a YAML file by path; default ``evasion``."""
    spec = "evasion" if spec is None else spec
    builtins = builtin_scenarios()
    path = builtins.get(str(spec), Path(spec))
    if not path.exists():
        raise ParamsError(
            f"scenario {str(spec)!r}: no such built-in scenario or file "
            f"(built-in: {', '.join(builtins)})"
        )
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except (OSError, yaml.YAMLError) as err:
        raise ParamsError(f"{path}: cannot read the scenario: {err}") from None
    if not isinstance(data, dict):
        raise ParamsError(f"{path}: expected a mapping, got {type(data).__name__}")
    data = apply_overrides(data, overrides or [])
    return Scenario.from_dict(data, source=str(path.name if path in builtins.values() else path))
