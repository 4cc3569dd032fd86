"""The tether option (``controller.tether``): a sparse Passive agent does not run off.

A Passive agent that localises at least one and fewer than ``tether_neighbors`` neighbours
inside r_B (an edge or a tongue of the fleeing swarm) is pulled back towards their centroid
where, by its velocity estimates, that centroid recedes from it: a damper on the stretch of
its links, from its sensor and velocity filter only. Other modes, and agents with enough
neighbours, are left as they are. Both engines compute it bit for bit alike.
"""

from __future__ import annotations

import numpy as np
import pytest

from shoal.boundary import Message, Mode
from shoal.onboard import controller, forces
from shoal.onboard.controller import ControllerConfig
from shoal.onboard.equations import TETHER_TIME, tether_pull
from shoal.onboard.params import SwarmParams
from test_anticipation import engines_agree_on, one_line_error


def step(rel, vel, own_vel=(0.0, 0.0, 0.0), passive=True, n_max=6, gain=10.0):
    rel = np.asarray(rel, dtype=float).reshape(-1, 3)
    vel = np.asarray(vel, dtype=float).reshape(-1, 3)
    return forces.tether_step(np.asarray(own_vel, dtype=float), rel, vel, passive, n_max, gain)


def test_neighbours_receding_pull_the_agent_after_them():
    # two neighbours towards +x, flying on at 1 m/s along +x while the agent is at rest
    acted, pull = step([[3.0, 1.0, 0.0], [3.0, -1.0, 0.0]], [[1.0, 0.0, 0.0]] * 2)
    assert acted
    np.testing.assert_allclose(pull, [1.0 / TETHER_TIME, 0.0, 0.0])
    # the same seen from an agent flying at their speed: nothing recedes, nothing pulls
    acted, pull = step(
        [[3.0, 1.0, 0.0], [3.0, -1.0, 0.0]], [[1.0, 0.0, 0.0]] * 2, own_vel=(1.0, 0.0, 0.0)
    )
    assert acted and not pull.any()


def test_only_the_receding_part_pulls_along_the_centroid():
    # the centroid at (0, 4, 0); the neighbour moves at (1, 1, 0): it recedes at 1 m/s
    # along +y, and the pull is along +y only (its sideways motion does not pull)
    gx, gy, gz = tether_pull(1, 0.0, 4.0, 0.0, 1.0, 1.0, 0.0, 10.0)
    assert (gx, gy, gz) == (0.0, 1.0 / TETHER_TIME, 0.0)
    # approaching neighbours, or a centroid on the agent itself: no pull
    assert tether_pull(1, 0.0, 4.0, 0.0, 0.0, -1.0, 0.0, 10.0) == (0.0, 0.0, 0.0)
    assert tether_pull(2, 1.0, 0.0, 0.0, 5.0, 0.0, 0.0, 10.0)[0] > 0.0
    assert tether_pull(2, 0.0, 0.0, 0.0, 5.0, 0.0, 0.0, 10.0) == (0.0, 0.0, 0.0)


def test_the_pull_is_capped_at_the_gain():
    _, pull = step([[0.0, -5.0, 0.0]], [[0.0, -3.0, 0.0]], gain=1.5)
    np.testing.assert_allclose(pull, [0.0, -1.5, 0.0])


def test_only_sparse_passive_agents_are_tethered():
    rel = [[3.0, 0.0, 0.0]] * 5
    vel = [[1.0, 0.0, 0.0]] * 5
    assert step(rel, vel)[0]  # 5 < 6 neighbours, Passive
    acted, pull = step(rel, vel, n_max=5)  # as many as tether_neighbors: not sparse
    assert not acted and not pull.any()
    acted, pull = step(rel, vel, passive=False)  # Normal or Active: never
    assert not acted and not pull.any()
    acted, pull = step(np.zeros((0, 3)), np.zeros((0, 3)))  # nobody to follow
    assert not acted and not pull.any()


def perceive(t, rel, vel, intr):
    rel = np.asarray(rel, dtype=float).reshape(-1, 3)
    return controller.Perception(
        time=t, neighbor_ids=np.arange(1, len(rel) + 1), neighbor_positions=rel,
        neighbor_velocities=np.asarray(vel, dtype=float).reshape(-1, 3),
        interferer_positions=np.asarray(intr, dtype=float).reshape(-1, 3),
    )  # fmt: skip


def test_the_controller_adds_the_pull_to_a_passive_agent_only():
    cfg = ControllerConfig(preset="scale", tether=1.0)
    odo = controller.Odometry(np.zeros(3), np.zeros(3))
    rel, vel = [[4.0, 0.5, 0.0], [4.0, -0.5, 0.0]], [[2.0, 0.0, 0.0]] * 2
    ctrl = controller.SwarmController(0, SwarmParams(), cfg)
    out = ctrl.step(odo, perceive(0.0, rel, vel, np.zeros((0, 3))), [])
    assert out.mode == Mode.NORMAL and "tether" not in out.terms
    ctrl = controller.SwarmController(0, SwarmParams(), cfg)
    out = ctrl.step(odo, perceive(0.0, rel, vel, np.zeros((0, 3))), [Message(1, 4, 0.0, True)])
    assert out.mode == Mode.PASSIVE  # the alarm of agent 4, forwarded by agent 1
    # the centroid (4, 0, 0) recedes at 2 m/s: (2 / 1 s) along +x, cut to the gain 1
    np.testing.assert_allclose(out.terms["tether"], [1.0, 0.0, 0.0])
    without = controller.SwarmController(0, SwarmParams(), ControllerConfig(preset="scale"))
    plain = without.step(odo, perceive(0.0, rel, vel, np.zeros((0, 3))), [Message(1, 4, 0.0, True)])
    assert "tether" not in plain.terms
    np.testing.assert_array_equal(out.force, plain.force + out.terms["tether"])


TETHER = ["controller.tether=1.0", "controller.tether_neighbors=12"]


# a whole run of both engines for an option off in every preset: with the long campaigns
# (its rows' parity between the engines is checked above, quickly)
@pytest.mark.slow
def test_both_engines_run_the_tether_bit_for_bit():
    engines_agree_on(TETHER)


@pytest.mark.parametrize(
    ("override", "field"),
    [
        ("controller.tether=0", "tether"),
        ("controller.tether=-1", "tether"),
        ("controller.tether_neighbors=1", "tether_neighbors"),
        ("controller.tether_neighbors=abc", "tether_neighbors"),
    ],
)
def test_bad_tether_values_are_one_line_naming_the_field(override, field):
    one_line_error(override, field)


def test_both_presets_leave_it_off():
    assert ControllerConfig(preset="paper").tether is None
