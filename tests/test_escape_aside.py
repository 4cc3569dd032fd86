"""The escape turned aside from a near neighbour (``controller.escape_aside``).

An Active agent whose nearest neighbour inside r_B is nearer than ``escape_aside`` has its
escape lose the part that points into that neighbour (before the acceleration budget), so
that a chased agent does not flee into the agent ahead of it. Farther, or away from the
neighbour, the escape is as it is. Both engines compute it bit for bit alike.
"""

from __future__ import annotations

import numpy as np
import pytest

from shoal.boundary import Mode
from shoal.onboard import controller
from shoal.onboard.controller import ControllerConfig
from shoal.onboard.params import SwarmParams
from test_anticipation import engines_agree_on, one_line_error


def chased(rel, aside, neighbour_vel=(0.0, 0.0, 0.0)):
    """One decision of an agent flying at 1 m/s along +x with the interferer 3 m behind it
    (-x) and neighbours at ``rel`` flying at ``neighbour_vel``, the ``scale`` preset with
    ``escape_aside`` (None: off)."""
    cfg = ControllerConfig(preset="scale", escape_aside=aside)
    ctrl = controller.SwarmController(0, SwarmParams(), cfg)
    rel = np.asarray(rel, dtype=float).reshape(-1, 3)
    odo = controller.Odometry(np.zeros(3), np.array([1.0, 0.0, 0.0]))
    out = ctrl.step(odo, controller.Perception(
        time=0.0, neighbor_ids=np.arange(1, len(rel) + 1), neighbor_positions=rel,
        neighbor_velocities=np.tile(neighbour_vel, (len(rel), 1)),
        interferer_positions=np.array([[-3.0, 0, 0]]),
    ), [])  # fmt: skip
    assert out.mode == Mode.ACTIVE
    return out


def test_the_escape_loses_its_part_into_a_near_neighbour_it_closes_in_on():
    plain = chased([[1.5, 1.5, 0.0], [0.0, 6.0, 0.0]], None).terms["escape"]
    assert plain[0] > 0.0 and plain[1] == 0.0  # away from the interferer, along +x
    out = chased([[1.5, 1.5, 0.0], [0.0, 6.0, 0.0]], 2.5)
    e = out.terms["escape"]
    q = np.array([1.5, 1.5, 0.0])  # the nearest neighbour, 2.12 m ahead and aside
    assert abs(e @ q) < 1e-12  # nothing left into it
    np.testing.assert_allclose(e, [plain[0] / 2, -plain[0] / 2, 0.0])  # turned along its side
    assert not np.array_equal(out.force, chased([[1.5, 1.5, 0.0], [0.0, 6.0, 0.0]], None).force)


def test_a_farther_a_rear_or_an_equally_fast_neighbour_leaves_the_escape_as_it_is():
    plain = chased([[1.5, 1.5, 0.0]], None).terms["escape"]
    np.testing.assert_array_equal(chased([[1.5, 1.5, 0.0]], 2.0).terms["escape"], plain)
    # ahead and near, but flying on as fast as the agent: not closing in
    same = chased([[1.5, 1.5, 0.0]], 2.5, neighbour_vel=(1.0, 0.0, 0.0)).terms["escape"]
    np.testing.assert_array_equal(same, plain)
    rear = chased([[-1.0, 1.0, 0.0]], None).terms["escape"]
    np.testing.assert_array_equal(chased([[-1.0, 1.0, 0.0]], 2.5).terms["escape"], rear)


# a whole run of both engines for an option off in every preset: with the long campaigns
# (its rows' parity between the engines is checked above, quickly)
@pytest.mark.slow
def test_both_engines_run_escape_aside_bit_for_bit():
    engines_agree_on(["controller.escape_aside=2.5"])


@pytest.mark.parametrize("override", ["controller.escape_aside=0", "controller.escape_aside=x"])
def test_bad_escape_aside_values_are_one_line_naming_the_field(override):
    one_line_error(override, "escape_aside")
