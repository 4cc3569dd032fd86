"""Evasion at scale: the settled open flock chased from outside, the paper's model and options.

Each case is ``open-flock`` (a settled lattice start) with the paper's model
(``controller.preset=paper``; the variants add the options) and UVDAR-like errors on (the
``sensing:`` block of ``evasion.yaml``: UVDAR on neighbours and interferer, interferer range
12 m, the neighbour filter's process noise 0.5 m^2 s^-3), the interferer pursuing the nearest
agent at 0.9 v_max from ``--outside`` m beyond the swarm, with the ``scale`` metric on. A
"variant" is a list of ``--set`` overrides on top (the named model options, or one switch of
the crowding study). Prints one table row per (N, variant) over the seeds, and writes every
run's summary to ``--json``; ``--figure`` draws the table's columns per variant.

Examples::

    python scripts/evasion_at_scale.py --n 1000 --seeds 10 --variants baseline paper best
    python scripts/evasion_at_scale.py --n 1000 --seeds 1 --study      # the crowding study

Runs are plain ``shoal.sim.simulate.run`` (batch engine), one after the other.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import ClassVar

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from shoal.boundary import Mode, row_starts
from shoal.onboard import forces
from shoal.sim.metrics import METRICS, Metric
from shoal.sim.metrics.scale import near_pairs
from shoal.sim.scenario import load_scenario
from shoal.sim.simulate import run

#: UVDAR-like errors on, as evasion.yaml's ``sensing:`` block and filter setting.
UVDAR = [
    "sensing.neighbors.uvdar={}",
    "sensing.interferers.uvdar={}",
    "sensing.interferers.range=12.0",
    "controller.estimator.process_noise=0.5",
]

#: The options of best3 (the scale preset's model) in the study's case.
BEST3 = [
    "controller.separation_braking=3.0",
    "controller.separation_braking_deadband=1.0",
    "controller.separation_priority=2.0",
    "controller.priority_first=escape",
]

#: The barrier filter's settings measured (variants scale-NAME and best3-NAME).
BARRIER = {
    "cbf1": ["controller.barrier=1.0"],
    "cbf1-g4": ["controller.barrier=1.0", "controller.barrier_deadband=1.0",
                "controller.barrier_gate=4.0"],
    "cbf1-g4-d15": ["controller.barrier=1.0", "controller.barrier_deadband=1.0",
                    "controller.barrier_gate=4.0", "controller.barrier_distance=1.5"],
}

#: The rally of the forest at N = 200: 1 m/s^2, at 1 m/s, back to the clearing's centre from
#: beyond its 30 m radius (the world frame: the agents localise in it).
FOREST_RALLY = [
    "controller.rally=1.0", "controller.rally_point=[0.0, 0.0, 3.0]",
    "controller.rally_radius=30.0",
]

#: Named variants: overrides on top of the common case.
_VARIANTS: dict[str, list[str]] = {
    # --as-shipped: the scenario as it is shipped (its default model preset and sensing) ...
    "shipped": [],
    # ... and the paper's model on the same runs (the only change: the preset)
    "paper-preset": ["controller.preset=paper"],
    # no interferer: the reference for "agents away from the main group"
    "baseline": ["interferers=[]"],
    # with --as-shipped: the scale preset with and without the rejoin option and the
    # priority guard (controller.rejoin, controller.priority_guard)
    "scale-best3": ["controller.rejoin=null", "controller.priority_guard=null"],
    "scale-rejoin": ["controller.rejoin=1.0", "controller.priority_guard=null"],
    "scale-rejoin-guard15": ["controller.rejoin=1.0", "controller.priority_guard=1.5"],
    "scale-rejoin-guard2": ["controller.rejoin=1.0", "controller.priority_guard=2.0"],
    # rejoin whose pull never points at the interferer, for the chased (Active) agents too
    "scale-rejoin-escape": [
        "controller.rejoin=1.0",
        "controller.rejoin_escape=true",
        "controller.priority_guard=null",
    ],
    # rejoin (not Active) with its pull only within what the acceleration budget leaves
    "scale-rejoin-budget": [
        "controller.rejoin=1.0",
        "controller.rejoin_budget=true",
        "controller.priority_guard=null",
    ],
    # the escape turned level at and below 1 m altitude (controller.escape_floor; 3-D)
    "scale-escape-floor1": ["controller.escape_floor=1.0"],
    # the Passive cohesion twice as stiff as the scale preset's (four times the Normal gains)
    "scale-passive-cohesion4": ["params.passive.cohesion.k1=0.8", "params.passive.cohesion.k2=1.6"],
    # ... and rejoin_escape with its pull only within what the budget leaves (rejoin_budget)
    "scale-rejoin-escape-budget": [
        "controller.rejoin=1.0",
        "controller.rejoin_escape=true",
        "controller.rejoin_budget=true",
        "controller.priority_guard=null",
    ],
    # the tether of the sparse Passive agents (controller.tether), on the scale preset
    "scale-tether": ["controller.tether=1.0"],
    # the forest at N = 200 (docs/evasion-at-scale.md, "The forest's pieces: a rally"): the
    # alarm rules that let an alarm expire (robust), and the rally to the clearing (its centre
    # and 30 m radius, SIZE_OVERRIDES) of Normal agents under them, or of Normal and Passive
    # agents under the shipped paper rules
    "forest-robust": ["params.protocol.rules=robust"],
    "forest-rally": ["params.protocol.rules=robust", *FOREST_RALLY],
    "forest-rally-passive": [*FOREST_RALLY, "controller.rally_passive=true"],
    "forest-rally-escape": [
        "params.protocol.rules=robust", *FOREST_RALLY, "controller.rally_escape=true",
    ],
    # the stale-alarm timeout (controller.passive_timeout): under the shipped paper rules a
    # Passive agent that has accepted no new alarm for 10 s flies as Normal; alone, and with
    # the rally of Normal agents
    "forest-timeout": ["controller.passive_timeout=10.0"],
    "forest-timeout-rally": [*FOREST_RALLY, "controller.passive_timeout=10.0"],
    "forest-timeout-rally-escape": [
        *FOREST_RALLY, "controller.passive_timeout=10.0", "controller.rally_escape=true",
    ],
    # rejoin after the alarm only (controller.rejoin_normal): the stopped pieces fly back
    "scale-rejoin-normal": ["controller.rejoin=1.0", "controller.rejoin_normal=true"],
    # the escape less its part towards a neighbour nearer than 2 m that it closes in on
    # (controller.escape_aside)
    "scale-aside2": ["controller.escape_aside=2.0"],
    # ... together with rejoining after the alarm
    "scale-aside2-rejoin-normal": [
        "controller.escape_aside=2.0", "controller.rejoin=1.0", "controller.rejoin_normal=true",
    ],
    # the control-barrier safety filter on the final command (controller.barrier: gamma;
    # barrier_deadband and barrier_gate against the estimates' noise, barrier_distance D_s),
    # on the scale preset (with --as-shipped) and on best3 (the study's case)
    **{
        f"{base}-{name}": [*opts, *cbf]
        for base, opts in (("scale", []), ("best3", BEST3))
        for name, cbf in BARRIER.items()
    },
    # with --as-shipped: the scale-barrier preset (open-flock's model; in place of scale where
    # a scenario ships scale), and candidates on top of it: rejoining after the alarm
    # (controller.rejoin_normal), the barrier's distance kept at 1.2 m (a margin against the
    # pairs it stopped short of l), and the two together
    "barrier": ["controller.preset=scale-barrier"],
    "barrier-rejoin-normal": [
        "controller.preset=scale-barrier", "controller.rejoin=1.0",
        "controller.rejoin_normal=true",
    ],
    "barrier-ds12": ["controller.preset=scale-barrier", "controller.barrier_distance=1.2"],
    "barrier-ds12-rejoin-normal": [
        "controller.preset=scale-barrier", "controller.barrier_distance=1.2",
        "controller.rejoin=1.0", "controller.rejoin_normal=true",
    ],
    # ... and the barrier's deadband halved (0.5 m/s: it brakes a head-on pair earlier)
    "barrier-db05": ["controller.preset=scale-barrier", "controller.barrier_deadband=0.5"],
    # ... and the QP loosened by the least uniform slack where its rows contradict each
    # other (controller.barrier_relax)
    "barrier-relax": ["controller.preset=scale-barrier", "controller.barrier_relax=true"],
    # the paper's model, pinned
    "paper": [
        "controller.separation_aggregation=mean",
        "controller.separation_priority=null",
        "controller.separation_braking=null",
    ],
    # the named options, one at a time and together
    "sum": ["controller.separation_aggregation=sum"],
    "priority": ["controller.separation_priority=2.0"],  # separation first
    "braking": ["controller.separation_braking=2.0", "controller.separation_braking_deadband=1.0"],
    "priority3": ["controller.separation_priority=3.0"],
    "braking-priority": [
        "controller.separation_braking=2.0",
        "controller.separation_braking_deadband=1.0",
        "controller.separation_priority=2.0",
    ],
    "escape-first": ["controller.separation_priority=2.0", "controller.priority_first=escape"],
    "braking-escape-first": [
        "controller.separation_braking=2.0",
        "controller.separation_braking_deadband=1.0",
        "controller.separation_priority=2.0",
        "controller.priority_first=escape",
    ],
    # the best combinations found (docs/evasion-at-scale.md): b = 2 and b = 3 m/s^2
    "best3": [
        "controller.separation_braking=3.0",
        "controller.separation_braking_deadband=1.0",
        "controller.separation_priority=2.0",
        "controller.priority_first=escape",
    ],
    "best3-d075": [
        "controller.separation_braking=3.0",
        "controller.separation_braking_deadband=0.75",
        "controller.separation_priority=2.0",
        "controller.priority_first=escape",
    ],
    # b between 3 and 4 m/s^2 with a deadband of 0.9 m/s (the N = 3,000 search)
    "best3-d09": [
        "controller.separation_braking=3.0",
        "controller.separation_braking_deadband=0.9",
        "controller.separation_priority=2.0",
        "controller.priority_first=escape",
    ],
    "best35-d09": [
        "controller.separation_braking=3.5",
        "controller.separation_braking_deadband=0.9",
        "controller.separation_priority=2.0",
        "controller.priority_first=escape",
    ],
    # best3 with a reaction time in the braking distance (controller.separation_braking_reaction)
    "best3-r02": [
        "controller.separation_braking=3.0",
        "controller.separation_braking_deadband=1.0",
        "controller.separation_braking_reaction=0.2",
        "controller.separation_priority=2.0",
        "controller.priority_first=escape",
    ],
    "best3-r04": [
        "controller.separation_braking=3.0",
        "controller.separation_braking_deadband=1.0",
        "controller.separation_braking_reaction=0.4",
        "controller.separation_priority=2.0",
        "controller.priority_first=escape",
    ],
    # best3 with the budget keeping the larger of escape and separation first
    "best3-larger": [
        "controller.separation_braking=3.0",
        "controller.separation_braking_deadband=1.0",
        "controller.separation_priority=2.0",
        "controller.priority_first=larger",
    ],
    "best3-r04-larger": [
        "controller.separation_braking=3.0",
        "controller.separation_braking_deadband=1.0",
        "controller.separation_braking_reaction=0.4",
        "controller.separation_priority=2.0",
        "controller.priority_first=larger",
    ],
    "best15": [  # b = 1.5 m/s^2: a pair closing at 2 m/s sees its neighbour 0.33 m nearer
        "controller.separation_braking=1.5",
        "controller.separation_braking_deadband=1.0",
        "controller.separation_priority=2.0",
        "controller.priority_first=escape",
    ],
    # best3 with another acceleration budget a_B (m/s^2; the vehicle's a_max is 2)
    "best3-p25": [
        "controller.separation_braking=3.0",
        "controller.separation_braking_deadband=1.0",
        "controller.separation_priority=2.5",
        "controller.priority_first=escape",
    ],
    "best3-p225": [
        "controller.separation_braking=3.0",
        "controller.separation_braking_deadband=1.0",
        "controller.separation_priority=2.25",
        "controller.priority_first=escape",
    ],
    "best3-p25-d11": [
        "controller.separation_braking=3.0",
        "controller.separation_braking_deadband=1.1",
        "controller.separation_priority=2.5",
        "controller.priority_first=escape",
    ],
    "best3-p3": [
        "controller.separation_braking=3.0",
        "controller.separation_braking_deadband=1.0",
        "controller.separation_priority=3.0",
        "controller.priority_first=escape",
    ],
    # best3 with the soft deadband (u^2 - u_0^2) / (2 b): 0.5 m at a 2 m/s closing, not 0.18
    "best3q": [
        "controller.separation_braking=3.0",
        "controller.separation_braking_deadband=1.0",
        "controller.separation_braking_deadband_kind=quadrature",
        "controller.separation_priority=2.0",
        "controller.priority_first=escape",
    ],
    "bestq": [  # b = 2: 0.75 m at a 2 m/s closing
        "controller.separation_braking=2.0",
        "controller.separation_braking_deadband=1.0",
        "controller.separation_braking_deadband_kind=quadrature",
        "controller.separation_priority=2.0",
        "controller.priority_first=escape",
    ],
    "best": [
        "controller.separation_braking=2.0",
        "controller.separation_braking_deadband=1.0",
        "controller.separation_priority=2.0",
        "controller.priority_first=escape",
    ],
    # the crowding study: one switch at a time on the paper's model
    "no-following": ["params.following.k=0.0"],
    "agile": ["swarm.vehicle.max_acceleration=4.0", "interferers.0.max_acceleration=2.0"],
    "no-escape": ["params.escape.k=0.0"],
    "ideal-sensing": ["sensing.neighbors.uvdar=null", "sensing.interferers.uvdar=null"],
    # the ideal-sensing puzzle: one sensor ideal at a time, and the filter's default q
    "ideal-neighbors": ["sensing.neighbors.uvdar=null"],
    "ideal-interferers": ["sensing.interferers.uvdar=null"],
    "ideal-noisy": [  # every neighbour in r_B localised, with UVDAR's error sizes
        "sensing.neighbors.uvdar=null",
        "sensing.interferers.uvdar=null",
        "sensing.neighbors.noise.range_fraction=0.1",
        "sensing.neighbors.noise.lateral_fraction=0.012",
    ],
    "ideal-sum": [  # ideal sensing without the 1/n: separation summed
        "sensing.neighbors.uvdar=null",
        "sensing.interferers.uvdar=null",
        "controller.separation_aggregation=sum",
    ],
    "ideal-range5": [  # ideal sensing of the neighbours within 5 m only (a smaller n)
        "sensing.neighbors.uvdar=null",
        "sensing.interferers.uvdar=null",
        "sensing.neighbors.range=5.0",
    ],
    "ideal-noisy-gt": [  # as ideal-noisy, the true neighbour velocities (no filter)
        "sensing.neighbors.uvdar=null",
        "sensing.interferers.uvdar=null",
        "sensing.neighbors.noise.range_fraction=0.1",
        "sensing.neighbors.noise.lateral_fraction=0.012",
        "sensing.neighbors.velocity=ground_truth",
    ],
    "ideal-no-following": [
        "sensing.neighbors.uvdar=null",
        "sensing.interferers.uvdar=null",
        "params.following.k=0.0",
    ],
    "ideal-sensing-q4": [
        "sensing.neighbors.uvdar=null",
        "sensing.interferers.uvdar=null",
        "controller.estimator.process_noise=4.0",
    ],
    "ideal-sensing-gt": [
        "sensing.neighbors.uvdar=null",
        "sensing.interferers.uvdar=null",
        "sensing.neighbors.velocity=ground_truth",
    ],
}

#: The ``scale-*`` variants are options on the ``scale`` preset (with --as-shipped): on
#: ``open-flock``, which ships ``scale-barrier``, the preset is set back to ``scale`` first
#: (a no-op where ``scale`` ships). ``scale`` alone is ``open-flock``'s model before it shipped
#: the barrier filter.
VARIANTS: dict[str, list[str]] = {
    name: (["controller.preset=scale", *opts] if name.startswith("scale-") else opts)
    for name, opts in _VARIANTS.items()
}
VARIANTS["scale"] = ["controller.preset=scale"]

#: The must-show campaign (docs/evasion-at-scale.md): (scenario, N, seeds), in the order run,
#: the small sizes first, each seed's variants one after the other (so that a campaign cut
#: short still compares the models on the seeds it reached). The seeds were fixed before
#: any tuning of the ``scale`` preset and are used for nothing else (tuning: seeds 0-9; the
#: candidates on top of ``scale-barrier``: seeds 17, 5 and 1010-1019).
MUST_SHOW = [
    ("open-flock", 1000, range(1000, 1005)),
    ("forest", 200, range(1200, 1210)),
    ("open-flock-3d", 1000, range(1100, 1103)),
    ("open-flock", 1000, range(1005, 1010)),
    ("open-flock", 3000, range(3000, 3005)),
    ("open-flock", 10000, range(10000, 10002)),
]
#: What a size needs beyond the scenario as shipped: the forest's 10 agents start in a 6 m
#: clearing; 200 start settled (open-flock's 3.4 m lattice, radius about 27 m) in a 30 m
#: clearing of a forest of about the same pole density (80 poles in 60 m x 40 m; 500 poles,
#: about as many as fit 4 m apart, in 160 m x 120 m). The 3-D lattice of 1,000 (radius about
#: 21 m) starts centred 30 m up.
SIZE_OVERRIDES = {
    ("forest", 200): [
        "swarm.generator={kind: lattice, spacing: 3.4, center: [0.0, 0.0, 3.0]}",
        "world.forest.region=[-70.0, -60.0, 90.0, 60.0]",
        "world.forest.count=500",
        "world.forest.clear=[{center: [0.0, 0.0], radius: 30.0}]",
    ],
    ("open-flock-3d", 1000): ["swarm.generator.center=[0,0,30]"],
}
MUST_SHOW_VARIANTS = ["shipped", "baseline", "paper-preset"]

STUDY = [
    "paper", "sum", "priority", "escape-first", "braking", "best", "no-following", "agile",
    "ideal-sensing",
]  # fmt: skip

COLUMNS = [
    ("min_agent_distance", "closest pair m", "min"),
    ("collisions", "collisions", "sum"),
    ("near_contacts", "contacts<l", "sum"),
    ("closest_p01", "closest p01 m", "mean"),
    ("min_interferer_distance", "interferer m", "min"),
    ("captures", "captures", "sum"),
    ("separated_final", "separated end", "max"),
    ("separated_max", "separated max", "max"),
    ("max_groups", "groups max", "max"),
    ("alarm_seconds", "alarm s", "mean"),
]


class Crowding(Metric):
    """The per-step decomposition at the close pairs (the crowding study).

    For each agent i of a pair (i, j) closer than :attr:`radius` (1.5 m: pairs about to
    break the safety distance l = 1 m, and those inside it) at a step, with ``u`` the unit vector
    from i to j (true positions): the closing components ``F . u`` (positive: pushes i into
    j) of its total force F_T (the decision), of its escape force E and its separation force
    S (recomputed from i's own observation rows with :mod:`shoal.onboard.forces`, the paper's mean),
    and of the rest ``F_T - E - S`` (cohesion, alignment, following); the pair's modes; and
    whether ``k_pa |F_T|`` is above the vehicle's acceleration limit (the budget that escape
    and separation share); and the closing speed ``(v_i - v_j) . u`` (true velocities, m/s;
    the pair's own closing speed, counted once from each side); and ``n``, the neighbours i
    localises within r_B (the 1/n of the mean, ``crowd_neighbors``). Needs the run's
    :class:`~shoal.onboard.params.SwarmParams`: :func:`crowding_metric` binds them. Summary keys
    start with ``crowd_``.
    """

    name = "crowding"
    series: ClassVar[dict] = {"crowd_samples": np.int64}
    params = None
    max_acceleration = 2.0
    radius = 1.5

    def __init__(self, n_agents, config):
        super().__init__(n_agents, config)
        # (E.u, S.u, rest.u, F.u, saturated, mode_i, mode_j, closing speed, n in r_B)
        self.rows = []
        self.first_near = None
        self.first_active = None

    def update(self, record):
        pos = record.positions
        modes = record.modes
        if self.first_active is None and np.any(modes == int(Mode.ACTIVE)):
            self.first_active = float(record.time)
        tree = cKDTree(pos)
        if self.first_near is None and len(near_pairs(tree, 1.0)):
            self.first_near = float(record.time)
        keys = near_pairs(tree, self.radius)
        if len(keys) == 0:
            return (0,)
        n = len(pos)
        obs = record.observations
        o_start = row_starts(obs.neighbor_owner, n)
        i_start = row_starts(obs.interferer_owner, n)
        p = self.params
        ftot = record.decision.forces
        for key in keys:
            for i, j in ((key // n, key % n), (key % n, key // n)):
                u = pos[j] - pos[i]
                u = u / np.linalg.norm(u)
                rel = obs.neighbor_rel[o_start[i] : o_start[i + 1]]
                rel = rel[np.linalg.norm(rel, axis=1) <= p.neighbor_radius]
                passive = modes[i] == int(Mode.PASSIVE)
                sep = forces.separation_force(
                    rel, p, p.passive_separation if passive else p.separation
                )
                esc = np.zeros(3)
                if modes[i] == int(Mode.ACTIVE):
                    esc = forces.escape_force(obs.interferer_rel[i_start[i] : i_start[i + 1]], p)
                f = ftot[i]
                sat = p.k_pa * np.linalg.norm(f) > self.max_acceleration
                closing = (record.velocities[i] - record.velocities[j]) @ u
                self.rows.append(
                    (esc @ u, sep @ u, (f - esc - sep) @ u, f @ u, sat, modes[i], modes[j],
                     closing, len(rel))
                )  # fmt: skip
        return (2 * len(keys),)

    def summary(self, series):
        out = {"crowd_first_near": self.first_near, "crowd_first_active": self.first_active}
        if not self.rows:
            return {**out, "crowd_samples": 0}
        a = np.array(self.rows, dtype=float)
        act, pas = float(Mode.ACTIVE), float(Mode.PASSIVE)
        out.update(
            crowd_samples=len(a),
            crowd_escape_in=float(a[:, 0].mean()),
            crowd_escape_in_share=float(np.mean(a[:, 0] > 0)),
            crowd_separation_out=float(-a[:, 1].mean()),
            crowd_rest_in=float(a[:, 2].mean()),
            crowd_total_in=float(a[:, 3].mean()),
            crowd_saturated=float(a[:, 4].mean()),
            crowd_closing_mean=float(a[:, 7].mean()),
            crowd_closing_p90=float(np.percentile(a[:, 7], 90)),
            crowd_neighbors=float(a[:, 8].mean()),
            crowd_active=float(np.mean(a[:, 5] == act)),
            crowd_passive=float(np.mean(a[:, 5] == pas)),
            crowd_rest_in_passive=float(a[a[:, 5] == pas, 2].mean()) if np.any(a[:, 5] == pas)
            else None,
        )  # fmt: skip
        return out


class _Rows(Metric):
    """A metric that collects rows (``self.rows``) over the run."""

    def __init__(self, n_agents, config):
        super().__init__(n_agents, config)
        self.rows = []


class PairTrace(_Rows):
    """Every step of every pair closer than :attr:`radius` (m): the per-pair trace.

    One row per (step, pair i < j): time s, ``i``, ``j``, true distance ``d`` m, the modes,
    the closing speed ``vc`` (true velocities, m/s, positive: approaching), both speeds,
    each agent's decided force along the pair towards the partner (``Fi_u``, ``Fj_u``, the
    sign as in :class:`Crowding`) and its norm, the distance at which each agent localised
    the other this step (None: not localised), the neighbours each localises within l +
    d_max, the true distance from i to the nearest interferer, and each agent's escape force
    (norm and component towards the partner) recomputed from its own interferer rows
    (zero where not Active). With :attr:`pair` ``(i, j)``, i < j, that pair only. Summary key
    ``trace_rows``; :func:`trace_metric` binds it.
    """

    name = "pairtrace"
    series: ClassVar[dict] = {"trace_pairs": np.int64}
    params = None
    radius = 1.0
    pair = None

    def update(self, record):
        pos, modes, obs = record.positions, record.modes, record.observations
        n, p, f = len(pos), self.params, record.decision.forces
        if self.pair is not None:
            i, j = self.pair
            near = np.linalg.norm(pos[j] - pos[i]) < self.radius
            keys = np.array([i * n + j] if near else [], dtype=np.int64)
        else:
            keys = near_pairs(cKDTree(pos), self.radius)
        if len(keys) == 0:
            return (0,)
        o_start = row_starts(obs.neighbor_owner, n)
        i_start = row_starts(obs.interferer_owner, n)
        reach = p.safety_distance + p.separation.d_max
        ip = record.interferer_positions

        def seen(a, b):
            rel = obs.neighbor_rel[o_start[a] : o_start[a + 1]]
            k = np.nonzero(obs.neighbor_id[o_start[a] : o_start[a + 1]] == b)[0]
            near = int(np.sum(np.linalg.norm(rel, axis=1) <= reach))
            return (float(np.linalg.norm(rel[k[0]])) if len(k) else None), near

        def escape(a, u):
            if modes[a] != int(Mode.ACTIVE):
                return 0.0, 0.0
            e = forces.escape_force(obs.interferer_rel[i_start[a] : i_start[a + 1]], p)
            return float(np.linalg.norm(e)), float(e @ u)

        for key in keys:
            i, j = int(key // n), int(key % n)
            u = pos[j] - pos[i]
            d = float(np.linalg.norm(u))
            u = u / d
            (sij, ni), (sji, nj) = seen(i, j), seen(j, i)
            (ei, eiu), (ej, eju) = escape(i, u), escape(j, -u)
            self.rows.append(dict(
                t=float(record.time), i=i, j=j, d=d, mi=int(modes[i]), mj=int(modes[j]),
                vc=float((record.velocities[i] - record.velocities[j]) @ u),
                vi=float(np.linalg.norm(record.velocities[i])),
                vj=float(np.linalg.norm(record.velocities[j])),
                Fi_u=float(f[i] @ u), Fj_u=float(-f[j] @ u),
                Fi=float(np.linalg.norm(f[i])), Fj=float(np.linalg.norm(f[j])),
                seen_ij=sij, seen_ji=sji, near_i=ni, near_j=nj,
                interferer=float(np.min(np.linalg.norm(ip - pos[i], axis=1))) if len(ip)
                else None,
                E_i=ei, Ei_u=eiu, E_j=ej, Ej_u=eju,
            ))  # fmt: skip
        return (len(keys),)

    def summary(self, series):
        return {"trace_rows": self.rows}


class Away(_Rows):
    """Who ends away from the main group, and how (``--away``).

    Every 0.5 s, for each agent outside the largest group (the graph of pairs closer than
    the group radius r_B, true positions, as the ``scale`` metric's): its mode, the agents
    within r_B of it, its distance to the nearest agent of the main group and to the nearest
    interferer, its speed. The summary ``away_final`` lists the agents away at the last of
    those times, each with that state at the end and at ``left``, the first time of the
    stretch of samples, running to the end, in which it was away. Summary key
    ``away_final``, and ``away_modes``: the swarm's count of Normal, Active and Passive
    agents at the end.
    """

    name = "away"
    series: ClassVar[dict] = {"away_agents": np.int64}
    radius = 8.0

    def update(self, record):
        t = float(record.time)
        if abs(2 * t - round(2 * t)) > 1e-6:
            return (0,)
        pos = np.asarray(record.positions, dtype=float)
        n = len(pos)
        tree = cKDTree(pos)
        pairs = tree.query_pairs(self.radius * (1 - 1e-12), output_type="ndarray")
        graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
        _, label = connected_components(graph, directed=False)
        main = np.bincount(label).argmax()
        away = np.flatnonzero(label != main)
        intr = np.asarray(record.interferer_positions, dtype=float).reshape(-1, 3)
        main_tree = cKDTree(pos[label == main])
        state = {}
        for a in away:
            d_main, _ = main_tree.query(pos[a])
            d_int = float(np.min(np.linalg.norm(intr - pos[a], axis=1))) if len(intr) else None
            state[int(a)] = dict(
                mode=Mode(int(record.modes[a])).name.lower(),
                neighbours=len(tree.query_ball_point(pos[a], self.radius)) - 1,
                d_main=round(float(d_main), 1),
                d_interferer=None if d_int is None else round(d_int, 1),
                speed=round(float(np.linalg.norm(record.velocities[a])), 2),
            )
        modes = np.bincount(np.asarray(record.modes, dtype=int), minlength=3)
        self.rows.append((t, [int(m) for m in modes], state))
        return (len(away),)

    def summary(self, series):
        if not self.rows:
            return {"away_final": [], "away_modes": None}
        t_end, modes, last = self.rows[-1]
        out = []
        for a, end in last.items():
            left = (t_end, end)
            for t, _, state in reversed(self.rows):
                if a not in state:
                    break
                left = (t, state[a])
            out.append({"agent": a, "end": end, "left": left[0], "at_left": left[1]})
        return {"away_final": out, "away_modes": dict(zip(("normal", "active", "passive"),
                                                          modes, strict=True))}  # fmt: skip


class Capture(_Rows):
    """Every step at which an agent is closer than :attr:`radius` (m) to an interferer
    (``--capture R``): time s, agent, distance m, the agent's and the interferer's altitude
    z m, the agent's mode, speed and vertical speed (m/s), the agents within l + d_max =
    3.5 m of it, and the interferer's speed. True states. Summary key ``capture_rows``.
    """

    name = "capture"
    series: ClassVar[dict] = {"capture_steps": np.int64}
    radius = 2.0

    def update(self, record):
        pos = np.asarray(record.positions, dtype=float)
        ip = np.asarray(record.interferer_positions, dtype=float).reshape(-1, 3)
        iv = np.asarray(record.interferer_velocities, dtype=float).reshape(-1, 3)
        if len(ip) == 0:
            return (0,)
        tree = cKDTree(pos)
        hits = 0
        for q, point in enumerate(ip):
            for a in tree.query_ball_point(point, self.radius):
                v = record.velocities[a]
                self.rows.append(dict(
                    t=float(record.time), agent=int(a),
                    d=round(float(np.linalg.norm(pos[a] - point)), 3),
                    z=round(float(pos[a, 2]), 2), z_interferer=round(float(point[2]), 2),
                    mode=Mode(int(record.modes[a])).name.lower(),
                    speed=round(float(np.linalg.norm(v)), 2), vz=round(float(v[2]), 2),
                    near=len(tree.query_ball_point(pos[a], 3.5)) - 1,
                    interferer_speed=round(float(np.linalg.norm(iv[q])), 2),
                ))  # fmt: skip
                hits += 1
        return (hits,)

    def summary(self, series):
        return {"capture_rows": self.rows}


class FilterCount:
    """``--filtered``: how many agents' commands the barrier filter (``controller.barrier``)
    changes at each control step, counted by wrapping the batch engine's pass
    (``shoal.onboard.batch.forces.barrier_forces``) to compare its input and output; and of
    those, how many still break one of their own rows (``barrier_row`` of the agent's rows
    inside r_B, recomputed, by more than 10^-6 m/s^2: the filter's known limit where the
    rows contradict each other), with the largest such excess (m/s^2)."""

    counts: ClassVar[list[int]] = []
    broken: ClassVar[list[float]] = []

    @classmethod
    def install(cls) -> None:
        from shoal.onboard.batch import engine
        from shoal.onboard.equations import barrier_row

        inner = engine.barrier_forces
        if getattr(inner, "counted", False):
            return

        def counted(pos, vel, o_start, rel, nvel, relative, total, desired, r_b, k_pa,
                    *rest):  # fmt: skip
            before = total.copy()
            inner(pos, vel, o_start, rel, nvel, relative, total, desired, r_b, k_pa, *rest)
            changed = np.flatnonzero(np.any(before != total, axis=1))
            cls.counts.append(len(changed))
            distance, braking, gamma, bound, _, deadband, gate = rest[:7]
            for a in changed:
                acc = k_pa * total[a]
                worst = 0.0
                for k in range(o_start[a], o_start[a + 1]):
                    if not np.linalg.norm(rel[k]) <= r_b:
                        continue
                    w = (vel[a] + nvel[k]) - vel[a] if relative else nvel[k] - vel[a]
                    row = barrier_row(*rel[k], *w, distance, braking, gamma, bound, deadband,
                                      gate)  # fmt: skip
                    worst = max(worst, float(np.dot(row[:3], acc) - row[3]))
                if worst > 1e-6:
                    cls.broken.append(worst)

        counted.counted = True  # type: ignore[attr-defined]
        engine.barrier_forces = counted

    @classmethod
    def summary(cls) -> dict:
        """The counts of the last run: mean per step, mean over its first 100 steps, max;
        the changed commands that still break a row, and the largest excess."""
        c = np.array(cls.counts, dtype=float)
        b = list(cls.broken)
        cls.counts.clear()
        cls.broken.clear()
        if not len(c):
            return {"filtered_mean": None, "filtered_first100": None, "filtered_max": None,
                    "filtered_total": 0, "filtered_broken": 0, "filtered_broken_max": None}
        return {"filtered_mean": float(c.mean()), "filtered_first100": float(c[:100].mean()),
                "filtered_max": int(c.max()), "filtered_total": int(c.sum()),
                "filtered_broken": len(b), "filtered_broken_max": max(b, default=None)}  # fmt: skip


def trace_metric(params, radius, pair=None):
    """Register :class:`PairTrace` bound to a run's parameters, a radius (m), a pair or None."""
    PairTrace.params = params
    PairTrace.radius = radius
    PairTrace.pair = None if pair is None else (min(pair), max(pair))
    METRICS[PairTrace.name] = PairTrace


def crowding_metric(params, max_acceleration):
    """Register :class:`Crowding` bound to a run's parameters (shoal.sim.metrics.METRICS)."""
    Crowding.params = params
    Crowding.max_acceleration = max_acceleration
    METRICS[Crowding.name] = Crowding


def scenario_for(
    n: int, seed: int, duration: float, outside: float, extra: list[str],
    scenario: str = "open-flock", as_shipped: bool = False,
):  # fmt: skip
    """The open-flock case for one run (see the module docstring); ``as_shipped``: the
    ``scenario`` as shipped, only its size, seed and duration set (and the scale metric)."""
    if as_shipped:
        over = [f"swarm.n={n}", f"seed={seed}", f"duration={duration}",
                *SIZE_OVERRIDES.get((scenario, n), []), "record.metrics=[scale]",
                *extra]  # fmt: skip
        return load_scenario(scenario, over)
    over = [
        f"swarm.n={n}",
        f"seed={seed}",
        f"duration={duration}",
        f"interferers.0.outside={outside}",
        "record.metrics=[scale]",
        # the study's base is the paper's model (open-flock ships the scale preset)
        "controller.preset=paper",
        *UVDAR,
        *extra,
    ]
    if "interferers=[]" in extra:
        over = [o for o in over if not o.startswith("interferers.0")]
    return load_scenario("open-flock", over)


def _agg(values: list, how: str):
    vals = [v for v in values if v is not None]
    if not vals:
        return None
    return {"min": min, "max": max, "sum": sum, "mean": lambda v: float(np.mean(v))}[how](vals)


def _fmt(v) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.2f}"
    return str(v)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, nargs="+", default=[1000], help="swarm sizes")
    ap.add_argument("--seeds", type=int, default=1, help="seeds 0..S-1 per (N, variant)")
    ap.add_argument("--seed0", type=int, default=0, help="first seed")
    ap.add_argument("--duration", type=float, default=120.0, help="simulated time, s")
    ap.add_argument("--outside", type=float, default=150.0, help="interferer start beyond, m")
    ap.add_argument("--variants", nargs="+", default=["baseline", "paper", "best"])
    ap.add_argument("--study", action="store_true", help="the crowding study's variants")
    ap.add_argument("--set", action="append", default=[], help="extra override, every run")
    ap.add_argument("--json", type=Path, default=None, help="write every run's summary here")
    ap.add_argument("--figure", type=Path, default=None, help="bar chart of the table")
    ap.add_argument("--crowding", action="store_true", help="the per-step decomposition")
    ap.add_argument(
        "--capture", type=float, default=None, metavar="R",
        help="every step an agent is closer than R m to an interferer (capture_rows)",
    )  # fmt: skip
    ap.add_argument(
        "--away", action="store_true",
        help="who ends away from the main group and how (the Away metric, away_* keys)",
    )  # fmt: skip
    ap.add_argument(
        "--trace", type=float, default=None, metavar="R",
        help="trace every pair closer than R m at each step (PairTrace) into --trace-json",
    )  # fmt: skip
    ap.add_argument("--trace-json", type=Path, default=Path("pair-trace.json"))
    ap.add_argument(
        "--filtered", action="store_true",
        help="count the agents whose command the barrier filter changes each step "
        "(FilterCount, filtered_* keys)",
    )  # fmt: skip
    ap.add_argument("--trace-pair", type=int, nargs=2, default=None, metavar=("I", "J"))
    ap.add_argument(
        "--as-shipped", action="store_true",
        help="run --scenario as shipped (its own preset, sensing and interferer start; only N, "
        "seed, duration and the scale metric set); the variants add their overrides",
    )  # fmt: skip
    ap.add_argument("--scenario", default="open-flock", help="with --as-shipped")
    ap.add_argument(
        "--must-show", action="store_true",
        help="the must-show campaign (MUST_SHOW: each scenario as shipped, its seeds, the "
        "variants shipped, baseline and paper-preset), 120 s; resumes from --json",
    )  # fmt: skip
    ap.add_argument("--threads", type=int, default=None, help="kernel threads (1: one core)")
    ap.add_argument(
        "--seed-list",
        type=int,
        nargs="+",
        default=None,
        help="these seeds instead of --seed0 .. --seed0 + --seeds - 1",
    )
    args = ap.parse_args(argv)
    variants = STUDY if args.study else args.variants
    if args.threads is not None:
        from shoal.jit import set_threads

        set_threads(args.threads)
    rows: list[dict] = []
    if args.json and args.json.exists():
        rows = json.loads(args.json.read_text())
    jobs = [
        (args.scenario, args.as_shipped, n, name, seed)
        for n in args.n
        for name in variants
        for seed in (args.seed_list or range(args.seed0, args.seed0 + args.seeds))
    ]
    if args.must_show:
        jobs = [
            (scenario, True, n, name, seed)
            for scenario, n, seeds in MUST_SHOW
            for seed in seeds
            for name in MUST_SHOW_VARIANTS
        ]
    done = {(r.get("scenario"), r["n"], r["variant"], r["seed"]) for r in rows}
    for scenario, as_shipped, n, name, seed in jobs:
        label = f"{scenario}:{name}" if as_shipped else name
        if args.must_show and (scenario, n, label, seed) in done:
            continue  # resumed: this run is in --json already
        extra = VARIANTS[name] + args.set
        where = {"scenario": scenario, "as_shipped": as_shipped}
        plugins = ["scale"]
        if args.crowding or args.trace is not None:
            base = scenario_for(n, seed, args.duration, args.outside, extra, **where)
        if args.crowding:
            crowding_metric(base.params, base.swarm.vehicle.max_acceleration)
            plugins.append("crowding")
        if args.trace is not None:
            trace_metric(base.params, args.trace, args.trace_pair)
            plugins.append("pairtrace")
        if args.away:
            METRICS[Away.name] = Away
            plugins.append("away")
        if args.capture is not None:
            Capture.radius = args.capture
            METRICS[Capture.name] = Capture
            plugins.append("capture")
        if len(plugins) > 1:
            extra = [*extra, f"record.metrics=[{','.join(plugins)}]"]
        sc = scenario_for(n, seed, args.duration, args.outside, extra, **where)
        if args.filtered:
            FilterCount.install()
        t0 = time.time()
        m = run(sc).metrics
        row = {"n": n, "variant": label, "seed": seed, "duration": args.duration,
               "wall_s": round(time.time() - t0, 1), "overrides": args.set,
               "scenario": scenario}  # fmt: skip
        row.update({k: m.get(k) for k, _, _ in COLUMNS})
        for k in ("closest_p05", "closest_p50", "interferer_p01", "regroup_time",
                  "near_contacts", "final_groups", "t_e", "t_d"):  # fmt: skip
            row[k] = m.get(k)
        row.update({k: v for k, v in m.items() if k.startswith(("crowd_", "away_", "capture_"))})
        if args.filtered:
            row.update(FilterCount.summary())
        if args.trace is not None:
            traced = {"n": n, "variant": name, "seed": seed, "rows": m["trace_rows"]}
            tj = args.trace_json
            old = json.loads(tj.read_text()) if tj.exists() else []
            tj.write_text(json.dumps([*old, traced]))
        rows.append(row)
        print(json.dumps(row), file=sys.stderr, flush=True)
        if args.json:
            args.json.write_text(json.dumps(rows, indent=1))
    print_table(rows)
    if args.must_show:
        print("\n".join(must_table(rows)))
    if args.figure:
        figure(rows, args.figure)
    return 0


def table(rows: list[dict]) -> list[list[str]]:
    """One line per (N, variant, duration, overrides) over its seeds."""
    keys: dict[tuple, list[dict]] = {}
    for r in rows:
        keys.setdefault((r["n"], r["variant"], r["duration"], tuple(r["overrides"])), []).append(r)
    out = []
    for (n, name, dur, over), rs in keys.items():
        cells = [str(n), name + (f" {' '.join(over)}" if over else ""), f"{len(rs)}", f"{dur:g}"]
        cells += [_fmt(_agg([r.get(k) for r in rs], how)) for k, _, how in COLUMNS]
        out.append(cells)
    return out


def must_table(rows: list[dict], safety: float = 1.0, interferer: float = 3.0) -> list[str]:
    """The must-show table of a campaign's rows (``--must-show``): per scenario and N, the
    shipped model and the paper's beside it, against the targets (no collision, closest pair
    >= l, closest interferer >= 3 m, separated at the end <= the no-interferer baseline's), on
    the seeds run (the targets are judged per seed: the worst seed is shown)."""
    out = [
        "| scenario | N | model | seeds run | collisions | closest pair m | closest interferer m "
        "| separated at end (baseline) | targets met |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    groups: dict[tuple, dict[str, dict[int, dict]]] = {}
    for r in rows:
        scenario, _, name = r["variant"].partition(":")
        groups.setdefault((scenario, r["n"]), {}).setdefault(name, {})[r["seed"]] = r
    for (scenario, n), by in groups.items():
        base = by.get("baseline", {})
        for name, label in (("shipped", "as shipped"), ("paper-preset", "paper")):
            runs = by.get(name, {})
            if not runs:
                continue
            seeds = sorted(runs)
            ok = []
            for s in seeds:
                r, b = runs[s], base.get(s)
                sep_ok = b is not None and (r["separated_final"] or 0) <= (
                    b["separated_final"] or 0
                )
                ok.append(
                    r["collisions"] == 0
                    and r["min_agent_distance"] >= safety
                    and (r["min_interferer_distance"] or np.inf) >= interferer
                    and sep_ok
                )
            sep = max(runs[s]["separated_final"] or 0 for s in seeds)
            bsep = [base[s]["separated_final"] or 0 for s in seeds if s in base]
            out.append(
                f"| {scenario} | {n:,} | {label} | {len(seeds)} ({seeds[0]}-{seeds[-1]}) | "
                f"{sum(runs[s]['collisions'] for s in seeds):,} | "
                f"{min(runs[s]['min_agent_distance'] for s in seeds):.2f} | "
                f"{_fmt(_agg([runs[s]['min_interferer_distance'] for s in seeds], 'min'))} | "
                f"{sep} ({max(bsep) if bsep else '-'}) | {sum(ok)} of {len(seeds)} seeds |"
            )
    return out


def print_table(rows: list[dict]) -> None:
    head = ["N", "variant", "seeds", "T s"] + [h for _, h, _ in COLUMNS]
    print("| " + " | ".join(head) + " |")
    print("|" + "---|" * len(head))
    for cells in table(rows):
        print("| " + " | ".join(cells) + " |")


def figure(rows: list[dict], path: Path) -> None:
    """Closest pair, closest interferer approach and agents separated at the end, per
    variant and N (one bar per seed-aggregate)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    lines = table(rows)
    labels = [f"{c[1]}\nN={c[0]}" for c in lines]
    picks = [(4, "closest pair [m] (min over seeds)", 1.0), (8, "interferer [m] (min)", 3.0),
             (10, "separated at end (max)", None)]  # fmt: skip
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.5))
    for ax, (col, title, line) in zip(axes, picks, strict=True):
        vals = [float(c[col]) if c[col] != "-" else np.nan for c in lines]
        ax.bar(range(len(vals)), vals, color="tab:blue")
        ax.set_xticks(range(len(vals)), labels, rotation=60, fontsize=7)
        ax.set_title(title)
        if line is not None:
            ax.axhline(line, color="tab:red", ls="--", lw=1)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)


if __name__ == "__main__":
    raise SystemExit(main())
