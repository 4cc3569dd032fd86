"""SwarmController: force sets per mode, desired position, neighbourhood, baseline options."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from shoal.onboard import forces
from shoal.onboard.controller import (
    ControllerConfig,
    Odometry,
    Perception,
    SwarmController,
    mode_forces,
)
from shoal.onboard.estimation import EstimatorParams
from shoal.onboard.params import CohesionParams, PassiveParams, SeparationParams, SwarmParams
from shoal.onboard.protocol import Message, Mode

# Two neighbours at distances that make cohesion (6 m) and separation (1.5 m) both non-zero.
IDS = np.array([1, 2])
REL = np.array([[6.0, 0.0, 0.0], [0.0, 1.5, 0.0]])
VEL = np.array([[1.0, 0.0, 0.0], [0.0, 0.5, 0.0]])
ODO = Odometry(position=np.array([1.0, 2.0, 3.0]), velocity=np.array([0.3, -0.2, 0.0]))

PASSIVE_COH = CohesionParams(d_min=1.0, d_c=2.0, k1=0.2, k2=0.4, k3=1.0)
PASSIVE_SEP = SeparationParams(d_max=3.0, d_s=1.0, k1=5.0, k2=40.0)
DISTINCT = SwarmParams(passive=PassiveParams(cohesion=PASSIVE_COH, separation=PASSIVE_SEP))


def perception(t=0.0, interferers=(), ids=IDS, rel=REL, vel=VEL):
    return Perception(
        time=t,
        neighbor_ids=np.asarray(ids),
        neighbor_positions=np.asarray(rel, dtype=float).reshape(-1, 3),
        interferer_positions=np.asarray(interferers, dtype=float).reshape(-1, 3),
        neighbor_velocities=None if vel is None else np.asarray(vel, dtype=float),
    )


def test_normal_mode_forces():
    ctl = SwarmController(0)
    out = ctl.step(ODO, perception(), [])
    p = ctl.params
    assert out.mode == Mode.NORMAL
    assert set(out.terms) == {"cohesion", "separation", "alignment"}
    np.testing.assert_allclose(out.terms["cohesion"], forces.cohesion_force(REL, p))
    np.testing.assert_allclose(out.terms["separation"], forces.separation_force(REL, p))
    np.testing.assert_allclose(out.terms["alignment"], forces.alignment_force(VEL, p))
    for term in out.terms.values():
        assert np.linalg.norm(term) > 0  # every term actually contributes here


def test_active_mode_adds_escape_with_normal_sets():
    ctl = SwarmController(0, DISTINCT)
    intr = np.array([[0.0, 0.0, -5.0]])
    out = ctl.step(ODO, perception(interferers=intr), [])
    assert out.mode == Mode.ACTIVE
    assert set(out.terms) == {"cohesion", "separation", "alignment", "escape"}
    np.testing.assert_allclose(out.terms["escape"], forces.escape_force(intr, DISTINCT))
    assert out.terms["escape"][2] > 0  # away from the interferer below
    # Active mode uses the Normal cohesion/separation (NOTES point 4)
    np.testing.assert_allclose(out.terms["cohesion"], forces.cohesion_force(REL, DISTINCT))
    np.testing.assert_allclose(out.terms["separation"], forces.separation_force(REL, DISTINCT))
    assert out.messages == (Message(0, 0, 0.0, True),)


def test_passive_mode_adds_following_and_uses_passive_sets():
    ctl = SwarmController(0, DISTINCT)
    out = ctl.step(ODO, perception(), [Message(1, 4, 0.0, True)])
    assert out.mode == Mode.PASSIVE
    assert set(out.terms) == {"cohesion", "separation", "alignment", "following"}
    coh = forces.cohesion_force(REL, DISTINCT, PASSIVE_COH)
    sep = forces.separation_force(REL, DISTINCT, PASSIVE_SEP)
    np.testing.assert_allclose(out.terms["cohesion"], coh)
    np.testing.assert_allclose(out.terms["separation"], sep)
    np.testing.assert_allclose(out.terms["following"], forces.following_force(VEL, DISTINCT))
    np.testing.assert_allclose(out.terms["alignment"], forces.alignment_force(VEL, DISTINCT))
    # the passive sets make a difference: the Normal ones would give other terms
    assert not np.allclose(coh, forces.cohesion_force(REL, DISTINCT))
    assert not np.allclose(sep, forces.separation_force(REL, DISTINCT))
    assert out.messages == (Message(0, 4, 0.0, True),)  # forwarded


def test_passive_with_gain_one_uses_normal_sets():
    ctl = SwarmController(0, SwarmParams.from_dict({"passive": {"gain": 1.0}}))
    out = ctl.step(ODO, perception(), [Message(1, 4, 0.0, True)])
    assert out.mode == Mode.PASSIVE
    np.testing.assert_allclose(out.terms["cohesion"], forces.cohesion_force(REL, ctl.params))


@pytest.mark.parametrize(
    ("interferers", "inbox", "mode"),
    [
        ((), [], Mode.NORMAL),
        ([[4.0, 3.0, 0.0]], [], Mode.ACTIVE),
        ((), [Message(1, 4, 0.0, True)], Mode.PASSIVE),
    ],
)
def test_desired_position_is_law_of_total_force(interferers, inbox, mode):
    params = SwarmParams(k_pa=1.7)
    ctl = SwarmController(0, params, ControllerConfig(control_period=0.25))
    out = ctl.step(ODO, perception(interferers=interferers), inbox)
    assert out.mode == mode
    total = np.sum(list(out.terms.values()), axis=0)
    np.testing.assert_allclose(out.force, total)
    expected = forces.desired_position(ODO.position, ODO.velocity, total, 0.25, params)
    np.testing.assert_allclose(out.desired_position, expected)
    assert out.desired_position.shape == (3,)


def test_neighbours_beyond_radius_ignored():
    far = np.array([[0.0, 0.0, 8.5]])  # p_C = 7.5: it would attract if counted
    assert forces.cohesion_magnitude(8.5, SwarmParams()) > 0
    base = SwarmController(0).step(ODO, perception(), [])
    ctl = SwarmController(0)
    out = ctl.step(
        ODO,
        perception(
            ids=[1, 2, 3], rel=np.vstack([REL, far]), vel=np.vstack([VEL, [[5.0, 5.0, 5.0]]])
        ),
        [],
    )
    for key in base.terms:
        np.testing.assert_allclose(out.terms[key], base.terms[key])
    np.testing.assert_allclose(out.desired_position, base.desired_position)


def test_neighbour_at_radius_counted():
    rel = np.array([[0.0, 8.0, 0.0]])
    out = SwarmController(0).step(ODO, perception(ids=[1], rel=rel, vel=[[0.0, 0.0, 0.0]]), [])
    np.testing.assert_allclose(out.terms["cohesion"], forces.cohesion_force(rel, SwarmParams()))
    assert out.terms["cohesion"][1] > 0


def test_radius_configurable():
    params = SwarmParams(neighbor_radius=5.0)
    out = SwarmController(0, params).step(ODO, perception(), [])
    # only the neighbour at 1.5 m is inside 5 m
    np.testing.assert_allclose(out.terms["cohesion"], 0.0)
    np.testing.assert_allclose(out.terms["separation"], forces.separation_force(REL[1:], params))
    np.testing.assert_allclose(out.terms["alignment"], forces.alignment_force(VEL[1:], params))


def test_evasion_off_stays_normal_and_silent():
    ctl = SwarmController(0, config=ControllerConfig(evasion=False))
    for k in range(25):
        out = ctl.step(
            ODO, perception(t=k * 0.1, interferers=[[3.0, 0, 0]]), [Message(1, 4, k * 0.1, True)]
        )
        assert out.mode == Mode.NORMAL
        assert out.messages == ()
        assert set(out.terms) == {"cohesion", "separation", "alignment"}
    assert ctl.mode == Mode.NORMAL


def test_no_neighbours_no_interferers_zero_force():
    out = SwarmController(0).step(ODO, perception(ids=[], rel=np.zeros((0, 3)), vel=None), [])
    np.testing.assert_array_equal(out.force, np.zeros(3))
    np.testing.assert_allclose(out.desired_position, ODO.position + ODO.velocity * 0.1)


def test_interferer_as_obstacle_in_separation():
    obstacle = SeparationParams(d_max=6.0, d_s=2.0, k1=3.0, k2=20.0)
    config = ControllerConfig(
        evasion=False, interferer_as_obstacle=True, obstacle_separation=obstacle
    )
    ctl = SwarmController(0, config=config)
    intr = np.array([[0.0, -4.0, 0.0]])  # p_S = 3: zero with the agents' set, not the obstacle's
    out = ctl.step(ODO, perception(interferers=intr), [])
    p = ctl.params
    assert forces.separation_magnitude(4.0, p) == 0.0
    kappa_obs = float(forces.separation_magnitude(4.0, p, obstacle))
    assert kappa_obs == pytest.approx(3.0 * (3.0 - 6.0) ** 2)
    kappas = forces.separation_magnitude(np.linalg.norm(REL, axis=1), p)
    # F_S = -1/n sum kappa_i u_i with the obstacle among the n = 3 rows
    expected = -(kappas[0] * np.array([1, 0, 0]) + kappas[1] * np.array([0, 1, 0])) / 3
    expected += -kappa_obs * np.array([0, -1, 0]) / 3
    np.testing.assert_allclose(out.terms["separation"], expected)
    assert "escape" not in out.terms
    assert out.mode == Mode.NORMAL


def test_interferer_as_obstacle_default_set_is_agents_own():
    config = ControllerConfig(evasion=False, interferer_as_obstacle=True)
    ctl = SwarmController(0, config=config)
    intr = np.array([[0.0, 0.0, 2.0]])
    out = ctl.step(ODO, perception(interferers=intr), [])
    rel = np.vstack([REL, intr])
    np.testing.assert_allclose(out.terms["separation"], forces.separation_force(rel, ctl.params))


def test_interferer_not_obstacle_by_default():
    ctl = SwarmController(0, config=ControllerConfig(evasion=False))
    out = ctl.step(ODO, perception(interferers=[[0.0, 0.0, 2.0]]), [])
    np.testing.assert_allclose(out.terms["separation"], forces.separation_force(REL, ctl.params))


def test_messages_of_controller_follow_protocol():
    ctl = SwarmController(5)
    out = ctl.step(ODO, perception(t=0.0), [])
    assert out.messages == (Message(5, 5, 0.0, False),)  # heartbeat
    out = ctl.step(ODO, perception(t=0.1, interferers=[[7.0, 0, 0]]), [])
    assert out.mode == Mode.ACTIVE
    assert out.messages == (Message(5, 5, 0.1, True),)
    out = ctl.step(ODO, perception(t=0.2, interferers=[[9.0, 0, 0]]), [])  # hysteresis
    assert out.mode == Mode.ACTIVE
    assert out.messages == ()
    out = ctl.step(ODO, perception(t=0.3, interferers=[[12.0, 0, 0]]), [])
    assert out.mode == Mode.NORMAL
    assert out.messages == (Message(5, 5, 0.3, False),)
    assert "escape" not in out.terms


def test_mode_forces_empty_inputs():
    p = SwarmParams()
    empty = np.zeros((0, 3))
    for mode in Mode:
        terms = mode_forces(mode, p, empty, empty, empty)
        assert all(np.array_equal(v, np.zeros(3)) for v in terms.values())


# --------------------------------------------------------------------------------------------
# neighbour velocities


def run_moving_neighbour(ctl, v_own, v_nb, steps, start=0.0, p_own0=None, p_nb0=None):
    p_own0 = np.zeros(3) if p_own0 is None else p_own0
    p_nb0 = np.array([5.0, 0.0, 0.0]) if p_nb0 is None else p_nb0
    out = None
    for k in range(steps):
        t = start + k * 0.1
        own = p_own0 + v_own * t
        rel = (p_nb0 + v_nb * t) - own  # p_ji = p_i - p_j
        out = ctl.step(Odometry(own, v_own), perception(t=t, ids=[9], rel=rel, vel=None), [])
    return out


@settings(max_examples=40, deadline=None)
@given(
    v_own=arrays(np.float64, (3,), elements=st.floats(-2, 2)),
    v_rel=arrays(np.float64, (3,), elements=st.floats(-1, 1)),
)
def test_estimated_absolute_velocity_converges(v_own, v_rel):
    ctl = SwarmController(0)
    v_nb = v_own + v_rel
    # starts 1 m away; after 3 s at most 1 + 3 sqrt(3) m: always inside r_B
    out = run_moving_neighbour(ctl, v_own, v_nb, 31, p_nb0=np.array([0.0, 1.0, 0.0]))
    # one neighbour: F_A = k_A v_i with the estimated absolute velocity
    v_est = out.terms["alignment"] / ctl.params.alignment.k
    np.testing.assert_allclose(v_est, v_nb, atol=1e-2)


def test_estimated_velocity_first_step_is_own_velocity():
    ctl = SwarmController(0)
    v_own = np.array([1.0, 0.5, 0.0])
    out = run_moving_neighbour(ctl, v_own, np.array([-1.0, 0.0, 0.0]), 1)
    # a new track has relative velocity 0: absolute estimate = own velocity
    np.testing.assert_allclose(out.terms["alignment"], ctl.params.alignment.k * v_own)


def test_stale_track_dropped():
    ctl = SwarmController(0)
    v = np.array([1.0, 0.0, 0.0])
    run_moving_neighbour(ctl, np.zeros(3), v, 20)  # seen until 1.9 s
    assert ctl.estimator.tracked_ids.tolist() == [9]
    ctl.step(ODO, perception(t=5.0, ids=[], rel=np.zeros((0, 3)), vel=None), [])  # 3.1 s later
    assert ctl.estimator.tracked_ids.tolist() == []
    # seen again: fresh track, relative velocity back to the prior 0
    out = run_moving_neighbour(ctl, np.zeros(3), v, 1, start=5.1)
    np.testing.assert_allclose(out.terms["alignment"], 0.0)


def test_track_timeout_from_config():
    config = ControllerConfig(estimator=EstimatorParams(track_timeout=0.5))
    ctl = SwarmController(0, config=config)
    run_moving_neighbour(ctl, np.zeros(3), np.array([1.0, 0, 0]), 10)  # until 0.9 s
    ctl.step(ODO, perception(t=1.5, ids=[], rel=np.zeros((0, 3)), vel=None), [])
    assert ctl.estimator.tracked_ids.tolist() == []


def test_far_neighbours_tracked_but_not_in_forces():
    ctl = SwarmController(0)
    rel = np.array([[0.0, 9.0, 0.0], [2.5, 0.0, 0.0]])
    out = ctl.step(ODO, perception(ids=[3, 4], rel=rel, vel=None), [])
    assert sorted(ctl.estimator.tracked_ids.tolist()) == [3, 4]
    np.testing.assert_allclose(out.terms["cohesion"], forces.cohesion_force(rel[1:], ctl.params))


def test_given_velocities_used_as_is():
    ctl = SwarmController(0, DISTINCT)
    vel = np.array([[3.0, 0.0, 0.0], [0.0, -1.0, 2.0]])
    for k in range(3):  # a moving relative position must not alter the given velocities
        rel = REL + k * np.array([0.5, 0.0, 0.0])
        out = ctl.step(ODO, perception(t=0.1 * k, rel=rel, vel=vel), [Message(1, 4, 0.0, True)])
        np.testing.assert_allclose(out.terms["alignment"], 0.1 * vel.mean(axis=0))
        np.testing.assert_allclose(out.terms["following"], forces.following_force(vel, DISTINCT))
    assert ctl.estimator.tracked_ids.tolist() == []  # the filter was not used
