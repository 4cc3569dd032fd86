"""``shoal reproduce``: every experiment of the paper's section 5, side by side with the paper.

For each experiment it runs the shipped scenario over K seeds (``--seeds``), draws the
paper-style figures of the first seed (:mod:`shoal.view.plots`), and writes ``report.md`` and
``report.html``: one table of every published claim with the paper's value, shoal's mean and
spread over the seeds and a verdict (:mod:`shoal.studies.claims`: matched, or not matched with the
known reason); then, per experiment, the paper's figure described beside shoal's, shoal's
figures and an animation of its first seed (with Pillow, the viz or plot extra), and its
claims; then the timing table t_s, t_d, t_e, t_ed, t_ds of the three Gazebo-like cases.
``report.html`` is one self-contained file (every image embedded).

The Gazebo-like scenarios and the real flight localise with the UVDAR sensor model
(:mod:`shoal.world.sensors.uvdar`), so their seeds matter; the paper's scenarios run the paper's
protocol rules (``protocol.rules: paper``). Every number in the report is computed from the
runs made here; nothing is stored.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from shoal.onboard.params import ParamsError
from shoal.sim.runs import FOLDER_KINDS, folder_kind, hold_folder, refuse_inside
from shoal.sim.scenario import load_scenario
from shoal.sim.simulate import finish_run
from shoal.studies.claims import (
    NO_CAUSE,
    Above,
    Below,
    Claim,
    Equals,
    Exceeds,
    Near,
    Undercuts,
    Verdict,
    judge,
    summary,
)
from shoal.view.plots import load_run, plot_run, shock_snapshots

__all__ = [
    "EXPERIMENTS",
    "MAX_SEEDS",
    "SENSING",
    "Experiment",
    "Sensing",
    "derived_quantities",
    "reproduce",
]


@dataclass(frozen=True)
class Experiment:
    """One experiment of the paper: the shipped ``scenario`` (with ``overrides``), where the
    paper reports it, what its figure shows, and the claims shoal is judged against."""

    key: str
    scenario: str
    title: str
    section: str
    paper_figure: str
    claims: list[Claim]
    overrides: list[str] = field(default_factory=list)


#: Timing quantities of the paper's table GazeboSimulationsTimes, in its order.
TIMES = ("t_s", "t_d", "t_e", "t_ed", "t_ds")

_ABSOLUTE = (
    "absolute times depend on where the interferer starts and how fast it is, which the paper "
    "does not give: reported, not judged"
)


def _timing(t_s: float | str, t_d: float | str, *judged: Claim) -> list[Claim]:
    return [
        Claim("t_s: interferer first within d_E1 of a member", t_s, "t_s", "s", why=_ABSOLUTE),
        Claim("t_d: first reacting detection", t_d, "t_d", "s", why=_ABSOLUTE),
        *judged,
    ]


_UVDAR_EARLY = (
    "UVDAR's range error (10 % of the distance, 0.8 m at d_E1) makes the first reading inside "
    "d_E1 come before the true crossing; the paper's positive t_ds implies a detection delay "
    "(UVDAR's processing and filtering) that its sources do not quantify, and shoal models none "
    "(explore it with --set sensing.interferers.latency=...); with the ideal sensor t_ds is 0"
)
_T_ED_FLICKER = (
    "the first reading inside d_E1 is an early, low one (UVDAR's 10 % range error at about 9 m); "
    "the next readings often exceed d_E2 = 10 m, which ends Active by the paper's rule, so the "
    "alarm is cleared and raised again before the whole swarm is alarmed; UVDAR's own Kalman "
    "filter smooths the distance, shoal's model reports raw measurements (bridging missed "
    "frames alone does not change it: measured); with the ideal sensor t_ed is 0.100 s"
)
_NO_EVASION_SPLIT = (
    "with UVDAR's errors the three UAVs packed around the interferer get noisy separation "
    "kicks, split into two groups around it (connected groups 2 in every seed) and drift off; "
    "with the ideal sensor the closest UAV settles at 3.5 m (mean 4.3 m over the UAVs) and the "
    "swarm stays one group"
)
_ENLARGED_ESCAPE = (
    "with UVDAR's errors the plain baseline already settles about 7.6 m away, so 'farther than "
    "no-evasion but below d_E1 = 8 m' has no room: the enlarged set pushes the swarm to about "
    "12 m; with the ideal sensor the shipped set keeps it at 6.0 m (no escape) against 4.3 m"
)
_NO_EVASION_ESCAPE = (
    "with UVDAR's raw errors the swarm splits around the interferer (connected groups 2 in every "
    "seed) and drifts off, settling 7.6 +- 0.7 m away (5 seeds), so in some seeds the mean "
    "distance at the end exceeds d_E1 = 8 m; with the ideal sensor it settles at 4.3 m"
)
_ENLARGED_EARLY = (
    "the shipped set reacts from the 24 m detection range, long before the interferer is within "
    "d_E1 of a member, so t_d precedes t_s (the interferer closes at 1.77 m/s: 8.6 s before t_s "
    "it is about 23 m away); the paper's positive 1.872 s puts its own first reaction 8 - 1.77 "
    "x 1.872 = 4.7 m from the interferer: its enlarged set acted from 4.7 m, the reach that "
    "--sensing calibrated gives the set (docs/calibration.md, 'The enlarged baseline's reach')"
)
_NO_EVASION_TDS = (
    "UVDAR's range error lets the interferer enter the separation range in some readings "
    "before it truly does (ideal sensor: 2.5 s); the published value lies within the spread of "
    "single runs only for a few seeds"
)
_FLICKER_CHASE = (
    "the paper's own hysteresis: when the noisy chase distance passes d_E2 = 10 m the Active UAV "
    "ends its escape and the swarm is Normal until the interferer closes to d_E1 = 8 m again "
    "(about 6 % of the chase); the swarm never stops fleeing for long"
)

_NO_EVASION_MIN = (
    "the closest pair comes as the interferer passes between two UAVs; each UAV averages one "
    "separation law over its neighbours and the interferer, so a UAV pushed towards its "
    "neighbour stops about midway and the pair stays about as far apart as the interferer is "
    "from the nearer UAV, which it never comes within 1 m of (ideal sensor: pair 2.57 m); "
    "softer separation softens the interferer's push as well, and an underdamped tracker does "
    "not bring the pair below 2.3 m (docs/calibration.md, 'What is not matched')"
)

_SHOCK_STEPS = {
    3: (
        "the count is the radio-graph eccentricity of the detector: the settled ball is dense "
        "(15 neighbours within 5 m), so the shortest paths run nearly straight, agents 3 hops "
        "away lie 7.6-12.1 m from the detector and a 4th hop begins about 12.6 m out (a ball "
        "of 200, seed 0). The ball of 50 is 11.5-12.5 m across and none of its agents is "
        "farther than 9.6-12.1 m from the detector (seeds 0-9; at the paper's 2.89 m instead "
        "of 2.78 m spacing 4 % farther), so it is 3 hops deep; 100 agents are still 3 hops, "
        "200 are 4 with a spacing that then misses (2.43 m). The paper's 5 steps fit its ball "
        "counting the detection step (4 here, matched). Settled under UVDAR's errors instead "
        "of ideal sensing (seeds 0-1): 3 hops with the filter and the simulator's spread, 4 "
        "only with the raw errors, whose ball is too loose (mean NN 3.37-3.41 m)"
    ),
    2: (
        "a disc of 50 at 3 m spacing puts its farthest agent 20.1-23.7 m from the detector "
        "(seeds 0-9), and with 5.3 neighbours within 5 m (15 in the ball) a hop advances 2.8 m "
        "on average, so the far side is 6-8 hops away: the planar variant is not the paper's "
        "sphere"
    ),
}
_SPACING_3D = (
    "the settled ball is uniform: every agent has 38 neighbours within the 8 m cohesion range, "
    "so the largest nearest-neighbour distance (2.94-2.98 m over seeds 0-9, an agent on the "
    "surface) is only 0.2 m above the mean, where the paper's is 0.6 m above; freezing "
    "earlier does not widen it (2.94 m after 20 s of settling, 2.96 m after 30 s, seed 0), "
    "nor do more agents (2.88 m with 100); the disc, 14.7 neighbours within 8 m, gets 3.25-3.46 "
    "m. Settled under UVDAR's errors (seeds 0-1) the ball loosens: 3.06-3.10 m with the filter "
    "and the simulator's spread, 3.15-3.28 m without the filter, 3.9-4.1 m with the raw errors "
    "(whose mean, 3.4 m, then misses): the paper's kinematic simulation is not said to use "
    "UVDAR, so shoal settles it ideally"
)


def _shock_claims(dims: int) -> list[Claim]:
    why_steps = _SHOCK_STEPS[dims]
    spacing = _SPACING_3D if dims == 3 else ""
    return [
        Claim("mean nearest-neighbour distance", 2.89, "nn_mean", "m", Near(2.89, 0.15),
              why=spacing),
        Claim("minimum nearest-neighbour distance", 2.45, "nn_min", "m", Near(2.45, 0.25),
              why=spacing),
        Claim("maximum nearest-neighbour distance", 3.46, "nn_max", "m", Near(3.46, 0.3),
              why=spacing),
        Claim(
            "steps until all agents are alarmed: hops after the detection step",
            5, "alarm_steps", "steps", Near(5, 1), why=why_steps,
        ),
        Claim(
            "steps until all agents are alarmed: detection step counted",
            5, "alarm_steps_inclusive", "steps", Near(5, 1), why=why_steps,
        ),
        Claim(
            "steps until all are Normal again: hops after the first all-clear",
            5, "clear_steps", "steps", Near(5, 1), why=why_steps,
        ),
        Claim(
            "steps until all are Normal again: first all-clear step counted",
            5, "clear_steps_inclusive", "steps", Near(5, 1), why=why_steps,
        ),
        Claim("radio-graph eccentricity of the first detector", None, "origin_hops", "hops"),
        Claim("lowest agent altitude (settled, frozen)", None, "min_altitude", "m"),
    ]  # fmt: skip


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
        claims=_shock_claims(3),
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
        claims=_shock_claims(2),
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
        claims=[
            *_timing(
                11.352,
                14.268,
                Claim(
                    "t_ds = t_d - t_s", 2.916, "t_ds", "s", Near(2.916, 0.5), why=_NO_EVASION_TDS
                ),
            ),
            Claim(
                "settled swarm-interferer distance (mean, last 10 s)",
                "about 3",
                "settled_mean",
                "m",
                Near(3.0, 1.0),
                why=_NO_EVASION_SPLIT,
            ),
            Claim(
                "minimum inter-UAV distance",
                "about 1",
                "min_agent_distance",
                "m",
                Near(1.0, 0.5),
                why=_NO_EVASION_MIN,
            ),
            Claim(
                "swarm escapes (mean distance at the end > d_E1)",
                "no",
                "escaped",
                "",
                Equals("no"),
                why=_NO_EVASION_ESCAPE,
            ),
            Claim("interferer between two UAVs (share of time)", None, "between_share"),
            Claim("largest inter-UAV distance", None, "max_agent_distance", "m"),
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
        claims=[
            *_timing(
                11.768,
                13.640,
                Claim(
                    "t_ds = t_d - t_s", 1.872, "t_ds", "s", Near(1.872, 0.5), why=_ENLARGED_EARLY
                ),
                Claim(
                    "t_ds smaller than without the enlarged range",
                    "about half",
                    "t_ds",
                    "s",
                    Undercuts("no-evasion", "t_ds"),
                ),
            ),
            Claim(
                "settled swarm-interferer distance (mean, last 10 s)",
                "larger than no-evasion",
                "settled_mean",
                "m",
                Exceeds("no-evasion", "settled_mean"),
            ),
            Claim(
                "swarm escapes (mean distance at the end > d_E1)",
                "no",
                "escaped",
                "",
                Equals("no"),
                why=_ENLARGED_ESCAPE,
            ),
            Claim(
                "interferer between two UAVs (share of time)",
                "> 0",
                "between_share",
                "",
                Above(0.0),
            ),
            Claim(
                "the interferer divides the swarm (most subgroups, cut links removed)",
                "two subgroups",
                "max_subgroups",
                "",
                Above(1.5),
            ),
            Claim("first time the swarm is divided", "30 (figure)", "split_start", "s"),
            Claim(
                "largest inter-UAV distance",
                "grows",
                "max_agent_distance",
                "m",
                Exceeds("no-evasion", "max_agent_distance"),
            ),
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
        claims=[
            *_timing(
                20.700,
                21.600,
                Claim("t_e: all members Active or Passive", 21.752, "t_e", "s", why=_ABSOLUTE),
                Claim("t_ed = t_e - t_d", 0.152, "t_ed", "s", Near(0.152, 0.1), why=_T_ED_FLICKER),
                Claim("t_ds = t_d - t_s", 0.900, "t_ds", "s", Near(0.9, 0.5), why=_UVDAR_EARLY),
            ),
            Claim(
                "minimum swarm-interferer distance",
                "> 5",
                "min_interferer_distance",
                "m",
                Above(5.0),
            ),
            Claim(
                "settled swarm-interferer distance (mean, last 10 s)",
                "> d_E1 = 8",
                "settled_mean",
                "m",
                Above(8.0),
            ),
            Claim("minimum inter-UAV distance", "> 2", "min_agent_distance", "m", Above(2.0)),
            Claim("connected groups (most at any time)", 1, "max_groups", "", Equals(1)),
        ],
    ),
    Experiment(
        key="real-flight",
        scenario="real-flight",
        title="Real-world experiment: three UAVs chased for 176 s",
        section="5.5 (experiments with real UAV swarm), figures expDistPred and expDisUAVs",
        paper_figure=(
            "Three UAVs, stabilised by the swarm model, are chased by a fourth for 176 s after "
            "detecting it; no collision, the minimum inter-UAV distance always above 2 m; the "
            "swarm-interferer distances first decrease, then stabilise, and afterwards grow "
            "above d_E1."
        ),
        claims=[
            Claim("chase duration", 176, "chase_seconds", "s", Near(176.0, 1.0)),
            Claim(
                "minimum inter-UAV distance during the chase",
                "> 2",
                "chase_min_agent_distance",
                "m",
                Above(2.0),
            ),
            Claim("collisions", 0, "collisions", "", Equals(0)),
            Claim(
                "share of the chase with the swarm evading (some UAV Active or Passive)",
                "entire chase",
                "chase_evading_share",
                "",
                Above(0.95),
                why=_FLICKER_CHASE,
            ),
            Claim(
                "distance first decreases (drop of the closest approach after t_d)",
                "yes",
                "chase_drop",
                "m",
                Above(0.5),
            ),
            Claim(
                "then stabilises (std of the closest approach, second half of the chase)",
                "yes",
                "chase_late_spread",
                "m",
                Below(1.0),
            ),
            Claim(
                "afterwards grows above d_E1 (closest approach, last 10 s)",
                "> d_E1 = 8",
                "final_min_interferer_distance",
                "m",
                Above(8.0),
            ),
            Claim(
                "minimum swarm-interferer distance during the chase",
                None,
                "chase_min_interferer_distance",
                "m",
            ),
            Claim(
                "error of the interferer position shared in the GNSS frame (mean)",
                None,
                "shared_error",
                "m",
            ),
        ],
    ),
]


@dataclass(frozen=True)
class Sensing:
    """A sensing variant of the experiments that localise with UVDAR (``shoal reproduce
    --sensing``): the ``overrides`` added to each of them, and the measured reasons (``why``,
    keyed by experiment and claim key) that replace the shipped variant's where they differ."""

    description: str
    overrides: list[str] = field(default_factory=list)
    why: dict[tuple[str, str], str] = field(default_factory=dict)
    #: overrides of single experiments (by key), after ``overrides``: a baseline's own
    #: parameters recalibrated under this sensing, the real flight's world
    experiment_overrides: dict[str, list[str]] = field(default_factory=dict)


#: The UVDAR errors at the standard deviation of the public simulator's draws: it draws
#: uniformly inside an ellipsoid of semi-axes 0.1 d (0.2 d with two markers) along the line of
#: sight and 0.012 d across it, whose standard deviation per axis is the semi-axis / sqrt(5)
#: (docs/uvdar.md).
_SIMULATOR_ERRORS = "{range_fraction: 0.0447, range_fraction_two: 0.0894, bearing_std: 0.0054}"

#: The enlarged-detection baseline's obstacle set under ``calibrated``: the reach the paper's own
#: t_ds implies. Its swarm first reacted 1.872 s after the interferer came within d_E1 = 8 m;
#: closing at the 1.77 m/s measured between t_s and t_d, the interferer was then 8 - 1.77 x
#: 1.872 = 4.7 m away, so its enlarged set acted from 4.7 m (its plain set from 8 - 1.77 x
#: 2.916 = 2.8 m), not from the 24 m detection range the shipped set reaches. l + d_max = 4.7
#: m; d_S = 0.6 d_max and k_1S = 15 as in the agents' own set, k_2S by the smooth join
#: 4 k_1S (d_max - d_S) d_S^1.5 (docs/calibration.md, "The enlarged baseline's reach").
_UVDAR_OBSTACLE = {"d_max": 3.7, "d_s": 2.2, "k1": 15.0, "k2": 293.7}

#: The real flight's chase under ``calibrated``: the interferer stops 176 s (the paper's chase)
#: after the first detection, as the shipped scenario's stop time (186.7 s) does for its raw
#: readings (t_d 10.7 s); under the calibrated sensing the first detection comes at the true
#: crossing, t_d 11.73 +- 0.26 s over seeds 0-9, so the stop is 187.7 s (docs/calibration.md).
_CALIBRATED_CHASE_STOP = 187.7

#: The experiments whose shipped scenarios localise with UVDAR.
UVDAR_EXPERIMENTS = ("no-evasion", "enlarged-detection", "evasion", "real-flight")

#: The sensing variants: ``uvdar`` (the shipped scenarios: UVDAR's raw readings), ``filtered``
#: (UVDAR's filter stage on both sensors with UVDAR's own constants, docs/uvdar.md),
#: ``calibrated`` (the filter, and the readings' errors at the public simulator's standard
#: deviation: docs/calibration.md) and ``ideal`` (the ideal sensor).
SENSING: dict[str, Sensing] = {
    "uvdar": Sensing("UVDAR model, raw readings (the shipped scenarios)"),
    "filtered": Sensing(
        "UVDAR model with UVDAR's filtered estimates on both sensors (uvdar.filter: UVDAR's "
        "constant-position Kalman filter per identity, its constants)",
        ["sensing.neighbors.uvdar.filter={}", "sensing.interferers.uvdar.filter={}"],
        {
            ("evasion", "t_ds"): (
                "measured (docs/uvdar.md, 'Detection latency'): UVDAR's constant-position "
                "filter lags a target closing at 1.8 m/s by 0.13 s (three markers) to 0.31 s "
                "(two), while its estimate at 8 m keeps a standard deviation of 0.43-0.76 m, so "
                "the first estimate inside d_E1 among three observers comes about as early as "
                "the lag is late; the rest of the paper's 0.9 s (image processing, transport, "
                "the MPC tracker) is given by no source"
            ),
            ("evasion", "min_interferer_distance"): (
                "the reaction now comes at the true crossing (t_ds about 0, raw readings -1.4 s), "
                "1.5-2.5 m later than with the raw readings, and the three UAVs flee with the "
                "filtered (lagging) interferer position: closest approach 4.4-6.6 m over seeds "
                "0-5 (ideal sensor: 5.7 m); the escape gain was calibrated on raw readings"
            ),
            ("evasion", "max_groups"): (
                "measured on seed 0: with a steady (filtered) interferer estimate the three "
                "UAVs stay Active for about 10 s, hovering 6-9 m from the stopped interferer "
                "where the escape force fades, and diverge (pair distances 4.7 -> 19.8 m) past "
                "the 8 m group reach; the raw readings end Active early (noise above d_E2) and "
                "keep them together. Escape gains 11 and 24, a constant-velocity neighbour "
                "filter and an unlimited radio range did not keep every seed one group"
            ),
            ("no-evasion", "settled_mean"): (
                "with the filtered estimates the three UAVs still split around the interferer "
                "(connected groups 2 in every seed measured) and settle 5.4-7.6 m from it; the "
                "ideal sensor keeps one group at 4.3 m: the split comes from the estimates' "
                "residual noise in the separation kicks, not from the swarm parameters"
            ),
            ("no-evasion", "t_ds"): (
                "the filtered interferer estimate still enters the separation range before the "
                "interferer in some seeds (2.40 +- 0.51 s over seeds 0-9, ideal sensor 2.5 s): "
                "the paper's 2.916 s lies within the spread of single runs"
            ),
            ("no-evasion", "escaped"): (
                "the swarm splits around the interferer under the filtered estimates as under "
                "the raw ones (settled 6.9 +- 1.5 m over seeds 0-9), and in the seeds where one "
                "group drifts off the mean distance at the end exceeds d_E1 = 8 m; the ideal "
                "sensor keeps one group at 4.3 m"
            ),
            ("enlarged-detection", "escaped"): (
                "the plain baseline settles 5.4-7.6 m away under the filtered estimates, split "
                "in two groups; in the seeds where the enlarged set pushes the larger group "
                "off first, its mean distance at the end exceeds d_E1 (settled 10.2 +- 2.1 m "
                "over seeds 0-2); with the ideal sensor it stays at 6.0 m"
            ),
        },
    ),
    "calibrated": Sensing(
        "UVDAR model with UVDAR's filtered estimates on both sensors, the readings' errors at "
        "the standard deviation of the public UVDAR simulator's draws (semi-axes / sqrt(5): "
        "range 4.47 % / 8.94 % of the distance with three / two markers, bearing 5.4 mrad), "
        "UVDAR's match-level weighting of each reading",
        [
            "sensing.neighbors.uvdar.filter={match_level: true}",
            "sensing.interferers.uvdar.filter={match_level: true}",
            f"sensing.neighbors.uvdar.errors={_SIMULATOR_ERRORS}",
            f"sensing.interferers.uvdar.errors={_SIMULATOR_ERRORS}",
            "sensing.neighbors.uvdar.bearing_only=true",
            "sensing.interferers.uvdar.bearing_only=true",
        ],
        {
            ("evasion", "t_ds"): (
                "measured (docs/uvdar.md, 'Detection latency'): UVDAR's own stages explain "
                "about a quarter of the paper's 0.9 s: the filter's lag (0.04-0.12 s with "
                "noise-free readings) and its match level, which keeps an early noisy reading "
                "from pulling the estimate inside d_E1 (without it 0.07 +- 0.35 s, negative in "
                "2 of seeds 0-9; with it 0.0-0.6 s, never negative); the two unsynchronised "
                "10 Hz stages (filter output, controller) add 0.1 s on average on hardware, but "
                "a whole control step of delay on every observation lets the interferer within "
                "4.2 m and splits the swarm in 7 of 10 seeds, so it is not added; image "
                "processing and the transport between the nodes are given by no source, and the "
                "tracker's lag does not enter t_d. A further delay of the interferer's estimates "
                "adds itself to t_ds (0.3 s: 0.54 s; 0.6 s: 0.84 s, seeds 0-9) but lets the "
                "interferer within 4.3 m (3.6 m) and splits the swarm in 4 (9) of 10 seeds: the "
                "paper's 0.9 s and its closest approach above 5 m do not hold together at the "
                "calibrated escape gain, nor at 24 or 32 (with the 0.6 s delay: closest 4.38 / "
                "4.70 m in some seed, the swarm split in every seed)"
            ),
            ("evasion", "min_interferer_distance"): (
                "the reaction comes at the true crossing or after it (t_ds 0.24 s; raw readings "
                "-1.4 s), so the interferer comes closer than with the raw readings: 5.31 +- "
                "0.23 m over seeds 0-9 (worst 5.06 m; without the match level 4.96 m in one "
                "seed; ideal sensor 5.58 m)"
            ),
            ("no-evasion", "min_agent_distance"): (
                "2.66 +- 0.14 m (2.46-2.98 m per seed), in every seed as the interferer passes "
                "the formation; each UAV averages one separation law over its neighbours and the "
                "interferer, so a UAV pushed towards its neighbour stops where the two pushes "
                "balance and the pair stays as far apart as the interferer is from the nearer "
                "UAV (2.60 m and 2.60 m, seeds 0-4); the interferer comes no closer than 1.6 m "
                "with any single change measured (docs/calibration.md, 'The no-evasion pair and "
                "settled distance': the separation's reach 2.8 m, 2.28 m; the ideal sensor, "
                "2.57 m; a head-on path, 2.04 m; slower interferers, the tracker's lag, jerk and "
                "damping, 2.43-2.68 m); only neighbour estimates 0.3 s old, which no UVDAR "
                "stage gives, bring single seeds to 1.2 m (mean 1.79 m) and split the swarm"
            ),
            ("no-evasion", "settled_mean"): (
                "the three UAVs settle beside the stopped interferer as if it were a fourth "
                "member kept at the separation's 3.5 m reach: the nearest at 4.0 m, the farthest "
                "across the rhombus at 6.6 m (seeds 0-4), a mean of about 1.24 times the "
                "spacing, which for 3 m would need a spacing near 2.4 m, below the 3.5 m pair "
                "equilibrium the 50-agent spacing set; only an interferer arriving at 1.0 m/s "
                "lets them close round it (settled 3.78 m), and then t_ds is 4.82 s against the "
                "paper's 2.916 s (at 1.5 m/s: 4.89 m, 2.92 s): no interferer speed gives both "
                "(docs/calibration.md, 'The no-evasion pair and settled distance')"
            ),
            ("enlarged-detection", "t_ds"): (
                "the obstacle set's reach is the one the paper's own t_ds implies (4.7 m: "
                "docs/calibration.md, 'The enlarged baseline's reach'); 1.94 +- 0.11 s over "
                "seeds 0-9 (1.8-2.2 s)"
            ),
            ("enlarged-detection", "escaped"): (
                "with the obstacle set reaching 4.7 m (the reach the paper's t_ds implies) the "
                "divided swarm settles 6.79 +- 0.24 m away (6.46-7.29 m) over seeds 0-9"
            ),
        },
        {
            # the baseline's strengthened obstacle set with the reach the paper's t_ds implies
            # (docs/calibration.md, "The enlarged baseline's reach")
            "enlarged-detection": [
                f"controller.obstacle_separation.{k}={v}" for k, v in _UVDAR_OBSTACLE.items()
            ],
            # the chase of 176 s counted from the first detection, which comes later here
            "real-flight": [f"interferers.0.stop_time={_CALIBRATED_CHASE_STOP}"],
        },
    ),
    "ideal": Sensing(
        "the ideal sensor (no UVDAR model)",
        ["sensing.neighbors.uvdar=null", "sensing.interferers.uvdar=null"],
    ),
}


def with_sensing(exp: Experiment, variant: str) -> Experiment:
    """``exp`` under the sensing ``variant`` (a key of :data:`SENSING`)."""
    if exp.key not in UVDAR_EXPERIMENTS:
        return exp
    sensing = SENSING[variant]
    claims = [
        dataclasses.replace(c, why=sensing.why[(exp.key, c.key)])
        if (exp.key, c.key) in sensing.why
        else c
        for c in exp.claims
    ]
    extra = sensing.experiment_overrides.get(exp.key, [])
    return dataclasses.replace(
        exp, claims=claims, overrides=[*exp.overrides, *sensing.overrides, *extra]
    )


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


def closest_pair(pos: np.ndarray, ipos: np.ndarray) -> tuple[float, float]:
    """The closest inter-agent distance of a run (m) and, at that recorded step, the distance
    from the nearest interferer to the nearer agent of that pair (m; inf without interferers).

    In the baselines the interferer joins one separation law, averaged with the neighbours',
    so an agent it pushes towards a neighbour stops where the two pushes balance: the pair
    then stays about as far apart as the interferer is from the nearer agent
    (docs/calibration.md, "The no-evasion pair and settled distance"). ``pos`` (K, N, 3),
    N >= 2, ``ipos`` (K, M, 3).
    """
    iu, ju = np.triu_indices(pos.shape[1], 1)
    pair = np.linalg.norm(pos[:, iu] - pos[:, ju], axis=2)  # (K, P)
    k, p = np.unravel_index(int(pair.argmin()), pair.shape)
    if ipos.shape[1] == 0:
        return float(pair[k, p]), math.inf
    ends = pos[k, [iu[p], ju[p]]]  # (2, 3)
    to_i = np.linalg.norm(ends[:, None] - ipos[k][None], axis=2).min()
    return float(pair[k, p]), float(to_i)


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
        if n >= 2:
            out["closest_pair_interferer"] = closest_pair(pos, ipos)[1]
        if n <= 60:
            groups = subgroups(pos, ipos, reach)
            out["max_subgroups"] = int(groups.max())
            split = np.nonzero(groups >= 2)[0]
            out["split_start"] = float(t[split[0]]) if len(split) else None
            out["split_seconds"] = float(len(split) * (t[1] - t[0])) if len(t) > 1 else 0.0
        out.update(chase_quantities(data, d, metrics.get("t_d")))
        out.update(shared_error(run_dir, data))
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


def shared_error(run_dir: Path, data: dict[str, Any]) -> dict[str, Any]:
    """``shared_error`` (m): the mean distance between the interferer position an origin's
    alarm shares (``shared.parquet``: its GNSS-like fix plus its measurement) and the true
    position of the nearest interferer at that step; empty when nothing was shared."""
    from shoal.sim.recording import read_table

    table = read_table(run_dir, "shared")
    if table.num_rows == 0:
        return {}
    own = np.array(table.column("agent")) == np.array(table.column("origin"))
    if not own.any():
        return {}
    steps = np.array(table.column("step"))[own]
    at = np.searchsorted(data["steps"], steps)
    ok = (at < len(data["steps"])) & (
        data["steps"][np.minimum(at, len(data["steps"]) - 1)] == steps
    )
    if not ok.any():
        return {}
    shared = np.column_stack([np.array(table.column(c))[own] for c in "xyz"])[ok]
    truth = data["interferers"][at[ok]]  # (S, M, 3)
    err = np.linalg.norm(truth - shared[:, None, :], axis=2).min(axis=1)
    return {"shared_error": float(err.mean())}


def _animation(run_dir: Path, path: Path, log: Callable[[str], None]) -> Path | None:
    """A GIF of the run (4x real time, 10 frames/s, 480 px) for the report; None without
    Pillow (the report then has the still figures only)."""
    try:
        from shoal.view.animate import animate_run, check_available

        check_available("gif")
    except ImportError:
        log("no animation in the report: it needs Pillow (pip install 'shoal[viz]')")
        return None
    if not path.exists() or path.stat().st_mtime < (run_dir / "metrics.json").stat().st_mtime:
        animate_run(run_dir, path, speed=4.0, fps=10, width=480)
    return path


def chase_quantities(
    data: dict[str, Any], distance: np.ndarray, t_d: float | None
) -> dict[str, Any]:
    """The real flight's quantities, for a run whose first interferer chases until its
    ``stop_time``: the chase is ``[t_d, stop_time]`` (``t_d`` s, the first reacting
    detection); ``distance`` (K, N) m is each agent's distance to its nearest interferer.

    ``chase_seconds``; ``chase_min_agent_distance`` and ``chase_min_interferer_distance`` (m)
    over the chase; ``chase_evading_share``, the share of its recorded steps at which some
    agent is Active or Passive; ``chase_drop`` (m), how far the closest approach falls from its
    value at ``t_d`` to its minimum in the first half of the chase ("the distances first
    decrease"); ``chase_late_spread`` (m), the standard deviation of the closest approach over
    the second half ("then stabilise"); ``final_min_interferer_distance`` (m), the closest
    approach over the last 10 s of the run ("afterwards grow above d_E1"). Empty when the run
    has no such chase or no detection.
    """
    import yaml

    scen = yaml.safe_load(data["scenario_text"]) if data["scenario_text"] else {}
    chasers = [c for c in (scen or {}).get("interferers") or [] if c.get("stop_time")]
    if not chasers or t_d is None:
        return {}
    t, pos, modes = data["times"], data["positions"], data["modes"]
    stop = float(chasers[0]["stop_time"])
    chase = (t >= t_d) & (t <= stop)
    if chase.sum() < 4:
        return {}
    closest = distance.min(axis=1)
    n = pos.shape[1]
    iu, ju = np.triu_indices(n, 1)
    pair = np.linalg.norm(pos[chase][:, iu] - pos[chase][:, ju], axis=2) if n > 1 else None
    idx = np.flatnonzero(chase)
    first, second = idx[: len(idx) // 2], idx[len(idx) // 2 :]
    return {
        "chase_seconds": float(min(stop, t[-1]) - t_d),
        "chase_min_agent_distance": None if pair is None else float(pair.min()),
        "chase_min_interferer_distance": float(closest[chase].min()),
        "chase_evading_share": float((modes[chase] != 0).any(axis=1).mean()),
        "chase_drop": float(closest[idx[0]] - closest[first].min()),
        "chase_late_spread": float(closest[second].std()),
        "final_min_interferer_distance": float(closest[t >= t[-1] - 10.0].min()),
    }


#: Most seeds per experiment of a reproduction: 1,000 seeds are 6,000 runs, the paper's
#: 176 s real flight among them, and a spread over 1,000 seeds is as tight as the claims need.
MAX_SEEDS = 1000


def reproduce(
    out_dir: str | Path,
    seeds: int = 3,
    duration_scale: float = 1.0,
    experiments: list[str] | None = None,
    log: Callable[[str], None] = print,
    sensing: str = "calibrated",
) -> Path:
    """Run the experiments and write the report folder; returns the path of report.md.

    ``seeds``: per experiment, 1 to :data:`MAX_SEEDS`. ``duration_scale`` < 1 shortens every run
    (for smoke tests); ``experiments`` picks a subset by key (a list, not empty). A re-run
    reuses the run folders that finished (``metrics.json`` with ``status: complete`` for the
    same resolved scenario) and resumes a stopped one from its checkpoint
    (:func:`shoal.sim.simulate.finish_run`), so an interrupted reproduction resumes where it
    stopped; a run folder of another resolved scenario (another ``duration_scale`` or
    ``sensing``) is refused.
    ``sensing`` picks the sensing variant of the experiments that localise with UVDAR
    (:data:`SENSING`).
    """
    if sensing not in SENSING:
        raise ValueError(f"unknown sensing {sensing!r}; known: {sorted(SENSING)}")
    if isinstance(seeds, bool) or not isinstance(seeds, numbers.Integral):  # np.bool_ is none
        raise ValueError(f"--seeds = {seeds!r}: expected a whole number of seeds")
    seeds = int(seeds)
    if not 1 <= seeds <= MAX_SEEDS:
        raise ValueError(f"--seeds = {seeds:,}: must be from 1 to {MAX_SEEDS:,}")
    if isinstance(duration_scale, bool) or not (
        isinstance(duration_scale, numbers.Real) and 0 < duration_scale <= 1
    ):
        raise ValueError(f"--duration-scale = {duration_scale!r}: must be in (0, 1]")
    if isinstance(experiments, str):
        raise ValueError(f"experiments = {experiments!r}: expected a list of experiment keys")
    if experiments is not None and not experiments:
        raise ValueError(
            f"--only: an empty list of experiments; known: {[e.key for e in EXPERIMENTS]}"
        )
    unknown = set(experiments or []) - {e.key for e in EXPERIMENTS}
    if unknown:
        raise ValueError(
            f"unknown experiment(s) {sorted(unknown)}; known: {[e.key for e in EXPERIMENTS]}"
        )
    chosen = [
        with_sensing(e, sensing) for e in EXPERIMENTS if experiments is None or e.key in experiments
    ]
    out = Path(out_dir)
    refuse_inside(out, f"--out {out}")
    kind = folder_kind(out)
    if kind not in (None, "reproduction"):
        raise ParamsError(
            f"--out {out}: holds {FOLDER_KINDS[kind]}, not a reproduction; choose another folder"
        )
    with hold_folder(out, "reproduction"):  # one writer per report folder
        return _reproduce(out, chosen, seeds, duration_scale, log, sensing)


def _reproduce(
    out: Path, chosen: list[Experiment], seeds: int, duration_scale: float,
    log: Callable[[str], None], sensing: str,
) -> Path:  # fmt: skip
    """:func:`reproduce` in its report folder, whose lock it holds."""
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
            metrics = finish_run(
                sc, run_dir, f"{exp.key} seed {seed}", log,
                other="this reproduction's (another --duration-scale or --sensing?)",
            )  # fmt: skip
            results[exp.key].append(
                derived_quantities(
                    run_dir, metrics, sc.params.escape.d_e1, sc.params.neighbor_radius
                )
            )
        figures[exp.key] = plot_run(out / exp.key / "seed-0", out / exp.key)
        movie = _animation(out / exp.key / "seed-0", out / exp.key / "animation.gif", log)
        if movie is not None:
            figures[exp.key].append(movie)
    path = out / "report.md"
    path.write_text(_report(chosen, results, figures, out, seeds, sensing, duration_scale))
    _html(path)
    log(f"report: {path}")
    return path


def _verdict_text(v: Verdict) -> str:
    """The verdict with its first words in bold (matched / not matched)."""
    for head in ("not matched", "matched"):
        if v.text.startswith(head):
            return f"**{head}**{v.text[len(head) :]}"
    return v.text


def verdicts(
    chosen: list[Experiment], results: dict[str, list[dict[str, Any]]],
    duration_scale: float = 1.0,
) -> dict[str, list[tuple[Claim, str, Verdict]]]:
    """Every claim of every experiment run: (claim, shoal's summary over the seeds, verdict).

    ``duration_scale`` < 1: the runs were shortened, so a claim that is not matched and has
    no known reason at full length names the shortening as a possible cause."""
    out = {}
    for exp in chosen:
        rows = results[exp.key]
        out[exp.key] = [
            (
                c,
                summary([r.get(c.key) for r in rows]),
                _shortened(judge(c, [r.get(c.key) for r in rows], results), c, duration_scale),
            )
            for c in exp.claims
        ]
    return out


def _shortened(verdict: Verdict, claim: Claim, duration_scale: float) -> Verdict:
    """``verdict``, its missing reason replaced on shortened runs (``duration_scale`` < 1):
    no known cause at full length, and these runs are shorter than the experiment."""
    if duration_scale == 1.0 or verdict.matched is not False or claim.why:
        return verdict
    head = verdict.text.removesuffix(f": {NO_CAUSE}")
    return Verdict(
        False,
        f"{head}: no known cause at full length; these runs last {duration_scale:g} of the "
        f"experiment's (`--duration-scale {duration_scale:g}`), which may be the cause",
    )


def claims_table(chosen: list[Experiment], judged) -> list[str]:
    """The one table of every judged claim (the report's summary, docs/calibration.md)."""
    lines = ["| experiment | claim | paper | shoal | verdict |", "|---|---|---|---|---|"]
    for exp in chosen:
        for claim, value, verdict in judged[exp.key]:
            if verdict.matched is None and claim.paper is None:
                continue
            unit = f" {claim.unit}" if claim.unit and value != "-" else ""
            lines.append(
                f"| {exp.key} | {claim.label} | {_paper(claim.paper)} | {value}{unit} | "
                f"{_verdict_text(verdict)} |"
            )
    return lines


def _paper(value: float | str | None) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.3f}"
    return str(value)


def _report(
    chosen, results, figures, out: Path, seeds: int, sensing: str = "calibrated",
    duration_scale: float = 1.0,
) -> str:  # fmt: skip
    from shoal import __version__

    judged = verdicts(chosen, results, duration_scale)
    flat = [v for rows in judged.values() for _, _, v in rows if v.matched is not None]
    matched = sum(v.matched for v in flat)
    shortened = []
    if duration_scale != 1.0:  # a smoke test's runs: the verdicts are not the paper's check
        shortened = [
            f"**Shortened runs: each run lasts {duration_scale:g} of its experiment's duration "
            f"and settle phase (`--duration-scale {duration_scale:g}`); the claims are judged on "
            "these runs, and the verdicts' reasons are those of the full-length runs.**",
            "",
        ]
    lines = [
        "# shoal reproduction of Novák et al. (2021), section 5",
        "",
        f"shoal {__version__}; {seeds} seed(s) per experiment. Every shoal number below is "
        "computed from the runs in this folder: mean ± standard deviation over the seeds. A "
        "claim is judged by the check in its verdict (bounds must hold in every seed); where "
        "shoal does not match, the verdict gives the known reason.",
        "",
        f"Sensing of the Gazebo-like cases and the real flight: {SENSING[sensing].description} "
        f"(`--sensing {sensing}`).",
        "",
        *shortened,
        f"**{matched} of {len(flat)} judged claims matched.**",
        "",
        "## Every claim",
        "",
        *claims_table(chosen, judged),
        "",
    ]
    for exp in chosen:
        lines += [f"## {exp.title}", "", f"Paper: section {exp.section}.", ""]
        lines += [f"**Paper's figure.** {exp.paper_figure}", ""]
        lines += ["**shoal's figures** (seed 0):", ""]
        for fig in figures[exp.key]:
            lines.append(f"![{fig.stem}]({fig.relative_to(out).as_posix()})")
            lines.append("")
        lines += ["| quantity | paper | shoal | unit | verdict |", "|---|---|---|---|---|"]
        for claim, value, verdict in judged[exp.key]:
            lines.append(
                f"| {claim.label} | {_paper(claim.paper)} | {value} | {claim.unit} | "
                f"{_verdict_text(verdict)} |"
            )
        lines.append("")
    gazebo = [e for e in chosen if e.key in ("no-evasion", "enlarged-detection", "evasion")]
    if gazebo:
        lines += ["## Timing table (paper table GazeboSimulationsTimes)", ""]
        lines += ["| case | | t_s [s] | t_d [s] | t_e [s] | t_ed [s] | t_ds [s] |"]
        lines += ["|---|---|---|---|---|---|---|"]
        for exp in gazebo:
            paper: dict[str, Any] = {}
            for c in exp.claims:
                if c.key in TIMES:
                    paper.setdefault(c.key, c.paper)
            res = results[exp.key]
            lines.append(
                f"| {exp.key} | paper | "
                + " | ".join(_paper(paper.get(k, "X")) for k in TIMES)
                + " |"
            )
            lines.append(
                f"| {exp.key} | shoal | "
                + " | ".join(summary([r.get(k) for r in res]) for k in TIMES)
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
    """``report.html`` beside ``report.md``: one self-contained file, every image that the
    report links (PNG, GIF) embedded as a data URI, so that it can be mailed or moved alone."""
    import base64
    import re

    import markdown

    body = markdown.markdown(md_path.read_text(), extensions=["tables"])
    kinds = {
        ".png": "image/png",
        ".gif": "image/gif",
        ".jpg": "image/jpeg",
        ".svg": "image/svg+xml",
    }

    def embed(match: re.Match) -> str:
        src = match.group(2)
        path = md_path.parent / src
        kind = kinds.get(path.suffix.lower())
        if kind is None or "://" in src or not path.is_file():
            return match.group(0)
        data = base64.b64encode(path.read_bytes()).decode("ascii")
        return f"{match.group(1)}data:{kind};base64,{data}{match.group(3)}"

    body = re.sub(r'(<img[^>]*\bsrc=")([^"]+)(")', embed, body)
    style = (
        "body{font-family:sans-serif;max-width:60em;margin:2em auto;line-height:1.4}"
        "table{border-collapse:collapse}td,th{border:1px solid #999;padding:.2em .5em}"
        "img{max-width:100%}"
    )
    md_path.with_suffix(".html").write_text(
        f"<!doctype html><html><head><meta charset='utf-8'><title>shoal reproduction</title>"
        f"<style>{style}</style></head><body>{body}</body></html>\n"
    )
