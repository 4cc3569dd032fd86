"""The priority guard (``controller.priority_guard``): escape first, but not into a neighbour.

With ``priority_first: escape`` the acceleration budget keeps an Active agent's escape whole
and cuts its separation; with the guard, an agent whose nearest neighbour inside r_B is nearer
than the guard keeps separation whole first at that step. Both engines alike, bit for bit.
"""

from __future__ import annotations

import numpy as np
import pytest

from shoal.boundary import Mode
from shoal.onboard import controller, forces
from shoal.onboard.controller import ControllerConfig
from shoal.onboard.params import SwarmParams
from test_anticipation import engines_agree_on, one_line_error


def test_nearest_distance_of_rows():
    rel = np.array([[3.0, 4.0, 0.0], [0.0, 0.0, 2.0], [10.0, 0.0, 0.0]])
    assert forces.nearest_distance(rel) == 2.0
    assert forces.nearest_distance(np.zeros((0, 3))) == np.inf


def chased(guard, neighbour):
    """An Active agent with the interferer 2 m behind it (-x) and one neighbour ahead at
    ``neighbour`` m (+x), under the budget with escape first: its F_T."""
    cfg = ControllerConfig(preset="scale", priority_guard=guard)
    ctrl = controller.SwarmController(0, SwarmParams(), cfg, n_agents=2)
    perception = controller.Perception(
        time=0.0, neighbor_ids=np.array([1]), neighbor_positions=np.array([[neighbour, 0, 0]]),
        neighbor_velocities=np.zeros((1, 3)), interferer_positions=np.array([[-2.0, 0, 0]]),
    )  # fmt: skip
    out = ctrl.step(controller.Odometry(np.zeros(3), np.zeros(3)), perception, [])
    assert out.mode == Mode.ACTIVE
    return out


def test_a_near_neighbour_keeps_separation_first():
    free = chased(None, 1.2)
    guarded = chased(1.5, 1.2)
    # escape first: the escape (towards +x, into the neighbour) takes the whole budget
    assert free.force[0] > 0.0
    # separation first: the agent is pushed back from the neighbour
    assert guarded.force[0] < 0.0
    # a neighbour beyond the guard: escape first as without it
    np.testing.assert_array_equal(chased(1.5, 2.5).force, chased(None, 2.5).force)


# a whole run of both engines for an option off in every preset: with the long campaigns
# (its rows' parity between the engines is checked above, quickly)
@pytest.mark.slow
def test_both_engines_run_the_guard_bit_for_bit():
    engines_agree_on(["controller.priority_guard=3.0"])


@pytest.mark.parametrize("value", ["0", "-1", "abc"])
def test_bad_guard_values_are_one_line_naming_the_field(value):
    one_line_error(f"controller.priority_guard={value}", "priority_guard")
