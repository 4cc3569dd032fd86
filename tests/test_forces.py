"""Magnitude functions and force vectors of shoal.onboard.forces against the paper's equations.

Distances given to the magnitude functions are raw centre-to-centre distances ``||p_ji||``;
the break points of the paper's piecewise functions, stated on ``p = ||p|| - l``, therefore sit
at ``l + d`` in raw distance (NOTES point 1).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from shoal.onboard import forces
from shoal.onboard.params import (
    CohesionParams,
    EscapeParams,
    FollowingParams,
    SeparationParams,
    SwarmParams,
)

# The paper's starting values (docs/parameters.md): hand-computed values below use them.
P = SwarmParams.from_dict(
    {
        "cohesion": {"d_min": 2.0, "d_c": 3.0, "k1": 0.05, "k2": 0.10, "k3": 1.0},
        "separation": {"d_max": 2.0, "d_s": 1.0, "k1": 15.0, "k2": 60.0},
        "escape": {"d_e1": 8.0, "d_e2": 10.0, "k": 11.0},
    }
)
L = P.safety_distance  # 1.0
LMIN = P.min_gap  # 0.2

SETTINGS = settings(max_examples=150, deadline=None)


def mag(fn, d, params=P, **kw):
    """Scalar value of a magnitude function at raw distance ``d``."""
    return float(fn(np.float64(d), params, **kw))


def slope(fn, x, side, h=1e-6, params=P, **kw):
    """One-sided finite-difference derivative of a magnitude function at ``x``."""
    if side < 0:
        return (mag(fn, x, params, **kw) - mag(fn, x - h, params, **kw)) / h
    return (mag(fn, x + h, params, **kw) - mag(fn, x, params, **kw)) / h


# --------------------------------------------------------------------------------------------
# strategies of valid parameter sets


@st.composite
def cohesion_sets(draw, smooth=False):
    d_min = draw(st.floats(0.0, 5.0))
    d_c = d_min + draw(st.floats(0.2, 5.0))
    k1 = draw(st.floats(0.01, 2.0))
    k3 = draw(st.floats(0.2, 5.0))
    k2 = 2 * k1 * (d_c - d_min) / k3 if smooth else draw(st.floats(0.0, 5.0))
    return CohesionParams(d_min=d_min, d_c=d_c, k1=k1, k2=k2, k3=k3)


@st.composite
def separation_sets(draw, smooth=False):
    d_s = draw(st.floats(0.3, 3.0))
    d_max = d_s + draw(st.floats(0.2, 4.0))
    k1 = draw(st.floats(0.1, 30.0))
    k2 = 4 * k1 * (d_max - d_s) * d_s**1.5 if smooth else draw(st.floats(0.0, 100.0))
    return SeparationParams(d_max=d_max, d_s=d_s, k1=k1, k2=k2)


@st.composite
def swarm_sets(draw):
    """Whole parameter sets with random geometry (l, l_min) and force sections."""
    return SwarmParams(
        safety_distance=draw(st.floats(0.0, 2.0)),
        min_gap=draw(st.floats(0.05, 1.0)),
        cohesion=draw(cohesion_sets()),
        separation=draw(separation_sets()),
        escape=EscapeParams(
            d_e1=(e1 := draw(st.floats(1.0, 10.0))),
            d_e2=e1 + draw(st.floats(0.5, 5.0)),
            k=draw(st.floats(0.0, 30.0)),
        ),
        following=FollowingParams(
            k=draw(st.floats(0.0, 3.0)),
            k_v=draw(st.floats(0.0, 3.0)),
            d=draw(st.floats(1.0, 3.0)),
        ),
    )


distances = st.floats(0.0, 30.0)


# --------------------------------------------------------------------------------------------
# cohesion epsilon_i


def test_cohesion_zero_up_to_d_min():
    c = P.cohesion
    d = np.linspace(0.0, L + c.d_min, 50)
    np.testing.assert_array_equal(forces.cohesion_magnitude(d, P), 0.0)


def test_cohesion_starts_right_after_d_min():
    for eps in (1e-3, 1e-2, 0.1):
        value = mag(forces.cohesion_magnitude, L + P.cohesion.d_min + eps)
        assert value == pytest.approx(0.05 * eps**2, rel=1e-6)


def test_cohesion_hand_values():
    # p_C = 2.5: quadratic branch, 0.05 * 0.5^2
    assert mag(forces.cohesion_magnitude, 3.5) == pytest.approx(0.0125)
    # p_C = 5: logarithmic branch, 0.1 log(1 * (5 - 3) + 1) + 0.05 * 1^2
    assert mag(forces.cohesion_magnitude, 6.0) == pytest.approx(0.1 * math.log(3) + 0.05)
    # exactly at d_C (raw 4): delta_C
    assert mag(forces.cohesion_magnitude, 4.0) == pytest.approx(0.05)


def test_cohesion_section_override_is_used():
    other = CohesionParams(d_min=0.5, d_c=1.5, k1=1.0, k2=2.0, k3=1.0)
    # p_C = 1.0: quadratic branch of the override, 1.0 * 0.5^2; Normal set gives 0
    assert mag(forces.cohesion_magnitude, 2.0, section=other) == pytest.approx(0.25)
    assert mag(forces.cohesion_magnitude, 2.0) == 0.0


@SETTINGS
@given(params=swarm_sets(), d=distances)
def test_cohesion_zero_region_property(params, d):
    value = mag(forces.cohesion_magnitude, d, params)
    above = d - params.safety_distance - params.cohesion.d_min
    if above <= 0:
        assert value == 0.0
    elif above > 1e-6:  # closer to d_min, k1 (p - d_min)^2 may underflow to 0
        assert value > 0.0 or params.cohesion.k1 == 0.0


@SETTINGS
@given(params=swarm_sets())
def test_cohesion_continuous_at_break_points(params):
    c = params.cohesion
    for p_break in (c.d_min, c.d_c):
        x = params.safety_distance + p_break
        left = mag(forces.cohesion_magnitude, x - 1e-9, params)
        right = mag(forces.cohesion_magnitude, x + 1e-9, params)
        at = mag(forces.cohesion_magnitude, x, params)
        assert left == pytest.approx(at, abs=1e-6)
        assert right == pytest.approx(at, abs=1e-6)


def test_cohesion_value_at_d_c_is_delta():
    c = P.cohesion
    assert mag(forces.cohesion_magnitude, L + c.d_c) == pytest.approx(c.delta)
    assert c.delta == pytest.approx(c.k1 * (c.d_c - c.d_min) ** 2)


@SETTINGS
@given(c=cohesion_sets(smooth=True), safety=st.floats(0.0, 2.0))
def test_cohesion_smooth_join_at_d_c(c, safety):
    params = SwarmParams(safety_distance=safety, cohesion=c)
    x = safety + c.d_c
    left = slope(forces.cohesion_magnitude, x, -1, params=params)
    right = slope(forces.cohesion_magnitude, x, +1, params=params)
    expected = 2 * c.k1 * (c.d_c - c.d_min)
    assert left == pytest.approx(expected, rel=1e-3, abs=1e-5)
    assert right == pytest.approx(expected, rel=1e-3, abs=1e-5)


def test_cohesion_defaults_join_smoothly_and_kink_otherwise():
    x = L + P.cohesion.d_c
    assert slope(forces.cohesion_magnitude, x, -1) == pytest.approx(0.1, rel=1e-4)
    assert slope(forces.cohesion_magnitude, x, +1) == pytest.approx(0.1, rel=1e-4)
    # with k2 off the smooth value the slopes differ: the check above can fail
    kinked = P.model_copy(update={"cohesion": P.cohesion.model_copy(update={"k2": 0.3})})
    left = slope(forces.cohesion_magnitude, x, -1, params=kinked)
    right = slope(forces.cohesion_magnitude, x, +1, params=kinked)
    assert right == pytest.approx(0.3, rel=1e-4)
    assert left != pytest.approx(right, rel=1e-2)


@SETTINGS
@given(params=swarm_sets(), a=distances, b=distances)
def test_cohesion_non_decreasing(params, a, b):
    lo, hi = sorted((a, b))
    assert (
        mag(forces.cohesion_magnitude, lo, params)
        <= mag(forces.cohesion_magnitude, hi, params) + 1e-12
    )


# --------------------------------------------------------------------------------------------
# separation kappa_i


def test_separation_zero_from_d_max():
    s = P.separation
    d = np.linspace(L + s.d_max, 50.0, 50)
    np.testing.assert_array_equal(forces.separation_magnitude(d, P), 0.0)
    assert mag(forces.separation_magnitude, L + s.d_max - 0.01) > 0.0


def test_separation_ends_right_at_d_max():
    for eps in (1e-3, 1e-2, 0.1):
        value = mag(forces.separation_magnitude, L + P.separation.d_max - eps)
        assert value == pytest.approx(15.0 * eps**2, rel=1e-6)


def test_escape_ends_right_at_d_e2():
    for eps in (1e-3, 1e-2, 0.1):
        value = mag(forces.escape_magnitude, L + P.escape.d_e2 - eps)
        assert value == pytest.approx(11.0 * ((10.0 - eps) ** -0.5 - 10.0**-0.5), rel=1e-6)


def test_separation_hand_values():
    # p_S = 1.5: quadratic branch, 15 * (1.5 - 2)^2
    assert mag(forces.separation_magnitude, 2.5) == pytest.approx(3.75)
    # delta_S = 15 (1 - 2)^2 - 60 (1 - 1/sqrt 2)
    delta = 15.0 - 60.0 * (1.0 - 2**-0.5)
    assert P.separation.delta == pytest.approx(delta)
    # p_S = 0.5: steep branch
    expected = 60.0 * (0.5**-0.5 - 2**-0.5) + delta
    assert mag(forces.separation_magnitude, 1.5) == pytest.approx(expected)
    assert expected == pytest.approx(39.8528, abs=1e-3)
    # raw 0.5 <= l + l_min: p_S is clamped to l_min = 0.2
    clamped = 60.0 * (0.2**-0.5 - 2**-0.5) + delta
    assert mag(forces.separation_magnitude, 0.5) == pytest.approx(clamped)


def test_separation_section_override_is_used():
    other = SeparationParams(d_max=4.0, d_s=1.0, k1=1.0, k2=0.0)
    # p_S = 3: zero with the Normal set (d_max = 2), 1 * (3 - 4)^2 with the override
    assert mag(forces.separation_magnitude, 4.0) == 0.0
    assert mag(forces.separation_magnitude, 4.0, section=other) == pytest.approx(1.0)


@SETTINGS
@given(params=swarm_sets(), d=distances)
def test_separation_zero_region_property(params, d):
    gap = d - params.safety_distance if d > params.safety_distance + params.min_gap else None
    p_s = params.min_gap if gap is None else gap
    value = mag(forces.separation_magnitude, d, params)
    if p_s >= params.separation.d_max:
        assert value == 0.0
    elif params.separation.d_max - p_s > 1e-6:  # closer, k1 (p - d_max)^2 may underflow
        assert value > 0.0 or params.separation.k1 == 0.0


@SETTINGS
@given(params=swarm_sets())
def test_separation_continuous_at_break_points(params):
    s = params.separation
    for p_break in (s.d_s, s.d_max):
        x = params.safety_distance + p_break
        if p_break <= params.min_gap:
            continue  # the break point lies inside the clamp: never reached
        at = mag(forces.separation_magnitude, x, params)
        for side in (-1e-9, 1e-9):
            assert mag(forces.separation_magnitude, x + side, params) == pytest.approx(
                at, rel=1e-6, abs=1e-6
            )


@SETTINGS
@given(s=separation_sets(smooth=True), safety=st.floats(0.0, 2.0))
def test_separation_smooth_join_at_d_s(s, safety):
    params = SwarmParams(safety_distance=safety, min_gap=0.1, separation=s)
    x = safety + s.d_s
    left = slope(forces.separation_magnitude, x, -1, params=params)
    right = slope(forces.separation_magnitude, x, +1, params=params)
    expected = 2 * s.k1 * (s.d_s - s.d_max)
    assert left == pytest.approx(expected, rel=1e-3)
    assert right == pytest.approx(expected, rel=1e-3)


def test_separation_defaults_join_smoothly_and_kink_otherwise():
    x = L + P.separation.d_s
    assert slope(forces.separation_magnitude, x, -1) == pytest.approx(-30.0, rel=1e-4)
    assert slope(forces.separation_magnitude, x, +1) == pytest.approx(-30.0, rel=1e-4)
    kinked = P.model_copy(update={"separation": P.separation.model_copy(update={"k2": 20.0})})
    left = slope(forces.separation_magnitude, x, -1, params=kinked)
    right = slope(forces.separation_magnitude, x, +1, params=kinked)
    assert left == pytest.approx(-10.0, rel=1e-4)
    assert right == pytest.approx(-30.0, rel=1e-4)


@SETTINGS
@given(params=swarm_sets(), a=distances, b=distances)
def test_separation_non_increasing(params, a, b):
    lo, hi = sorted((a, b))
    assert (
        mag(forces.separation_magnitude, lo, params)
        >= mag(forces.separation_magnitude, hi, params) - 1e-9
    )


# --------------------------------------------------------------------------------------------
# escape sigma_r


def test_escape_zero_from_d_e2_on_the_clamped_gap():
    e = P.escape
    # zero where p_E >= d_E2, i.e. raw distance >= d_E2 + l (not raw >= d_E2)
    d = np.linspace(L + e.d_e2, 60.0, 50)
    np.testing.assert_array_equal(forces.escape_magnitude(d, P), 0.0)
    assert mag(forces.escape_magnitude, e.d_e2 + 0.5 * L) > 0.0


def test_escape_hand_values():
    # p_E = 4
    assert mag(forces.escape_magnitude, 5.0) == pytest.approx(11.0 * (0.5 - 10**-0.5))
    # clamped: p_E = l_min
    assert mag(forces.escape_magnitude, 0.3) == pytest.approx(11.0 * (0.2**-0.5 - 10**-0.5))


@SETTINGS
@given(params=swarm_sets())
def test_escape_continuous_at_d_e2(params):
    x = params.safety_distance + params.escape.d_e2
    # l + d_E2 - l may round either side of d_E2: the value there is zero up to round-off
    assert mag(forces.escape_magnitude, x, params) == pytest.approx(0.0, abs=1e-12)
    assert mag(forces.escape_magnitude, x + 1e-9, params) == 0.0
    assert mag(forces.escape_magnitude, x - 1e-9, params) == pytest.approx(0.0, abs=1e-6)


@SETTINGS
@given(params=swarm_sets(), a=distances, b=distances)
def test_escape_non_increasing(params, a, b):
    lo, hi = sorted((a, b))
    assert (
        mag(forces.escape_magnitude, lo, params) >= mag(forces.escape_magnitude, hi, params) - 1e-12
    )


# --------------------------------------------------------------------------------------------
# l_min clamp (p_S and p_E); p_C is not clamped


@SETTINGS
@given(params=swarm_sets(), frac=st.floats(0.0, 1.0))
def test_clamp_constant_below_l_plus_l_min(params, frac):
    clamp = params.safety_distance + params.min_gap
    d = frac * clamp
    for fn in (forces.separation_magnitude, forces.escape_magnitude):
        assert mag(fn, d, params) == pytest.approx(mag(fn, clamp, params))
        # continuous when leaving the clamp
        assert mag(fn, clamp + 1e-10, params) == pytest.approx(
            mag(fn, clamp, params), rel=1e-6, abs=1e-9
        )
    assert float(forces.clamped_gap(d, params)) == params.min_gap


def test_clamped_gap_values():
    np.testing.assert_allclose(
        forces.clamped_gap([0.0, 1.1, 1.2, 1.5, 3.0], P), [0.2, 0.2, 0.2, 0.5, 2.0]
    )


# --------------------------------------------------------------------------------------------
# following zeta_i


def test_following_hand_values():
    assert mag(forces.following_magnitude, 0.0) == 0.0
    assert mag(forces.following_magnitude, 1.0) == pytest.approx(0.9 * math.log(2.0))
    custom = SwarmParams(following=FollowingParams(k=2.0, k_v=0.5, d=2.0))
    assert mag(forces.following_magnitude, 4.0, custom) == pytest.approx(2.0 * math.log(4.0))


@SETTINGS
@given(params=swarm_sets(), a=st.floats(0.0, 20.0), b=st.floats(0.0, 20.0))
def test_following_non_negative_and_non_decreasing(params, a, b):
    lo, hi = sorted((a, b))
    zlo = mag(forces.following_magnitude, lo, params)
    assert zlo >= 0.0
    assert zlo <= mag(forces.following_magnitude, hi, params) + 1e-12


# --------------------------------------------------------------------------------------------
# finiteness at distance 0 / speed 0


@SETTINGS
@given(params=swarm_sets())
def test_magnitudes_finite_at_zero(params):
    with np.errstate(all="raise", under="ignore"):
        for fn in (
            forces.cohesion_magnitude,
            forces.separation_magnitude,
            forces.escape_magnitude,
            forces.following_magnitude,
        ):
            values = fn(np.array([0.0, 0.0]), params)
            assert np.all(np.isfinite(values))
            assert np.all(values >= 0.0)
    assert mag(forces.cohesion_magnitude, 0.0, params) == 0.0
    assert mag(forces.following_magnitude, 0.0, params) == pytest.approx(
        params.following.k * math.log(params.following.d)
    )


@SETTINGS
@given(params=swarm_sets(), d=arrays(np.float64, (7,), elements=distances))
def test_magnitudes_vectorised_equal_scalar(params, d):
    for fn in (
        forces.cohesion_magnitude,
        forces.separation_magnitude,
        forces.escape_magnitude,
        forces.following_magnitude,
    ):
        vec = fn(d, params)
        assert vec.shape == d.shape
        np.testing.assert_allclose(vec, [mag(fn, x, params) for x in d], rtol=1e-14, atol=0)


# --------------------------------------------------------------------------------------------
# force vectors


def unit(v):
    return np.asarray(v) / np.linalg.norm(v)


def test_cohesion_points_towards_neighbour():
    rel = np.array([[6.0, 0.0, 0.0]])
    f = forces.cohesion_force(rel, P)
    eps = mag(forces.cohesion_magnitude, 6.0)
    np.testing.assert_allclose(f, [eps, 0.0, 0.0])
    rel = np.array([[0.0, 3.0, 4.0]])  # ||p|| = 5
    np.testing.assert_allclose(
        forces.cohesion_force(rel, P), mag(forces.cohesion_magnitude, 5.0) * unit(rel[0])
    )


def test_separation_and_escape_point_away():
    rel = np.array([[0.0, 1.5, 0.0]])
    f = forces.separation_force(rel, P)
    np.testing.assert_allclose(f, [0.0, -mag(forces.separation_magnitude, 1.5), 0.0])
    assert f[1] < 0.0
    rel = np.array([[3.0, 0.0, -4.0]])
    f = forces.escape_force(rel, P)
    np.testing.assert_allclose(f, -mag(forces.escape_magnitude, 5.0) * unit(rel[0]))
    assert np.dot(f, rel[0]) < 0.0


@SETTINGS
@given(
    v=arrays(np.float64, (3,), elements=st.floats(-10, 10)).filter(
        lambda v: np.linalg.norm(v) > 1e-3
    )
)
def test_direction_property(v):
    rel = v[None, :]
    for fn, sign in (
        (forces.cohesion_force, 1),
        (forces.separation_force, -1),
        (forces.escape_force, -1),
        (forces.following_force, 1),
    ):
        f = fn(rel, P)
        # parallel to rel, with the expected orientation (or zero)
        np.testing.assert_allclose(np.cross(f, v), 0.0, atol=1e-9)
        assert sign * np.dot(f, v) >= 0.0


def test_alignment_is_mean_velocity_times_gain():
    vel = np.array([[1.0, 0.0, 0.0], [0.0, 2.0, 0.0], [0.0, 0.0, -3.0]])
    np.testing.assert_allclose(forces.alignment_force(vel, P), 0.1 * np.array([1, 2, -3]) / 3)


def test_following_direction_and_magnitude():
    vel = np.array([[0.0, 3.0, 0.0]])
    np.testing.assert_allclose(forces.following_force(vel, P), [0.0, 0.9 * math.log(4.0), 0.0])
    # a neighbour at rest adds a zero vector but counts in n
    vel2 = np.vstack([vel, np.zeros((1, 3))])
    np.testing.assert_allclose(forces.following_force(vel2, P), [0.0, 0.45 * math.log(4.0), 0.0])


FORCE_FNS = [
    forces.cohesion_force,
    forces.separation_force,
    forces.escape_force,
    forces.following_force,
    forces.alignment_force,
]


@pytest.mark.parametrize("fn", FORCE_FNS)
def test_two_identical_neighbours_same_as_one(fn):
    one = np.array([[1.7, 0.4, -0.2]])
    np.testing.assert_allclose(fn(np.vstack([one, one]), P), fn(one, P))
    np.testing.assert_allclose(fn(np.vstack([one, one, one]), P), fn(one, P))


@pytest.mark.parametrize(
    ("fn", "near", "far"),
    [
        (forces.cohesion_force, [6.0, 0.0, 0.0], [0.0, 2.0, 0.0]),  # p_C = 1 <= d_min
        (forces.separation_force, [1.5, 0.0, 0.0], [0.0, 10.0, 0.0]),  # p_S >= d_max
        (forces.escape_force, [5.0, 0.0, 0.0], [0.0, 30.0, 0.0]),  # p_E >= d_E2
        (forces.following_force, [2.0, 0.0, 0.0], [0.0, 0.0, 0.0]),  # speed 0
    ],
)
def test_zero_magnitude_neighbour_dilutes_by_n(fn, near, far):
    single = fn(np.array([near]), P)
    assert np.linalg.norm(single) > 0.0
    np.testing.assert_allclose(fn(np.array([near, far]), P), single / 2)
    np.testing.assert_allclose(fn(np.array([near, far, far]), P), single / 3)


@pytest.mark.parametrize("fn", FORCE_FNS)
def test_empty_input_gives_zero_force(fn):
    np.testing.assert_array_equal(fn(np.zeros((0, 3)), P), np.zeros(3))
    np.testing.assert_array_equal(fn(np.zeros(0), P), np.zeros(3))


@pytest.mark.parametrize("fn", FORCE_FNS)
def test_zero_length_rows_finite_and_counted(fn):
    with np.errstate(all="raise", under="ignore"):
        f = fn(np.zeros((2, 3)), P)
    assert np.all(np.isfinite(f))
    np.testing.assert_array_equal(f, np.zeros(3))
    # a zero row still counts in n: it halves the force of a real neighbour
    row = np.array([[1.5, 0.5, 0.0]])
    with np.errstate(all="raise", under="ignore"):
        mixed = fn(np.vstack([row, np.zeros((1, 3))]), P)
    if fn is not forces.alignment_force:
        np.testing.assert_allclose(mixed, fn(row, P) / 2)


def test_bad_shape_rejected():
    with pytest.raises(ValueError, match=r"\(P, 3\)"):
        forces.cohesion_force(np.zeros((2, 2)), P)
    with pytest.raises(ValueError, match="n_agents"):
        forces.radial_mean(np.ones((1, 3)), np.ones(1), owner=np.zeros(1, dtype=np.intp))


@st.composite
def pair_sets(draw):
    n_agents = draw(st.integers(1, 6))
    n_rows = draw(st.integers(0, 20))
    owner = np.array(
        draw(st.lists(st.integers(0, n_agents - 1), min_size=n_rows, max_size=n_rows)),
        dtype=np.intp,
    )
    rel = draw(arrays(np.float64, (n_rows, 3), elements=st.floats(-12.0, 12.0)))
    if n_rows and draw(st.booleans()):
        rel[draw(st.integers(0, n_rows - 1))] = 0.0  # a zero-length row
    return n_agents, owner, rel


@settings(max_examples=100, deadline=None)
@given(data=pair_sets(), params=swarm_sets())
def test_batch_equals_per_agent(data, params):
    n_agents, owner, rel = data
    for fn in FORCE_FNS:
        batch = fn(rel, params, owner=owner, n_agents=n_agents)
        assert batch.shape == (n_agents, 3)
        assert np.all(np.isfinite(batch))
        for agent in range(n_agents):
            single = fn(rel[owner == agent], params)
            np.testing.assert_allclose(batch[agent], single, rtol=1e-12, atol=1e-12)


def test_batch_section_override():
    rel = np.array([[1.5, 0, 0], [0, 2.5, 0], [0, 0, 4.0]])
    owner = np.array([0, 0, 1], dtype=np.intp)
    sec = SeparationParams(d_max=4.0, d_s=1.0, k1=2.0, k2=0.0)
    batch = forces.separation_force(rel, P, sec, owner=owner, n_agents=3)
    np.testing.assert_allclose(batch[0], forces.separation_force(rel[:2], P, sec))
    np.testing.assert_allclose(batch[1], forces.separation_force(rel[2:], P, sec))
    np.testing.assert_array_equal(batch[2], 0.0)  # no rows


# --------------------------------------------------------------------------------------------
# desired position


def test_desired_position_single():
    params = SwarmParams(k_pa=2.0)
    p = np.array([1.0, 2.0, 3.0])
    v = np.array([0.5, -1.0, 0.0])
    f = np.array([1.0, 0.0, -4.0])
    dt = 0.1
    out = forces.desired_position(p, v, f, dt, params)
    assert out.shape == (3,)
    np.testing.assert_allclose(out, p + v * dt + 0.5 * 2.0 * f * dt**2)
    np.testing.assert_allclose(out, [1.06, 1.9, 2.96])


@SETTINGS
@given(
    n=st.integers(1, 8),
    dt=st.floats(0.01, 1.0),
    k_pa=st.floats(0.1, 5.0),
    seed=st.integers(0, 2**32 - 1),
)
def test_desired_position_batch(n, dt, k_pa, seed):
    rng = np.random.default_rng(seed)
    params = SwarmParams(k_pa=k_pa)
    p, v, f = (rng.normal(size=(n, 3)) for _ in range(3))
    out = forces.desired_position(p, v, f, dt, params)
    assert out.shape == (n, 3)
    np.testing.assert_allclose(out, p + v * dt + 0.5 * k_pa * f * dt**2)
    for i in range(n):
        np.testing.assert_allclose(out[i], forces.desired_position(p[i], v[i], f[i], dt, params))


def test_desired_position_zero_force_is_linear_motion():
    out = forces.desired_position([0, 0, 0], [2.0, 0, 0], [0, 0, 0], 0.5, P)
    np.testing.assert_allclose(out, [1.0, 0.0, 0.0])


@pytest.mark.parametrize("passive", [False, True])
def test_batch_kernel_exact_at_break_points(passive):
    """The batch force kernel (block form: its magnitudes from the pieces of
    ``cohesion_eps``/``separation_kappa``, the log and ``p^-1/2`` branches apart) gives
    bit for bit the scalar functions' forces, at and around every break point."""
    from shoal.onboard.batch.forces import force_options, force_params, mode_forces, plain_sets
    from shoal.onboard.controller import ControllerConfig
    from shoal.onboard.equations import norm3

    params = P
    coh = params.passive_cohesion if passive else params.cohesion
    sep = params.passive_separation if passive else params.separation
    breaks = [0.0, L, L + LMIN, L + coh.d_min, L + coh.d_c, L + sep.d_s, L + sep.d_max]
    breaks.append(params.neighbor_radius)
    d = np.array([x for b in breaks for x in (np.nextafter(b, -1.0), b, np.nextafter(b, 9.0))])
    d = np.concatenate([d[d >= 0.0], np.linspace(0.0, params.neighbor_radius + 1.0, 301)])
    rng = np.random.default_rng(5)
    u = rng.normal(size=(d.size, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    rel = np.ascontiguousarray(u * d[:, None])
    rel[: d.size // 4] = 0.0  # on an axis: the norm is the distance exactly
    rel[: d.size // 4, 0] = d[: d.size // 4]
    n = d.size  # one agent per row
    o_start = np.arange(n + 1, dtype=np.int64)
    modes = np.full(n, 2 if passive else 0, dtype=np.int8)
    zeros = np.zeros((n, 3))
    prm, sets = force_params(params, ControllerConfig())
    none = np.zeros((0, 3))
    args = (
        zeros, zeros, modes, o_start, rel, np.zeros((n, 3)), False,
        np.zeros(n + 1, dtype=np.int64), none, *plain_sets(prm, sets), False, 0.1, 0.5, 0.01,
    )  # fmt: skip
    options = force_options(ControllerConfig(), params.k_pa)
    total, _ = mode_forces.serial(*args, 1, *options)
    for parts in (2, 3, 1000):  # runs of blocks (one a thread): the same bits however split
        assert np.array_equal(mode_forces.serial(*args, parts, *options)[0], total)
    norm = np.array([norm3(*r) for r in rel])
    eps = forces.cohesion_magnitude(norm, params, coh)
    kap = forces.separation_magnitude(norm, params, sep)
    safe = np.where(norm > 0, norm, 1.0)
    c = rel * np.where(norm > 0, eps / safe, 0.0)[:, None]  # _radial_scaled
    s = rel * np.where(norm > 0, kap / safe, 0.0)[:, None]
    k_a = params.alignment.k
    expected = (c + k_a * (0.0 / 1.0)) + -s
    expected[norm > params.neighbor_radius] = 0.0
    assert np.array_equal(total, expected)
    assert np.array_equal(np.signbit(total), np.signbit(expected))
