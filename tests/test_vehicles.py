"""Vehicle models: limits, exact reach of the ideal model, damping of the tracker, shapes,
and the plug-in point (a model registered from a test, the tagged configuration)."""

from __future__ import annotations

import itertools
from importlib.resources import files
from typing import Literal, Self

import numpy as np
import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st
from pydantic import Field, ValidationError, model_validator

from shoal.onboard.params import ParamsError
from shoal.sim.scenario import Scenario, SwarmConfig, load_scenario
from shoal.sim.simulate import run
from shoal.world.vehicles import (
    VEHICLES,
    IdealConfig,
    IdealVehicle,
    TrackerConfig,
    TrackerVehicle,
    Vehicle,
    VehicleLimits,
    VehicleState,
    clamp_norm,
    make_vehicle,
    register_vehicle,
)
from shoal.world.vehicles.vehicle_template import TemplateConfig, TemplateVehicle

T = 0.1  # control period, s
DT = 0.01  # physics step, s
SUB = round(T / DT)
TOL = 1e-9


def config(model, **settings):
    """The validated configuration of ``model`` with ``settings`` (as from a scenario)."""
    return VEHICLES.validate({"model": model, **settings})


@pytest.fixture(scope="module", autouse=True)
def template_registered():
    # the template is not registered (scenarios cannot name it); its checks here need it
    VEHICLES.register(TemplateVehicle)
    yield
    VEHICLES.unregister("template")


def fly(vehicle, state, refs):
    """Feed one reference (N, 3) per control step; return the states of every physics step."""
    states = [state]
    for ref in refs:
        vehicle.set_reference(state, ref, T)
        for _ in range(SUB):
            state = vehicle.step(state, DT)
            states.append(state)
    return states


def stacked(states, name):
    return np.stack([getattr(s, name) for s in states])  # (steps, N, 3)


# -- configuration --------------------------------------------------------------------------


def test_config_defaults_are_stable_and_documented():
    cfg = TrackerConfig()
    assert cfg.model == "tracker"
    assert cfg.velocity_gain * cfg.acceleration_gain > cfg.position_gain
    for kind in (TrackerConfig, IdealConfig, TemplateConfig):
        for name, field in kind.model_fields.items():
            assert field.description and "[" in field.description, (kind, name)


def test_config_rejects_unstable_gains_naming_the_fields():
    with pytest.raises(ValidationError) as err:
        TrackerConfig(position_gain=10.0, velocity_gain=1.0, acceleration_gain=5.0)
    msg = str(err.value)
    assert "position_gain=10.0" in msg and "velocity_gain" in msg and "Routh" in msg


@pytest.mark.parametrize(
    ("field", "value"), [("max_speed", 0.0), ("max_jerk", -1.0), ("model", "rigid")]
)
def test_config_rejects_bad_values_naming_the_field(field, value):
    with pytest.raises(ValidationError) as err:
        VEHICLES.validate({field: value})
    assert field in str(err.value)


def test_config_rejects_unknown_fields():
    with pytest.raises(ValidationError, match="max_sped"):
        TrackerConfig(max_sped=3.0)


def test_make_vehicle_picks_the_model():
    assert isinstance(make_vehicle(IdealConfig(), 3), IdealVehicle)
    assert isinstance(make_vehicle(TrackerConfig(), 3), TrackerVehicle)


def test_clamp_norm_keeps_direction_and_bounds_norm():
    x = np.array([[3.0, 4.0, 0.0], [0.1, 0.0, 0.0], [0.0, 0.0, 0.0]])
    y = clamp_norm(x, 2.0)
    np.testing.assert_allclose(y[0], [1.2, 1.6, 0.0])
    np.testing.assert_array_equal(y[1:], x[1:])


# -- limits over random references -------------------------------------------------------------

limits = st.tuples(
    st.floats(0.5, 5.0),  # max_speed
    st.floats(0.5, 4.0),  # max_acceleration
    st.floats(5.0, 40.0),  # max_jerk
)


@settings(max_examples=25, deadline=None)
@given(
    model=st.sampled_from(["ideal", "tracker", "template"]),
    lim=limits,
    seed=st.integers(0, 2**32 - 1),
)
def test_limits_hold_at_every_physics_step(model, lim, seed):
    vmax, amax, jmax = lim
    jerk = {"max_jerk": jmax} if model == "tracker" else {}  # the tracker's own setting
    cfg = config(model, max_speed=vmax, max_acceleration=amax, **jerk)
    rng = np.random.default_rng(seed)
    n = 6
    state = VehicleState.at_rest(rng.uniform(-5, 5, (n, 3)))
    # Jumps of up to 8 m, and some steady stretches, so that every limit binds at some point.
    jumps = rng.uniform(-8, 8, (25, n, 3)) * (rng.random((25, 1, 1)) < 0.3)
    refs = state.position + np.cumsum(jumps, axis=0)
    states = fly(make_vehicle(cfg, n), state, refs)
    v, a = stacked(states, "velocity"), stacked(states, "acceleration")
    assert np.all(np.isfinite(v)) and np.all(np.isfinite(a))
    assert np.linalg.norm(v, axis=-1).max() <= vmax * (1 + TOL)
    assert np.linalg.norm(a, axis=-1).max() <= amax * (1 + TOL)
    if model == "tracker":
        jerk = np.diff(a, axis=0) / DT
        assert np.abs(jerk).max() <= jmax * (1 + 1e-6)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_ideal_positions_integrate_the_velocity(seed):
    # Also when the speed clamp binds: each step moves by the mean of its end velocities.
    rng = np.random.default_rng(seed)
    cfg = IdealConfig(max_speed=1.0, max_acceleration=3.0)
    state = VehicleState(
        rng.normal(size=(4, 3)), clamp_norm(rng.normal(size=(4, 3)), 1.0), np.zeros((4, 3))
    )
    refs = state.position + rng.uniform(-3, 3, (5, 4, 3))
    states = fly(IdealVehicle(cfg, 4), state, refs)
    p, v = stacked(states, "position"), stacked(states, "velocity")
    np.testing.assert_allclose(np.diff(p, axis=0), 0.5 * (v[1:] + v[:-1]) * DT, atol=1e-12)


# -- ideal: the paper's kinematic simulation ----------------------------------------------------


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_ideal_reaches_an_unclamped_reference_in_one_control_period(seed):
    rng = np.random.default_rng(seed)
    n = 5
    p = rng.uniform(-10, 10, (n, 3))
    v = rng.uniform(-0.5, 0.5, (n, 3))
    # Within the limits: |a| <= 2 * 0.0085 / 0.01 = 1.7 m/s^2 and the speed stays below 0.9*2.
    ref = p + v * T + rng.uniform(-0.0049, 0.0049, (n, 3))
    vehicle = IdealVehicle(IdealConfig(), n)
    state = fly(vehicle, VehicleState(p, v, np.zeros_like(p)), [ref])[-1]
    np.testing.assert_allclose(state.position, ref, rtol=0, atol=1e-9)


def test_ideal_follows_the_paper_desired_position_law_exactly():
    # p_ref = p + v T + a T^2 / 2 with |a| below the limit: the vehicle realises exactly a.
    p, v = np.zeros((1, 3)), np.array([[1.0, 0.0, 0.0]])
    a = np.array([[0.0, 1.5, 0.0]])
    vehicle = IdealVehicle(IdealConfig(), 1)
    state = VehicleState(p, v, np.zeros((1, 3)))
    vehicle.set_reference(state, p + v * T + 0.5 * a * T**2, T)
    for _ in range(SUB):
        state = vehicle.step(state, DT)
        np.testing.assert_allclose(state.acceleration, a, atol=1e-12)
    np.testing.assert_allclose(state.velocity, v + a * T, atol=1e-12)


def test_ideal_clamps_a_far_reference_and_then_coasts():
    vehicle = IdealVehicle(IdealConfig(max_acceleration=1.0), 1)
    state = VehicleState.at_rest([[0.0, 0.0, 0.0]])
    states = fly(vehicle, state, [np.array([[10.0, 0.0, 0.0]])])
    np.testing.assert_allclose(states[-1].velocity, [[1.0 * T, 0.0, 0.0]], atol=1e-12)
    # No new reference: constant velocity, zero acceleration.
    after = vehicle.step(states[-1], DT)
    np.testing.assert_allclose(after.velocity, states[-1].velocity, atol=0)
    np.testing.assert_array_equal(after.acceleration, 0.0)


# -- tracker: the MPC tracker's stand-in --------------------------------------------------------


def _law_refs(vehicle, state, force, steps, k_pa=1.0):
    """Drive ``vehicle`` with the paper's desired-position law under a constant force."""
    states = [state]
    for _ in range(steps):
        ref = state.position + state.velocity * T + 0.5 * k_pa * force * T**2
        vehicle.set_reference(state, ref, T)
        for _ in range(SUB):
            state = vehicle.step(state, DT)
        states.append(state)
    return states


def test_undamped_tracker_follows_the_ideal_vehicle():
    force = np.array([[0.3, -0.2, 0.0]])
    start = VehicleState.at_rest(np.zeros((1, 3)))
    ideal = _law_refs(IdealVehicle(IdealConfig(), 1), start, force, 40)
    track = _law_refs(TrackerVehicle(TrackerConfig(damping=0.0), 1), start, force, 40)
    # The acceleration lags by about 1/K_a = 0.11 s while it ramps up; the law starts again
    # from the vehicle's own state each period, so that velocity deficit (about |F| / K_a)
    # stays but does not grow.
    lag = [np.linalg.norm(a.velocity - b.velocity) for a, b in zip(ideal, track, strict=True)]
    assert max(lag) < 1.2 * np.linalg.norm(force) / TrackerConfig().acceleration_gain
    assert abs(lag[-1] - lag[20]) < 1e-3
    np.testing.assert_allclose(track[-1].acceleration, force, atol=1e-3)
    # 4 s at 0.36 m/s^2 from rest: the ideal vehicle is at v = a t
    np.testing.assert_allclose(ideal[-1].velocity, force * 4.0, atol=1e-9)


@pytest.mark.parametrize("damping", [0.25, 0.5, 1.0])
def test_damping_sets_the_terminal_speed(damping):
    force = np.array([[0.4, 0.0, 0.0]])
    veh = TrackerVehicle(TrackerConfig(damping=damping, max_speed=5.0), 1)
    states = _law_refs(veh, VehicleState.at_rest(np.zeros((1, 3))), force, 300)
    np.testing.assert_allclose(states[-1].velocity[0, 0], 0.4 / damping, rtol=0.02)


def test_damping_bleeds_velocity_without_force():
    state = VehicleState(np.zeros((1, 3)), np.array([[1.0, 0.0, 0.0]]), np.zeros((1, 3)))
    veh = TrackerVehicle(TrackerConfig(damping=0.5), 1)
    states = _law_refs(veh, state, np.zeros((1, 3)), 20)
    assert states[-1].velocity[0, 0] == pytest.approx(np.exp(-0.5 * 2.0), rel=0.03)
    speeds = [s.velocity[0, 0] for s in states]
    assert all(b <= a + 1e-12 for a, b in itertools.pairwise(speeds))


def test_tracker_target_is_the_arc_of_the_law():
    veh = TrackerVehicle(TrackerConfig(damping=0.5), 2)
    state = VehicleState(np.zeros((2, 3)), np.array([[1.0, 0, 0], [0, 2.0, 0]]), np.zeros((2, 3)))
    ref = state.position + state.velocity * T + 0.5 * np.array([[0.0, 1.0, 0.0]]) * T**2
    veh.set_reference(state, ref, T)
    p_t, v_t, a_ff = veh.target(state)
    np.testing.assert_allclose(p_t, state.position)
    np.testing.assert_allclose(v_t, state.velocity)
    np.testing.assert_allclose(a_ff, np.array([[0.0, 1.0, 0.0]]) - 0.5 * state.velocity, atol=1e-9)


# -- purity and shapes --------------------------------------------------------------------------


@pytest.mark.parametrize("model", ["ideal", "tracker", "template"])
def test_step_does_not_mutate_its_input(model):
    rng = np.random.default_rng(1)
    state = VehicleState(
        rng.normal(size=(3, 3)), rng.normal(size=(3, 3)) * 0.3, rng.normal(size=(3, 3)) * 0.3
    )
    before = state.copy()
    vehicle = make_vehicle(config(model), 3)
    ref = rng.normal(size=(3, 3))
    vehicle.set_reference(state, ref, T)
    new = vehicle.step(state, DT)
    for name in ("position", "velocity", "acceleration"):
        np.testing.assert_array_equal(getattr(state, name), getattr(before, name))
        assert not np.shares_memory(getattr(new, name), getattr(state, name))
    assert not np.shares_memory(new.position, ref)


@pytest.mark.parametrize("model", ["ideal", "tracker", "template"])
@pytest.mark.parametrize("n", [0, 1, 1000])
def test_vectorised_shapes(model, n):
    rng = np.random.default_rng(n)
    state = VehicleState.at_rest(rng.uniform(-20, 20, (n, 3)))
    vehicle = make_vehicle(config(model), n)
    refs = state.position + rng.uniform(-1, 1, (3, n, 3))
    final = fly(vehicle, state, refs)[-1]
    for name in ("position", "velocity", "acceleration"):
        assert getattr(final, name).shape == (n, 3)
    assert final.n == n


@pytest.mark.parametrize("model", ["ideal", "tracker", "template"])
def test_agents_do_not_interact(model):
    # Agent 7 of a swarm of 50 moves exactly as it would alone.
    rng = np.random.default_rng(7)
    state = VehicleState.at_rest(rng.uniform(-5, 5, (50, 3)))
    refs = state.position + np.cumsum(rng.uniform(-1, 1, (10, 50, 3)), axis=0)
    cfg = config(model)
    many = fly(make_vehicle(cfg, 50), state, refs)[-1]
    alone_state = VehicleState.at_rest(state.position[7:8])
    alone = fly(make_vehicle(cfg, 1), alone_state, refs[:, 7:8])[-1]
    np.testing.assert_allclose(many.position[7:8], alone.position, atol=1e-12)


# -- one call for a control period ----------------------------------------------------------


def _twins(rng, model, n, planar):
    """Two vehicles of ``model`` (tight limits) and two copies of a random moving state of
    ``n`` agents, and their altitude (None unless ``planar``)."""
    cfg = config(model, max_speed=1.5, max_acceleration=1.2)
    start = VehicleState(
        rng.uniform(-5, 5, (n, 3)), rng.normal(0, 1.5, (n, 3)), rng.normal(0, 1.2, (n, 3))
    )
    alt = start.position[:, 2].copy() if planar else None
    return make_vehicle(cfg, n), make_vehicle(cfg, n), start.copy(), start.copy(), alt


@pytest.mark.parametrize("model", ["ideal", "tracker", "template"])
@pytest.mark.parametrize("planar", [False, True])
def test_advance_is_repeated_step_bit_for_bit(model, planar):
    # advance (what the simulator calls once per control period) against single steps,
    # with the end of a period overrun (13 steps of a 10-step period) and z pinned or not
    rng = np.random.default_rng(3)
    n = 64
    one, many, a, b, alt = _twins(rng, model, n, planar)
    for k in range(8):
        if k:  # the first period runs before any reference
            target = a.position + rng.normal(0, [0.01, 0.3, 3.0][k % 3], (n, 3))
            one.set_reference(a, target, T)
            many.set_reference(b, target, T)
        steps = 13 if k == 4 else SUB
        for _ in range(steps):
            a = one.step(a, DT)
            if planar:
                a.position[:, 2], a.velocity[:, 2], a.acceleration[:, 2] = alt, 0.0, 0.0
        b = many.advance(b, DT, steps, alt)
        for name in ("position", "velocity", "acceleration"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name))


@pytest.mark.parametrize("model", ["ideal", "tracker", "template"])
@pytest.mark.parametrize("planar", [False, True])
def test_follow_is_set_reference_then_advance_bit_for_bit(model, planar):
    # follow (the simulator's one call a control period; the tracker's one compiled call)
    # against set_reference and advance, over periods of calm and saturating references
    rng = np.random.default_rng(7)
    n = 70
    one, two, a, b, alt = _twins(rng, model, n, planar)
    for k in range(9):
        target = a.position + rng.normal(0, [0.01, 0.3, 3.0][k % 3], (n, 3))
        if planar:
            target[:, 2] = alt
        steps = 13 if k == 4 else SUB
        one.set_reference(a, target, T)
        a = one.advance(a, DT, steps, alt)
        before = b.copy()
        b = two.follow(b, target, T, DT, steps, alt)
        for name in ("position", "velocity", "acceleration"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
            assert getattr(b, name) is not getattr(before, name)
    # and the vehicles go on alike (the same arc, the same clock)
    a, b = one.advance(a, DT, 4, alt), two.advance(b, DT, 4, alt)
    np.testing.assert_array_equal(a.position, b.position)


def test_tracker_follow_does_not_depend_on_the_thread_count():
    from shoal.jit import PARALLEL_MIN
    from shoal.world.vehicles import kernels

    rng = np.random.default_rng(6)
    n, cfg = PARALLEL_MIN, TrackerConfig()
    state = VehicleState.at_rest(rng.uniform(-50, 50, (n, 3)))
    ref = state.position + rng.normal(0, 2.0, (n, 3))
    out = []
    for kernel in (kernels.tracker_follow.serial, kernels.tracker_follow.parallel):
        p, v, a = (
            kernels.own_rows(x) for x in (state.position, state.velocity, state.acceleration)
        )
        arc = [np.empty((n, 3)) for _ in range(3)]
        elapsed = kernel(
            p, v, a, ref, cfg.damping, *arc, T, DT, SUB, 1e-12, cfg.position_gain,
            cfg.velocity_gain, cfg.acceleration_gain, cfg.max_acceleration, cfg.max_jerk,
            cfg.max_speed, False, kernels.NO_ALTITUDE,
        )  # fmt: skip
        out.append((p, v, a, *arc, np.array([elapsed])))
    for x, y in zip(*out, strict=True):
        np.testing.assert_array_equal(x, y)


def test_tracker_steps_do_not_depend_on_the_thread_count():
    # the kernel runs on all cores from PARALLEL_MIN rows; each row is its own chain
    from shoal.jit import PARALLEL_MIN
    from shoal.world.vehicles import kernels

    rng = np.random.default_rng(5)
    n, cfg = PARALLEL_MIN, TrackerConfig()
    state = VehicleState.at_rest(rng.uniform(-50, 50, (n, 3)))
    veh = TrackerVehicle(cfg, n)
    veh.set_reference(state, state.position + rng.normal(0, 2.0, (n, 3)), T)
    out = []
    for kernel in (kernels.tracker_steps.serial, kernels.tracker_steps.parallel):
        p, v, a = (
            kernels.own_rows(x) for x in (state.position, state.velocity, state.acceleration)
        )
        kernel(
            p, v, a, veh._p0, veh._v0, veh._a, True, 0.0, T, DT, SUB, 1e-12, cfg.position_gain,
            cfg.velocity_gain, cfg.acceleration_gain, cfg.max_acceleration, cfg.max_jerk,
            cfg.max_speed, False, kernels.NO_ALTITUDE,
        )  # fmt: skip
        out.append((p, v, a))
    for x, y in zip(*out, strict=True):
        np.testing.assert_array_equal(x, y)


@pytest.mark.parametrize("planar", [False, True])
def test_tracker_steps_rows_do_not_depend_on_their_block(planar):
    # the kernel runs agents in vectorized blocks and skips a limit's square roots in a block
    # where no agent needs them: each row must come out as it does alone, to the bit
    from shoal.world.vehicles import kernels

    rng = np.random.default_rng(11)
    n, cfg = 200, TrackerConfig()
    calm = np.arange(n) < 128  # two all-calm blocks, then calm and saturated rows mixed
    calm[128:] = rng.random(n - 128) < 0.5
    big = ~calm[:, None]
    p = rng.uniform(-50, 50, (n, 3))
    v = np.where(big, rng.normal(0, 3.0, (n, 3)), rng.normal(0, 0.05, (n, 3)))
    a = np.where(big, rng.normal(0, 3.0, (n, 3)), rng.normal(0, 0.05, (n, 3)))
    ref = p + T * v + np.where(big, rng.normal(0, 5.0, (n, 3)), rng.normal(0, 1e-3, (n, 3)))
    p0, v0, ak = kernels.tracker_arc(p, v, ref, T, cfg.damping)
    alt = rng.uniform(-5, 5, n) if planar else kernels.NO_ALTITUDE
    rest = (
        True, 0.0, T, DT, SUB, 1e-12, cfg.position_gain, cfg.velocity_gain,
        cfg.acceleration_gain, cfg.max_acceleration, cfg.max_jerk, cfg.max_speed, planar,
    )  # fmt: skip
    together = [x.copy() for x in (p, v, a)]
    kernels.tracker_steps(*together, p0, v0, ak, *rest, alt)
    for i in range(n):
        alone = [x[i : i + 1].copy() for x in (p, v, a)]
        row = slice(i, i + 1)
        kernels.tracker_steps(*alone, p0[row], v0[row], ak[row], *rest, alt[row] if planar else alt)
        for x, y in zip(alone, together, strict=True):
            np.testing.assert_array_equal(x[0], y[i])


def test_tracker_writes_each_arc_into_its_own_buffers():
    # every reference's arc goes into the buffers of the first: the same bits as a fresh arc,
    # the same buffers, never the state's or the reference's arrays
    from shoal.world.vehicles import kernels

    rng = np.random.default_rng(5)
    n, cfg = 50, TrackerConfig()
    tracker = TrackerVehicle(cfg, n)
    state = VehicleState(rng.normal(0, 10, (n, 3)), rng.normal(0, 1, (n, 3)), np.zeros((n, 3)))
    tracker.set_reference(state, state.position + 1.0, T)
    kept = (tracker._p0, tracker._v0, tracker._a)
    first = kernels.tracker_arc(
        state.position, state.velocity, state.position + 1.0, T, cfg.damping
    )
    for mine, want in zip(kept, first, strict=True):
        np.testing.assert_array_equal(mine, want)
    for _ in range(3):
        state = tracker.advance(state, DT, SUB)
        ref = state.position + rng.normal(0, 1, (n, 3))
        tracker.set_reference(state, ref, T)
        fresh = kernels.tracker_arc(state.position, state.velocity, ref, T, cfg.damping)
        arc = (tracker._p0, tracker._v0, tracker._a)
        for mine, want, buffer in zip(arc, fresh, kept, strict=True):
            assert mine is buffer
            np.testing.assert_array_equal(mine, want)
        assert not any(np.shares_memory(b, x) for b in kept for x in (state.position, ref))


# -- the plug-in point: a model registered from outside the package ---------------------------


class DriftConfig(VehicleLimits):
    """A test model's settings: the shared limits and a constant velocity."""

    model: Literal["test-drift"] = Field("test-drift", description="test model [-]")
    drift: tuple[float, float, float] = Field(
        (0.5, 0.0, 0.0), description="velocity of every agent [m/s]"
    )

    @model_validator(mode="after")
    def _within_limit(self) -> Self:
        if np.linalg.norm(self.drift) > self.max_speed:
            raise ValueError(f"drift {self.drift} is faster than max_speed {self.max_speed}")
        return self


class DriftVehicle(Vehicle):
    """Ignores the reference: every agent flies at ``drift``, unaccelerated."""

    config_class = DriftConfig

    def set_reference(self, state, reference, control_period):
        pass

    def step(self, state, dt):
        v = np.broadcast_to(np.asarray(self.config.drift, dtype=float), state.position.shape)
        return VehicleState(state.position + v * dt, v.copy(), np.zeros_like(state.position))


@pytest.fixture
def drift_registered():
    register_vehicle(DriftVehicle)
    yield
    VEHICLES.unregister("test-drift")


def _drift_scenario(vehicle):
    return Scenario.from_dict(
        {
            "name": "drift",
            "duration": 3.0,
            "swarm": {"positions": [[0.0, 0.0, 3.0], [4.0, 0.0, 3.0]], "vehicle": vehicle},
        }
    )


def test_a_registered_model_is_validated_from_a_scenario_and_flown(drift_registered):
    sc = _drift_scenario({"model": "test-drift", "drift": [0.3, -0.1, 0.0], "max_speed": 1.0})
    assert isinstance(sc.swarm.vehicle, DriftConfig)
    assert sc.swarm.vehicle.drift == (0.3, -0.1, 0.0)
    assert Scenario.from_dict(yaml.safe_load(sc.to_yaml())) == sc  # its fields are written
    result = run(sc)
    start = np.array([[0.0, 0.0, 3.0], [4.0, 0.0, 3.0]])
    moved = np.array([0.3, -0.1, 0.0]) * sc.duration
    np.testing.assert_allclose(result.final_positions, start + moved)
    faster = r"swarm\.vehicle: drift \(3\.0, 0\.0, 0\.0\) is faster than max_speed"
    with pytest.raises(ParamsError, match=faster):
        _drift_scenario({"model": "test-drift", "drift": [3.0, 0.0, 0.0]})
    with pytest.raises(ParamsError, match=r"swarm\.vehicle\.damping = .*a setting of: tracker"):
        _drift_scenario({"model": "test-drift", "damping": 0.5})


def test_an_unregistered_model_is_rejected_naming_the_registered_ones():
    shipped = r"swarm\.vehicle\.model = 'test-drift': .*registered: ideal, tracker"
    with pytest.raises(ParamsError, match=shipped):
        _drift_scenario({"model": "test-drift"})


def test_ideal_rejects_tracker_settings_naming_the_field():
    with pytest.raises(ParamsError) as err:
        load_scenario("evasion", ["swarm.vehicle.model=ideal", "swarm.vehicle.max_jerk=20"])
    msg = str(err.value)
    assert "swarm.vehicle.max_jerk" in msg and "'ideal'" in msg and "tracker" in msg
    with pytest.raises(ValidationError, match="max_jerk"):
        IdealConfig(max_jerk=20.0)


def test_a_scenario_file_without_model_gives_the_tracker(tmp_path):
    text = (files("shoal") / "sim" / "scenarios" / "evasion.yaml").read_text()
    assert "    model: tracker\n" in text
    path = tmp_path / "no-model.yaml"
    path.write_text(text.replace("    model: tracker\n", "    max_jerk: 12.0\n"))
    vehicle = load_scenario(str(path)).swarm.vehicle
    assert isinstance(vehicle, TrackerConfig) and vehicle.max_jerk == 12.0
    assert isinstance(SwarmConfig(positions=[(0.0, 0.0, 0.0)]).vehicle, TrackerConfig)
    assert isinstance(make_vehicle(vehicle, 2), TrackerVehicle)


def test_the_registry_holds_the_shipped_models_and_checks_new_ones():
    assert VEHICLES.tags[:2] == ("ideal", "tracker") and VEHICLES.default == "tracker"
    register_vehicle(TrackerVehicle)  # the same class again: nothing changes

    class Other(TrackerVehicle):
        pass

    with pytest.raises(ValueError, match="'tracker' is already registered"):
        register_vehicle(Other)

    class NoTag(VehicleLimits):
        model: str = Field("x", description="[-]")

    class Untagged(DriftVehicle):
        config_class = NoTag

    with pytest.raises(TypeError, match="Literal"):
        register_vehicle(Untagged)
    with pytest.raises(TypeError, match="subclasses Vehicle"):
        register_vehicle(dict)
    assert VEHICLES.tags[:2] == ("ideal", "tracker") and "x" not in VEHICLES.tags
