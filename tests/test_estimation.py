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


# -- the outlier gate (gate, min_dt) -----------------------------------------------------------


def _settled(params: EstimatorParams, steps: int = 40) -> tuple[NeighborVelocityEstimator, float]:
    """A filter of neighbour 1 at rest 3 m away, measured with noise, for ``steps`` steps."""
    est = NeighborVelocityEstimator(params)
    rng = np.random.default_rng(3)
    t = 0.0
    for _ in range(steps):
        est.update(t, np.array([1]), np.array([[3.0, 0, 0]]) + rng.normal(0, 0.05, (1, 3)))
        t = round(t + 0.1, 9)
    return est, t


@pytest.mark.parametrize(
    ("reading", "dt", "passes"),
    [
        ((1e5, 0.0, 0.0), 0.1, False),  # plausible (below the reading limit), not true
        ((3.0 + 2.0, 0.0, 0.0), 0.1, False),  # 2 m off in 0.1 s: 20 m/s
        ((3.05, 0.02, 0.0), 0.1, True),  # the measurement noise
        ((3.0, 0.0, 0.0), 1e-10, False),  # below min_dt
    ],
)
def test_the_gate_drops_an_outlier_and_leaves_its_track(reading, dt, passes):
    params = EstimatorParams(gate=16.27, min_dt=0.01)
    est, t = _settled(params)
    before = (est._pos.copy(), est._vel.copy(), est._cov.copy(), est._seen.copy())
    vel, ok = est.filter(t - 0.1 + dt, np.array([1, 2]), np.array([reading, (0, 3.0, 0)]))
    assert ok.tolist() == [passes, True]  # neighbour 2 is new: never gated
    assert est.gated == (0 if passes else 1)
    if not passes:
        for a, b in zip(before, (est._pos, est._vel, est._cov, est._seen), strict=True):
            np.testing.assert_array_equal(a[:1], b[:1])  # its track as it was
        assert (vel[0] == 0).all()
        assert np.abs(est._vel[0]).max() < 0.5  # the estimate kept, not 1e5 m/0.1 s


def test_a_track_gated_throughout_times_out_and_starts_again():
    params = EstimatorParams(gate=16.27, track_timeout=1.0)
    est, t = _settled(params, steps=10)
    for k in range(12):  # the neighbour is now measured 20 m away: a track swap
        _, ok = est.filter(t + 0.1 * k, np.array([1]), np.array([[23.0, 0, 0]]))
        if not ok[0]:
            continue
        break
    assert ok[0] and est.gated == 10  # after the timeout, a new track at the new reading
    np.testing.assert_array_equal(est._pos[0], [23.0, 0, 0])


def test_the_gate_off_is_the_filter_as_it_was():
    plain, _ = _settled(EstimatorParams())
    wide, _ = _settled(EstimatorParams(gate=1e6))  # on, but passing everything
    for a, b in ((plain._pos, wide._pos), (plain._vel, wide._vel), (plain._cov, wide._cov)):
        np.testing.assert_array_equal(a, b)
    assert plain.gated == wide.gated == 0


@pytest.mark.parametrize("field", [{"gate": 0.0}, {"gate": -1.0}, {"min_dt": -0.1},
                                   {"gate": float("nan")}, {"min_dt": True}])
def test_the_gate_options_are_validated(field):
    from pydantic import ValidationError

    with pytest.raises(ValidationError, match=next(iter(field))):
        EstimatorParams(**field)
