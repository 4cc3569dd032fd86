"""Parameters of the swarm model and of fast collective evasion (paper sections 3-4).

Every field carries its unit and the paper's symbol. Values are validated when the object
is built (from Python, a dict or a YAML file): anything that makes the model meaningless is
rejected with a message naming the field, the value and the allowed range. Inner code trusts
a built :class:`SwarmParams`.

Defaults are the calibrated values of ``docs/calibration.md`` (starting values derived
from the paper's constraints, with cohesion and separation recalibrated against the paper's
figures); ``docs/parameters.md`` lists every field.

This module holds numbers only: no behaviour. The force functions live in
:mod:`shoal.onboard.forces`, the mode logic in :mod:`shoal.onboard.protocol` and
:mod:`shoal.onboard.controller`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, ClassVar, Literal, Self

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from shoal.config import (
    BOOL_FOR_NUMBER,
    MAX_DISTANCE,
    MAX_GAIN,
    ConfigModel,
    ParamsError,
    close_field,
    user_loc,
)
from shoal.inputs import flat, load_yaml_file, short_repr

__all__ = [
    "AlignmentParams",
    "CohesionParams",
    "EscapeParams",
    "FollowingParams",
    "ParamsError",
    "PassiveParams",
    "ProtocolParams",
    "SeparationParams",
    "SwarmParams",
    "format_validation_error",
]


class _Model(ConfigModel):
    # Unknown keys, non-finite numbers and booleans for numbers are rejected (ConfigModel).
    model_config = ConfigDict(validate_default=True)


def _positive(
    description: str, default: float, unit: str, symbol: str, le: float | None = None
) -> Any:
    bound = f"; at most {le:g}" if le is not None else ""
    return Field(default, gt=0, le=le, description=f"{description} [{unit}] ({symbol}){bound}")


def _nonneg(
    description: str, default: float, unit: str, symbol: str, le: float | None = None
) -> Any:
    bound = f"; at most {le:g}" if le is not None else ""
    return Field(default, ge=0, le=le, description=f"{description} [{unit}] ({symbol}){bound}")


#: Bound of the distance parameters, m (:data:`shoal.config.MAX_DISTANCE`).
_D = MAX_DISTANCE
#: Bound of the force gains (:data:`shoal.config.MAX_GAIN`: beyond it a gain only saturates
#: the vehicle's acceleration bound).
_G = MAX_GAIN


class CohesionParams(_Model):
    """Magnitude function epsilon_i of the Cohesion force (paper eq. for F_C)."""

    d_min: float = _nonneg("distance p_C at which cohesion starts", 2.5, "m", "d_min", _D)
    d_c: float = _positive("switch from quadratic to logarithmic branch", 3.5, "m", "d_C", _D)
    k1: float = _nonneg("quadratic gain", 0.2, "m^-2", "k_1C", _G)
    k2: float = _nonneg("logarithmic gain", 0.4, "-", "k_2C", _G)
    k3: float = _positive("scale of (p_C - d_C) inside the logarithm", 1.0, "m^-1", "k_3C", _G)

    @model_validator(mode="after")
    def _order(self) -> Self:
        if self.d_c <= self.d_min:
            raise ValueError(
                f"d_c = {self.d_c} must be greater than d_min = {self.d_min} "
                "(the quadratic branch d_min < p_C < d_C would be empty)"
            )
        return self

    @property
    def delta(self) -> float:
        """delta_C = k_1C (d_C - d_min)^2, the value at the branch switch (dimensionless)."""
        return self.k1 * (self.d_c - self.d_min) ** 2


class SeparationParams(_Model):
    """Magnitude function kappa_i of the Separation force (paper eq. sepForceKappai)."""

    d_max: float = _positive("distance p_S beyond which separation is zero", 2.5, "m", "d_max", _D)
    d_s: float = _positive("switch from the steep to the quadratic branch", 1.5, "m", "d_S", _D)
    k1: float = _nonneg("quadratic gain", 15.0, "m^-2", "k_1S", _G)
    k2: float = _nonneg("gain of the steep 1/sqrt branch", 110.227, "m^1/2", "k_2S", _G)

    @model_validator(mode="after")
    def _order(self) -> Self:
        if self.d_s >= self.d_max:
            raise ValueError(
                f"d_s = {self.d_s} must be smaller than d_max = {self.d_max} "
                "(the quadratic branch d_S < p_S < d_max would be empty)"
            )
        return self

    @property
    def delta(self) -> float:
        """delta_S, which makes kappa continuous at p_S = d_S (dimensionless)."""
        return self.k1 * (self.d_s - self.d_max) ** 2 - self.k2 * (
            self.d_s**-0.5 - self.d_max**-0.5
        )


class AlignmentParams(_Model):
    """Gain of the Alignment force F_A = k_A mean(v_i)."""

    k: float = _nonneg("alignment gain", 0.1, "s m^-1", "k_A", _G)


class EscapeParams(_Model):
    """Mode thresholds and magnitude sigma_r of the Escape force."""

    d_e1: float = _positive(
        "raw distance ||p_jr|| below which a detected interferer makes the agent Active",
        8.0,
        "m",
        "d_E1",
        _D,
    )
    d_e2: float = _positive(
        "raw distance above which the agent leaves Active; also the p_E where sigma_r = 0",
        10.0,
        "m",
        "d_E2",
        _D,
    )
    k: float = _nonneg("escape gain", 16.0, "m^1/2", "k_E", _G)

    @model_validator(mode="after")
    def _order(self) -> Self:
        if self.d_e1 >= self.d_e2:
            raise ValueError(
                f"d_e1 = {self.d_e1} must be smaller than d_e2 = {self.d_e2} "
                "(Active is entered below d_E1 and left above d_E2)"
            )
        return self


class FollowingParams(_Model):
    """Magnitude zeta_i = k_F log(k_V ||v_i|| + d_F) of the Following force (Passive mode)."""

    k: float = _nonneg("following gain", 0.9, "-", "k_F", _G)
    k_v: float = _nonneg("speed scale inside the logarithm", 1.0, "s m^-1", "k_V", _G)
    d: float = Field(
        1.0,
        ge=1.0,
        le=_G,
        description="offset inside the logarithm [-] (d_F); >= 1 keeps zeta >= 0; at most 1e6",
    )


class PassiveParams(_Model):
    """Cohesion and separation used in Passive mode (open point 4).

    The paper says both are "modified to decrease the reaction time" but gives no values.
    shoal's default stiffens both: their gains ``k1`` and ``k2`` are the Normal ones times
    ``gain`` (which keeps the smooth joins, since each k2 is proportional to its k1).
    ``cohesion`` / ``separation`` replace that with an explicit set; a partial one starts from
    the Normal set. ``gain: 1`` with no explicit set means "same as Normal mode".
    """

    gain: float = Field(
        2.0,
        gt=0,
        le=1000.0,
        description="factor on the cohesion and separation gains in Passive [-]; at most 1000 "
        "(the gains it scales are bounded by 1e6)",
    )
    cohesion: CohesionParams | None = Field(
        None, description="explicit Passive cohesion set (fields as cohesion); None: scaled"
    )
    separation: SeparationParams | None = Field(
        None, description="explicit Passive separation set (as separation); None: scaled"
    )


class ProtocolParams(_Model):
    """Timing of the alarm protocol and its protections against slow or hostile traffic.

    ``heartbeat_period`` is the problem statement's; everything else is a shoal addition.
    ``origin_expiry`` (open point 7): an alarm origin neither refreshed nor cleared for that
    long is forgotten, so a crashed detector cannot hold the swarm in Passive mode forever.

    The protections (``docs/protocol.md``, "Protections"): ``tombstone`` keeps the timestamp
    of a forgotten origin so that late copies of its last message are not taken for new ones,
    and drops messages older than that; ``timestamp_horizon`` drops messages stamped further
    ahead of the receiver's clock; ``max_origins`` bounds the origins an agent remembers and
    ``max_accepted`` the messages it accepts (and so forwards) in one control step. With
    honest traffic and deliveries faster than ``tombstone`` none of them changes a decision.
    ``tombstone: null, timestamp_horizon: null`` and large bounds give the unprotected rules.

    ``rules`` picks the rule set (``docs/protocol.md``, "Rule sets"): ``robust``, the default,
    is the paper's rules with shoal's additions (refreshes forwarded, heartbeat, expiry);
    ``paper`` is the paper's rules exactly (a stored origin's newer alarm is not forwarded, no
    heartbeat, no expiry): ``heartbeat_period``, ``origin_expiry`` and ``tombstone`` then play
    no role, ``timestamp_horizon``, ``max_origins`` and ``max_accepted`` still bound hostile
    traffic.
    """

    #: ``max_origins`` when it is None and the swarm size is not known (or smaller).
    DEFAULT_MAX_ORIGINS: ClassVar[int] = 1024

    rules: Literal["paper", "robust"] = Field(
        "robust",
        description="rule set: 'paper', the paper's rules exactly (a newer alarm of a stored "
        "origin is not forwarded, no heartbeat, no expiry), or 'robust', with shoal's "
        "additions (refreshes forwarded, heartbeat, expiry) [-]",
    )
    heartbeat_period: float = _positive(
        "longest time between two messages of one agent", 1.0, "s", "-"
    )
    origin_expiry: float = _positive(
        "time after which a stored alarm origin, not refreshed nor cleared, is dropped",
        3.0,
        "s",
        "shoal addition",
    )
    tombstone: float | None = Field(
        60.0,
        gt=0,
        description="longest plausible delivery: a forgotten origin's timestamp is kept until "
        "it is this old, and an older message is dropped as a stale copy [s] (shoal addition); "
        "None: timestamps kept until evicted, messages of any age accepted",
    )
    timestamp_horizon: float | None = Field(
        5.0,
        ge=0,
        description="how far ahead of the receiver's clock a timestamp may be; later ones are "
        "dropped [s] (shoal addition); None: no bound (non-finite ones are always dropped)",
    )
    max_origins: int | None = Field(
        None,
        gt=0,
        description="origins one agent remembers (records and tombstones); the stalest is "
        "evicted beyond [-] (shoal addition); None: the swarm size, at least 1024",
    )
    max_accepted: int | None = Field(
        None,
        gt=0,
        description="messages one agent accepts (and so forwards) in one control step; "
        "further ones are dropped [-] (shoal addition); None: the max_origins bound",
    )

    @model_validator(mode="after")
    def _order(self) -> Self:
        if self.origin_expiry <= self.heartbeat_period:
            raise ValueError(
                f"origin_expiry = {self.origin_expiry} must be greater than heartbeat_period = "
                f"{self.heartbeat_period} (an alarm refreshed every heartbeat must not expire)"
            )
        return self

    def origin_bound(self, n_agents: int | None = None) -> int:
        """The most origins one agent remembers: ``max_origins``, or when None the swarm size
        ``n_agents`` (an honest agent hears at most the others), at least
        :attr:`DEFAULT_MAX_ORIGINS`."""
        if self.max_origins is not None:
            return self.max_origins
        return max(self.DEFAULT_MAX_ORIGINS, n_agents or 0)

    def accept_bound(self, n_agents: int | None = None) -> int:
        """The most messages one agent accepts in one control step: ``max_accepted``, or when
        None :meth:`origin_bound`."""
        if self.max_accepted is not None:
            return self.max_accepted
        return self.origin_bound(n_agents)


class SwarmParams(_Model):
    """All parameters of one agent's swarm model and evasion, grouped by force.

    Example::

        params = SwarmParams()                       # the calibrated defaults
        params.cohesion.d_min, params.escape.d_e1    # 2.0, 8.0
        SwarmParams.from_yaml("my.yaml")             # any subset of fields
    """

    safety_distance: float = _nonneg("safety distance around the agent", 1.0, "m", "l", _D)
    min_gap: float = _positive(
        "clamp of p_S and p_E when ||p|| <= l + l_min", 0.2, "m", "l_min", _D
    )
    neighbor_radius: float = _positive(
        "neighbourhood (localisation) range; neighbours beyond it are ignored",
        8.0,
        "m",
        "r_B",
        _D,
    )
    k_pa: float = _positive(
        "gain turning the virtual acceleration into the desired position",
        1.0,
        "m s^-2",
        "k_pa",
        _G,
    )
    cohesion: CohesionParams = CohesionParams()
    separation: SeparationParams = SeparationParams()
    alignment: AlignmentParams = AlignmentParams()
    escape: EscapeParams = EscapeParams()
    following: FollowingParams = FollowingParams()
    passive: PassiveParams = PassiveParams()
    protocol: ProtocolParams = ProtocolParams()

    @model_validator(mode="before")
    @classmethod
    def _inherit_passive(cls, data: Any) -> Any:
        """A partial passive override starts from the Normal set, not from the defaults."""
        if not isinstance(data, dict) or not isinstance(data.get("passive"), dict):
            return data
        passive = dict(data["passive"])
        for key in ("cohesion", "separation"):
            over, base = passive.get(key), data.get(key, {})
            if isinstance(base, BaseModel):
                base = base.model_dump()
            if isinstance(over, dict) and isinstance(base, dict):
                passive[key] = {**base, **over}
        return {**data, "passive": passive}

    @property
    def passive_cohesion(self) -> CohesionParams:
        """Cohesion parameters in Passive mode."""
        if self.passive.cohesion is not None:
            return self.passive.cohesion
        g = self.passive.gain
        return self.cohesion.model_copy(
            update={"k1": g * self.cohesion.k1, "k2": g * self.cohesion.k2}
        )

    @property
    def passive_separation(self) -> SeparationParams:
        """Separation parameters in Passive mode."""
        if self.passive.separation is not None:
            return self.passive.separation
        g, s = self.passive.gain, self.separation
        return s.model_copy(update={"k1": g * s.k1, "k2": g * s.k2})

    @classmethod
    def from_dict(cls, data: dict[str, Any], source: str = "parameters") -> SwarmParams:
        """Build from a mapping; raise :class:`ParamsError` naming each bad field."""
        try:
            return cls.model_validate(data)
        except ValidationError as err:
            raise ParamsError(format_validation_error(err, source, cls)) from None

    @classmethod
    def from_yaml(cls, path: str | Path) -> SwarmParams:
        """Load from a YAML file holding any subset of the fields.

        The file is read with the limits of :mod:`shoal.inputs` (a regular UTF-8 file, no
        duplicate keys, bounded nesting and alias expansion).
        """
        data = load_yaml_file(path, "parameters", "cannot read parameters") or {}
        if not isinstance(data, dict):
            raise ParamsError(
                f"{short_repr(str(path), 120)}: expected a mapping of parameters, got "
                f"{type(data).__name__}"
            )
        return cls.from_dict(data, source=str(path))


#: Most problems one message lists (the count says how many there were).
_MAX_LISTED = 5


def format_validation_error(
    err: ValidationError, source: str, model: type | None = None, extra: tuple[str, ...] = ()
) -> str:
    """One line: ``source: field.path = value: what is allowed``, problems joined by ``; ``.

    Values are echoed by :func:`shoal.inputs.short_repr` (at most 200 characters), at most
    five problems are listed, and a message of several problems starts with their count.
    With the ``model`` validated, a field is named by its path in the data (:func:`user_loc`:
    without the labels of union choices) and an unknown field names the closest known one
    ("did you mean"; ``extra``: more names valid at the top level).
    """
    problems = []
    errors = err.errors(include_url=False)
    for e in errors[:_MAX_LISTED]:
        where = user_loc(model, e["loc"]) if model is not None else e["loc"]
        loc = ".".join(str(p) for p in where) or "(top level)"
        loc = flat(loc, 120)
        msg = flat(e["msg"].removeprefix("Value error, "), 400)
        if not e["loc"] and e["type"] == "value_error":  # a check of the whole document
            problems.append(msg)
        elif e["type"] == "value_error" and isinstance(e.get("input"), dict):
            problems.append(f"{loc}: {msg}")  # a check of a section: its message names fields
        elif e["type"] == BOOL_FOR_NUMBER:  # names the field itself
            problems.append(f"{loc + '.' if e['loc'] else ''}{msg}")
        elif e["type"] == "extra_forbidden":
            close = close_field(model, where, extra) if model is not None else ""
            hint = f"did you mean {close!r}?" if close else "check the spelling"
            problems.append(f"{loc}: unknown field ({hint})")
        elif e["type"] == "missing":
            problems.append(f"{loc}: required field is missing")
        else:
            problems.append(f"{loc} = {flat(short_repr(e.get('input')))}: {msg}")
    more = len(errors) - _MAX_LISTED
    if more > 0:
        problems.append(f"and {more} more")
    head = f"{source}: " if len(errors) == 1 else f"{source}: {len(errors)} invalid field(s): "
    return head + "; ".join(problems)
