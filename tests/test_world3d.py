"""The 3-D world: pursuit in 3-D, the ground and the ceiling, the coordinated pincer."""

from __future__ import annotations

import math

import numpy as np
import pytest

from shoal.onboard.params import ParamsError
from shoal.sim.scenario import load_scenario
from shoal.sim.simulate import Simulation, hold_in_world, run
from shoal.world.interferers import Interferers
from shoal.world.interferers.pincer import STATION_TOLERANCE, station
from shoal.world.vehicles.base import VehicleState

VMAX, AMAX, DT = 2.0, 2.0, 0.01


def _pursuer(**extra):
    return dict(strategy="pursue_nearest", start=(0.0, 0.0, 0.0), **extra)


def _fly(configs, swarm, seconds, control_dt=0.1):
    """Fly interferers against a static swarm (N, 3) m; their positions (steps, M, 3) m."""
    it = Interferers(configs, VMAX, AMAX, swarm.mean(axis=0), swarm_positions=swarm)
    out = []
    for k in range(round(seconds / control_dt)):
        it.command(k * control_dt, swarm)
        it.advance(DT, round(control_dt / DT))
        out.append(it.state.position.copy())
    return it, np.array(out)


# -- 3-D pursuit ------------------------------------------------------------------------------


def test_level_pursuit_is_the_default_and_keeps_the_altitude():
    swarm = np.array([[20.0, 0.0, 10.0]])
    _, default = _fly([_pursuer()], swarm, 3.0)
    _, level = _fly([_pursuer(level=True)], swarm, 3.0)
    np.testing.assert_array_equal(default, level)  # bit-identical
    assert np.all(default[:, 0, 2] == 0.0)
    assert default[-1, 0, 0] > 3.0


def test_3d_pursuit_climbs_to_a_target_above_within_the_bounds():
    swarm = np.array([[6.0, 0.0, 8.0]])
    it, path = _fly([_pursuer(level=False)], swarm, 4.0)
    assert path[-1, 0, 2] > 4.0  # climbed
    # It flies straight at the target: the direction of flight is the direction to it.
    u = it.state.velocity[0] / np.linalg.norm(it.state.velocity[0])
    d = swarm[0] - it.state.position[0]
    np.testing.assert_allclose(u, d / np.linalg.norm(d), atol=1e-9)
    step = np.linalg.norm(np.diff(path[:, 0], axis=0), axis=1)
    assert step.max() <= 0.9 * VMAX * 0.1 + 1e-9  # 0.9 v_max, one control step of 0.1 s


def test_3d_pursuit_dives_at_the_swarm_and_the_ground_holds_on_both_engines():
    runs = {}
    for engine in ("batch", "reference"):
        sim = Simulation(load_scenario("open-flock-3d", ["duration=25", f"engine={engine}"]))
        agents, interferer = [], []
        for _ in range(250):
            sim.step()
            agents.append(sim.state.position.copy())
            interferer.append(sim.interferers.state.position[0].copy())
        runs[engine] = np.array(agents), np.array(interferer)
    np.testing.assert_array_equal(runs["batch"][0], runs["reference"][0])
    np.testing.assert_array_equal(runs["batch"][1], runs["reference"][1])
    agents, interferer = runs["batch"]
    radius = sim.scenario.swarm.body_radius
    assert agents[..., 2].min() >= radius  # never below the ground
    assert interferer[:, 2].min() >= radius
    assert np.isclose(agents[..., 2].min(), radius)  # the ground was reached: it held them
    assert interferer[0, 2] - interferer[:, 2].min() > 10.0  # the interferer dived
    assert np.ptp(agents[..., 2], axis=0).max() > 3.0  # agents changed altitude


def test_the_3d_flock_starts_settled_and_stays_one_group_without_a_pursuer():
    sc = load_scenario("open-flock-3d", ["interferers=[]", "record.metrics=[scale]"])
    sim = Simulation(sc)
    start = sim.state.position.copy()
    d = np.linalg.norm(start[:, None] - start[None], axis=-1)[np.triu_indices(len(start), 1)]
    assert d.min() == pytest.approx(3.4)  # a cubic lattice at the spacing
    assert np.ptp(start[:, 2]) > 3.0  # in 3-D, not a layer
    assert np.all(sim.state.velocity == 0.0)  # hovering
    assert start[:, 2].min() > sc.swarm.body_radius + 3.0  # well above the ground
    m = run(sc).metrics
    assert m["max_groups"] == 1 and m["separated_max"] == 0 and m["collisions"] == 0
    assert m["min_agent_distance"] > 2.0


def test_without_the_ground_the_same_run_goes_below_it():
    sim = Simulation(load_scenario("open-flock-3d", ["duration=25", "world.ground=null"]))
    low = np.inf
    for _ in range(250):
        sim.step()
        low = min(low, sim.state.position[:, 2].min(), sim.interferers.state.position[0, 2])
    assert low < 0.0


# -- the ground and the ceiling ---------------------------------------------------------------


def test_hold_in_world_puts_bodies_on_the_limits_and_zeroes_velocity_into_them():
    state = VehicleState(
        np.array([[0.0, 0.0, -1.0], [0.0, 0.0, 0.1], [0.0, 0.0, 5.0], [0.0, 0.0, 12.0]]),
        np.array([[1.0, 0.0, -2.0], [0.0, 0.0, 1.0], [0.0, 0.0, -1.0], [0.0, 2.0, 3.0]]),
        np.array([[0.0, 0.0, -9.0], [0.0, 0.0, 1.0], [0.0, 0.0, -1.0], [0.0, 0.0, 4.0]]),
    )
    out = hold_in_world(state, 0.0, 10.0, 0.3)
    np.testing.assert_array_equal(out.position[:, 2], [0.3, 0.3, 5.0, 9.7])
    np.testing.assert_array_equal(out.velocity[:, 2], [0.0, 1.0, -1.0, 0.0])  # away: kept
    np.testing.assert_array_equal(out.velocity[:, :2], state.velocity[:, :2])
    np.testing.assert_array_equal(out.acceleration[:, 2], [0.0, 1.0, -1.0, 0.0])
    assert state.position[0, 2] == -1.0  # the input is not modified


def test_a_ceiling_holds_a_climbing_swarm_and_interferer():
    sim = Simulation(
        load_scenario(
            "open-flock-3d",
            [
                "duration=10",
                "world.ground=null",
                "world.ceiling=12.0",
                "interferers.0.start=[-1.0,0.0,-1.0]",
            ],
        )
    )
    high = -np.inf
    for _ in range(100):
        sim.step()
        high = max(high, sim.state.position[:, 2].max(), sim.interferers.state.position[0, 2])
    assert high <= 12.0 - sim.scenario.swarm.body_radius


# -- the pincer --------------------------------------------------------------------------------


def _pincer(index, **extra):
    return dict(strategy="pincer", start=(-40.0, 5.0 * index, 3.0), index=index, **extra)


def _bearing(points, centre):
    return np.arctan2(points[..., 1] - centre[1], points[..., 0] - centre[0])


def test_two_pincers_close_from_opposite_sides():
    rng = np.random.default_rng(4)
    swarm = rng.uniform(-5.0, 5.0, (10, 3)) * [1, 1, 0] + [0.0, 0.0, 3.0]
    c = swarm.mean(axis=0)
    both = dict(bearing=0.5, close_time=40.0)
    it, path = _fly([_pincer(0, **both), _pincer(1, **both)], swarm, 50.0)
    at_close = round(40.0 / 0.1) - 1  # the last step before the close-in
    for k, s in enumerate(it.strategies):
        assert s.phase == "close" and s.closed_at == pytest.approx(40.0)
        # Each waited on its station until the common close_time.
        goal = station(swarm, k, 2, 0.5, 15.0)
        assert np.linalg.norm(path[at_close, k] - goal) <= STATION_TOLERANCE
    later = at_close + 20  # 2 s into the close-in
    b = _bearing(path[later], c)
    gap = abs((b[0] - b[1] + math.pi) % (2 * math.pi) - math.pi)
    assert gap == pytest.approx(math.pi, abs=0.1)
    assert b[0] == pytest.approx(0.5, abs=0.1)
    r = np.linalg.norm(path[later] - c, axis=1)
    assert np.all(r < np.linalg.norm(path[at_close] - c, axis=1) - 2.0)  # closing in


def test_without_a_close_time_each_closes_once_on_station():
    swarm = np.array([[0.0, 0.0, 3.0], [2.0, 0.0, 3.0], [0.0, 2.0, 3.0]])
    it, path = _fly([_pincer(1, standoff=5.0)], swarm, 40.0)
    s = it.strategies[0]
    assert s.phase == "close"
    goal = station(swarm, 1, 2, 0.0, 5.0)
    k = round(s.closed_at / 0.1) - 1
    assert np.linalg.norm(path[k, 0] - goal) <= STATION_TOLERANCE
    assert np.linalg.norm(path[-1, 0] - swarm.mean(axis=0)) < 1.0  # then closed in


def test_three_pincers_spread_evenly():
    swarm = np.array([[0.0, 0.0, 3.0], [2.0, 0.0, 3.0], [0.0, 2.0, 3.0]])
    stations = np.array([station(swarm, k, 3, 0.0, 10.0) for k in range(3)])
    b = np.sort(_bearing(stations, swarm.mean(axis=0)))
    np.testing.assert_allclose(np.diff(b), 2 * math.pi / 3, atol=1e-12)
    r = np.linalg.norm(stations - swarm.mean(axis=0), axis=1)
    edge = np.hypot(*(swarm[:, :2] - swarm.mean(axis=0)[:2]).T).max()
    np.testing.assert_allclose(r, edge + 10.0)


def test_a_pincer_scenario_runs_the_same_on_both_engines():
    overrides = [
        "duration=6", "swarm.n=6",
        'interferers=[{"strategy": "pincer", "start": [-30.0, 0.0, 3.0], "index": 0,'
        ' "standoff": 5.0, "close_time": 3.0},'
        ' {"strategy": "pincer", "start": [-30.0, 4.0, 3.0], "index": 1,'
        ' "standoff": 5.0, "close_time": 3.0}]',
    ]  # fmt: skip
    paths = {}
    for engine in ("batch", "reference"):
        sim = Simulation(load_scenario("open-flock", [*overrides, f"engine={engine}"]))
        p = []
        for _ in range(60):
            sim.step()
            p.append(sim.interferers.state.position.copy())
        paths[engine] = np.array(p)
        assert all(s.phase == "close" for s in sim.interferers.strategies)
    np.testing.assert_array_equal(paths["batch"], paths["reference"])


# -- validation ---------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("override", "words"),
    [
        ("world.ground=abc", "world.ground"),
        ("world.ceiling=0.4", "world.ceiling = 0.4 m is less than 2 * swarm.body_radius"),
        ("world.floor=0", "world.floor: unknown field"),
        ("interferers.0.level=3", "level"),
    ],
)
def test_bad_world_and_pursuit_fields_are_named_in_one_line(override, words):
    with pytest.raises(ParamsError) as err:
        load_scenario("open-flock-3d", [override])
    assert words in str(err.value)
    assert "\n" not in str(err.value).strip()


def test_a_pincer_index_beyond_its_count_is_refused():
    with pytest.raises(ParamsError) as err:
        load_scenario(
            "open-flock",
            ['interferers=[{"strategy": "pincer", "start": [-30.0, 0.0, 3.0], "index": 2}]'],
        )
    assert "index=2 is not below count=2" in str(err.value)
    assert "\n" not in str(err.value).strip()
