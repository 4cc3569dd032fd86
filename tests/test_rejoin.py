"""The rejoin option (``controller.rejoin``): a lost agent flies back to its neighbours.

An agent that localises fewer than ``rejoin_neighbors`` neighbours inside r_B is lost: it flies
back the way its neighbours were when it last saw enough of them (the direction to their
centroid), from its own memory and odometry only. With enough neighbours it only remembers
that direction. An Active agent keeps its escape. Both engines compute it bit for
bit alike.
"""

from __future__ import annotations

import numpy as np
import pytest

from shoal.boundary import Mode
from shoal.onboard import controller, forces
from shoal.onboard.controller import ControllerConfig
from shoal.onboard.equations import REJOIN_TIME, rejoin_aside
from shoal.onboard.params import SwarmParams
from shoal.sim.scenario import load_scenario
from shoal.sim.simulate import Simulation, run, run_replicas
from test_anticipation import SMALL, engines_agree_on, one_line_error


def step(rel, memory, time, n_min=3, gain=10.0, speed=1.0, own_vel=(0.0, 0.0, 0.0),
         active=False):  # fmt: skip
    rel = np.asarray(rel, dtype=float).reshape(-1, 3)
    return forces.rejoin_step(
        np.asarray(own_vel, dtype=float), rel, not active, n_min, memory, time, gain, speed
    )


def test_with_enough_neighbours_it_remembers_the_direction_to_them():
    memory = forces.rejoin_memory()
    rel = [[2.0, 0.0, 0.0], [0.0, 4.0, 0.0], [1.0, 2.0, 0.0]]  # centroid (1, 2, 0)
    acted, pull = step(rel, memory, 5.0)
    assert not acted and not pull.any()
    np.testing.assert_allclose(memory, [1 / np.sqrt(5), 2 / np.sqrt(5), 0.0, 5.0])
    step([[1.0, 0, 0], [-1.0, 0, 0], [0, 1.0, 0], [0, -1.0, 0]], memory, 6.0)
    np.testing.assert_array_equal(memory, [0.0, 0.0, 0.0, 6.0])  # surrounded evenly


def remembered():
    """An agent that saw three neighbours at (3, 0, 0)."""
    memory = forces.rejoin_memory()
    step([[3.0, 0.0, 0.0]] * 3, memory, 0.0)
    return memory


def test_a_lost_agent_flies_back_the_way_its_neighbours_were():
    memory = remembered()
    # one neighbour left, somewhere else: at rest, it aims at 1 m/s towards +x
    acted, pull = step([[0.0, 6.0, 0.0]], memory, 2.0, speed=1.0)
    assert acted
    np.testing.assert_allclose(pull, [1.0 / REJOIN_TIME, 0.0, 0.0])
    assert memory[3] == 0.0  # a lost agent keeps its memory
    # already flying that way at that speed: nothing is left to pull, at any later time
    acted, pull = step([], memory, 60.0, own_vel=(1.0, 0.0, 0.0))
    assert acted and not pull.any()


def test_the_pull_is_capped_at_the_gain():
    memory = remembered()
    # flying away at 3 m/s: the pull (4 m/s^2 wanted) is cut to the gain
    _, pull = step([], memory, 1.0, gain=1.5, own_vel=(-3.0, 0.0, 0.0))
    np.testing.assert_allclose(pull, [1.5, 0.0, 0.0])


def test_no_memory_or_active_adds_nothing():
    memory = forces.rejoin_memory()
    acted, pull = step([[3.0, 0.0, 0.0]], memory, 1.0)
    assert not acted and not pull.any()  # never saw enough neighbours
    acted, pull = step([], remembered(), 1.0, active=True)
    assert not acted and not pull.any()  # the chased agent keeps its escape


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
    np.testing.assert_allclose(pull, [np.sqrt(0.5), np.sqrt(0.5), 0.0])  # 1 m/s towards them
    np.testing.assert_array_equal(out.force, pull)  # nothing else acts on a lone agent


def test_the_escape_form_removes_only_the_part_towards_the_interferer():
    q = (4.0, 0.0, 0.0)  # the nearest interferer, 4 m along +x
    # towards it and aside: the part along +x goes, the aside part stays as it is
    assert rejoin_aside(0.6, 0.8, 0.0, *q) == (0.0, 0.8, 0.0)
    # away from it, or across it: unchanged
    assert rejoin_aside(-0.6, 0.8, 0.0, *q) == (-0.6, 0.8, 0.0)
    assert rejoin_aside(0.0, 1.0, 0.0, *q) == (0.0, 1.0, 0.0)
    # no interferer detected: unchanged
    assert rejoin_aside(0.6, 0.8, 0.0, 0.0, 0.0, 0.0) == (0.6, 0.8, 0.0)
    gx, gy, gz = rejoin_aside(1.0, 1.0, 0.5, 1.0, 2.0, -2.0)  # oblique: orthogonal after
    assert abs(gx * 1.0 + gy * 2.0 - gz * 2.0) < 1e-15


def test_the_budget_form_takes_only_what_the_budget_leaves():
    budget = 2.0
    # room left: the whole pull
    assert forces.rejoin_within(1.0, 0.0, 0.0, 0.0, 0.5, 0.0, budget) == (0.0, 0.5, 0.0)
    # F_T already at the budget: nothing
    assert forces.rejoin_within(0.0, 2.0, 0.0, 1.0, 0.0, 0.0, budget) == (0.0, 0.0, 0.0)
    # in between: cut so that F_T + pull is at the budget exactly
    gx, gy, gz = forces.rejoin_within(1.5, 0.0, 0.0, 0.0, 1.5, 0.0, budget)
    assert gx == 0.0 and gz == 0.0 and 0.0 < gy < 1.5
    assert np.hypot(1.5, gy) == pytest.approx(budget, rel=1e-12)


def test_nearest_row_is_the_nearest_interferer():
    rows = np.array([[5.0, 0.0, 0.0], [0.0, -3.0, 0.0], [0.0, 0.0, 4.0]])
    assert forces.nearest_row(rows, 0, 3) == (0.0, -3.0, 0.0)
    assert forces.nearest_row(rows, 2, 3) == (0.0, 0.0, 4.0)
    assert forces.nearest_row(rows, 1, 1) == (0.0, 0.0, 0.0)  # no row: none detected


def escaping_controller(escape):
    """A scale-preset controller with rejoin that remembers neighbours towards +x, then is
    lost (no neighbour) with an interferer 5 m away along +x (between it and them)."""
    cfg = ControllerConfig(preset="scale", rejoin=1.0, rejoin_escape=escape)
    ctrl = controller.SwarmController(0, SwarmParams(), cfg)
    odo = controller.Odometry(np.zeros(3), np.array([-1.0, 0.0, 0.0]))
    rel = np.array([[3.5, 0, 0], [3.5, 0.5, 0], [3.5, -0.5, 0]])
    ctrl.step(odo, controller.Perception(
        time=0.0, neighbor_ids=np.arange(1, 4), neighbor_positions=rel,
        neighbor_velocities=np.zeros_like(rel), interferer_positions=np.zeros((0, 3)),
    ), [])  # fmt: skip
    out = ctrl.step(odo, controller.Perception(
        time=0.1, neighbor_ids=np.zeros(0, dtype=np.int64), neighbor_positions=np.zeros((0, 3)),
        interferer_positions=np.array([[5.0, 1.0, 0.0]]),
    ), [])  # fmt: skip
    return out


def test_with_rejoin_escape_a_lost_active_agent_turns_aside_not_back():
    plain = escaping_controller(False)
    assert plain.mode == Mode.ACTIVE and "rejoin" not in plain.terms  # keeps its escape
    out = escaping_controller(True)
    assert out.mode == Mode.ACTIVE
    pull = out.terms["rejoin"]
    q = np.array([5.0, 1.0, 0.0])
    # the remembered way back (+x, through the interferer) is cut to its part across it
    assert abs(pull @ q) < 1e-12 and np.linalg.norm(pull) > 0.1
    np.testing.assert_allclose(out.force, plain.force + pull)


REJOIN = ["controller.rejoin=1.0", "controller.rejoin_neighbors=8"]


@pytest.mark.slow  # over 10 s on a quiet machine
def test_both_engines_run_rejoin_bit_for_bit():
    engines_agree_on(REJOIN)


# a whole run of both engines for an option off in every preset: with the long campaigns
# (its rows' parity between the engines is checked above, quickly)
@pytest.mark.slow
def test_both_engines_run_rejoin_escape_bit_for_bit():
    engines_agree_on([*REJOIN, "controller.rejoin_escape=true"])


# a whole run of both engines for an option off in every preset: with the long campaigns
# (its rows' parity between the engines is checked above, quickly)
@pytest.mark.slow
def test_both_engines_run_rejoin_within_the_budget_bit_for_bit():
    engines_agree_on([*REJOIN, "controller.rejoin_escape=true", "controller.rejoin_budget=true"])


@pytest.mark.parametrize(
    ("override", "field"),
    [
        ("controller.rejoin=0", "rejoin"),
        ("controller.rejoin_neighbors=0", "rejoin_neighbors"),
        ("controller.rejoin_neighbors=abc", "rejoin_neighbors"),
        ("controller.rejoin_speed=0", "rejoin_speed"),
        ("controller.rejoin_escape=maybe", "rejoin_escape"),
        ("controller.rejoin_budget=maybe", "rejoin_budget"),
    ],
)
def test_bad_rejoin_values_are_one_line_naming_the_field(override, field):
    one_line_error(override, field)


def test_replicas_with_their_own_gains_rejoin_as_their_single_runs():
    """One batch controller over replicas that differ in their force parameters (its runs
    of agents, one parameter row each): rejoin and the priority guard act per run of agents,
    each replica as in its single run, bit for bit."""
    options = [*REJOIN, "controller.priority_guard=2.0", "engine=batch"]
    scenarios = [
        load_scenario("open-flock", [*SMALL, *options, f"seed={k}", f"params.escape.k={k_e}"])
        for k, k_e in enumerate((12.0, 30.0, 6.0))
    ]
    assert len(Simulation(scenarios).onboard.controller._rows) == 3
    results = run_replicas(scenarios)
    for sc, res in zip(scenarios, results, strict=True):
        single = run(sc)
        np.testing.assert_array_equal(res.final_positions, single.final_positions)
        assert {k: v for k, v in res.metrics.items() if k != "wall_time_s"} == {
            k: v for k, v in single.metrics.items() if k != "wall_time_s"
        }
    plain = run(load_scenario("open-flock", [*SMALL, "engine=batch", "seed=1",
                                             "params.escape.k=30.0"]))  # fmt: skip
    assert not np.array_equal(plain.final_positions, results[1].final_positions)  # it acts


def lost_controller(normal, inbox):
    """A scale-preset controller with rejoin that saw three neighbours towards +x, then none,
    with ``inbox`` at the second step (an alarm there makes it Passive)."""
    cfg = ControllerConfig(preset="scale", rejoin=1.0, rejoin_normal=normal)
    ctrl = controller.SwarmController(0, SwarmParams(), cfg)
    odo = controller.Odometry(np.zeros(3), np.zeros(3))
    rel = np.array([[3.5, 0, 0], [3.5, 0.5, 0], [3.5, -0.5, 0]])
    ctrl.step(odo, controller.Perception(
        time=0.0, neighbor_ids=np.arange(1, 4), neighbor_positions=rel,
        neighbor_velocities=np.zeros_like(rel), interferer_positions=np.zeros((0, 3)),
    ), [])  # fmt: skip
    return ctrl.step(odo, controller.Perception(
        time=0.1, neighbor_ids=np.zeros(0, dtype=np.int64), neighbor_positions=np.zeros((0, 3)),
        interferer_positions=np.zeros((0, 3)),
    ), inbox)  # fmt: skip


def test_with_rejoin_normal_only_a_normal_agent_rejoins():
    from shoal.boundary import Message

    alarm = [Message(1, 4, 0.1, True)]
    assert lost_controller(False, alarm).mode == Mode.PASSIVE
    assert "rejoin" in lost_controller(False, alarm).terms  # Passive rejoins by default
    out = lost_controller(True, alarm)
    assert out.mode == Mode.PASSIVE and "rejoin" not in out.terms  # not during the chase
    out = lost_controller(True, [])
    assert out.mode == Mode.NORMAL
    np.testing.assert_allclose(out.terms["rejoin"], [1.0, 0.0, 0.0])  # back towards +x


# a whole run of both engines for an option off in every preset: with the long campaigns
# (its rows' parity between the engines is checked above, quickly)
@pytest.mark.slow
def test_both_engines_run_rejoin_normal_bit_for_bit():
    engines_agree_on([*REJOIN, "controller.rejoin_normal=true"])


def test_the_batch_controller_holds_rejoin_memory_only_with_the_option():
    from shoal.onboard.batch.engine import BatchController

    off = BatchController(5, SwarmParams(), ControllerConfig())
    on = BatchController(5, SwarmParams(), ControllerConfig(rejoin=1.0))
    assert off.rejoin_memory.shape == (0, 4)
    assert on.rejoin_memory.shape == (5, 4) and np.isnan(on.rejoin_memory).all()
