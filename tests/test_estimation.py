"""Neighbour velocity estimation: per-neighbour constant-velocity Kalman filters."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from shoal.onboard.estimation import EstimatorParams, NeighborVelocityEstimator, kf_predict_update

DT = 0.1


def observe_constant(est, v_rel, p0, n, start=0.0, ident=7, noise=0.0, rng=None):
    """Feed ``n`` observations every 0.1 s of one neighbour at constant relative velocity."""
    out = None
    for k in range(n):
        t = start + k * DT
        z = p0 + v_rel * t
        if noise:
            z = z + rng.normal(scale=noise, size=3)
        out = est.update(t, np.array([ident]), z[None, :])
    return out


def test_first_observation_gives_zero_relative_velocity():
    est = NeighborVelocityEstimator()
    out = est.update(0.0, np.array([3]), np.array([[1.0, 2.0, 3.0]]))
    np.testing.assert_array_equal(out, np.zeros((1, 3)))
    assert est.tracked_ids.tolist() == [3]


def test_constant_velocity_converges():
    est = NeighborVelocityEstimator()
    v_rel = np.array([0.8, -0.5, 0.1])
    out = observe_constant(est, v_rel, np.array([3.0, 1.0, 0.0]), 50)
    np.testing.assert_allclose(out[0], v_rel, atol=1e-3)


def test_constant_velocity_converges_with_noise():
    # low process noise: the filter trusts the constant-velocity model and averages the noise
    rng = np.random.default_rng(1)
    est = NeighborVelocityEstimator(EstimatorParams(process_noise=0.05))
    v_rel = np.array([1.5, 0.0, -0.3])
    errors = []
    for k in range(150):
        t = k * DT
        z = np.array([2.0, -1.0, 0.5]) + v_rel * t + rng.normal(scale=0.05, size=3)
        errors.append(np.linalg.norm(est.update(t, np.array([1]), z[None, :])[0] - v_rel))
    assert np.mean(errors[-50:]) < 0.15
    assert np.mean(errors[-50:]) < 0.2 * errors[1]


def test_error_decreases_over_time():
    est = NeighborVelocityEstimator()
    v_rel = np.array([2.0, 0.0, 0.0])
    errs = []
    for k in range(30):
        t = k * DT
        out = est.update(t, np.array([1]), (v_rel * t)[None, :])
        errs.append(np.linalg.norm(out[0] - v_rel))
    assert errs[0] == pytest.approx(2.0)
    assert errs[5] < errs[1] < errs[0]
    assert errs[-1] < 1e-2


def test_several_neighbours_in_any_order():
    est = NeighborVelocityEstimator()
    va, vb = np.array([1.0, 0.0, 0.0]), np.array([0.0, -2.0, 0.5])
    for k in range(60):
        t = k * DT
        ids = np.array([1, 2]) if k % 2 == 0 else np.array([2, 1])
        rel = {1: va * t, 2: np.array([5.0, 5.0, 0.0]) + vb * t}
        out = est.update(t, ids, np.stack([rel[int(i)] for i in ids]))
    assert ids.tolist() == [2, 1]
    np.testing.assert_allclose(out[0], vb, atol=1e-3)
    np.testing.assert_allclose(out[1], va, atol=1e-3)


def test_track_dropped_after_timeout():
    est = NeighborVelocityEstimator()  # track_timeout 3 s
    v_rel = np.array([1.0, 0.0, 0.0])
    observe_constant(est, v_rel, np.zeros(3), 30)  # last seen at 2.9 s
    # another neighbour keeps the estimator busy; neighbour 7 is unseen for 3.1 s
    est.update(6.0, np.array([8]), np.zeros((1, 3)))
    assert est.tracked_ids.tolist() == [8]
    # seen again: a new track, prior relative velocity 0
    out = est.update(6.1, np.array([7]), (v_rel * 6.1)[None, :])
    np.testing.assert_array_equal(out, np.zeros((1, 3)))


def test_track_kept_within_timeout():
    est = NeighborVelocityEstimator()
    v_rel = np.array([1.0, 0.0, 0.0])
    observe_constant(est, v_rel, np.zeros(3), 30)  # last seen at 2.9 s
    out = est.update(5.8, np.array([7]), (v_rel * 5.8)[None, :])  # 2.9 s unseen
    assert est.tracked_ids.tolist() == [7]
    np.testing.assert_allclose(out[0], v_rel, atol=1e-2)


def test_timeout_configurable():
    est = NeighborVelocityEstimator(EstimatorParams(track_timeout=0.5))
    observe_constant(est, np.array([1.0, 0, 0]), np.zeros(3), 10)  # last 0.9 s
    est.update(1.5, np.zeros(0, dtype=np.int64), np.zeros((0, 3)))
    assert est.tracked_ids.tolist() == []


def test_empty_update():
    est = NeighborVelocityEstimator()
    out = est.update(0.0, np.zeros(0, dtype=np.int64), np.zeros((0, 3)))
    assert out.shape == (0, 3)


@settings(max_examples=60, deadline=None)
@given(
    v=arrays(np.float64, (3,), elements=st.floats(-5, 5)),
    p0=arrays(np.float64, (3,), elements=st.floats(-8, 8)),
)
def test_constant_velocity_converges_property(v, p0):
    est = NeighborVelocityEstimator()
    out = observe_constant(est, v, p0, 60)
    np.testing.assert_allclose(out[0], v, atol=1e-3 * (1 + np.abs(v).max()))


def test_kf_predict_update_matches_matrix_form():
    rng = np.random.default_rng(0)
    pos, vel, z = rng.normal(size=(3, 2, 3))
    cov = np.array([[0.3, 0.1, 1.0], [0.05, -0.02, 0.4]])
    dt = np.array([0.1, 0.4])
    q, r = 2.0, 0.1
    pos_n, vel_n, cov_n = kf_predict_update(pos, vel, cov, dt, z, q, r)
    for k in range(2):
        d = dt[k]
        f = np.array([[1, d], [0, 1]])
        qm = q * np.array([[d**3 / 3, d**2 / 2], [d**2 / 2, d]])
        p = np.array([[cov[k, 0], cov[k, 1]], [cov[k, 1], cov[k, 2]]])
        pp = f @ p @ f.T + qm
        h = np.array([[1.0, 0.0]])
        gain = pp @ h.T / (h @ pp @ h.T + r * r)
        p_new = (np.eye(2) - gain @ h) @ pp
        np.testing.assert_allclose(cov_n[k], [p_new[0, 0], p_new[0, 1], p_new[1, 1]])
        for axis in range(3):
            x = f @ np.array([pos[k, axis], vel[k, axis]])
            x = x + gain[:, 0] * (z[k, axis] - x[0])
            np.testing.assert_allclose([pos_n[k, axis], vel_n[k, axis]], x)
