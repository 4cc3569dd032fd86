"""The ``intercept`` strategy: the prediction, the chase, the timing, the config, a full run."""

from __future__ import annotations

import numpy as np
import pyarrow.parquet as pq
import pytest
from pydantic import TypeAdapter, ValidationError

from shoal.world.interferers import InterfererConfig, Interferers
from shoal.world.interferers.intercept import InterceptInterferer, intercept_point

T, DT = 0.1, 0.01  # control period, physics step, s
SWARM_VMAX, SWARM_AMAX = 2.0, 2.0


def make(**config):
    return Interferers(
        [dict(dict(strategy="intercept", start=(0.0, 0.0, 2.0)), **config)],
        SWARM_VMAX,
        SWARM_AMAX,
        np.zeros(3),
    )


def chase(strategy, duration, p0=(20.0, 0.0, 2.0), v=(0.0, 1.5, 0.0), **config):
    """Chase one agent flying a straight line from ``p0`` m at ``v`` m/s; return the times (s),
    the distances (m) and the interferer's velocities (m/s) after each control period."""
    it = make(strategy=strategy, **config)
    p0, v = np.asarray(p0), np.asarray(v)
    ts, ds, vs = [], [], []
    for k in range(round(duration / T)):
        t = k * T
        it.command(t, (p0 + v * t)[None], v[None])
        it.advance(DT, round(T / DT))
        ts.append(it.time)
        ds.append(np.linalg.norm(it.state.position[0] - (p0 + v * it.time)))
        vs.append(it.state.velocity[0].copy())
    return np.asarray(ts), np.asarray(ds), np.asarray(vs)


# -- the prediction -----------------------------------------------------------------------------


def test_predicted_point_on_hand_computed_cases():
    # |(8, 3t)| = 5t: 64 + 9 t^2 = 25 t^2, t = 2 s, the point (8, 6).
    np.testing.assert_allclose(intercept_point((0, 0, 2), (8, 0, 2), (0, 3, 0), 5.0), (8, 6, 2))
    # A target coming head-on faster than the flyer: |10 - 4t| = 2t at t = 5/3 s and 5 s;
    # the first meeting is the one.
    np.testing.assert_allclose(
        intercept_point((0, 0, 2), (10, 0, 2), (-4, 0, 0), 2.0), (10 / 3, 0, 2)
    )
    # As fast as the flyer, crossing: the linear case 2 (d.v) t + d.d = 0 has no positive root
    # when moving away; moving towards, t = d.d / (-2 d.v) = 100 / 40 = 2.5 s.
    np.testing.assert_allclose(intercept_point((0, 0, 0), (10, 0, 0), (2, 0, 0), 2.0), (10, 0, 0))
    np.testing.assert_allclose(intercept_point((0, 0, 0), (10, 0, 0), (-2, 0, 0), 2.0), (5, 0, 0))
    # Altitude does not count: the flyer keeps its own.
    np.testing.assert_allclose(intercept_point((0, 0, 9), (8, 0, 2), (0, 3, 0), 5.0), (8, 6, 2))


def test_no_positive_root_falls_back_to_the_current_position():
    # Faster and running away: it cannot be caught.
    np.testing.assert_array_equal(
        intercept_point((0, 0, 2), (10, 0, 2), (5, 0, 0), 1.8), (10, 0, 2)
    )
    # On the target already.
    np.testing.assert_array_equal(intercept_point((1, 1, 2), (1, 1, 2), (3, 0, 0), 1.8), (1, 1, 2))


def test_it_flies_towards_the_predicted_point_of_the_nearest_agent():
    it = Interferers(
        [dict(strategy="intercept", start=(0.0, 0.0, 2.0), speed_ratio=0.5)],
        10.0,
        SWARM_AMAX,
        np.zeros(3),
    )
    swarm = np.array([[8.0, 0.0, 2.0], [-30.0, 0.0, 2.0]])
    it.command(0.0, swarm, np.array([[0.0, 3.0, 0.0], [9.0, 0.0, 0.0]]))
    it.step(DT)
    v = it.state.velocity[0]
    np.testing.assert_allclose(v / np.linalg.norm(v), [0.8, 0.6, 0.0], atol=1e-12)


# -- the chase ----------------------------------------------------------------------------------


def test_it_catches_a_straight_line_target_sooner_than_pure_pursuit():
    # 1.8 m/s against 1.5 m/s crossing 20 m ahead: the collision course meets it after
    # 20 / sqrt(1.8^2 - 1.5^2) = 20.1 s; pure pursuit needs 20 * 1.8 / (1.8^2 - 1.5^2) = 36 s.
    t, d_int, v_int = chase("intercept", 40.0)
    _, d_pur, _ = chase("pursue_nearest", 40.0)
    assert t[np.argmax(d_int < 1.0)] < 22.0
    assert t[np.argmax(d_pur < 1.0)] > 30.0
    at = np.searchsorted(t, 22.0)
    assert d_int[at] < 0.5 < 4.0 < d_pur[at]
    # It flies the collision course: a constant heading, the distance falling at a constant rate.
    heading = v_int[10:190] / np.linalg.norm(v_int[10:190], axis=1)[:, None]
    np.testing.assert_allclose(heading, np.broadcast_to(heading[0], heading.shape), atol=1e-3)
    rate = -np.diff(d_int[10:190]) / T
    assert rate.min() > 0.9 * rate.max()


def test_bounds_and_level_flight():
    _, _, v = chase("intercept", 10.0, v=(0.5, 1.5, 0.3), speed_ratio=0.7, max_acceleration=1.0)
    speed = np.linalg.norm(v, axis=1)
    assert speed.max() <= 0.7 * SWARM_VMAX * (1 + 1e-12)
    assert speed.max() == pytest.approx(0.7 * SWARM_VMAX)
    assert np.all(v[:, 2] == 0.0)
    assert np.linalg.norm(np.diff(v, axis=0), axis=1).max() <= 1.0 * T * (1 + 1e-9)


def test_start_time_holds_and_stop_time_brakes_to_rest():
    t, _, v = chase("intercept", 8.0, start_time=1.0, stop_time=4.0)
    speed = np.linalg.norm(v, axis=1)
    assert speed[t <= 1.0].max() == 0.0
    assert speed[(t > 3.0) & (t <= 4.0)].min() > 1.5
    assert speed[t > 5.0].max() == 0.0  # 1.8 m/s at 2 m/s^2: at rest 0.9 s after stop_time
    assert np.all(np.diff(speed[(t > 4.0) & (t < 5.1)]) <= 1e-12)


# -- the config ---------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("extra", "field", "value"),
    [
        (dict(speed_ratio=1.2), "speed_ratio", "1.2"),
        (dict(speed_ratio=0.0), "speed_ratio", "0.0"),
        (dict(start_time=5, stop_time=2), "stop_time", "2"),
        (dict(frame="body"), "frame", "body"),
        (dict(speed_rato=0.5), "speed_rato", "0.5"),
    ],
)
def test_config_errors_name_field_and_value(extra, field, value):
    with pytest.raises(ValidationError) as err:
        TypeAdapter(InterfererConfig).validate_python(
            dict(strategy="intercept", start=(0, 0, 0), **extra)
        )
    assert field in str(err.value) and value in str(err.value)


def test_config_defaults():
    cfg = TypeAdapter(InterfererConfig).validate_python(dict(strategy="intercept", start=(1, 2, 3)))
    assert isinstance(cfg, InterceptInterferer)
    assert cfg.speed_ratio == 0.9 and cfg.frame == "world" and cfg.stop_time is None
    assert make().max_speed[0] == pytest.approx(0.9 * SWARM_VMAX)


# -- a whole run --------------------------------------------------------------------------------


def test_a_scenario_with_intercept_runs(tmp_path):
    from shoal.sim.scenario import Scenario
    from shoal.sim.simulate import run

    sc = Scenario.from_dict(
        {
            "name": "intercept",
            "duration": 3.0,
            "dimensions": 2,
            "swarm": {"positions": [[0.0, 0.0, 2.0], [3.0, 0.0, 2.0], [0.0, 3.0, 2.0]]},
            "interferers": [
                {"strategy": "intercept", "frame": "swarm", "start": [-15.0, 0.0, 0.0]}
            ],
        }
    )
    assert isinstance(sc.interferers[0], InterceptInterferer)
    result = run(sc, tmp_path / "run")
    assert result.status == "complete"
    it = pq.read_table(tmp_path / "run" / "interferers.parquet").to_pydict()
    x = np.asarray(it["x"])
    assert x[-1] > x[0] + 2.0  # it moved in on the swarm
    d = result.timeseries["mean_interferer_distance"]
    assert d[-1] < d[0]
