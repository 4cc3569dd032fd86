"""Template of an onboard controller: copy this file to write your own.

A controller is any object with the ``step`` of :class:`shoal.onboard.controller.SwarmController`.
The simulator runs one per agent on the per-agent path (:class:`shoal.sim.engines.PerAgentOnboard`)
when given a factory::

    from shoal.onboard.controller_template import TemplateController
    from shoal.sim.scenario import load_scenario
    from shoal.sim.simulate import run

    result = run(load_scenario("evasion"), controller=TemplateController)

``controller`` is called ``factory(agent_id, params, config)`` once per agent (a class with
that constructor is a factory). Three steps make a controller: copy this file, write ``step``,
test it through :func:`shoal.sim.simulate.run` (see ``tests/test_engines.py``).

Inputs of ``step`` (all in the agent's own world-aligned frame; nothing else reaches it)
-------------------------------------------------------------------------------------
odometry.position : (3,) m, own position
odometry.velocity : (3,) m/s, own velocity
perception.time : float, s
perception.neighbor_ids : (n,) int, identified neighbours (UVDAR blink codes)
perception.neighbor_positions : (n, 3) m, relative positions p_ji = p_i - p_j
perception.neighbor_velocities : (n, 3) m/s absolute, or None (estimate them yourself,
    e.g. with :class:`shoal.onboard.estimation.NeighborVelocityEstimator`)
perception.interferer_positions : (m, 3) m, relative positions of detected interferers
inbox : list of :class:`shoal.boundary.Message`, delivered since the last step

Output (any object with these attributes; :class:`shoal.onboard.controller.ControllerOutput` fits)
--------------------------------------------------------------------------------------
desired_position : (3,) m, where the agent should be at the next control step (the
    vehicle model tracks it)
mode : :class:`shoal.boundary.Mode` (recorded, drives the metrics)
messages : sequence of :class:`shoal.boundary.Message` to broadcast now (sender = own id)
force : (3,) optional, logged
events : sequence of :class:`shoal.boundary.ProtocolEvent`, optional, logged

This template is a working controller, not one the scenarios use: it keeps its distance
from its neighbours with the paper's Separation force and otherwise hovers.
"""

from __future__ import annotations

import numpy as np

from shoal.boundary import Message, Mode, Odometry, Perception
from shoal.onboard import forces
from shoal.onboard.controller import ControllerConfig, ControllerOutput
from shoal.onboard.params import SwarmParams

__all__ = ["TemplateController"]


class TemplateController:
    """Separation only: ``F_T = S``, turned into the next desired position (eq.
    desiredPosition); Normal mode always, no messages."""

    def __init__(
        self,
        agent_id: int,
        params: SwarmParams | None = None,
        config: ControllerConfig | None = None,
    ) -> None:
        self.agent_id = int(agent_id)
        self.params = params or SwarmParams()
        self.config = config or ControllerConfig()

    def step(
        self, odometry: Odometry, perception: Perception, inbox: list[Message]
    ) -> ControllerOutput:
        rel = np.asarray(perception.neighbor_positions, dtype=float).reshape(-1, 3)
        inside = np.linalg.norm(rel, axis=1) <= self.params.neighbor_radius
        separation = forces.separation_force(rel[inside], self.params)
        hover = -np.asarray(odometry.velocity, dtype=float) / self.config.control_period
        total = separation + 0.5 * hover  # brake towards rest while keeping the distance
        desired = forces.desired_position(
            odometry.position, odometry.velocity, total, self.config.control_period, self.params
        )
        return ControllerOutput(
            desired, Mode.NORMAL, (), total, {"separation": separation, "hover": hover}
        )
