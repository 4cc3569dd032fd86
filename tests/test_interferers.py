"""Interferers: waypoint flights, pursuit, limits, validation."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydantic import TypeAdapter, ValidationError

from shoal.world.interferers import (
    ARRIVAL_TOLERANCE,
    InterfererConfig,
    Interferers,
    PursuitInterferer,
    WaypointsInterferer,
)

T = 0.1  # control period, s
DT = 0.01  # physics step, s
SWARM_VMAX = 2.0
SWARM_AMAX = 2.0


def run(interferers, duration, swarm=lambda t: np.zeros((3, 3))):
    """Command at each control step, step at the physics rate; return time, positions, vels."""
    ts, ps, vs = [0.0], [interferers.state.position.copy()], [interferers.state.velocity.copy()]
    for k in range(round(duration / T)):
        interferers.command(k * T, swarm(k * T))
        for _ in range(round(T / DT)):
            interferers.step(DT)
            ts.append(interferers.time)
            ps.append(interferers.state.position.copy())
            vs.append(interferers.state.velocity.copy())
    return np.asarray(ts), np.stack(ps), np.stack(vs)


def make(*configs, centroid=(0.0, 0.0, 0.0)):
    return Interferers(list(configs), SWARM_VMAX, SWARM_AMAX, np.asarray(centroid))


# -- waypoints ----------------------------------------------------------------------------------


def test_waypoints_visited_in_order_with_pauses_then_hold():
    wps = [(6.0, 0.0, 2.0), (6.0, 4.0, 3.0), (0.0, 4.0, 2.0)]
    pauses = [1.5, 0.0, 0.0]
    cfg = WaypointsInterferer(
        strategy="waypoints",
        start=(0, 0, 2),
        waypoints=wps,
        speed=1.5,
        pauses=pauses,
        start_time=1.0,
    )
    it = make(cfg)
    t, p, v = run(it, 25.0)
    p, v = p[:, 0], v[:, 0]
    # Holds at the start until start_time.
    np.testing.assert_allclose(p[t < 1.0], [[0.0, 0.0, 2.0]] * int((t < 1.0).sum()))
    assert np.linalg.norm(v[t > 1.5], axis=1).max() > 1.4  # then flies
    # Each waypoint reached, in order.
    first = []
    for w in wps:
        close = np.linalg.norm(p - w, axis=1) <= ARRIVAL_TOLERANCE
        assert close.any(), w
        first.append(t[np.argmax(close)])
    assert first == sorted(first)
    # The pause at the first waypoint: still there pauses[0] s after arriving.
    at_first = (t >= first[0]) & (t <= first[0] + pauses[0])
    assert np.linalg.norm(p[at_first] - wps[0], axis=1).max() <= ARRIVAL_TOLERANCE
    assert np.linalg.norm(v[at_first][-1]) < 0.05
    # Final hold: on the last waypoint at rest.
    np.testing.assert_allclose(p[-1], wps[-1], atol=1e-6)
    assert np.linalg.norm(v[t > t[-1] - 3.0], axis=1).max() < 1e-6


def test_waypoint_speed_is_the_lesser_of_speed_and_limits():
    cfg = dict(strategy="waypoints", start=(0, 0, 0), waypoints=[(30, 0, 0)], speed=1.0)
    _, _, v = run(make(cfg), 8.0)
    assert np.linalg.norm(v[:, 0], axis=1).max() == pytest.approx(1.0)
    fast = dict(cfg, speed=5.0)
    assert make(fast).max_speed[0] == pytest.approx(0.9 * SWARM_VMAX)  # the paper's 90 %
    assert make(dict(fast, max_speed=1.2)).max_speed[0] == pytest.approx(1.2)
    assert make(dict(fast, max_speed=9.0)).max_speed[0] == pytest.approx(SWARM_VMAX)  # capped
    assert make(dict(cfg, max_acceleration=9.0)).max_acceleration[0] == SWARM_AMAX


@pytest.mark.parametrize("amax", [0.3, 2.0])
@pytest.mark.parametrize("speed", [0.2, 1.8])
def test_waypoint_stop_does_not_overshoot(amax, speed):
    cfg = dict(
        strategy="waypoints",
        start=(0, 0, 0),
        waypoints=[(5, 0, 0)],
        speed=speed,
        max_acceleration=amax,
    )
    _, p, v = run(make(cfg), 30.0)
    assert p[:, 0, 0].max() <= 5.0 + 1e-9
    assert np.all(v[:, 0, 0] >= 0.0)  # never turns back
    np.testing.assert_allclose(p[-1, 0], [5, 0, 0], atol=1e-9)


def test_swarm_frame_offsets_from_the_initial_centroid():
    centroid = np.array([10.0, -5.0, 3.0])
    cfg = WaypointsInterferer(
        strategy="waypoints", start=(-8, 0, 0), waypoints=[(-3, 0, 0)], speed=1.0, frame="swarm"
    )
    it = make(cfg, centroid=centroid)
    np.testing.assert_allclose(it.state.position[0], centroid + np.array([-8, 0, 0]))
    _, p, _ = run(it, 10.0)
    np.testing.assert_allclose(p[-1, 0], centroid + np.array([-3, 0, 0]), atol=1e-6)
    pursuer = make(
        dict(strategy="pursue_centroid", start=(0, 12, 0), frame="swarm"), centroid=centroid
    )
    np.testing.assert_allclose(pursuer.state.position[0], centroid + np.array([0, 12, 0]))


# -- pursuit ------------------------------------------------------------------------------------


def moving_swarm(t):
    # A swarm of 20 fleeing along x at 1.5 m/s, spread over a few metres.
    base = np.random.default_rng(0).uniform(-3, 3, (20, 3))
    base[:, 2] = 2.0
    return base + np.array([1.5 * t, 0.3 * t, 0.0])


@pytest.mark.parametrize("strategy", ["pursue_nearest", "pursue_centroid"])
def test_pursuit_never_exceeds_ninety_percent_of_swarm_speed(strategy):
    it = make(dict(strategy=strategy, start=(-15.0, 4.0, 2.0)))
    _, _, v = run(it, 15.0, moving_swarm)
    speed = np.linalg.norm(v[:, 0], axis=1)
    assert speed.max() <= 0.9 * SWARM_VMAX * (1 + 1e-12)
    assert speed.max() == pytest.approx(0.9 * SWARM_VMAX)  # and flies at it
    acc = np.linalg.norm(np.diff(v[:, 0], axis=0) / DT, axis=1)
    assert acc.max() <= SWARM_AMAX * (1 + 1e-9)


def test_pursue_nearest_heads_to_the_nearest_agent():
    swarm = np.array([[10.0, 0.0, 2.0], [0.0, 4.0, 2.0], [-9.0, -9.0, 2.0]])
    it = make(dict(strategy="pursue_nearest", start=(0.0, 0.0, 2.0)))
    _, p, v = run(it, 1.5, lambda t: swarm)
    direction = v[-1, 0] / np.linalg.norm(v[-1, 0])
    np.testing.assert_allclose(direction, [0.0, 1.0, 0.0], atol=1e-9)
    assert p[-1, 0, 1] > 0.5


def test_pursue_nearest_with_many_agents_matches_brute_force():
    rng = np.random.default_rng(3)
    swarm = rng.uniform(-50, 50, (5000, 3))
    swarm[:, 2] = 1.0
    it = make(dict(strategy="pursue_nearest", start=(3.0, -2.0, 1.0)))
    run(it, 0.5, lambda t: swarm)
    nearest = swarm[np.argmin(np.linalg.norm(swarm - [3.0, -2.0, 1.0], axis=1))]
    d = it.state.position[0] - [3.0, -2.0, 1.0]
    expected = (nearest - [3.0, -2.0, 1.0]) / np.linalg.norm(nearest - [3.0, -2.0, 1.0])
    np.testing.assert_allclose(d / np.linalg.norm(d), expected, atol=1e-3)


@pytest.mark.parametrize("level", [True, False])
def test_pursue_nearest_in_one_call_is_the_chase_command_bit_for_bit(level):
    from shoal.world.interferers.base import OwnState, SwarmView, VelocityCommand
    from shoal.world.interferers.pursuit import Chase

    rng = np.random.default_rng(11)
    it = make(dict(strategy="pursue_nearest", start=(3.0, -2.0, 1.0), level=level,
                   stop_time=5.0))  # fmt: skip
    strategy = it.strategies[0]
    for t in (0.0, 1.3, 4.9):
        swarm = rng.normal(0.0, 20.0, (int(rng.integers(1, 300)), 3))
        own = OwnState(rng.normal(0.0, 20.0, 3), rng.normal(0.0, 1.0, 3))
        view = SwarmView(swarm, np.zeros_like(swarm))
        fused, plain = strategy.command(t, own, view), Chase.command(strategy, t, own, view)
        assert isinstance(fused, VelocityCommand)
        assert fused.velocity.tobytes() == plain.velocity.tobytes()
        assert np.linalg.norm(fused.velocity) == pytest.approx(strategy.max_speed)
        if level:
            assert fused.velocity[2] == 0.0
    # past the stop time and with no swarm: the chase's own answers
    stopped = strategy.command(5.0, own, view)
    assert isinstance(stopped, VelocityCommand) and not stopped.velocity.any()
    empty = SwarmView(np.zeros((0, 3)), np.zeros((0, 3)))
    assert not strategy.command(1.0, own, empty).velocity.any()


def test_pursue_centroid_heads_to_the_centroid_at_constant_altitude():
    swarm = np.array([[10.0, 0.0, 5.0], [10.0, 10.0, 5.0], [0.0, 10.0, 5.0], [0.0, 0.0, 5.0]])
    it = make(dict(strategy="pursue_centroid", start=(-5.0, -5.0, 2.0)))
    _, p, v = run(it, 2.0, lambda t: swarm)
    direction = v[-1, 0] / np.linalg.norm(v[-1, 0])
    np.testing.assert_allclose(direction, [np.sqrt(0.5), np.sqrt(0.5), 0.0], atol=1e-9)
    np.testing.assert_array_equal(p[:, 0, 2], 2.0)  # z kept as given


def test_start_time_holds_and_stop_time_brakes_to_rest():
    it = make(
        dict(strategy="pursue_nearest", start=(-10.0, 0.0, 2.0), start_time=1.0, stop_time=4.0)
    )
    t, p, v = run(it, 8.0, moving_swarm)
    speed = np.linalg.norm(v[:, 0], axis=1)
    assert speed[t <= 1.0].max() == 0.0
    assert speed[(t > 3.0) & (t < 4.0)].min() > 1.5
    # Braking from 1.8 m/s at 2 m/s^2 takes 0.9 s; after that it holds still.
    assert speed[t > 5.0].max() == 0.0
    np.testing.assert_allclose(p[t > 5.0, 0], np.broadcast_to(p[-1, 0], p[t > 5.0, 0].shape))
    # It decelerates, never reverses.
    after = (t > 4.0) & (t < 5.0)
    assert np.all(np.diff(speed[after]) <= 1e-12)


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), ratio=st.floats(0.1, 1.0), amax=st.floats(0.3, 2.0))
def test_pursuit_limits_hold_for_any_swarm_motion(seed, ratio, amax):
    rng = np.random.default_rng(seed)
    jumps = rng.uniform(-3, 3, (40, 5, 3))
    swarm_path = np.cumsum(jumps, axis=0)
    it = make(
        dict(
            strategy="pursue_nearest",
            start=tuple(rng.uniform(-10, 10, 3)),
            speed_ratio=ratio,
            max_acceleration=amax,
        )
    )
    _, _, v = run(it, 4.0, lambda t: swarm_path[round(t / T)])
    assert np.linalg.norm(v[:, 0], axis=1).max() <= ratio * SWARM_VMAX * (1 + 1e-12)
    acc = np.linalg.norm(np.diff(v[:, 0], axis=0) / DT, axis=1)
    assert acc.max() <= amax * (1 + 1e-9)


# -- several and none ---------------------------------------------------------------------------


def test_zero_interferers():
    it = make()
    assert it.m == 0
    assert it.state.position.shape == (0, 3)
    it.command(0.0, np.zeros((5, 3)))
    it.step(DT)
    assert it.state.velocity.shape == (0, 3)


def test_several_interferers_and_an_empty_swarm():
    it = make(
        dict(strategy="waypoints", start=(0, 0, 0), waypoints=[(1, 0, 0)], speed=1.0),
        dict(strategy="pursue_centroid", start=(5, 5, 0)),
    )
    _, p, v = run(it, 3.0, lambda t: np.zeros((0, 3)))
    assert p.shape[1:] == (2, 3)
    np.testing.assert_allclose(p[-1, 0], [1, 0, 0], atol=1e-6)
    np.testing.assert_array_equal(v[:, 1], 0.0)  # nobody to chase: it holds


# -- validation ---------------------------------------------------------------------------------

ADAPTER = TypeAdapter(InterfererConfig)
WAYPOINTS = dict(strategy="waypoints", start=(0, 0, 0), waypoints=[(1, 0, 0), (2, 0, 0)], speed=1.0)


@pytest.mark.parametrize(
    ("data", "field", "value"),
    [
        (dict(WAYPOINTS, pauses=[1.0]), "pauses", "[1.0]"),
        (dict(WAYPOINTS, speed=-1.0), "speed", "-1.0"),
        (dict(WAYPOINTS, waypoints=[]), "waypoints", "[]"),
        (dict(WAYPOINTS, start=(0, 0)), "start", "(0, 0)"),
        (dict(WAYPOINTS, frame="body"), "frame", "body"),
        (dict(WAYPOINTS, pauses=[1.0, -2.0]), "pauses", "-2.0"),
        (dict(strategy="pursue_nearest", start=(0, 0, 0), speed_ratio=1.2), "speed_ratio", "1.2"),
        (
            dict(strategy="pursue_nearest", start=(0, 0, 0), start_time=5, stop_time=2),
            "stop_time",
            "2",
        ),
    ],
)
def test_validation_errors_name_field_and_value(data, field, value):
    with pytest.raises(ValidationError) as err:
        ADAPTER.validate_python(data)
    msg = str(err.value)
    assert field in msg and value in msg


def test_unknown_strategy_lists_the_allowed_ones():
    with pytest.raises(ValidationError) as err:
        ADAPTER.validate_python(dict(strategy="ambush", start=(0, 0, 0)))
    msg = str(err.value)
    assert "ambush" in msg and "strategy" in msg
    for tag in ("waypoints", "pursue_nearest", "pursue_centroid"):
        assert tag in msg


def test_unknown_field_is_rejected():
    with pytest.raises(ValidationError, match="sped"):
        ADAPTER.validate_python(dict(WAYPOINTS, sped=2.0))


def test_configs_are_frozen_and_dicts_are_accepted():
    cfg = ADAPTER.validate_python(dict(strategy="pursue_centroid", start=(1, 2, 3)))
    assert isinstance(cfg, PursuitInterferer) and cfg.speed_ratio == 0.9
    with pytest.raises(ValidationError):
        cfg.speed_ratio = 0.5
    it = make(dict(WAYPOINTS))
    assert isinstance(it.configs[0], WaypointsInterferer)


# -- the compiled steps and the pooled fleets ---------------------------------------------------


def test_compiled_steps_are_the_numpy_steps():
    """advance() (one compiled call) gives the bits of step() called once per physics step,
    for goal and velocity commands mixed."""
    rng = np.random.default_rng(3)
    configs = [
        {"strategy": "pursue_nearest", "start": list(rng.uniform(-20, 20, 3)), "speed_ratio": 0.9}
        for _ in range(12)
    ]
    a, b = make(*configs), make(*configs)
    for k in range(40):
        use_goal = rng.random(12) < 0.5
        goal = rng.uniform(-30, 30, (12, 3))
        v_cmd = rng.normal(0, 2, (12, 3))
        for x in (a, b):
            x._use_goal, x._goal, x._v_cmd = use_goal.copy(), goal.copy(), v_cmd.copy()
        a.advance(DT, 10)
        for _ in range(10):
            b.step(DT)
        for f in ("position", "velocity", "acceleration"):
            np.testing.assert_array_equal(getattr(a.state, f), getattr(b.state, f), f"{k} {f}")
        assert a.time == b.time


FLEETS = [
    {"strategy": "approach", "start": [25.0, 3.0, 2.0], "speed": 2.0, "hold": 1.5,
     "stop_distance": 5.0, "leave_distance": 12.0},
    {"strategy": "approach", "start": [-4.0, 22.0, 0.0], "speed": 1.5, "hold": 0.0,
     "start_time": 2.0, "stop_distance": 6.0, "leave_distance": 9.0},
    {"strategy": "pincer", "start": [-20.0, 0.0, 3.0], "index": 0, "count": 2, "standoff": 4.0},
    {"strategy": "pincer", "start": [20.0, 1.0, 3.0], "index": 1, "count": 2, "standoff": 4.0,
     "bearing": 0.3, "close_time": 6.0, "level": False, "stop_time": 14.0},
    {"strategy": "pursue_centroid", "start": [0.0, -25.0, 1.0], "level": False},
    {"strategy": "pursue_nearest", "start": [10.0, -25.0, 1.0], "start_time": 1.0},
    {"strategy": "intercept", "start": [-15.0, -15.0, 1.0], "speed_ratio": 0.95},
]  # fmt: skip


def test_pooled_fleets_command_as_their_own_containers():
    """Interferers.pooled over replicas of every swarm-reading strategy (each class
    commanded at once): every state, phase and phase time bit for bit its own container's,
    with swarms of other sizes that move, one of them empty for a while."""
    rng = np.random.default_rng(5)
    sizes = [6, 1, 9, 4]
    swarms = [rng.normal(0.0, 2.0, (n, 3)) for n in sizes]
    own = [make(*FLEETS, centroid=s.mean(axis=0)) for s in swarms]
    pool = Interferers.pooled([make(*FLEETS, centroid=s.mean(axis=0)) for s in swarms])
    m = len(FLEETS)
    owner = np.repeat(np.arange(len(sizes)), m)
    for k in range(200):
        t = k * T
        vel = [rng.normal(0.0, 0.5, s.shape) for s in swarms]
        views = [s if not (r == 1 and 40 <= k < 60) else s[:0] for r, s in enumerate(swarms)]
        bounds = np.cumsum([0] + [len(v) for v in views])
        for c, v, w in zip(own, views, vel, strict=True):
            c.command(t, v, w[: len(v)])
            c.advance(DT, 10)
        seen = np.concatenate([w[: len(v)] for v, w in zip(views, vel, strict=True)])
        pool.command_views(t, np.concatenate(views), seen, bounds[owner], bounds[owner + 1])
        pool.advance(DT, 10)
        for f in ("position", "velocity"):
            np.testing.assert_array_equal(
                getattr(pool.state, f), np.concatenate([getattr(c.state, f) for c in own])
            )
        swarms = [s + 0.05 * w for s, w in zip(swarms, vel, strict=True)]
    mine = [s for c in own for s in c.strategies]
    for a, b in zip(pool.strategies, mine, strict=True):
        assert getattr(a, "phase", None) == getattr(b, "phase", None)
        assert getattr(a, "phases", None) == getattr(b, "phases", None)
        assert getattr(a, "closed_at", None) == getattr(b, "closed_at", None)
    phases = {tuple(s.phases) for s in mine if hasattr(s, "phases")}
    assert ("approach", "hold", "leave", "done") in phases  # every phase was flown
    assert all(s.phase == "close" for s in mine if hasattr(s, "closed_at"))
