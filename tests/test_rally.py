"""The rally option (``controller.rally``): a cut-off piece flies back to the mission's area.

An agent whose mode may rally (Normal; with ``rally_passive`` Passive too; with
``rally_escape`` Active too, the pull less its part towards the interferer) and that is
farther than ``rally_radius`` from ``rally_point`` by its own odometry flies at
``rally_speed`` straight back towards the point, a pull cut to the gain. Inside the radius
nothing acts. Both engines compute it bit for bit alike.
"""

from __future__ import annotations

import numpy as np
import pytest

from shoal.boundary import Message, Mode
from shoal.onboard import controller, forces
from shoal.onboard.controller import ControllerConfig
from shoal.onboard.equations import REJOIN_TIME
from shoal.onboard.params import SwarmParams
from shoal.sim.scenario import load_scenario
from shoal.sim.simulate import run
from test_anticipation import engines_agree_on, one_line_error


def rally(pos, vel=(0.0, 0.0, 0.0), ok=True, point=(0.0, 0.0, 0.0), radius=10.0, gain=10.0,
          speed=1.0):  # fmt: skip
    return forces.rally_step(
        np.asarray(pos, dtype=float), np.asarray(vel, dtype=float), ok,
        np.asarray(point, dtype=float), radius, gain, speed,
    )  # fmt: skip


def test_an_agent_beyond_the_radius_flies_back_towards_the_point():
    acted, pull = rally([30.0, 40.0, 0.0])  # 50 m out, at rest
    assert acted
    np.testing.assert_allclose(pull, [-0.6 / REJOIN_TIME, -0.8 / REJOIN_TIME, 0.0])
    # already flying back at the rally speed: nothing is left to pull
    acted, pull = rally([30.0, 40.0, 0.0], vel=(-0.6, -0.8, 0.0))
    assert acted and np.allclose(pull, 0.0, atol=1e-15)
    # the point anywhere: the direction is to it, from the own position
    acted, pull = rally([5.0, 3.0, 3.0], point=(5.0, 23.0, 3.0), speed=2.0)
    np.testing.assert_allclose(pull, [0.0, 2.0, 0.0])


def test_inside_the_radius_or_a_mode_that_may_not_rally_adds_nothing():
    acted, pull = rally([6.0, 8.0, 0.0])  # 10 m: on the radius, not beyond it
    assert not acted and not pull.any()
    acted, pull = rally([60.0, 80.0, 0.0], ok=False)
    assert not acted and not pull.any()


def test_the_pull_is_capped_at_the_gain():
    # flying away from the point at 3 m/s: 4 m/s^2 wanted, cut to the gain
    _, pull = rally([20.0, 0.0, 0.0], vel=(3.0, 0.0, 0.0), gain=1.5)
    np.testing.assert_allclose(pull, [-1.5, 0.0, 0.0])


def lone_controller(inbox, passive=False, interferer=None, escape=False):
    """A scale-preset controller with the rally (point at the origin, radius 10 m) of a lone
    agent 20 m out on +x, at rest; ``inbox`` (an alarm makes it Passive), ``interferer`` a
    relative position it detects (close: Active), ``escape`` the option ``rally_escape``."""
    cfg = ControllerConfig(preset="scale", rally=1.0, rally_radius=10.0, rally_passive=passive,
                           rally_escape=escape)  # fmt: skip
    ctrl = controller.SwarmController(0, SwarmParams(), cfg)
    odo = controller.Odometry(np.array([20.0, 0.0, 3.0]), np.zeros(3))
    intr = np.zeros((0, 3)) if interferer is None else np.array([interferer], dtype=float)
    return ctrl.step(odo, controller.Perception(
        time=0.1, neighbor_ids=np.zeros(0, dtype=np.int64), neighbor_positions=np.zeros((0, 3)),
        neighbor_velocities=np.zeros((0, 3)), interferer_positions=intr,
    ), inbox)  # fmt: skip


def test_the_controller_adds_the_pull_for_the_modes_it_names():
    out = lone_controller([])
    assert out.mode == Mode.NORMAL
    # towards the point (0, 0, 0) from (20, 0, 3): the unit direction at 1 m/s
    np.testing.assert_allclose(out.terms["rally"], np.array([-20.0, 0.0, -3.0]) / np.hypot(20, 3))
    np.testing.assert_array_equal(out.force, out.terms["rally"])  # nothing else acts
    alarm = [Message(1, 4, 0.1, True)]
    out = lone_controller(alarm)
    assert out.mode == Mode.PASSIVE and "rally" not in out.terms  # not during the chase
    out = lone_controller(alarm, passive=True)
    assert out.mode == Mode.PASSIVE and "rally" in out.terms
    out = lone_controller([], passive=True, interferer=[-2.0, 0.0, 0.0])
    assert out.mode == Mode.ACTIVE and "rally" not in out.terms  # the chased one escapes


def test_with_rally_escape_a_chased_agent_turns_aside_never_back():
    # the interferer 2 m away, between the agent and the point (towards -x) and aside (+y)
    q = np.array([-2.0, 2.0, 0.0]) / np.sqrt(2.0)
    out = lone_controller([], interferer=q, escape=True)
    assert out.mode == Mode.ACTIVE
    pull = out.terms["rally"]
    assert abs(pull @ q) < 1e-12  # nothing left towards the interferer
    toward = np.array([-20.0, 0.0, -3.0]) / np.hypot(20, 3)  # the plain pull, at rest
    np.testing.assert_allclose(pull, toward - (toward @ q) / (q @ q) * q)
    # an interferer behind it (away from the point): the pull is whole
    out = lone_controller([], interferer=[2.0, 0.0, 0.0], escape=True)
    np.testing.assert_allclose(out.terms["rally"], toward)


RALLY = ["controller.rally=1.0", "controller.rally_radius=6.0", "controller.rally_point=[0,0,3]"]


def test_both_engines_run_rally_bit_for_bit():
    engines_agree_on(RALLY)


@pytest.mark.slow  # over 10 s on a quiet machine
def test_both_engines_run_rally_passive_bit_for_bit():
    engines_agree_on([*RALLY, "controller.rally_passive=true"])


def test_both_engines_run_rally_escape_bit_for_bit():
    engines_agree_on([*RALLY, "controller.rally_escape=true"])


def forest_engines_agree_on(options: list[str], without: list[str]) -> None:
    """A 30 s run of ``forest`` with ``options``: both engines give the same bits, no pole is
    hit, and the run differs from the one with ``without`` (the options act)."""
    out = {}
    for engine in ("reference", "batch"):
        out[engine] = run(load_scenario("forest", ["duration=30", f"engine={engine}", *options]))
    ref, bat = out["reference"], out["batch"]
    np.testing.assert_array_equal(bat.final_positions, ref.final_positions)
    for key, column in ref.timeseries.items():
        np.testing.assert_array_equal(bat.timeseries[key], column, err_msg=key)
    plain = run(load_scenario("forest", ["duration=30", *without]))
    assert not np.array_equal(plain.final_positions, bat.final_positions)  # it acts
    assert ref.metrics["obstacle_collisions"] == 0


def test_both_engines_rally_round_the_poles_bit_for_bit():
    """In the forest the rally comes before the static-obstacle term, which turns it round
    the poles: both engines in the same order, bit for bit."""
    forest_engines_agree_on(
        ["params.protocol.rules=robust", *RALLY, "controller.rally_radius=2.0",
         "controller.rally_escape=true"],
        ["params.protocol.rules=robust"],
    )  # fmt: skip


@pytest.mark.parametrize(
    ("override", "field"),
    [
        ("controller.rally=0", "rally"),
        ("controller.rally_radius=-1", "rally_radius"),
        ("controller.rally_speed=0", "rally_speed"),
        ("controller.rally_point=[0,0]", "rally_point"),
        ("controller.rally_point=[0,0,1e99]", "rally_point"),
        ("controller.rally_passive=maybe", "rally_passive"),
        ("controller.rally_escape=maybe", "rally_escape"),
    ],
)
def test_bad_rally_values_are_one_line_naming_the_field(override, field):
    one_line_error(override, field)
