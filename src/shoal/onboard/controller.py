"""The onboard controller: what runs on one UAV each control step.

Interface (the template every controller follows, in the style of rotorpy's
``controller_template``)::

    output = controller.step(odometry, perception, inbox)

Inputs, all in the agent's own world-aligned frame:

* ``odometry`` (:class:`Odometry`): own ``position`` (3,) m and ``velocity`` (3,) m/s.
* ``perception`` (:class:`Perception`), what the onboard sensors report now:
  ``time`` s; ``neighbor_ids`` (n,) ids of identified neighbours (UVDAR blink codes);
  ``neighbor_positions`` (n, 3) relative positions ``p_ji = p_i - p_j`` in m;
  ``neighbor_velocities`` (n, 3) absolute neighbour velocities in m/s, or ``None`` (the
  default) to have the controller estimate them from the sequence of relative positions;
  ``interferer_positions`` (m, 3) relative positions of detected interferers in m;
  ``neighbor_signals`` (n,) the :class:`~shoal.boundary.Signal` each localised neighbour is
  recognised to display (the implicit channel, read by the implicit rules).
* ``inbox``: the :class:`~shoal.boundary.Message` s delivered since the last step.

Output (:class:`ControllerOutput`): ``desired_position`` (3,) m, the reference for the
position tracker at the next control step; ``mode``; ``messages`` to broadcast; and the force
terms, for logging.

The controller never sees the world's ground truth: only these arguments. That boundary is
what makes it deployable on a real vehicle.
"""

from __future__ import annotations

import dataclasses
import math
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray
from pydantic import Field, model_validator

from shoal.boundary import Message, Mode, Odometry, Perception, ProtocolEvent
from shoal.config import MAX_DURATION, ConfigModel, Position
from shoal.onboard import forces
from shoal.onboard.contract import (
    CLOCK_FAULTS,
    ClockGuard,
    check_agent_id,
    check_step_arguments,
    clean_inbox,
    clean_perception,
    own_state_fault,
    seconds,
)
from shoal.onboard.equations import barrier_filter, escape_level, rejoin_aside, slide_row
from shoal.onboard.estimation import EstimatorParams, NeighborVelocityEstimator
from shoal.onboard.implicit import ImplicitConfig, ImplicitRules
from shoal.onboard.params import SeparationParams, SwarmParams
from shoal.onboard.protocol import AlarmProtocol, stale_alarm
from shoal.onboard.sharing import share

__all__ = [
    "PRESETS",
    "Controller",
    "ControllerConfig",
    "ControllerOutput",
    "Odometry",
    "Perception",
    "SwarmController",
    "mode_forces",
    "static_slide_term",
]

Vec = NDArray[np.float64]


#: The default separation set of static obstacles (``ControllerConfig.static_obstacles``):
#: the agents' own distances (acting from l + d_max = 3.5 m of an obstacle's closest point,
#: steeply below l + d_s = 2.5 m) with a steeper inner gain k2 = 200 (the agents': 110.227),
#: summed over the obstacles: with the ``repel`` mode, zero pole collisions in the ``forest``
#: over 20 seeds, where the agents' own set left one, but the swarm stalls at the gaps
#: (docs/world.md; the ``forest`` scenario slides with a short set).
STATIC_OBSTACLE_SEPARATION = SeparationParams(d_max=2.5, d_s=1.5, k1=15.0, k2=200.0)


#: The named model presets of ``ControllerConfig.preset``: the model-option fields each one
#: sets (a field given explicitly beside the preset wins). ``paper`` is the paper's model (the
#: defaults, bit for bit); ``scale`` the option set measured to keep large swarms out of
#: contact under UVDAR-like errors (docs/evasion-at-scale.md: ``best3``).
PRESETS: dict[str, dict[str, object]] = {
    "paper": {
        "separation_aggregation": "mean",
        "separation_priority": None,
        "priority_first": "separation",
        "separation_braking": None,
        "separation_braking_deadband": 0.0,
        "separation_braking_reaction": 0.0,
        "separation_braking_deadband_kind": "subtract",
        "anticipation": None,
        "rejoin": None,
        "rejoin_escape": False,
        "rejoin_budget": False,
        "rejoin_normal": False,
        "escape_floor": None,
        "priority_guard": None,
        "tether": None,
        "rally": None,
        "rally_passive": False,
        "rally_escape": False,
        "passive_timeout": None,
        "escape_aside": None,
        "barrier": None,
        "barrier_deadband": 0.0,
        "barrier_gate": None,
    },
    "scale": {
        "separation_aggregation": "mean",
        "separation_priority": 2.0,
        "priority_first": "escape",
        "separation_braking": 3.0,
        "separation_braking_deadband": 1.0,
        "separation_braking_reaction": 0.0,
        "separation_braking_deadband_kind": "subtract",
        "anticipation": None,
        "rejoin": None,
        "rejoin_escape": False,
        "rejoin_budget": False,
        "rejoin_normal": False,
        "escape_floor": 1.0,
        "priority_guard": None,
        "tether": None,
        "rally": None,
        "rally_passive": False,
        "rally_escape": False,
        "passive_timeout": None,
        "escape_aside": None,
        "barrier": None,
        "barrier_deadband": 0.0,
        "barrier_gate": None,
    },
}
#: ``scale-barrier``: ``scale`` and the barrier safety filter on the final command with its
#: two guards against the UVDAR-like velocity estimates (gamma = 1 s m^-2, a 1 m/s deadband on
#: the closing rate, rows above 4 m/s left out; docs/evasion-at-scale.md, "A safety filter").
PRESETS["scale-barrier"] = {
    **PRESETS["scale"], "barrier": 1.0, "barrier_deadband": 1.0, "barrier_gate": 4.0,
}


class ControllerConfig(ConfigModel):
    """How the onboard controller treats interferers, and its timing.

    ``evasion: false`` with ``interferer_as_obstacle: true`` is the paper's baseline (the
    interferer is "detected as only a static obstacle" in the Separation force), with
    ``obstacle_separation`` the strengthened set of the enlarged-detection baseline.

    ``channel`` picks what decides the evasive modes: ``radio``, the message protocol
    (:mod:`shoal.onboard.protocol`); ``implicit``, the implicit rules
    (:mod:`shoal.onboard.implicit`: the modes signalled through the UVDAR markers, no radio message
    sent); ``both``, the two side by side, Passive when either says so.
    """

    preset: Literal["paper", "scale", "scale-barrier"] = Field(
        "paper",
        description="named model preset: 'paper', the paper's model (the defaults); 'scale', "
        "the option set measured best at keeping large swarms out of contact (speed-dependent "
        "spacing b = 3 m/s^2 with a 1 m/s deadband, an acceleration budget of 2 m/s^2 with "
        "escape kept whole first, the escape turned level at and below 1 m altitude; "
        "docs/evasion-at-scale.md); 'scale-barrier', 'scale' and the barrier safety filter "
        "(barrier 1, barrier_deadband 1 m/s, barrier_gate 4 m/s). It sets the model-option fields "
        "it lists (shoal.onboard.controller.PRESETS); a field given beside it wins [-]",
    )
    control_period: float = Field(
        0.1,
        gt=0,
        le=10.0,
        description="t_{c+1} - t_c of the desired-position law [s]; at most 10 s (the "
        "bound of timing.control_dt, which it equals in a scenario)",
    )
    clock_jump: float = Field(
        60.0,
        gt=0,
        le=MAX_DURATION,
        description="the largest step forward of the controller's clock [s]: a step stamped "
        "more than this after the last accepted one is refused (a fault: the last safe "
        "reference is held, shoal.onboard.contract.clock_fault); at least control_period; at "
        "most 24 h",
    )
    clock_resync: int = Field(
        10,
        ge=1,
        le=100_000,
        description="the steps in a row refused for their clock (earlier than the last "
        "accepted one, or more than clock_jump after it), each at or after the one before by "
        "at most clock_jump, after which the controller takes their clock as the new one: it "
        "restarts its clock-keyed state (neighbour filters, alarm protocol, implicit rules, "
        "rejoin memory), runs that step and counts a re-synchronisation "
        "(SwarmController.resyncs) [-]",
    )
    evasion: bool = Field(True, description="run the Normal/Active/Passive modes and protocol")
    interferer_as_obstacle: bool = Field(
        False, description="add detected interferers to the Separation force (baseline)"
    )
    obstacle_separation: SeparationParams | None = Field(
        None, description="separation parameters for interferers; None: the agents' own"
    )
    static_obstacles: SeparationParams | None = Field(
        default_factory=lambda: STATIC_OBSTACLE_SEPARATION,
        description="separation set of the perceived static obstacles (poles, boxes, walls, "
        "the ground: Perception.obstacle_positions), in every mode; their terms are summed "
        "(not counted in the neighbours' 1/n) and added to F_T; None: obstacles are ignored "
        "(the paper's controller has no obstacle term) [-]",
    )
    static_obstacles_mode: Literal["repel", "slide"] = Field(
        "repel",
        description="how the static-obstacle term acts: 'repel', each obstacle pushes the "
        "agent straight away with kappa_o (the neighbours' separation); 'slide', the part of "
        "the agent's intended motion (the sum of the other forces) that points into an "
        "obstacle in range is turned sideways around it, and each obstacle's push is scaled "
        "by the cosine of the agent's approach (velocity towards it), so that the agent "
        "flows around and between obstacles instead of stalling at them (docs/world.md) [-]",
    )
    static_obstacles_braking: float | None = Field(
        None,
        gt=0,
        le=1000.0,
        description="the 'slide' mode's braking deceleration: each obstacle's kappa is taken "
        "at its distance less the braking distance of the agent's approach speed u_o, "
        "u_o^2 / (2 braking), so that the term acts earlier the faster the agent flies at "
        "it; None: at the distance itself [m s^-2]; at most 1000 m/s^2",
    )
    estimator: EstimatorParams = EstimatorParams()
    channel: Literal["radio", "implicit", "both"] = Field(
        "radio",
        description="what decides the modes: 'radio' (the message protocol), 'implicit' (the "
        "implicit rules over the signalled modes, no messages) or 'both' (Passive if either "
        "says so)",
    )
    implicit: ImplicitConfig = ImplicitConfig()
    separation_aggregation: Literal["mean", "sum"] = Field(
        "mean",
        description="how the separation terms of the neighbours combine: 'mean' (the paper: "
        "1/n of the sum over the n neighbours in r_B) or 'sum' (each close neighbour's full "
        "push; kappa is 0 beyond l + d_max) [-]",
    )
    separation_priority: float | None = Field(
        None,
        gt=0,
        le=1000.0,
        description="acceleration budget a_B [m/s^2] shared in order of priority: a total "
        "force above a_B / k_pa is cut to that norm by shortening the other forces first, "
        "then escape, separation last (forces.separation_first); None: the paper's plain "
        "sum, no budget",
    )
    priority_first: Literal["separation", "escape", "larger"] = Field(
        "separation",
        description="which force separation_priority keeps whole first: 'separation' "
        "(then escape), 'escape' (then separation) or 'larger' (the longer of the two, at "
        "each step and agent: forces.escape_is_larger); the rest is always cut first [-]",
    )
    priority_guard: float | None = Field(
        None,
        gt=0,
        le=100.0,
        description="with priority_first: escape, the distance [m] of the nearest neighbour "
        "inside r_B below which the budget keeps separation whole first instead, at that "
        "step (forces.nearest_distance): an escaping agent does not fly into a neighbour; "
        "None: escape first at any distance",
    )
    separation_braking: float | None = Field(
        None,
        gt=0,
        le=1000.0,
        description="braking deceleration b [m/s^2] of speed-dependent spacing: separation "
        "sees each approaching neighbour nearer by v_c^2 / (2 b), v_c the closing speed "
        "(forces.braking_distance); None: the paper's plain distances",
    )
    separation_braking_deadband: float = Field(
        0.0,
        ge=0,
        le=100.0,
        description="closing speed that separation_braking ignores [m/s] (the noise of the "
        "neighbour velocity estimates); v_c above it counts",
    )
    separation_braking_reaction: float = Field(
        0.0,
        ge=0,
        le=10.0,
        description="reaction time t_r of separation_braking [s]: the braking distance adds "
        "(v_c - deadband) t_r, the approach before the braking takes hold (control period, "
        "vehicle lag); 0: none (forces.braking_distance)",
    )
    separation_braking_deadband_kind: Literal["subtract", "quadrature"] = Field(
        "subtract",
        description="how separation_braking ignores closing speeds u up to the deadband "
        "u_0 [-]: 'subtract' (v_c = u - u_0, distance v_c^2 / (2 b)) or 'quadrature' (the "
        "soft deadband, (u^2 - u_0^2) / (2 b); forces.braking_distance)",
    )
    anticipation: float | None = Field(
        None,
        gt=0,
        le=1000.0,
        description="anticipatory separation: the gain k_T [m] of a time-to-collision term, "
        "-k_T tau^-2 exp(-tau / tau_0) along the predicted contact normal for each approaching "
        "neighbour, tau its predicted time to contact from the relative position and the "
        "estimated relative velocity (shoal.onboard.equations.ttc_row), summed over the "
        "neighbours and "
        "added to F_T after the acceleration budget of separation_priority (which never cuts "
        "it); None: off",
    )
    anticipation_horizon: float = Field(
        2.0, gt=0, le=100.0,
        description="tau_0 of anticipation [s]: the time to contact beyond which the term "
        "fades (exp(-tau / tau_0))",
    )  # fmt: skip
    anticipation_radius: float = Field(
        1.5, gt=0, le=100.0,
        description="the contact distance of anticipation [m] (centre to centre): tau is the "
        "time until the pair would be this close",
    )  # fmt: skip
    anticipation_min_time: float = Field(
        0.2, gt=0, le=100.0,
        description="the clamp of tau in anticipation's magnitude [s]: at most "
        "k_T / min_time^2 per neighbour",
    )  # fmt: skip
    anticipation_deadband: float = Field(
        0.0, ge=0, le=100.0,
        description="closing speed that anticipation ignores [m/s] (the noise of the "
        "neighbour velocity estimates): subtracted from the approach along the pair",
    )  # fmt: skip

    rejoin: float | None = Field(
        None, gt=0, le=1000.0,
        description="rejoining: the largest pull [m/s^2] of an agent that is not Active and "
        "localises fewer than rejoin_neighbors neighbours inside r_B: it flies at "
        "rejoin_speed back the way its neighbours were when it last saw enough of them (the "
        "direction to their centroid; shoal.onboard.equations.rejoin_pull), added to F_T "
        "after the acceleration budget and anticipation; None: off (a lost agent drifts)",
    )  # fmt: skip
    rejoin_speed: float = Field(
        1.0, gt=0, le=100.0,
        description="the speed at which a lost agent flies back under rejoin [m/s]",
    )  # fmt: skip
    rejoin_neighbors: int = Field(
        3, ge=1, le=1000,
        description="the neighbours inside r_B below which rejoin counts an agent lost; with "
        "at least as many it remembers the direction to them [-]",
    )  # fmt: skip

    rejoin_escape: bool = Field(
        False,
        description="with rejoin: a lost Active agent rejoins too, and in every mode the pull "
        "loses its part towards the nearest detected interferer (shoal.onboard.equations."
        "rejoin_aside), so it turns the agent aside without slowing its escape; false: an "
        "Active agent keeps its escape alone",
    )  # fmt: skip

    rejoin_budget: bool = Field(
        False,
        description="with rejoin and separation_priority: the pull takes only what the "
        "acceleration budget leaves after F_T (shoal.onboard.forces.rejoin_within), never "
        "acceleration from separation or escape; false: added beyond the budget",
    )  # fmt: skip

    rejoin_normal: bool = Field(
        False,
        description="with rejoin: only a Normal agent rejoins (its alarm expired: a piece "
        "cut off from the swarm that has stopped), never a Passive or Active one during the "
        "chase; false: every agent that is not Active (rejoin_escape: every agent)",
    )  # fmt: skip

    escape_floor: float | None = Field(
        None, ge=-1e6, le=1e6,
        description="the altitude [m] (own odometry z) at or below which an Active agent's "
        "escape, where it points downwards, is turned level at the same norm "
        "(shoal.onboard.equations.escape_level): near the ground the world stops the "
        "downward part, so a pursuer diving from above would leave the agent a slow "
        "escape; None: off",
    )  # fmt: skip

    escape_aside: float | None = Field(
        None, gt=0, le=1000.0,
        description="the distance [m] of the nearest neighbour inside r_B below which an "
        "Active agent closing in on it (its velocity estimate: shoal.onboard.forces.closing) "
        "has its escape lose its part towards that neighbour (shoal.onboard."
        "equations.rejoin_aside with the neighbour's relative position), before the "
        "acceleration budget: a chased agent does not flee into the agent ahead of it; "
        "None: off",
    )  # fmt: skip

    tether: float | None = Field(
        None, gt=0, le=1000.0,
        description="the tether: the largest pull [m/s^2] of a Passive agent that localises "
        "at least one and fewer than tether_neighbors neighbours inside r_B (an edge or a "
        "tongue of the fleeing swarm) back towards their centroid where it recedes, (u / 1 s) "
        "along it, u the centroid's receding speed from the neighbours' relative positions "
        "and velocity estimates (shoal.onboard.equations.tether_pull); added to F_T after "
        "the acceleration budget, anticipation and rejoin; None: off",
    )  # fmt: skip
    tether_neighbors: int = Field(
        6, ge=2, le=1000,
        description="the neighbours inside r_B below which the tether acts on a Passive "
        "agent [-]",
    )  # fmt: skip

    rally: float | None = Field(
        None, gt=0, le=1000.0,
        description="the rally: the largest pull [m/s^2] of a Normal agent (rally_passive: "
        "or Passive; rally_escape: or Active) farther than rally_radius from rally_point by "
        "its own odometry: it flies "
        "at rally_speed straight back towards the point (shoal.onboard.forces.rally_sums), "
        "added to F_T after the acceleration budget, anticipation, rejoin and the tether, "
        "before the static-obstacle term (which turns it round the poles); a piece cut off "
        "from the swarm returns to the mission's area; None: off",
    )  # fmt: skip
    rally_point: Position = Field(
        (0.0, 0.0, 0.0),
        description="the rally point of rally [m]: a mission constant every agent is given, "
        "in the frame of its odometry (the world frame where it localises in it)",
    )
    rally_radius: float = Field(
        30.0, ge=0, le=1e6,
        description="the distance from rally_point [m] beyond which rally pulls an agent back "
        "(the mission area's radius: inside it the swarm flocks freely)",
    )
    rally_speed: float = Field(
        1.0, gt=0, le=100.0,
        description="the speed at which rally flies an agent back towards rally_point [m/s]",
    )
    rally_passive: bool = Field(
        False,
        description="with rally: a Passive agent rallies too (under the paper's alarm rules "
        "an alarm whose clear never reaches a cut-off piece leaves it Passive to the end); "
        "false: only a Normal agent, its alarm over",
    )
    rally_escape: bool = Field(
        False,
        description="with rally: an Active agent rallies too, and in every mode the pull loses "
        "its part towards the nearest detected interferer (shoal.onboard.equations."
        "rejoin_aside), so a chased agent turns aside towards the area, never back into the "
        "interferer; false: an Active agent keeps its escape alone",
    )
    passive_timeout: float | None = Field(
        None, gt=0, le=1e6,
        description="the stale-alarm timeout [s]: a Passive agent whose newest stored alarm "
        "was accepted (stored or refreshed) more than this long ago by its own clock flies "
        "as Normal (C + S + A, no Following; Normal for rally) until a newer alarm comes or "
        "it detects an interferer itself; its alarm records stay as they are (the radio "
        "protocol's mode only; the implicit rules see the mode it flies in); None: off",
    )

    barrier: float | None = Field(
        None, gt=0, le=1e6,
        description="the control-barrier safety filter: its gain gamma [s m^-2], the last "
        "stage of the command (after the acceleration budget and every other term): for each "
        "neighbour inside r_B, from its relative position and estimated relative velocity, "
        "the double-integrator barrier h = sqrt(4 a_b (d - D_s)) + (closing rate) of Wang, "
        "Ames and Egerstedt (2017) must keep dh/dt >= -gamma h^3, each agent taking half; the "
        "command is changed only where a pair would break it, as little as possible "
        "(shoal.onboard.equations.barrier_filter); None: off",
    )  # fmt: skip
    barrier_distance: float | None = Field(
        None, gt=0, le=100.0,
        description="D_s of barrier [m], centre to centre: the distance the filter keeps "
        "pairs apart; None: the safety distance l",
    )  # fmt: skip
    barrier_acceleration: float = Field(
        2.0, gt=0, le=100.0,
        description="the largest acceleration the barrier filter commands [m/s^2] (the "
        "vehicle's bound: 2 m/s^2 for the tracker's defaults), and the braking a_b each "
        "agent of a pair counts on unless barrier_braking is given",
    )  # fmt: skip
    barrier_braking: float | None = Field(
        None, gt=0, le=100.0,
        description="the braking a_b [m/s^2] each agent of a pair counts on in the barrier "
        "h (less than barrier_acceleration: the filter acts earlier); None: "
        "barrier_acceleration",
    )  # fmt: skip
    barrier_deadband: float = Field(
        0.0, ge=0, le=100.0,
        description="closing speed that the barrier filter ignores [m/s] (the noise of the "
        "neighbour velocity estimates): the closing rate in h counts less it, and as none "
        "up to it; 0: the barrier as published",
    )  # fmt: skip
    barrier_gate: float | None = Field(
        None, gt=0, le=1000.0,
        description="relative speed [m/s] above which the barrier filter does not trust a "
        "neighbour's velocity estimate and leaves its row out (more than two vehicles can "
        "close at: an outlier of the filter); None: every row",
    )  # fmt: skip
    barrier_sweeps: int = Field(
        50, ge=1, le=10_000,
        description="the cyclic projection sweeps of the barrier filter where more than one "
        "constraint binds (shoal.onboard.equations.barrier_project) [-]",
    )  # fmt: skip
    barrier_relax: bool = Field(
        False,
        description="where the barrier filter's sweeps end on a command that still breaks a "
        "constraint (the rows contradict each other within the acceleration ball), the QP with "
        "every row loosened by the least uniform slack instead (shoal.onboard.equations."
        "barrier_project); false: the sweeps' last point [-]",
    )

    @model_validator(mode="after")
    def _clock_bound(self) -> ControllerConfig:
        if self.clock_jump < self.control_period:
            raise ValueError(
                f"clock_jump = {self.clock_jump} s is shorter than control_period = "
                f"{self.control_period} s: every step would be refused"
            )
        return self

    @model_validator(mode="before")
    @classmethod
    def _apply_preset(cls, data: Any) -> Any:
        """Fill the preset's model-option fields that are not given explicitly."""
        if not isinstance(data, dict) or "preset" not in data:
            return data
        preset = PRESETS.get(data["preset"]) if isinstance(data["preset"], str) else None
        if preset is None:
            return data  # the field's own check names the allowed presets
        return {**preset, **data}


@dataclass(frozen=True)
class ControllerOutput:
    desired_position: Vec  #: reference for the tracker, m
    mode: Mode
    messages: tuple[Message, ...]
    force: Vec  #: total force F_T (dimensionless = virtual acceleration in m/s^2 for m = 1)
    terms: dict[str, Vec]  #: the individual forces that make up ``force``
    events: tuple[ProtocolEvent, ...] = ()
    #: why the own state could not be used this step (the step was skipped and the last
    #: safe reference held, :mod:`shoal.onboard.contract`), or None
    fault: str | None = None
    dropped: int = 0  #: readings and messages dropped this step (:mod:`shoal.onboard.contract`)


class Controller(ABC):
    """The interface of an onboard controller (see the module docstring)."""

    agent_id: int

    @abstractmethod
    def step(
        self, odometry: Odometry, perception: Perception, inbox: list[Message]
    ) -> ControllerOutput: ...


def mode_forces(
    mode: Mode,
    params: SwarmParams,
    neighbor_rel: Vec,
    neighbor_vel: Vec,
    interferer_rel: Vec,
    obstacle_rel: Vec | None = None,
    obstacle_separation: SeparationParams | None = None,
    static_rel: Vec | None = None,
    static_separation: SeparationParams | None = None,
    separation_aggregation: str = "mean",
    own_velocity: Vec | None = None,
    separation_braking: float | None = None,
    braking_deadband: float = 0.0,
    static_mode: str = "repel",
    static_braking: float | None = None,
    braking_reaction: float = 0.0,
    braking_quadrature: bool = False,
) -> dict[str, Vec]:
    """The force terms acting on one agent in ``mode`` (paper: F_T of each mode).

    Normal: C + S + A. Active: C + S + A + E. Passive: C' + S' + A + F with the passive
    cohesion/separation sets. ``obstacle_rel`` (the baseline) joins the separation sum, with
    ``obstacle_separation`` for its rows, and counts in its ``n``. ``static_rel`` (k, 3) m, the
    perceived closest points of static obstacles, add their own separation term, a sum
    ``static_obstacles = -sum_o kappa_o p_o / ||p_o||`` with ``static_separation`` (the
    mode's own set when None), in every mode, last in F_T (after the acceleration budget of
    ``separation_priority``, which limits the other terms). ``separation_aggregation``
    ``"sum"`` (:attr:`ControllerConfig.separation_aggregation`) sums the separation terms
    instead of averaging them. ``separation_braking`` (m/s^2, with ``own_velocity`` m/s)
    shortens each neighbour's distance in separation by its braking distance (closing
    speeds above ``braking_deadband`` m/s, plus ``braking_reaction`` s of approach;
    ``braking_quadrature``: the soft deadband)
    (:func:`shoal.onboard.forces.braked_separation_magnitude`; obstacle rows as they are).
    """
    summed = separation_aggregation == "sum"
    passive = mode == Mode.PASSIVE
    coh = params.passive_cohesion if passive else params.cohesion
    sep = params.passive_separation if passive else params.separation
    braked = None
    if separation_braking is not None and len(neighbor_rel):
        braked = forces.braked_separation_magnitude(
            neighbor_rel, neighbor_vel - own_velocity, separation_braking, params, sep,
            braking_deadband, braking_reaction, quadrature=braking_quadrature,
        )  # fmt: skip
    terms = {
        "cohesion": forces.cohesion_force(neighbor_rel, params, coh),
        "alignment": forces.alignment_force(neighbor_vel, params),
    }
    if obstacle_rel is not None and len(obstacle_rel):
        rel = np.vstack([neighbor_rel, obstacle_rel])
        mags = np.concatenate(
            [
                forces.separation_magnitude(np.linalg.norm(neighbor_rel, axis=1), params, sep)
                if braked is None
                else braked,
                forces.separation_magnitude(
                    np.linalg.norm(obstacle_rel, axis=1), params, obstacle_separation or sep
                ),
            ]
        )
        terms["separation"] = -(forces.radial_sum if summed else forces.radial_mean)(rel, mags)
    elif braked is not None:
        terms["separation"] = -(forces.radial_sum if summed else forces.radial_mean)(
            neighbor_rel, braked
        )
    elif summed:
        terms["separation"] = forces.separation_sum_force(neighbor_rel, params, sep)
    else:
        terms["separation"] = forces.separation_force(neighbor_rel, params, sep)
    if mode == Mode.ACTIVE:
        terms["escape"] = forces.escape_force(interferer_rel, params)
    if passive:
        terms["following"] = forces.following_force(neighbor_vel, params)
    if static_rel is not None and len(static_rel):
        # F_T without the term, in its order: what ``slide`` turns around the obstacles
        intended = np.sum(list(terms.values()), axis=0)
        terms["static_obstacles"] = static_obstacle_term(
            static_rel,
            intended,
            own_velocity,
            params,
            static_separation or sep,
            static_mode,
            static_braking,
        )
    return terms


def rejoin_args(
    cfg: ControllerConfig, k_pa: float
) -> tuple[float, int, float, bool, float, bool] | None:
    """``(gain, n_min, speed, escape, budget, normal)`` of the rejoin option, None when it is
    off; ``budget`` the force budget of ``rejoin_budget`` (``a_B / k_pa``), 0 without one;
    ``normal`` the option ``rejoin_normal``."""
    if cfg.rejoin is None:
        return None
    budget = 0.0
    if cfg.rejoin_budget and cfg.separation_priority is not None:
        budget = cfg.separation_priority / k_pa
    return (
        cfg.rejoin, cfg.rejoin_neighbors, cfg.rejoin_speed, cfg.rejoin_escape, budget,
        cfg.rejoin_normal,
    )  # fmt: skip


def anticipation_args(cfg: ControllerConfig) -> tuple[float, ...] | None:
    """``(gain, horizon, radius, min_time, deadband)`` of the anticipation option, None when
    it is off (the engines' argument)."""
    if cfg.anticipation is None:
        return None
    return (cfg.anticipation, cfg.anticipation_horizon, cfg.anticipation_radius,
            cfg.anticipation_min_time, cfg.anticipation_deadband)  # fmt: skip


def barrier_args(
    cfg: ControllerConfig, safety: float, k_pa: float
) -> tuple[float, float, float, float, float, int, float, float, bool] | None:
    """``(k_pa, distance, braking, gamma, bound, sweeps, deadband, gate, relax)`` of the barrier
    filter, None when it is off (the engines' argument to
    :func:`shoal.onboard.equations.barrier_filter`; ``gate`` inf for None); ``safety`` the
    parameters' l, the distance unless ``barrier_distance`` is given."""
    if cfg.barrier is None:
        return None
    distance = safety if cfg.barrier_distance is None else cfg.barrier_distance
    braking = cfg.barrier_acceleration if cfg.barrier_braking is None else cfg.barrier_braking
    return (k_pa, distance, braking, cfg.barrier, cfg.barrier_acceleration,
            cfg.barrier_sweeps, cfg.barrier_deadband,
            math.inf if cfg.barrier_gate is None else cfg.barrier_gate,
            cfg.barrier_relax)  # fmt: skip


def static_obstacle_term(
    static_rel: Vec,
    intended: Vec,
    velocity: Vec | None,
    params: SwarmParams,
    sep: SeparationParams,
    static_mode: str = "repel",
    braking: float | None = None,
) -> Vec:
    """The static-obstacle term of one agent (3,), dimensionless: ``repel``, the sum
    ``-sum_o kappa_o p_o / ||p_o||`` over the perceived closest points ``static_rel`` (k, 3) m
    with the set ``sep``; ``slide``, :func:`static_slide_term` of the ``intended`` F_T (3,)
    (the other terms, after the acceleration budget when there is one) and the own
    ``velocity`` (3,) m/s (zero when None)."""
    if static_mode == "slide":
        vel = np.zeros(3) if velocity is None else velocity
        return static_slide_term(static_rel, intended, vel, params, sep, braking)
    mags = forces.separation_magnitude(np.linalg.norm(static_rel, axis=1), params, sep)
    # a sum, not a mean: one row per obstacle, each row's push whatever else is in view
    k = len(static_rel)
    rows = forces.radial_mean(static_rel, mags, np.arange(k), k)  # each row alone
    push = np.zeros(3)
    for row in rows:
        push = push + row
    return -push


def static_slide_term(
    static_rel: Vec,
    intended: Vec,
    velocity: Vec,
    params: SwarmParams,
    sep: SeparationParams,
    braking: float | None = None,
) -> Vec:
    """The ``slide`` static-obstacle term of one agent (``static_obstacles_mode: slide``).

    For each perceived closest point ``p_o`` (row of ``static_rel`` (k, 3), m) at distance
    ``d = ||p_o||`` in the unit direction ``u = p_o / d``, approached at ``w = max(v . u, 0)``
    m/s by the agent's ``velocity`` v (3,) m/s, with the set's ``kappa_o = kappa(d - w^2 /
    (2 braking))`` (the distance less the braking distance at the deceleration ``braking``
    m/s^2; ``kappa(d)`` when ``braking`` is None; zero beyond l + d_max):

    * the push ``- kappa_o c_o u``, where ``c_o = w / ||v||`` is the cosine of the
      approach (1 when v is zero): full when the agent
      flies straight at the obstacle, none when it passes it or leaves it;
    * when ``kappa_o > 0`` and the ``intended`` motion F (3,) (F_T without this term) points
      into the obstacle, ``t = F . u > 0``: its part ``t u`` is turned sideways, ``+ t (s -
      u)``, where ``s`` is the unit vector along the rest of F across u (``F - t u``; for a
      head-on approach, the left of u about z), so the agent slides around the obstacle at
      the intended strength instead of stalling against it.

    Every row is computed from the same F (a sum over the rows, not one after the other),
    in row order, with scalar IEEE operations (the batch engine's
    :func:`shoal.onboard.batch.forces.static_obstacle_forces` repeats them). A zero row (inside an
    obstacle, when the sensor reports no direction) adds nothing. Returns (3,), dimensionless.
    """
    fx, fy, fz = float(intended[0]), float(intended[1]), float(intended[2])
    vx, vy, vz = float(velocity[0]), float(velocity[1]), float(velocity[2])
    speed = math.sqrt(vx * vx + vy * vy + vz * vz)
    b = 0.0 if braking is None else float(braking)
    ox = oy = oz = 0.0
    for row in np.asarray(static_rel, dtype=float).reshape(-1, 3):
        ox, oy, oz = slide_row(
            ox, oy, oz, float(row[0]), float(row[1]), float(row[2]), fx, fy, fz, vx, vy, vz,
            speed, params.safety_distance, params.min_gap, sep.d_max, sep.d_s, sep.k1, sep.k2,
            sep.delta, b,
        )  # fmt: skip
    return np.array([ox, oy, oz])


class SwarmController(Controller):
    """The paper's controller: swarm model + fast collective evasion, for agent ``agent_id``.

    ``n_agents``: the swarm size, when known (it bounds the protocol's stored origins, see
    :class:`~shoal.onboard.params.ProtocolParams`)."""

    def __init__(
        self,
        agent_id: int,
        params: SwarmParams | None = None,
        config: ControllerConfig | None = None,
        n_agents: int | None = None,
    ) -> None:
        check_agent_id(agent_id, n_agents)
        self.agent_id = int(agent_id)
        self.params = params or SwarmParams()
        self.config = config or ControllerConfig()
        self.n_agents = n_agents
        self._restart_clocked()
        self.dropped = 0  #: readings and messages dropped so far (shoal.onboard.contract)
        self.faults = 0  #: steps skipped for a bad own state so far
        self._safe: Vec | None = None  # the last reference computed from a good state
        self._clock = ClockGuard(self.config.clock_jump, self.config.clock_resync)

    def _restart_clocked(self) -> None:
        """A fresh state of everything keyed by the controller's clock: the neighbour
        filters, the alarm protocol, the implicit rules, the rejoin memory."""
        self.estimator = NeighborVelocityEstimator(self.config.estimator)
        self.protocol = AlarmProtocol(self.agent_id, self.params.protocol, n_agents=self.n_agents)
        self.implicit = ImplicitRules(
            self.agent_id, self.config.implicit, self.config.control_period
        )
        self._rejoin = forces.rejoin_memory()  # the rejoin option's remembered neighbours
        self._stale = False  # passive_timeout: the newest stored alarm was too old last step

    @property
    def resyncs(self) -> int:
        """Re-synchronisations of the clock so far (``ControllerConfig.clock_resync``)."""
        return self._clock.resyncs

    @property
    def mode(self) -> Mode:
        if not self.config.evasion:
            return Mode.NORMAL
        if self.config.channel != "radio":
            return self.implicit.mode
        mode = self.protocol.mode
        return Mode.NORMAL if self._stale and mode == Mode.PASSIVE else mode

    def step(
        self, odometry: Odometry, perception: Perception, inbox: list[Message]
    ) -> ControllerOutput:
        """One control step (the module docstring), under the input contract of
        :mod:`shoal.onboard.contract`: a wrong argument raises one ``ValueError`` naming it; bad
        readings and messages are dropped and counted (``dropped``); a bad own state skips
        the step, holding the last safe reference (``fault``)."""
        check_step_arguments(odometry, perception, inbox)
        perception, dropped = clean_perception(self.agent_id, self.n_agents, perception)
        inbox, bad = clean_inbox(inbox, self.n_agents)
        dropped += bad
        self.dropped += dropped
        clock = self._clock
        time = seconds(perception.time)
        fault = own_state_fault(odometry, time, clock.last, clock.jump)
        if fault is not None:
            if not (fault.startswith(CLOCK_FAULTS) and clock.refused(time)):
                return self._hold(odometry, fault, dropped)
            self._restart_clocked()  # a new clock: nothing keyed by the old one holds
        perception, estimates, gated = self._estimates(perception)
        if gated:
            dropped += gated
            self.dropped += gated
        out = self._step(odometry, perception, inbox, estimates)
        self._safe = out.desired_position
        clock.accept(float(perception.time))
        return dataclasses.replace(out, dropped=dropped) if dropped else out

    def _hold(self, odometry: Odometry, fault: str, dropped: int) -> ControllerOutput:
        """The output of a step skipped for a bad own state: the last safe reference (before
        any, the own position if it is finite), the mode as it was, nothing sent."""
        self.faults += 1
        held = self._safe
        if held is None:
            pos = np.asarray(odometry.position, dtype=float)
            if not np.isfinite(pos).all():
                raise ValueError(
                    f"odometry.position: {fault}, and no safe reference to hold yet"
                )
            held = pos.copy()
        zero = np.zeros(3)
        return ControllerOutput(held.copy(), self.mode, (), zero, {}, (), fault, dropped)

    def _estimates(self, perception: Perception) -> tuple[Perception, Vec | None, int]:
        """The neighbour filters' relative velocities (n, 3) m/s from every tracked
        observation (None when the perception gives velocities), the perception without the
        readings their outlier gate dropped, and how many it dropped."""
        if perception.neighbor_velocities is not None:
            return perception, None, 0
        ids = np.asarray(perception.neighbor_ids, dtype=np.int64)
        rel = np.asarray(perception.neighbor_positions, dtype=float).reshape(-1, 3)
        est, passed = self.estimator.filter(perception.time, ids, rel)
        if passed.all():
            return perception, est, 0
        signals = perception.neighbor_signals
        kept = dataclasses.replace(
            perception, neighbor_ids=ids[passed], neighbor_positions=rel[passed],
            neighbor_signals=None if signals is None else np.asarray(signals)[passed],
        )  # fmt: skip
        return kept, est[passed], int(len(passed) - passed.sum())

    def _step(
        self, odometry: Odometry, perception: Perception, inbox: list[Message],
        estimates: Vec | None,
    ) -> ControllerOutput:
        p = self.params
        own_pos = np.asarray(odometry.position, dtype=float)
        own_vel = np.asarray(odometry.velocity, dtype=float)
        ids = np.asarray(perception.neighbor_ids, dtype=np.int64)
        rel = np.asarray(perception.neighbor_positions, dtype=float).reshape(-1, 3)
        intr = np.asarray(perception.interferer_positions, dtype=float).reshape(-1, 3)

        # Velocities are estimated from every tracked observation (``estimates``), then the
        # swarm rules see only neighbours inside r_B.
        if estimates is not None:
            vel = own_vel + estimates
        else:
            vel = np.asarray(perception.neighbor_velocities, dtype=float).reshape(-1, 3)
        inside = np.linalg.norm(rel, axis=1) <= p.neighbor_radius
        rel, vel = rel[inside], vel[inside]

        messages: list[Message] = []
        events: list[ProtocolEvent] = []
        mode = Mode.NORMAL
        channel = self.config.channel
        if self.config.evasion:
            distances = list(np.linalg.norm(intr, axis=1))
            if channel != "implicit":
                mode, messages, events = self.protocol.step(
                    perception.time, distances, list(inbox), p.escape.d_e1, p.escape.d_e2
                )
                timeout = self.config.passive_timeout
                if timeout is not None:
                    self._stale = stale_alarm(
                        mode == Mode.PASSIVE, float(perception.time),
                        self.protocol.newest_alarm(), timeout,
                    )  # fmt: skip
                    if self._stale:
                        mode = Mode.NORMAL
                if perception.gnss_position is not None and messages:
                    messages = share(self.agent_id, messages, perception.gnss_position, intr,
                                     list(inbox))  # fmt: skip
            if channel != "radio":
                # the implicit rules see every localised neighbour, not only those inside r_B
                mode, signalled = self.implicit.step(
                    perception.time, distances, ids, perception.neighbor_signals,
                    p.escape.d_e1, p.escape.d_e2, passive_elsewhere=mode == Mode.PASSIVE,
                )  # fmt: skip
                events = events + signalled
        obstacles = intr if self.config.interferer_as_obstacle else None
        static_set = self.config.static_obstacles
        static = None
        if static_set is not None and perception.obstacle_positions is not None:
            static = np.asarray(perception.obstacle_positions, dtype=float).reshape(-1, 3)
        cfg = self.config
        terms = mode_forces(
            mode, p, rel, vel, intr, obstacles, cfg.obstacle_separation, None, None,
            cfg.separation_aggregation, own_vel, cfg.separation_braking,
            cfg.separation_braking_deadband, braking_reaction=cfg.separation_braking_reaction,
            braking_quadrature=cfg.separation_braking_deadband_kind == "quadrature",
        )  # fmt: skip
        floor = cfg.escape_floor
        if "escape" in terms and floor is not None and own_pos[2] <= floor:
            terms["escape"] = np.array(escape_level(*terms["escape"]))
        aside = cfg.escape_aside
        if "escape" in terms and aside is not None and len(rel):
            k = forces.nearest_index(np.ascontiguousarray(rel))
            q, w = rel[k], vel[k] - own_vel
            if forces.nearest_distance(rel[k : k + 1]) < aside and forces.closing(*q, *w):
                # turned aside from the nearest neighbour, which it closes in on
                terms["escape"] = np.array(rejoin_aside(*terms["escape"], *q))
        total = np.sum(list(terms.values()), axis=0)
        if cfg.separation_priority is not None:
            s, e = terms["separation"], terms.get("escape", np.zeros(3))
            budget = cfg.separation_priority / p.k_pa
            guard = cfg.priority_guard
            guarded = guard is not None and len(rel) and forces.nearest_distance(rel) < guard
            if (cfg.priority_first == "escape" and not guarded) or (
                cfg.priority_first == "larger" and forces.escape_is_larger(*s, *e)
            ):
                s, e = e, s
            total = np.array(forces.separation_first(*total, *s, *e, budget))
        ttc = anticipation_args(cfg)
        if ttc is not None and len(rel):
            # the anticipatory term comes after the acceleration budget (as the batch engine
            # adds it): the budget never cuts it
            terms["anticipation"] = -forces.anticipation_sum(rel, vel - own_vel, *ttc)
            total = total + terms["anticipation"]
        rejoin = rejoin_args(cfg, p.k_pa)
        if rejoin is not None:
            # after the budget and anticipation (as the batch engine adds it)
            gain, n_min, speed, escape, within, normal = rejoin
            lost_ok = mode == Mode.NORMAL if normal else escape or mode != Mode.ACTIVE
            acted, pull = forces.rejoin_step(
                own_vel, np.ascontiguousarray(rel), lost_ok, n_min,
                self._rejoin, float(perception.time), gain, speed,
            )  # fmt: skip
            if acted and escape:
                pull = forces.rejoin_away(pull, np.ascontiguousarray(intr))
            if acted and within > 0.0:
                pull = np.array(forces.rejoin_within(*total, *pull, within))
            if acted:
                terms["rejoin"] = pull
                total = total + pull
        if cfg.tether is not None:
            # after the budget, anticipation and rejoin (as the batch engine adds it)
            acted, pull = forces.tether_step(
                own_vel, np.ascontiguousarray(rel), np.ascontiguousarray(vel),
                mode == Mode.PASSIVE, cfg.tether_neighbors, cfg.tether,
            )  # fmt: skip
            if acted:
                terms["tether"] = pull
                total = total + pull
        if cfg.rally is not None:
            # after the budget, anticipation, rejoin and the tether (as the batch engine adds
            # it), before the static-obstacle term, which turns it round the poles
            ok = (mode == Mode.NORMAL or (cfg.rally_passive and mode == Mode.PASSIVE)
                  or (cfg.rally_escape and mode == Mode.ACTIVE))  # fmt: skip
            acted, pull = forces.rally_step(
                own_pos, own_vel, ok, np.asarray(cfg.rally_point, dtype=float),
                cfg.rally_radius, cfg.rally, cfg.rally_speed,
            )  # fmt: skip
            if acted and cfg.rally_escape:
                pull = forces.rejoin_away(pull, np.ascontiguousarray(intr))
            if acted:
                terms["rally"] = pull
                total = total + pull
        if static is not None and len(static):
            # the static-obstacle term comes last, after the acceleration budget (as the batch
            # engine adds it after the mode's forces); ``slide`` turns that F_T
            sep = p.passive_separation if mode == Mode.PASSIVE else p.separation
            terms["static_obstacles"] = static_obstacle_term(
                static, total, own_vel, p, static_set or sep, cfg.static_obstacles_mode,
                cfg.static_obstacles_braking,
            )  # fmt: skip
            total = total + terms["static_obstacles"]
        barrier = barrier_args(cfg, p.safety_distance, p.k_pa)
        if barrier is not None and len(rel):
            # the safety filter comes last (as the batch engine applies it), on the command
            k_pa, *rest = barrier
            filtered = np.array(barrier_filter(
                *total, np.ascontiguousarray(rel), np.ascontiguousarray(vel - own_vel), 0,
                len(rel), p.neighbor_radius, k_pa, *rest,
            ))  # fmt: skip
            if not np.array_equal(filtered, total):
                terms["barrier"] = filtered - total
                total = filtered
        desired = forces.desired_position(own_pos, own_vel, total, self.config.control_period, p)
        return ControllerOutput(desired, mode, tuple(messages), total, terms, tuple(events))
