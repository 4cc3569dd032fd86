"""Scenarios: a validated description of one experiment, loaded from YAML.

A scenario says who flies (``swarm``), with which model (``params``, a
:class:`~shoal.onboard.params.SwarmParams`; ``controller``), what they sense (``sensing``) and how
they talk (``radio``), who chases them (``interferers``), for how long and how finely
(``duration``, ``timing``), and what is recorded (``record``). Built-in scenarios ship in
``shoal/sim/scenarios/*.yaml`` (``shoal scenarios`` lists them); any file with the same schema
works too.

Overrides ``path.to.field=value`` (the CLI's ``--set``) are applied to the raw mapping before
validation, values parsed as YAML. Paths that start with a :class:`SwarmParams` section
(``escape.k=12``, ``cohesion.d_min=2.5``) are shorthand for ``params.<...>``.

Validation errors name the field, the value and what is allowed
(:class:`~shoal.onboard.params.ParamsError`). Beyond each field's range, a scenario is refused when
it would not run or not fit: fewer than one or more than :data:`MAX_STEPS` control steps,
agents given closer to each other (or to an interferer's start) than the body diameter, or
a memory estimate (:meth:`Scenario.memory_estimate`) above the machine's memory. Files and
``--set`` values are parsed with the limits of :mod:`shoal.inputs`.
"""

from __future__ import annotations

import copy
import math
import os
from pathlib import Path
from typing import Any, Literal, Self, get_args

import numpy as np
import yaml
from pydantic import Field, ValidationError, field_validator, model_serializer, model_validator

from shoal.config import (
    MAX_COORDINATE,
    MAX_DISTANCE,
    MAX_DURATION,
    ConfigModel,
    Coordinate,
    Position,
    Velocity,
    user_loc,
)
from shoal.inputs import flat, load_yaml, load_yaml_file, packaged_files, short_repr
from shoal.onboard.controller import ControllerConfig
from shoal.onboard.params import ParamsError, SwarmParams, format_validation_error
from shoal.world.faults import FaultConfig
from shoal.world.hostile import HostileConfig
from shoal.world.interferers import InterfererConfig
from shoal.world.obstacles import ForestConfig, ObstacleConfig
from shoal.world.radio import RadioConfig
from shoal.world.sensors import SensingConfig
from shoal.world.sensors.uvdar import IN_PLACE_TRACKS
from shoal.world.vehicles import TrackerConfig, VehicleConfig

__all__ = [
    "MAX_AGENTS",
    "MAX_PHYSICS_STEPS",
    "MAX_STEPS",
    "GeneratorConfig",
    "RecordConfig",
    "Scenario",
    "SwarmConfig",
    "TimingConfig",
    "WorldConfig",
    "apply_overrides",
    "builtin_scenarios",
    "load_scenario",
    "parse_override",
]

Vec3 = Position

#: Most agents a scenario may have, whatever the memory (agent ids are int32 in the recording;
#: the memory estimate, :meth:`Scenario.memory_estimate`, usually bounds N far lower).
MAX_AGENTS = 2**31 - 1
#: Most control steps of a run (settle included): 10 million, 11.6 days at 10 Hz.
MAX_STEPS = 10_000_000
#: Most physics steps of a run (control steps times substeps).
MAX_PHYSICS_STEPS = 1_000_000_000
#: Most physics substeps per control step.
MAX_SUBSTEPS = 10_000


class _Model(ConfigModel):
    """Unknown keys, non-finite numbers and booleans for numbers are rejected (ConfigModel)."""


class TimingConfig(_Model):
    physics_dt: float = Field(
        0.01,
        ge=1e-5,
        le=1.0,
        description="physics step [s] (100 Hz); 10 us to 1 s (the vehicle dynamics are "
        "resolved at 1 s at worst; below 10 us the run is only slower)",
    )
    control_dt: float = Field(
        0.1,
        ge=1e-4,
        le=10.0,
        description="control step [s] (10 Hz, the localisation rate); 0.1 ms to 10 s",
    )

    @model_validator(mode="after")
    def _multiple(self) -> Self:
        ratio = self.control_dt / self.physics_dt
        if ratio < 1 - 1e-9 or abs(ratio - round(ratio)) > 1e-6:
            raise ValueError(
                f"control_dt = {self.control_dt} must be a whole multiple (>= 1) of "
                f"physics_dt = {self.physics_dt}"
            )
        if round(ratio) > MAX_SUBSTEPS:
            raise ValueError(
                f"control_dt / physics_dt = {round(ratio)} physics steps per control step: at "
                f"most {MAX_SUBSTEPS:,}"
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
        None,
        gt=0,
        le=MAX_COORDINATE,
        description="radius of the disc/ball [m]; None: sized to the spacing; at most 1e6 m",
    )
    min_spacing: float = Field(
        2.5,
        gt=0,
        le=MAX_DISTANCE,
        description="minimum distance between agents [m]; at least the body diameter, at most "
        "1000 m",
    )
    spacing: float = Field(
        3.0,
        gt=0,
        le=MAX_DISTANCE,
        description="lattice constant [m] (lattice only); at least the body diameter, at most "
        "1000 m",
    )
    center: Vec3 = Field(
        (0.0, 0.0, 0.0), description="centre [m]; z is the altitude in 2-D; within +-1e6 m"
    )

    def placement_radius(self, n: int) -> float:
        """The radius n agents are drawn in (disc and ball), m: ``radius``, or without it
        :meth:`sized_radius`."""
        return self.radius or self.sized_radius(n)

    def sized_radius(self, n: int) -> float:
        """The radius of a disc or ball of n agents sized to the spacing, m: twice the area
        / volume a packing at ``min_spacing`` needs."""
        dims = 2 if self.kind == "disc" else 3
        return self.min_spacing * (2.0 * n) ** (1 / dims)

    def capacity(self, radius: float) -> int:
        """The most agents a random placement at ``min_spacing`` holds in a disc or ball of
        ``radius`` m (disc and ball kinds): the jamming coverage of random sequential
        placement (:data:`JAMMING`) of the disc / ball grown by half the spacing, covered by
        discs / balls of half the spacing, plus one."""
        dims = 2 if self.kind == "disc" else 3
        room = ((2 * radius + self.min_spacing) / self.min_spacing) ** dims
        return int(min(JAMMING[dims] * room, MAX_AGENTS)) + 1

    def radius_for(self, n: int) -> float:
        """The smallest radius whose :meth:`capacity` is at least ``n`` agents, m."""
        dims = 2 if self.kind == "disc" else 3
        s = self.min_spacing
        return max(0.0, s / 2 * (((n - 1) / JAMMING[dims]) ** (1 / dims) - 1))


def _metres(x: float) -> str:
    """A length for a message: three significant digits, whole metres from 1 km."""
    return f"{x:,.0f}" if x >= 1000 else f"{x:.3g}"


#: The coverage at which random sequential placement of equal discs (2) or balls (3) jams,
#: leaving no room for one more: 0.547 in the plane, 0.385 in space (random sequential
#: adsorption; the generator's dart throw places no more, docs/inputs.md).
JAMMING = {2: 0.547, 3: 0.385}


class SwarmConfig(_Model):
    n: int | None = Field(
        None,
        ge=1,
        le=MAX_AGENTS,
        description="number of agents (default: len(positions)); at most 2^31 - 1 (agent ids "
        "are 32-bit in the recording) and what the machine's memory holds "
        "(Scenario.memory_estimate)",
    )
    positions: list[Vec3] | None = Field(
        None,
        min_length=1,
        max_length=MAX_AGENTS,
        description="explicit initial positions [m], within +-1e6 m, no two closer than the "
        "body diameter",
    )
    generator: GeneratorConfig | None = Field(None, description="or: how to draw them")
    velocities: list[Velocity] | None = Field(
        None, description="initial velocities [m/s], each component within +-100 m/s"
    )
    frozen: bool = Field(False, description="agents hold still; sensing and protocol still run")
    settle: float = Field(
        0.0,
        ge=0,
        le=MAX_DURATION,
        description="flock this long without interferers before t = 0 [s]; at most 24 h",
    )
    body_radius: float = Field(
        0.3,
        gt=0,
        le=5.0,
        description="UAV radius [m] (diameter < 0.6 m); at most 5 m (a 10 m wide UAV is no "
        "multirotor of a swarm)",
    )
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
        diameter = 2 * self.body_radius
        gen = self.generator
        if gen is not None:
            spacing, what = (
                (gen.spacing, "spacing") if gen.kind == "lattice" else (gen.min_spacing, "min")
            )
            if spacing < diameter:
                name = "spacing" if what == "spacing" else "min_spacing"
                raise ValueError(
                    f"generator.{name} = {spacing} m is less than the body diameter "
                    f"2 * body_radius = {diameter:g} m: the agents would start inside each other"
                )
            if gen.kind != "lattice" and gen.radius is not None:
                fit = gen.capacity(gen.radius)
                if self.count > fit:
                    raise ValueError(
                        f"generator.radius = {gen.radius:g} m holds at most {fit:,} agent"
                        f"{'' if fit == 1 else 's'} "
                        f"{gen.min_spacing:g} m apart (a random placement jams beyond that), "
                        f"not n = {self.count:,}: give a radius well above "
                        f"{_metres(gen.radius_for(self.count))} m (left out, it is sized to the "
                        f"spacing: {_metres(gen.sized_radius(self.count))} m) or swarm.n <= {fit:,}"
                    )
        if self.positions is not None and len(self.positions) > 1:
            close = _closest_pair(np.asarray(self.positions, dtype=float), diameter)
            if close is not None:
                i, j, d = close
                raise ValueError(
                    f"agents {i} and {j} are {d:.3g} m apart, closer than the body diameter "
                    f"2 * body_radius = {diameter:g} m: they would start inside each other"
                )
        return self

    @property
    def count(self) -> int:
        return self.n if self.n is not None else len(self.positions or [])


EventKind = Literal[
    "mode", "detect", "lose", "send", "deliver", "stored", "refreshed", "cleared",
    "discarded", "expired", "resent_clear",
]  # fmt: skip
#: The kinds of rows of the event log (docs/outputs.md), for ``record.events: [...]``.
EVENT_KINDS: tuple[str, ...] = get_args(EventKind)


class RecordConfig(_Model):
    every: int = Field(
        1, ge=1, le=MAX_STEPS, description="record agent states every k-th control step"
    )
    events: bool | list[EventKind] = Field(
        True,
        description="write the event log (messages, mode changes): true (every kind), false "
        "(none), or the kinds to keep, e.g. [mode, detect, send] (at large N most rows are "
        "deliver and discarded)",
    )

    @field_validator("events", mode="before")
    @classmethod
    def _kinds(cls, value: Any) -> Any:
        if isinstance(value, list | tuple):
            bad = [v for v in value if v not in EVENT_KINDS]
            if bad:
                raise ValueError(
                    f"{short_repr(bad[0])} is not an event kind; the kinds: "
                    f"{', '.join(EVENT_KINDS)} (or true / false for all / none)"
                )
        return value

    batch_rows: int = Field(
        200_000,
        ge=1000,
        le=10_000_000,
        description="rows buffered before a part of the tables is written; at most 10 million "
        "(about 1 GB of buffer)",
    )
    chunk_steps: int = Field(
        100,
        ge=1,
        le=1_000_000,
        description="control steps between two parts of the tables: what a killed run can "
        "lose at most",
    )
    checkpoint_seconds: float = Field(
        10.0,
        gt=0,
        le=86_400,
        description="wall time between two checkpoints a stopped run resumes from [s]: the "
        "first is written with the first chunk of the tables, the next at the first chunk "
        "after this much time, so a killed run loses at most the larger of chunk_steps steps "
        "and this time",
    )
    capture_radius: float | None = Field(
        None,
        ge=0,
        le=MAX_DISTANCE,
        description="an interferer closer than this to an agent's centre has caught it (the "
        "captures metric) [m]; None: the safety distance l",
    )
    metrics: list[str] = Field(
        default_factory=list,
        max_length=100,
        description="plug-in metrics to compute, by name (shoal.sim.metrics.METRICS)",
    )

    @field_validator("metrics")
    @classmethod
    def _known_metrics(cls, names: list[str]) -> list[str]:
        from shoal.sim.metrics import METRICS

        unknown = [n for n in names if n not in METRICS]
        if unknown:
            raise ValueError(
                f"unknown metric(s) {', '.join(map(repr, unknown))}: the plug-in metrics are "
                f"{', '.join(METRICS) or 'none'}"
            )
        if len(set(names)) != len(names):
            raise ValueError(f"metrics {names!r} names a metric twice")
        return names


#: Up to this many points, :func:`_closest_pair` takes every pair's distance.
_FEW_POINTS = 64


def _closest_pair(points: np.ndarray, below: float) -> tuple[int, int, float] | None:
    """A pair (i < j, distance m) of ``points`` closer than ``below`` m, or None.

    O(N log N) time and O(N) memory, however many points coincide: coinciding points are
    found by sorting (a k-d tree cannot split them), the others by each point's nearest
    neighbour (a k-d tree's; every pair's distance for a few points: scipy.spatial, a slow
    import, is then not imported for a small scenario's check).
    """
    order = np.lexsort(points.T[::-1])
    same = np.flatnonzero(np.all(points[order[1:]] == points[order[:-1]], axis=1))
    if len(same):
        a, b = sorted((int(order[same[0]]), int(order[same[0] + 1])))
        return a, b, 0.0
    if len(points) <= _FEW_POINTS:
        pair = np.linalg.norm(points[:, None, :] - points[None, :, :], axis=2)
        np.fill_diagonal(pair, np.inf)
        close = np.flatnonzero(pair.min(axis=1) < below)
        if len(close) == 0:
            return None
        a = int(close[0])
        b = int(np.argmin(pair[a]))
    else:
        from scipy.spatial import cKDTree

        dist, idx = cKDTree(points).query(points, k=2)
        close = np.flatnonzero(dist[:, 1] < below)
        if len(close) == 0:
            return None
        a = int(close[0])
        # the second neighbour of a is a itself when points coincide: take the other one
        b = int(idx[a, 1]) if int(idx[a, 1]) != a else int(idx[a, 0])
    i, j = min(a, b), max(a, b)
    return i, j, float(np.linalg.norm(points[i] - points[j]))


def machine_memory() -> int:
    """The memory this process may use, bytes: the machine's physical memory, or the control
    group's limit where that is smaller (16 GiB where neither can be read)."""
    limit = 16 * 2**30
    try:
        limit = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        pass
    for path in ("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory/memory.limit_in_bytes"):
        try:
            text = Path(path).read_text().strip()
        except OSError:
            continue
        if text.isdigit():
            limit = min(limit, int(text))
    return int(limit)


def _size(nbytes: float) -> str:
    for unit in ("B", "KB", "MB", "GB", "TB", "PB"):
        if nbytes < 1000 or unit == "PB":
            return f"{nbytes:.3g} {unit}"
        nbytes /= 1000
    return f"{nbytes:.3g} PB"  # pragma: no cover


class SafetyAreaConfig(_Model):
    """A horizontal box the agents' references are kept in: the geofence of the MRS UAV
    system's safety area (its control manager does not let a reference leave the area), e.g.
    the paper's 100 m x 200 m meadow of the real flight (docs/uvdar.md, "The meadow").

    Each decided reference is clipped into ``[min, max]`` per horizontal axis before the
    vehicle tracks it; the swarm rules do not know the area (the paper's do not). Interferers
    are not held by it.
    """

    min: tuple[Coordinate, Coordinate] = Field(description="lowest x and y of the area [m]")
    max: tuple[Coordinate, Coordinate] = Field(description="highest x and y of the area [m]")

    @model_validator(mode="after")
    def _ordered(self) -> SafetyAreaConfig:
        if not all(lo < hi for lo, hi in zip(self.min, self.max, strict=True)):
            raise ValueError(
                f"safety_area: min {list(self.min)} must be below max {list(self.max)}"
            )
        return self

    def clip(self, refs: np.ndarray) -> np.ndarray:
        """``refs`` (N, 3) m with x and y clipped into the area (a copy)."""
        out = np.array(refs, dtype=np.float64, copy=True)
        out[:, 0] = np.clip(out[:, 0], self.min[0], self.max[0])
        out[:, 1] = np.clip(out[:, 1], self.min[1], self.max[1])
        return out


class WorldConfig(_Model):
    """The world's altitude limits: a ground plane and a ceiling, both optional.

    Applied by the world after every control step's physics (:mod:`shoal.sim.simulate`, act
    phase) to the agents and the interferers alike: a body's centre stays at least
    ``swarm.body_radius`` above ``ground`` and below ``ceiling``, and its vertical velocity
    (and acceleration) into the limit is zeroed. Default: neither, open space.
    """

    ground: Coordinate | None = Field(
        None, description="height of the ground plane, within +-1e6; None: no ground [m]"
    )
    ceiling: Coordinate | None = Field(
        None, description="highest allowed altitude, within +-1e6; None: no ceiling [m]"
    )
    obstacles: list[ObstacleConfig] = Field(
        default_factory=list,
        max_length=100_000,
        description="static obstacles, each tagged by kind: cylinder, box, wall "
        "(shoal.world.obstacles); at most 100,000",
    )
    forest: ForestConfig | None = Field(
        None,
        description="a generated field of poles (shoal.world.obstacles.ForestConfig); None: none",
    )
    safety_area: SafetyAreaConfig | None = Field(
        None,
        description="horizontal box the agents' references are clipped into "
        "(shoal.sim.scenario.SafetyAreaConfig); None: open space",
    )
    interferers_avoid: bool = Field(
        False,
        description="the interferers steer around the static obstacles (shoal.world.interferers."
        "Interferers.avoid); false: they fly through them (over them, say) [-]",
    )

    # without a safety area the section dumps as before (resolved scenarios read back unchanged)
    @model_serializer(mode="wrap")
    def _drop_absent_area(self, handler):  # type: ignore[no-untyped-def]
        out = handler(self)
        if isinstance(out, dict) and out.get("safety_area", ...) is None:
            del out["safety_area"]
        return out

    @property
    def limited(self) -> bool:
        """Whether the world has a ground or a ceiling."""
        return self.ground is not None or self.ceiling is not None

    @property
    def has_obstacles(self) -> bool:
        """Whether the world has static obstacles (listed or a forest)."""
        return bool(self.obstacles) or self.forest is not None


class Scenario(_Model):
    name: str = Field(
        "custom",
        min_length=1,
        max_length=200,
        description="short name, at most 200 printable characters (the default run folder "
        "is named after it, made safe: shoal.inputs.folder_name)",
    )
    description: str = Field("", max_length=100_000, description="what the scenario is for")
    seed: int = Field(0, ge=0, le=2**63 - 1, description="seed of every random draw")
    duration: float = Field(
        60.0,
        gt=0,
        le=MAX_DURATION,
        description="simulated time [s]; at least one control step, at most 24 h",
    )
    dimensions: Literal[2, 3] = Field(
        2, description="2: altitude fixed at the initial z (the paper's experiments); 3: free"
    )
    timing: TimingConfig = TimingConfig()
    swarm: SwarmConfig
    params: SwarmParams = SwarmParams()
    controller: ControllerConfig = ControllerConfig()
    sensing: SensingConfig = SensingConfig()
    radio: RadioConfig = RadioConfig()
    interferers: list[InterfererConfig] = Field(
        default_factory=list, max_length=1000, description="the interferers, at most 1000"
    )
    hostile: list[HostileConfig] = Field(
        default_factory=list,
        max_length=1000,
        description="hostile transmitters attacking the protocol, at most 1000",
    )
    faults: list[FaultConfig] = Field(
        default_factory=list,
        max_length=1000,
        description="faults during the run (lost agents, blackouts, blind sensors, "
        "duplicated or reordered messages, wrong clocks; shoal.world.faults), at most 1000",
    )
    world: WorldConfig = Field(
        WorldConfig(), description="the ground and the ceiling (WorldConfig); default: neither"
    )
    record: RecordConfig = RecordConfig()
    engine: Literal["reference", "batch"] = Field(
        "batch",
        description="'batch': all onboard controllers in one compiled step (shoal.onboard.batch); "
        "'reference': one SwarmController per agent (the specification, slow)",
    )

    @field_validator("name")
    @classmethod
    def _printable(cls, name: str) -> str:
        if not name.isprintable():
            raise ValueError("must be printable: no control characters, tabs or line breaks")
        return name

    @model_validator(mode="after")
    def _consistent(self) -> Self:
        if abs(self.controller.control_period - self.timing.control_dt) > 1e-12:
            raise ValueError(
                f"controller.control_period = {self.controller.control_period} must equal "
                f"timing.control_dt = {self.timing.control_dt} (leave it unset: it follows "
                "timing.control_dt)"
            )
        dt = self.timing.control_dt
        steps = round(self.duration / dt)
        if steps < 1:
            raise ValueError(
                f"duration = {self.duration} s is shorter than half a control step "
                f"(timing.control_dt = {dt} s): the run would have 0 steps"
            )
        total = steps + round(self.swarm.settle / dt)
        if total > MAX_STEPS:
            raise ValueError(
                f"duration = {self.duration} s (settle {self.swarm.settle} s) at "
                f"timing.control_dt = {dt} s is {total:,} control steps: at most {MAX_STEPS:,}"
            )
        if total * self.timing.substeps > MAX_PHYSICS_STEPS:
            raise ValueError(
                f"{total:,} control steps of {self.timing.substeps:,} physics steps each: at "
                f"most {MAX_PHYSICS_STEPS:,} physics steps in all (increase timing.physics_dt "
                "or shorten the run)"
            )
        gen = self.swarm.generator
        if gen is not None and gen.kind == "ball" and self.dimensions == 2:
            raise ValueError("swarm.generator.kind = 'ball' needs dimensions: 3 (use 'disc')")
        self._check_interferer_starts()
        self._check_fault_agents()
        self._check_world()
        need, limit = self.memory_estimate(), machine_memory()
        if need > limit:
            raise ValueError(
                f"this run would need about {_size(need)} of memory ({self.swarm.count:,} "
                f"agents, about {self._neighbors():,.0f} neighbours each within "
                f"{self._pair_range():g} m, {total:,} steps), more than this machine's "
                f"{_size(limit)}: use fewer agents, shorter ranges or latencies, or a shorter run"
            )
        return self

    def _check_world(self) -> None:
        """The ground must lie a body diameter below the ceiling, so that a body fits."""
        w, r = self.world, self.swarm.body_radius
        if w.ground is not None and w.ceiling is not None and w.ceiling - w.ground < 2 * r:
            raise ValueError(
                f"world.ceiling = {w.ceiling:g} m is less than 2 * swarm.body_radius = "
                f"{2 * r:g} m above world.ground = {w.ground:g} m: no body fits between them"
            )
        if not w.limited:
            return
        low = -math.inf if w.ground is None else w.ground + r
        high = math.inf if w.ceiling is None else w.ceiling - r
        where = "between world.ground + body_radius and world.ceiling - body_radius"
        if self.swarm.positions is not None:
            z = np.asarray(self.swarm.positions, dtype=float).reshape(-1, 3)[:, 2]
            out = np.flatnonzero((z < low) | (z > high))
            if len(out):
                k = int(out[0])
                raise ValueError(
                    f"swarm.positions[{k}] starts at z = {z[k]:g} m, outside the world's "
                    f"altitude limits [{low:g}, {high:g}] m ({where}; {len(out)} agent(s))"
                )
        elif self.swarm.generator is not None:
            z = float(self.swarm.generator.center[2])
            if not low <= z <= high:
                raise ValueError(
                    f"swarm.generator.center starts the swarm at z = {z:g} m, outside the "
                    f"world's altitude limits [{low:g}, {high:g}] m ({where})"
                )

    def _check_fault_agents(self) -> None:
        """A fault's ``agents`` ids and ``count`` must name agents of the swarm."""
        n = self.swarm.count
        for k, fault in enumerate(self.faults):
            if fault.agents is not None and max(fault.agents, default=-1) >= n:
                raise ValueError(
                    f"faults[{k}].agents: id {max(fault.agents)} is not an agent of the swarm "
                    f"of {n} (ids 0..{n - 1})"
                )
            if fault.count is not None and fault.count > n:
                raise ValueError(
                    f"faults[{k}].count = {fault.count}: more than the swarm's {n} agents"
                )

    def _check_interferer_starts(self) -> None:
        """An interferer may not start inside an agent (explicit positions, no settle)."""
        if self.swarm.positions is None or self.swarm.settle > 0 or not self.interferers:
            return
        pos = np.asarray(self.swarm.positions, dtype=float)
        diameter = 2 * self.swarm.body_radius
        for k, cfg in enumerate(self.interferers):
            start = getattr(cfg, "start", None)
            if start is None:
                continue
            point = np.asarray(start, dtype=float)
            if getattr(cfg, "frame", "world") == "swarm":
                point = point + pos.mean(axis=0)
            dist = np.linalg.norm(pos - point, axis=1)
            j = int(np.argmin(dist))
            if dist[j] < diameter:
                raise ValueError(
                    f"interferers[{k}].start is {dist[j]:.3g} m from agent {j}, closer than the "
                    f"body diameter 2 * body_radius = {diameter:g} m: it would start inside it"
                )

    # -- size of a run ----------------------------------------------------------------------
    def _pair_range(self) -> float:
        """The widest range agents are paired over (localisation, radio, neighbourhood), m."""
        p = self.params.neighbor_radius
        return max(p, self.sensing.neighbors.range or p, self.radio.range or p)

    def _neighbors(self) -> float:
        """Expected neighbours of one agent within :meth:`_pair_range` at the start: from the
        given positions (a sample of 256 agents), the lattice's spacing or the generator's
        density (at least the count of a disc or ball at the generator's spacing)."""
        n, r, dims = self.swarm.count, self._pair_range(), self.dimensions
        gen = self.swarm.generator
        k = 0.0
        if self.swarm.positions is not None:
            pos = np.asarray(self.swarm.positions, dtype=float)
            rows = np.random.default_rng(0).choice(len(pos), min(len(pos), 256), replace=False)
            if len(pos) <= _FEW_POINTS:  # every pair (without the slow import of scipy.spatial)
                gap = pos[rows][:, None, :] - pos[None, :, :]
                counts = np.count_nonzero(np.sum(gap * gap, axis=2) <= r * r, axis=1)
            else:
                from scipy.spatial import cKDTree

                counts = cKDTree(pos).query_ball_point(pos[rows], r, return_length=True)
            k = float(np.mean(counts)) - 1
        elif gen is not None and gen.kind == "lattice":
            # the lattice points within r of one point (not the disc's area: 20 where the
            # area gives 17 at r = 8 m and 3.4 m spacing)
            m = int(r / gen.spacing)
            axis = np.arange(-m, m + 1, dtype=float) * gen.spacing
            grid = np.meshgrid(*[axis] * dims, indexing="ij")
            k = float(np.count_nonzero(sum(g**2 for g in grid) <= r * r * (1 + 1e-12)) - 1)
        elif gen is not None:
            gdims = 2 if gen.kind == "disc" else 3
            radius = gen.placement_radius(n)
            k = n * min(1.0, r / radius) ** gdims  # (r / radius) ** gdims may overflow
        return min(float(n - 1), k)

    def _first_detection(self) -> float:
        """The earliest time an interferer can come within the interferer sensor's range of an
        agent, s (inf: no interferer): a chaser started ``outside`` m beyond the swarm, at
        ``speed_ratio`` times the swarm's top speed after its ``start_time``; 0 for any other
        interferer (its path is not worked out here)."""
        reach, top = self.sensing.interferers.range, self.swarm.vehicle.max_speed
        earliest = math.inf
        for cfg in self.interferers:
            gap, ratio = getattr(cfg, "outside", None), getattr(cfg, "speed_ratio", None)
            if gap is None or ratio is None:
                return 0.0
            start = float(getattr(cfg, "start_time", 0.0))
            earliest = min(earliest, start + max(0.0, gap - reach) / (ratio * top))
        return earliest

    def memory_parts(self) -> dict[str, int]:
        """The parts of :meth:`memory_estimate`, bytes, by what holds them.

        With k the expected neighbours of an agent (:meth:`_neighbors`, the start's density):

        * ``runtime``: the interpreter, its libraries and the compiled kernels
          (:data:`RUNTIME_BYTES`);
        * ``agents``: 800 B an agent: state held from step to step (positions, vehicle,
          neighbour search grids, protocol state, sensor state) and what a step allocates per
          agent; with the implicit rules (``controller.channel`` other than ``radio``) 12 B
          more for each of their ``max_parents`` slots;
        * ``tracks``: the neighbour filter bank, k tracks an agent, 120 B each (a row of ten
          float64 and an int32 id in buffers 1/8 larger than the bank, which the step's merge
          writes in place, and the estimates it returns);
        * ``origin tables``: the protocol's records of neighbours' heartbeats, 21 B a slot; all
          agents have the widest row's capacity, a power of two (at least 8) that keeps the row
          at most 3/4 full, for a widest row of k + 2 records on a lattice (every agent has
          the same neighbours) and k + 3 sqrt(k) + 1 on a random start;
        * ``tombstones``: 20 B an agent (each agent's tombstone row number, count and oldest
          timestamp; the rows themselves are held only by agents whose records expire, none
          at the start);
        * ``pairs``: 42 B per neighbour pair, plus 64 B for each control step of sensor
          latency and 48 B for each step of radio delay: what is held from step to step (the
          search's last pairs, as rows once the metrics have asked for them again, 12 B, and
          its Verlet list's 32-bit indices; the UVDAR identification tracks, 16 B) and, with
          the other parts' margins, what the sense phase allocates and drops (the pairs'
          relative vectors, 24 B, and the sensor's per-pair arrays, about 51 B at their
          highest with the kept pairs' 32-bit ids, which sets a large run's peak); 16 B less
          where the neighbour sensor is UVDAR and its identification tracks, a track a pair,
          are more than
          :data:`~shoal.world.sensors.uvdar.IN_PLACE_TRACKS` (merged in place, not written
          beside the old ones);
        * ``recording``: the row buffer of the agents' table (the rows of the recorded steps,
          at most ``record.batch_rows``, plus one step's rows, 128 B each);
        * ``event log``: with events, a row per message copy (every agent to its neighbours,
          each step of a part of ``record.chunk_steps`` steps), at most ``record.batch_rows``
          rows, 300 B each: the buffer (57 B a row), its concatenation into columns, their
          Arrow arrays and the Parquet writer's pages at the flush. The recorder makes and
          writes a step's rows in slices of ``record.batch_rows`` and writes a part whenever
          its buffer fills, so an alarm flood's steps (over a million rows a step at
          N = 10,000) hold no more;
        * ``metrics``: 256 B of series per control step;
        * ``alarm flood``: where an interferer can be detected before the run ends
          (:meth:`_first_detection`), :data:`FLOOD_PAIR_BYTES` per neighbour pair: in a flood
          every agent relays the alarms of several origins each step (about 2.75 copies per
          neighbour pair a step in ``open-flock``) and keeps a record of every alarmed origin
          it hears, and the evading flock's agents track more neighbours: the filter bank
          (about three times the start's tracks), the protocol's tables (the origin tables
          twice as wide, a tombstone row for every agent) and each step's copies (in flight,
          delivered, the protocol's message slots) grow.

        A swarm that contracts well below its start's spacing (a crushed flock) needs more
        than this.
        """
        n, dt = self.swarm.count, self.timing.control_dt
        k = self._neighbors()
        pairs = n * k
        log = self.record
        event_rows = min(log.batch_rows, n * k * log.chunk_steps) if log.events else 0
        sense = self.sensing.neighbors.latency
        sense_steps = round(max(sense, self.sensing.interferers.latency) / dt)
        radio_steps = max(1, math.ceil(self.radio.latency / dt - 1e-9))
        steps = round(self.duration / dt) + round(self.swarm.settle / dt)
        recorded = n * math.ceil(round(self.duration / dt) / log.every)
        implicit = (
            0 if self.controller.channel == "radio" else 12 * self.controller.implicit.max_parents
        )
        # the widest row: a lattice's agents have the same neighbours, a random start's a
        # Poisson-like spread about k
        lattice = self.swarm.generator is not None and self.swarm.generator.kind == "lattice"
        widest = (k + 2 if lattice else k + 3 * math.sqrt(k) + 1) / 0.75
        slots = 8 if widest <= 8 else 2 ** math.ceil(math.log2(widest))
        in_place = self.sensing.neighbors.uvdar is not None and pairs > IN_PLACE_TRACKS
        per_pair = (26 if in_place else 42) + 64 * sense_steps + 48 * radio_steps
        parts = {
            "runtime": RUNTIME_BYTES,
            "agents": (800 + implicit) * n,
            "tracks": 120 * pairs,
            "origin tables": 21 * slots * n,
            "tombstones": 20 * n,
            "pairs": pairs * per_pair,
            "recording": 128 * (min(log.batch_rows, recorded) + n),
            "event log": 300 * event_rows,
            "metrics": 256 * steps,
            "alarm flood": FLOOD_PAIR_BYTES * pairs * (self._first_detection() < self.duration),
        }
        return {name: int(min(v, 2**60)) for name, v in parts.items()}

    def memory_estimate(self) -> int:
        """An estimate of the peak memory a run of this scenario needs, bytes: the sum of
        :meth:`memory_parts` (calibrated against ``benchmarks/memory.py``'s measured peaks of
        ``open-flock``, docs/performance.md)."""
        return int(min(sum(self.memory_parts().values()), 2**62))

    @classmethod
    def from_dict(
        cls, data: dict[str, Any], source: str = "scenario", overrides: list[str] | None = None
    ) -> Scenario:
        """The validated scenario of a raw mapping; ``source`` names it in an error, or the
        ``--set`` flags among ``overrides`` (applied to it already) that the error is about.

        Raises
        ------
        ParamsError
            One line naming the source and the bad fields.
        """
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
            flags, every = _flags_of(err, overrides or [])
            if flags:
                named = ", ".join(f"--set {short_repr(f, 120)}" for f in flags)
                source = named if every else f"{source} with {named}"
            extra = tuple(sorted(_PARAM_SECTIONS)) if flags else ()
            raise ParamsError(format_validation_error(err, source, cls, extra)) from None

    def to_yaml(self) -> str:
        return yaml.safe_dump(self.model_dump(mode="json"), sort_keys=False)


#: The memory of the interpreter and the compiled kernels, part of every run's estimate [B].
RUNTIME_BYTES = 280e6
#: What an alarm flood adds to a run's peak, bytes per neighbour pair (``Scenario.memory_parts``;
#: measured: ``open-flock`` at N = 10,000 over 60 s, docs/performance.md "Memory").
FLOOD_PAIR_BYTES = 380


def builtin_scenarios() -> dict[str, Path]:
    """Names and files of the scenarios shipped with shoal."""
    return packaged_files("sim", "scenarios")


def parse_override(text: str) -> tuple[list[str], Any]:
    """``"a.b=1.5"`` -> (["a", "b"], 1.5), the value parsed as YAML (with the limits of
    :func:`shoal.inputs.load_yaml`)."""
    shown = short_repr(text)
    if "=" not in text:
        raise ParamsError(f"--set {shown}: expected KEY=VALUE, e.g. escape.k=12")
    key, raw = text.split("=", 1)
    parts = [p for p in key.strip().split(".") if p]
    if not parts:
        raise ParamsError(f"--set {shown}: empty key")
    if len(parts) > 16 or any(len(p) > 100 for p in parts):
        raise ParamsError(f"--set {shown}: not a field path (at most 16 names of 100 characters)")
    source = f"--set {short_repr(key, 100)}"
    value = load_yaml(raw, source, failure="cannot parse the value") if raw.strip() else None
    return parts, value


_PARAM_SECTIONS = set(SwarmParams.model_fields) - set(Scenario.model_fields)


def _flags_of(err: ValidationError, overrides: list[str]) -> tuple[list[str], bool]:
    """The ``--set`` overrides whose path is at, above or below a field ``err`` names, and
    whether they account for every problem of ``err``."""
    locs = [user_loc(Scenario, e["loc"]) for e in err.errors(include_url=False)]
    paths = {}
    for text in overrides:
        try:
            parts, _ = parse_override(text)
        except ParamsError:
            continue
        paths[text] = tuple(["params", *parts] if parts[0] in _PARAM_SECTIONS else parts)

    def hit(path: tuple[str, ...], loc: tuple[str, ...]) -> bool:
        return bool(loc) and (loc[: len(path)] == path or path[: len(loc)] == loc)

    flags = [t for t, path in paths.items() if any(hit(path, loc) for loc in locs)]
    every = all(any(hit(path, loc) for path in paths.values()) for loc in locs)
    return flags, every


def apply_overrides(data: dict[str, Any], overrides: list[str]) -> dict[str, Any]:
    """Apply ``--set`` overrides to a raw scenario mapping (returns a new mapping).

    A path goes through sections by name and through lists by index
    (``swarm.positions.1.0=2.5``, ``interferers.0.speed_ratio=0.8``); an index must name an
    existing entry.
    """
    data = copy.deepcopy(data)
    for text in overrides:
        parts, value = parse_override(text)
        if parts[0] in _PARAM_SECTIONS:
            parts = ["params", *parts]
        node: Any = data
        for depth, k in enumerate(parts):
            last = depth == len(parts) - 1
            if isinstance(node, list):
                if not (k.isascii() and k.isdigit() and int(k) < len(node)):
                    held = f"0 to {len(node) - 1}" if node else "set the whole list instead"
                    raise ParamsError(
                        f"--set {short_repr(text)}: {short_repr(k)} is no index of "
                        f"{'.'.join(parts[:depth])}, a list of {len(node)} entries ({held})"
                    )
                if last:
                    node[int(k)] = value
                    break
                node = node[int(k)]
                continue
            if not isinstance(node, dict):
                raise ParamsError(
                    f"--set {short_repr(text)}: {'.'.join(parts[:depth])} is a value "
                    f"({short_repr(node)}), not a section with fields"
                )
            if last:
                node[k] = value
                break
            child = node.get(k)
            if child is None:
                if parts[depth + 1].isascii() and parts[depth + 1].isdigit():
                    raise ParamsError(
                        f"--set {short_repr(text)}: {short_repr(parts[depth + 1])} is no index "
                        f"of {'.'.join(parts[: depth + 1])}, which this scenario does not set: "
                        f"set the whole list, e.g. --set '{'.'.join(parts[: depth + 1])}=[...]'"
                    )
                child = node[k] = {}
            node = child
    return data


def load_scenario(spec: str | Path | None = None, overrides: list[str] | None = None) -> Scenario:
    """Load a built-in scenario by name, or a YAML file by path; default ``evasion``.

    The file is read with the limits of :mod:`shoal.inputs` (a regular UTF-8 file of at most
    16 MiB, no duplicate keys, bounded nesting and alias expansion).

    Raises
    ------
    ParamsError
        If the file cannot be read or parsed, or the scenario is invalid (one line).
    """
    spec = "evasion" if spec is None else spec
    builtins = builtin_scenarios()
    path = builtins.get(str(spec), Path(spec))
    try:
        path.stat()
    except (FileNotFoundError, NotADirectoryError):
        raise ParamsError(
            f"scenario {short_repr(str(spec), 120)}: no such built-in scenario or file "
            f"(built-in: {', '.join(builtins)})"
        ) from None
    except (OSError, ValueError) as err:  # a name too long, a NUL byte, no permission
        raise ParamsError(
            f"scenario {short_repr(str(spec), 120)}: cannot read it: "
            f"{flat(getattr(err, 'strerror', None) or str(err))}"
        ) from None
    data = load_yaml_file(path, "scenario") or {}
    if not isinstance(data, dict):
        raise ParamsError(
            f"{short_repr(str(path), 120)}: expected a mapping of scenario fields, got "
            f"{type(data).__name__}"
        )
    data = apply_overrides(data, overrides or [])
    source = path.name if path in builtins.values() else flat(str(path), 160)
    return Scenario.from_dict(data, source=str(source), overrides=overrides)
