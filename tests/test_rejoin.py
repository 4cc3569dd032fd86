"""The rejoin option (``controller.rejoin``): a lost agent flies back to its neighbours.

An agent that localises fewer than ``rejoin_neighbors`` neighbours inside r_B is lost: it is
pulled towards where it expects the neighbours it last saw (their centroid then, carried on
with their mean estimated velocity for at most ``rejoin_horizon`` s), from its own memory and
odometry only. With enough neighbours it only remembers them. Both engines compute it bit for
bit alike.
"""

from __future__ import annotations

import numpy as np
import pytest

from shoal.onboard import controller, forces
from shoal.onboard.controller import ControllerConfig
from shoal.onboard.equations import REJOIN_TIME
from shoal.onboard.params import SwarmParams
from test_anticipation import engines_agree_on, one_line_error


def step(pos, rel, vel, memory, time, n_min=3, gain=10.0, horizon=10.0, speed=1.0,
         own_vel=(0.0, 0.0, 0.0), active=False):  # fmt: skip
    rel = np.asarray(rel, dtype=float).reshape(-1, 3)
    vel = np.asarray(vel, dtype=float).reshape(-1, 3)
    return forces.rejoin_step(
        np.asarray(pos, dtype=float), np.asarray(own_vel, dtype=float), rel, vel, not active,
        n_min, memory, time, gain, horizon, speed,
    )  # fmt: skip


def test_with_enough_neighbours_it_remembers_their_centroid_and_velocity():
    memory = forces.rejoin_memory()
    rel = [[2.0, 0.0, 0.0], [0.0, 4.0, 0.0], [-2.0, 2.0, 0.0]]
    vel = [[1.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 3.0, 0.0]]
    acted, pull = step((10.0, 0.0, 3.0), rel, vel, memory, 5.0)
    assert not acted and not pull.any()
    np.testing.assert_allclose(memory, [10.0, 2.0, 3.0, 1.0, 1.0, 0.0, 5.0])


def remembered(vel=(0.0, 1.0, 0.0)):
    """An agent at the origin that saw three neighbours at (3, 0, 0) moving at ``vel``."""
    memory = forces.rejoin_memory()
    step((0.0, 0.0, 0.0), [[3.0, 0.0, 0.0]] * 3, [vel] * 3, memory, 0.0)
    return memory


def test_a_lost_agent_aims_at_the_carried_on_memory_with_their_velocity():
    memory = remembered()
    # 2 s later, one neighbour left: the remembered centroid (3, 0, 0) moved on to (3, 2, 0);
    # the agent at rest aims at 1 m/s towards it plus the neighbours' 1 m/s along y
    acted, pull = step((0.0, 0.0, 0.0), [[6.0, 0.0, 0.0]], [[0.0, 0.0, 0.0]], memory, 2.0)
    assert acted
    want = np.array([3.0, 2.0, 0.0]) / np.sqrt(13.0) + [0.0, 1.0, 0.0]
    np.testing.assert_allclose(pull, want / REJOIN_TIME)
    assert memory[6] == 0.0  # a lost agent keeps its memory
    # past the horizon (2 s, 30 s later) the point stays where it got to, and the aim has no
    # carried velocity; already flying that way at 1 m/s, nothing is left to pull
    direction = np.array([3.0, 2.0, 0.0]) / np.sqrt(13.0)
    acted, pull = step((0.0, 0.0, 0.0), [], [], memory, 30.0, horizon=2.0, own_vel=direction)
    assert acted
    np.testing.assert_allclose(pull, 0.0, atol=1e-15)


def test_the_pull_slows_the_approach_near_the_point_and_is_capped():
    memory = remembered(vel=(0.0, 0.0, 0.0))
    # 0.5 m short of the point, at rest: aim at 0.5 m/s (d / T with T = 1 s), pull 0.5
    acted, pull = step((2.5, 0.0, 0.0), [], [], memory, 1.0)
    assert acted
    np.testing.assert_allclose(pull, [0.5 / REJOIN_TIME**2, 0.0, 0.0])
    # flying away at 3 m/s: the pull (4 m/s^2 wanted) is cut to the gain
    _, pull = step((0.0, 0.0, 0.0), [], [], memory, 1.0, gain=1.5, own_vel=(-3.0, 0, 0))
    np.testing.assert_allclose(pull, [1.5, 0.0, 0.0])


def test_no_memory_active_or_at_rest_at_the_point_adds_nothing():
    memory = forces.rejoin_memory()
    acted, pull = step((1.0, 2.0, 3.0), [[3.0, 0.0, 0.0]], [[0.0, 0.0, 0.0]], memory, 1.0)
    assert not acted and not pull.any()  # never saw enough neighbours
    memory = remembered(vel=(0.0, 0.0, 0.0))
    acted, pull = step((0.0, 0.0, 0.0), [], [], memory, 1.0, active=True)
    assert not acted and not pull.any()  # the chased agent keeps its escape
    acted, pull = step((3.0, 0.0, 0.0), [], [], memory, 20.0)
    assert acted and not pull.any()


def test_the_controller_adds_the_pull_last_beside_the_budget():
    params = SwarmParams()
    cfg = ControllerConfig(preset="scale", rejoin=1.0)
    ctrl = controller.SwarmController(0, params, cfg)
    odo = controller.Odometry(np.zeros(3), np.zeros(3))

    def perceive(t, rel):
        rel = np.asarray(rel, dtype=float).reshape(-1, 3)
        return controller.Perception(
            time=t, neighbor_ids=np.arange(1, len(rel) + 1), neighbor_positions=rel,
            neighbor_velocities=np.zeros_like(rel), interferer_positions=np.zeros((0, 3)),
        )  # fmt: skip

    out = ctrl.step(odo, perceive(0.0, [[3.5, 0, 0], [0, 3.5, 0], [3.5, 3.5, 0]]), [])
    assert "rejoin" not in out.terms
    out = ctrl.step(odo, perceive(0.1, np.zeros((0, 3))), [])  # every neighbour gone
    pull = out.terms["rejoin"]
    np.testing.assert_allclose(pull, [np.sqrt(0.5), np.sqrt(0.5), 0.0])  # 1 m/s^2, the cap
    np.testing.assert_array_equal(out.force, pull)  # nothing else acts on a lone agent


REJOIN = ["controller.rejoin=1.0", "controller.rejoin_neighbors=8",
          "controller.rejoin_horizon=3"]  # fmt: skip


def test_both_engines_run_rejoin_bit_for_bit():
    engines_agree_on(REJOIN)


@pytest.mark.parametrize(
    ("override", "field"),
    [
        ("controller.rejoin=0", "rejoin"),
        ("controller.rejoin_neighbors=0", "rejoin_neighbors"),
        ("controller.rejoin_horizon=-1", "rejoin_horizon"),
        ("controller.rejoin_horizon=abc", "rejoin_horizon"),
        ("controller.rejoin_speed=0", "rejoin_speed"),
    ],
)
def test_bad_rejoin_values_are_one_line_naming_the_field(override, field):
    one_line_error(override, field)
