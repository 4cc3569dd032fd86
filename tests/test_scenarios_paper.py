"""The shipped scenarios as the paper describes them, for every seed and swarm size asked.

shock50 is a settled 3-D ball above the ground whose interferer is detected and leaves for
any N and seed (the ``approach`` strategy); open-flock's interferer starts outside the swarm
for any N (``outside``); enlarged-detection reacts from its 24 m detection range, farther
than no-evasion without escaping, and splits the swarm around t = 30 s.
"""

from __future__ import annotations

import numpy as np
import pytest

from shoal.sim.scenario import load_scenario
from shoal.sim.simulate import Simulation, run
from shoal.studies.reproduce import derived_quantities, subgroups
from shoal.view.plots import load_run
from shoal.world.interferers import Interferers
from shoal.world.interferers.approach import STOP_TOLERANCE, ApproachInterferer
from shoal.world.interferers.base import start_outside

SHORT = ["duration=20"]  # the approach, the hold and the retreat take about 16 s

#: the ideal sensor instead of the scenarios' UVDAR model
IDEAL = ["sensing.neighbors.uvdar=null", "sensing.interferers.uvdar=null"]


# -- shock50: a ball above the ground ----------------------------------------------------------


@pytest.mark.parametrize("seed", range(10))
def test_shock50_settles_into_a_ball_above_the_ground(seed):
    sc = load_scenario("shock50", [f"seed={seed}", "duration=0.1"])
    assert sc.dimensions == 3 and sc.swarm.generator.kind == "ball" and sc.swarm.frozen
    sim = Simulation(sc, events=False)  # runs the settle phase
    z = sim.state.position[:, 2]
    assert z.min() > sc.swarm.body_radius + 0.5
    assert np.ptp(z) > 5.0  # a ball, not a disc


@pytest.mark.parametrize("n", [20, 50, pytest.param(200, marks=pytest.mark.slow)])
def test_shock50_alarm_and_all_clear_for_any_n_and_seed(n):
    for seed in range(5):
        res = run(load_scenario("shock50", [f"swarm.n={n}", f"seed={seed}", *SHORT]))
        m = res.metrics
        assert m["alarm_steps"] is not None, (n, seed)  # everyone alarmed
        assert m["clear_steps"] is not None, (n, seed)  # and everyone Normal again
        assert m["alarm_steps_inclusive"] == m["alarm_steps"] + 1
        assert m["clear_steps_inclusive"] == m["clear_steps"] + 1
        # the approach stops at stop_distance from the nearest agent, never closer
        assert 6.0 - 1e-9 <= m["min_interferer_distance"] < 6.0 + STOP_TOLERANCE + 0.01


def test_shock50_planar_keeps_the_disc_and_works_for_other_seeds():
    for seed in (0, 7):
        sc = load_scenario("shock50-planar", [f"seed={seed}", *SHORT])
        assert sc.dimensions == 2
        m = run(sc).metrics
        assert m["alarm_steps"] >= 5 and m["clear_steps"] is not None


def test_shock_step_readings_on_a_run(tmp_path):
    sc = load_scenario("shock50", SHORT)
    res = run(sc, tmp_path)
    q = derived_quantities(tmp_path, res.metrics, sc.params.escape.d_e1)
    assert q["alarm_steps"] == q["origin_hops"]  # one hop per step after the detection
    assert q["alarm_steps_inclusive"] == q["origin_hops"] + 1


# -- the approach strategy ---------------------------------------------------------------------


def _approach(**kw):
    cfg = dict(strategy="approach", start=[30.0, 0.0, 0.0], speed=1.8, hold=2.0)
    return Interferers([{**cfg, **kw}], 2.0, 2.0, np.zeros(3))


def _fly(it, swarm, seconds, dt=0.1, substeps=10):
    nearest = []
    for k in range(round(seconds / dt)):
        it.command(k * dt, swarm)
        it.advance(dt / substeps, substeps)
        nearest.append(np.linalg.norm(swarm - it.state.position[0], axis=1).min())
    return np.array(nearest)


def test_approach_stops_holds_and_leaves_by_the_nearest_agent():
    swarm = np.array([[0.0, 0.0, 0.0], [2.0, 3.0, 0.0], [-2.0, -3.0, 1.0]])
    it = _approach(stop_distance=6.0, leave_distance=15.0)
    d = _fly(it, swarm, 40.0)
    s = it.strategies[0]
    assert d.min() >= 6.0 - 1e-9 and d.min() < 6.0 + STOP_TOLERANCE
    assert list(s.phases) == ["approach", "hold", "leave", "done"]
    assert s.phases["leave"] - s.phases["hold"] == pytest.approx(2.0, abs=0.11)
    assert d[-1] >= 15.0 and it.state.velocity[0] == pytest.approx(np.zeros(3), abs=1e-6)
    assert np.abs(it.state.velocity).max() <= 1.8 + 1e-9  # speed 1.8 m/s, never above


def test_approach_config_is_validated():
    with pytest.raises(ValueError, match="leave_distance"):
        ApproachInterferer(
            strategy="approach", start=[1, 0, 0], speed=1.0, stop_distance=6, leave_distance=5
        )
    with pytest.raises(ValueError, match="stop_distance"):
        ApproachInterferer(strategy="approach", start=[1, 0, 0], speed=1.0, stop_distance=-1)


# -- starts outside the swarm ------------------------------------------------------------------


@pytest.mark.parametrize("n", [50, 300, 1000])
def test_open_flock_interferer_starts_outside_the_swarm(n):
    sc = load_scenario("open-flock", [f"swarm.n={n}", "duration=0.1"])
    sim = Simulation(sc, events=False)
    d = np.linalg.norm(sim.state.position - sim.interferers.state.position[0], axis=1)
    assert d.min() > sc.params.escape.d_e1
    assert d.min() >= 60.0 - 1e-9  # `outside: 60`
    res = run(load_scenario("open-flock", [f"swarm.n={n}", "duration=0.5"]))
    assert res.metrics["t_s"] is None and res.metrics["collisions"] == 0


def test_start_outside_is_beyond_every_agent():
    rng = np.random.default_rng(3)
    swarm = rng.normal(size=(200, 3)) * 10.0
    for direction in ([1.0, 0, 0], [-1.0, 2.0, 0.5], [0, 0, -3.0]):
        p = start_outside(direction, swarm, 7.0)
        assert np.linalg.norm(swarm - p, axis=1).min() >= 7.0
    with pytest.raises(ValueError, match="direction"):
        start_outside([0.0, 0.0, 0.0], swarm, 7.0)
    config = dict(strategy="pursue_nearest", start=[-1.0, 0.0, 0.0], frame="swarm", outside=5.0)
    with pytest.raises(ValueError, match="swarm_positions"):
        Interferers([config], 2.0, 2.0, np.zeros(3))


# -- enlarged detection ------------------------------------------------------------------------


@pytest.fixture(scope="module")
def enlarged(tmp_path_factory):
    root = tmp_path_factory.mktemp("enlarged")
    out = {}
    for key, name, over in (
        ("plain", "no-evasion", []),
        ("enlarged", "enlarged-detection", []),
        ("enlarged-12", "enlarged-detection", ["sensing.interferers.range=12"]),
    ):
        # the baselines' shapes are those of the ideal sensor: with UVDAR's errors the plain
        # baseline splits around the interferer (docs/calibration.md, reported as not matched)
        sc = load_scenario(name, [*IDEAL, *over])
        res = run(sc, root / key)
        q = derived_quantities(root / key, res.metrics, sc.params.escape.d_e1)
        out[key] = (sc, res, q, load_run(root / key))
    return out


@pytest.mark.slow
def test_enlarged_detection_range_matters(enlarged):
    _, a, qa, _ = enlarged["enlarged"]
    _, b, qb, _ = enlarged["enlarged-12"]
    assert not np.array_equal(a.final_positions, b.final_positions)
    assert qa["t_d"] < qb["t_d"]  # the reaction starts at the detection range


@pytest.mark.slow
def test_enlarged_detection_reacts_at_24_m(enlarged):
    _, _, q, data = enlarged["enlarged"]
    d = np.linalg.norm(data["positions"] - data["interferers"][:, :1], axis=2).min(axis=1)
    k = int(np.searchsorted(data["times"], q["t_d"]))
    assert 22.0 < d[k] <= 24.0


@pytest.mark.slow
def test_enlarged_detection_keeps_farther_does_not_escape_and_splits_near_30_s(enlarged):
    sc, _, q, data = enlarged["enlarged"]
    _, _, base, _ = enlarged["plain"]
    assert q["settled_mean"] > base["settled_mean"] + 1.0
    assert q["escaped"] == "no"
    t, pos, ipos = data["times"], data["positions"], data["interferers"]
    d = np.linalg.norm(pos[:, :, None] - ipos[:, None], axis=3).min(axis=2).mean(axis=1)
    assert d[-1] < sc.params.escape.d_e1
    window = (t >= 25.0) & (t <= 35.0)
    assert subgroups(pos[window], ipos[window], sc.params.neighbor_radius).max() >= 2
    assert q["max_agent_distance"] > base["max_agent_distance"]
    assert q["min_agent_distance"] > 2 * sc.swarm.body_radius and q["collisions"] == 0


def test_subgroups_geometry():
    pos = np.array([[[0.0, 0, 0], [4.0, 0, 0], [20.0, 0, 0]]] * 2)
    ipos = np.array([[[2.0, 0.5, 0]], [[2.0, 5.0, 0]]])
    # step 0: the interferer cuts the only link; step 1: the pair is linked, 20 m is alone
    assert list(subgroups(pos, ipos, reach=8.0)) == [3, 2]
    assert list(subgroups(pos, ipos[:, :0], reach=8.0)) == [2, 2]
