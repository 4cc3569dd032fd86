"""The escape_floor option (``controller.escape_floor``): near the ground an Active agent's
escape is turned level where it points down, at the same norm.

A pursuer that dives from above pushes the escape of the agents below it into the ground,
which stops that part of it (the world holds the bodies above it): the agent on the ground
is left a slow escape. With the option its escape flies level at full strength. Only the
own altitude (odometry) and the interferer observations are used. Both engines compute it
bit for bit alike.
"""

from __future__ import annotations

import numpy as np
import pytest

from shoal.boundary import Mode
from shoal.onboard import controller
from shoal.onboard.controller import ControllerConfig
from shoal.onboard.equations import escape_level
from shoal.onboard.params import SwarmParams
from shoal.sim.scenario import load_scenario
from shoal.sim.simulate import run
from test_anticipation import one_line_error


def test_a_downward_escape_is_turned_level_at_the_same_norm():
    ex, ey, ez = escape_level(0.6, 0.0, -0.8)
    assert (ey, ez) == (0.0, 0.0) and ex == pytest.approx(1.0, rel=1e-15)
    ex, ey, ez = escape_level(0.3, 0.4, -1.2)  # along its horizontal part
    assert ez == 0.0 and np.hypot(ex, ey) == pytest.approx(1.3, rel=1e-15)
    assert ex / ey == pytest.approx(0.75, rel=1e-15)
    # level or upwards: unchanged; straight down (no horizontal part): unchanged
    assert escape_level(0.6, 0.0, 0.8) == (0.6, 0.0, 0.8)
    assert escape_level(0.6, 0.2, 0.0) == (0.6, 0.2, 0.0)
    assert escape_level(0.0, 0.0, -1.0) == (0.0, 0.0, -1.0)


def step_under_a_diving_pursuer(floor, altitude):
    """One controller step of an agent at ``altitude`` with an interferer 3 m above and 2 m
    behind it (its escape points forwards and down), no neighbour."""
    cfg = ControllerConfig(escape_floor=floor)
    ctrl = controller.SwarmController(0, SwarmParams(), cfg)
    odo = controller.Odometry(np.array([0.0, 0.0, altitude]), np.zeros(3))
    out = ctrl.step(odo, controller.Perception(
        time=0.0, neighbor_ids=np.zeros(0, dtype=np.int64), neighbor_positions=np.zeros((0, 3)),
        interferer_positions=np.array([[-2.0, 0.0, 3.0]]),
    ), [])  # fmt: skip
    assert out.mode == Mode.ACTIVE
    return out.terms["escape"]


def test_the_controller_turns_the_escape_level_at_and_below_the_floor_only():
    plain = step_under_a_diving_pursuer(None, 0.3)
    assert plain[2] < 0 and plain[0] > 0  # forwards and into the ground
    level = step_under_a_diving_pursuer(1.0, 0.3)
    assert level[2] == 0.0 and level[1] == 0.0
    assert level[0] == pytest.approx(np.linalg.norm(plain), rel=1e-15)
    high = step_under_a_diving_pursuer(1.0, 1.5)  # above the floor: as without it
    np.testing.assert_array_equal(high, step_under_a_diving_pursuer(None, 1.5))


CHASE_3D = ["duration=25", "controller.escape_floor=20.0"]


def test_both_engines_run_escape_floor_bit_for_bit():
    out = {e: run(load_scenario("open-flock-3d", [*CHASE_3D, f"engine={e}"]))
           for e in ("reference", "batch")}  # fmt: skip
    ref, bat = out["reference"], out["batch"]
    assert ref.metrics["t_e"] is not None  # the pursuer reached the swarm
    np.testing.assert_array_equal(bat.final_positions, ref.final_positions)
    for key, column in ref.timeseries.items():
        np.testing.assert_array_equal(bat.timeseries[key], column, err_msg=key)
    shipped = run(load_scenario("open-flock-3d", ["duration=25"]))
    assert not np.array_equal(shipped.final_positions, bat.final_positions)  # it acts


def test_in_2d_the_option_changes_nothing():
    """A planar swarm's escape has no vertical part: the option is the shipped model."""
    base = ["swarm.n=40", "duration=25", "interferers.0.outside=5"]
    shipped = run(load_scenario("open-flock", base))
    floor = run(load_scenario("open-flock", [*base, "controller.escape_floor=10.0"]))
    np.testing.assert_array_equal(floor.final_positions, shipped.final_positions)


def test_a_bad_escape_floor_is_one_line_naming_the_field():
    one_line_error("controller.escape_floor=abc", "escape_floor")
