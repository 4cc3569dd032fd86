"""Sensing: range, latency, dropout, the error models and their plug-in point."""

from typing import Literal

import numpy as np
import pytest
import yaml
from pydantic import Field

from shoal.onboard.params import ParamsError
from shoal.sim.scenario import Scenario, load_scenario
from shoal.sim.simulate import Simulation, run
from shoal.world.sensors import (
    ERROR_MODELS,
    BaseErrorConfig,
    DetectionConfig,
    ErrorModel,
    GaussianConfig,
    GaussianError,
    LocalizationConfig,
    NoiseConfig,
    Sensing,
    SensingConfig,
    make_error_model,
    register_error_model,
)
from shoal.world.sensors.error_template import TemplateError, TemplateErrorConfig

#: the shipped evasion scenario with the ideal sensor instead of its UVDAR model
IDEAL = ["sensing.neighbors.uvdar=null", "sensing.interferers.uvdar=null"]


def _sensing(cfg=None, seed=0, planar=True):
    return Sensing(cfg or SensingConfig(), 8.0, 0.1, np.random.default_rng(seed), planar=planar)


def _line(xs):
    return np.column_stack([xs, np.zeros(len(xs)), np.full(len(xs), 3.0)])


def test_neighbors_only_within_range_and_relative_positions_exact_without_noise():
    pos = _line([0.0, 5.0, 14.0])
    obs = _sensing().observe(0.0, pos, np.zeros((3, 3)), np.zeros((0, 3)))
    pairs = set(zip(obs.neighbor_owner.tolist(), obs.neighbor_id.tolist(), strict=True))
    assert pairs == {(0, 1), (1, 0)}  # 9 m and 14 m are beyond r_B = 8 m
    for o, i, rel in zip(obs.neighbor_owner, obs.neighbor_id, obs.neighbor_rel, strict=True):
        np.testing.assert_allclose(rel, pos[i] - pos[o])


def test_interferer_detection_range():
    pos = _line([0.0, 20.0])
    intr = np.array([[11.0, 0.0, 3.0]])
    obs = _sensing().observe(0.0, pos, np.zeros((2, 3)), intr)
    assert obs.interferer_owner.tolist() == [0, 1]  # 11 m and 9 m, both inside 12 m
    obs = _sensing(SensingConfig(interferers=DetectionConfig(range=10.0))).observe(
        0.0, pos, np.zeros((2, 3)), intr
    )
    assert obs.interferer_owner.tolist() == [1]


def test_perceptions_split_per_agent():
    pos = _line([0.0, 3.0, 6.0])
    obs = _sensing().observe(1.5, pos, np.zeros((3, 3)), np.array([[0.0, 4.0, 3.0]]))
    per = obs.perceptions()
    assert [p.neighbor_ids.tolist() for p in per] == [[1, 2], [0, 2], [0, 1]]
    assert all(p.time == 1.5 for p in per)
    assert all(p.neighbor_velocities is None for p in per)
    np.testing.assert_allclose(per[2].interferer_positions, [[-6.0, 4.0, 0.0]])


def test_ground_truth_velocity_is_an_explicit_option():
    pos = _line([0.0, 3.0])
    vel = np.array([[1.0, 0, 0], [0, 2.0, 0]])
    cfg = SensingConfig(neighbors=LocalizationConfig(velocity="ground_truth"))
    per = _sensing(cfg).observe(0.0, pos, vel, np.zeros((0, 3))).perceptions()
    np.testing.assert_allclose(per[0].neighbor_velocities, [[0, 2.0, 0]])


def test_latency_delivers_old_measurements():
    cfg = SensingConfig(neighbors=LocalizationConfig(latency=0.2))
    s = _sensing(cfg)
    outs = []
    for k in range(4):
        pos = _line([0.0, 3.0 + k])
        outs.append(s.observe(0.1 * k, pos, np.zeros((2, 3)), np.zeros((0, 3))))
    assert len(outs[0].neighbor_id) == 0 and len(outs[1].neighbor_id) == 0
    # at step 3, the measurement of step 1 (neighbour at x = 4)
    np.testing.assert_allclose(outs[3].perceptions()[0].neighbor_positions, [[4.0, 0, 0]])


def test_dropout_fraction():
    n = 60
    pos = np.zeros((n, 3))
    pos[:, 0] = np.linspace(0, 5, n)
    cfg = SensingConfig(neighbors=LocalizationConfig(dropout=0.25))
    obs = _sensing(cfg, seed=4).observe(0.0, pos, np.zeros((n, 3)), np.zeros((0, 3)))
    frac = len(obs.neighbor_id) / (n * (n - 1))
    assert 0.7 < frac < 0.8


def test_noise_statistics_and_planar():
    n = 2
    pos = _line([0.0, 5.0])
    cfg = SensingConfig(
        neighbors=LocalizationConfig(noise=NoiseConfig(range_fraction=0.1, lateral_fraction=0.02))
    )
    s = _sensing(cfg, seed=7)
    rels = np.array(
        [
            s.observe(0.0, pos, np.zeros((n, 3)), np.zeros((0, 3))).neighbor_rel[0]
            for _ in range(4000)
        ]
    )
    assert np.all(rels[:, 2] == 0.0)  # 2-D: error stays in the plane
    assert rels[:, 0].std() == pytest.approx(0.5, rel=0.08)  # range error 10 % of 5 m
    assert rels[:, 1].std() == pytest.approx(0.1, rel=0.08)  # lateral 2 % of 5 m
    assert rels[:, 0].mean() == pytest.approx(5.0, abs=0.03)


def test_same_seed_same_noise():
    pos = _line([0.0, 4.0, 7.0])
    cfg = SensingConfig(neighbors=LocalizationConfig(noise=NoiseConfig(sigma=0.3), dropout=0.2))
    a = _sensing(cfg, seed=11).observe(0.0, pos, np.zeros((3, 3)), np.zeros((0, 3)))
    b = _sensing(cfg, seed=11).observe(0.0, pos, np.zeros((3, 3)), np.zeros((0, 3)))
    assert np.array_equal(a.neighbor_rel, b.neighbor_rel)
    assert np.array_equal(a.neighbor_id, b.neighbor_id)


# -- the gaussian error model ---------------------------------------------------------------


def _many(model, rel, count, seed=3):
    """``count`` measurements of the rows ``rel`` (P, 3): (count, P, 3)."""
    rng = np.random.default_rng(seed)
    return np.stack([model.apply(rel, rng) for _ in range(count)])


def _basis(u):
    """Two unit vectors completing the unit vector ``u`` to an orthonormal basis."""
    a = np.cross(u, [0.0, 0.0, 1.0] if abs(u[2]) < 0.9 else [1.0, 0.0, 0.0])
    a /= np.linalg.norm(a)
    return a, np.cross(u, a)


def test_gaussian_range_error_is_along_and_lateral_across_the_line_of_sight():
    rel = np.array([[3.0, -4.0, 12.0]])  # 13 m, out of every axis
    d, u = 13.0, rel[0] / 13.0
    cfg = GaussianConfig(range_fraction=0.1, lateral_fraction=0.02)
    err = _many(GaussianError(cfg, planar=False), rel, 6000)[:, 0] - rel[0]
    a, b = _basis(u)
    assert (err @ u).std() == pytest.approx(0.1 * d, rel=0.05)
    assert (err @ a).std() == pytest.approx(0.02 * d, rel=0.05)
    assert (err @ b).std() == pytest.approx(0.02 * d, rel=0.05)
    assert abs((err @ u).mean()) < 0.05 and abs((err @ a).mean()) < 0.01
    iso = _many(GaussianError(GaussianConfig(sigma=0.3), planar=False), rel, 6000)[:, 0] - rel
    np.testing.assert_allclose(iso.std(axis=0), 0.3, rtol=0.05)


def test_gaussian_error_stays_planar_in_2d():
    rel = np.array([[3.0, 4.0, 0.0], [1.0, 0.0, -2.0]])
    cfg = GaussianConfig(sigma=0.1, range_fraction=0.1, lateral_fraction=0.05)
    got = _many(GaussianError(cfg, planar=True), rel, 4000)
    np.testing.assert_array_equal(got[..., 2], np.broadcast_to(rel[:, 2], got.shape[:2]))
    err = got[:, 0] - rel[0]
    u, across = rel[0] / 5.0, np.array([-0.8, 0.6, 0.0])  # horizontal, across the sight
    assert (err @ across).std() == pytest.approx(np.hypot(0.1, 0.05 * 5.0), rel=0.05)
    assert (err @ u).std() == pytest.approx(np.hypot(0.1, 0.1 * 5.0), rel=0.05)


def test_gaussian_draws_follow_the_documented_order():
    # n1 (P, 3), n2 (P, 1), n3 (P, 3) per call; nothing drawn without error or observations
    rel = np.random.default_rng(0).normal(size=(5, 3))
    rng, twin = np.random.default_rng(9), np.random.default_rng(9)
    out = GaussianError(GaussianConfig(sigma=0.5), planar=False).apply(rel, rng)
    np.testing.assert_array_equal(out, rel + 0.5 * twin.standard_normal((5, 3)))
    twin.standard_normal((5, 1)), twin.standard_normal((5, 3))
    assert rng.random() == twin.random()
    for cfg, rows in ((GaussianConfig(), rel), (GaussianConfig(sigma=1.0), rel[:0])):
        assert GaussianError(cfg, planar=True).apply(rows, rng) is rows
    assert rng.random() == twin.random()


def test_noise_without_model_is_gaussian_and_is_written_as_before():
    sc = load_scenario("evasion", [*IDEAL, "sensing.neighbors.noise.sigma=0.05"])
    noise = sc.sensing.neighbors.noise
    assert isinstance(noise, NoiseConfig) and NoiseConfig is GaussianConfig
    assert noise.sigma == 0.05 and isinstance(make_error_model(noise, True), GaussianError)
    written = yaml.safe_load(sc.to_yaml())["sensing"]["neighbors"]["noise"]
    assert written == {"sigma": 0.05, "range_fraction": 0.0, "lateral_fraction": 0.0}
    explicit = load_scenario(
        "evasion", [*IDEAL, "sensing.neighbors.noise={model: gaussian, sigma: 0.05}"]
    )
    assert explicit == sc
    with pytest.raises(ParamsError, match=r"noise\.model = 'nope': .*registered: gaussian"):
        load_scenario("evasion", [*IDEAL, "sensing.interferers.noise.model=nope"])
    assert ERROR_MODELS.tags[0] == "gaussian" and ERROR_MODELS.default == "gaussian"


# -- the template error model ---------------------------------------------------------------


def test_template_error_grows_with_distance_and_stays_planar():
    for name, field in TemplateErrorConfig.model_fields.items():
        assert field.description and "[" in field.description, name
    rel = np.array([[6.0, 8.0, 0.0], [0.0, 0.0, 0.0]])
    cfg = TemplateErrorConfig(sigma=0.1, growth=0.02)
    err = _many(TemplateError(cfg, planar=True), rel, 4000) - rel
    np.testing.assert_allclose(err[:, 0, :2].std(axis=0), 0.1 + 0.02 * 10.0, rtol=0.05)
    np.testing.assert_allclose(err[:, 1, :2].std(axis=0), 0.1, rtol=0.05)
    assert np.all(err[..., 2] == 0.0)
    rows = np.zeros((0, 3))
    assert TemplateError(cfg, planar=False).apply(rows, np.random.default_rng(0)) is rows


# -- the plug-in point: a model registered from a test ----------------------------------------


class BiasConfig(BaseErrorConfig):
    """A test model's settings: a constant offset of every measurement."""

    model: Literal["test-bias"] = Field("test-bias", description="test model [-]")
    bias: tuple[float, float, float] = Field((0.0, 0.0, 0.0), description="offset [m]")


class BiasError(ErrorModel):
    """Adds ``bias`` to every measured relative position; draws nothing."""

    config_class = BiasConfig

    def apply(self, relative, rng):
        return relative + np.asarray(self.config.bias)


@pytest.fixture
def bias_registered():
    register_error_model(BiasError)
    yield
    ERROR_MODELS.unregister("test-bias")


def _pair(bias, engine):
    # 4 m apart across y, beyond d_C: cohesion pulls each towards where it sees the other
    return Scenario.from_dict(
        {
            "name": "bias",
            "duration": 2.0,
            "engine": engine,
            "swarm": {"positions": [[0.0, 0.0, 3.0], [0.0, 4.0, 3.0]]},
            "sensing": {"neighbors": {"noise": {"model": "test-bias", "bias": bias}}},
        }
    )


def test_a_registered_error_model_is_what_the_controllers_perceive(bias_registered):
    sc = _pair([0.5, 0.0, 0.0], "batch")
    assert isinstance(sc.sensing.neighbors.noise, BiasConfig)
    assert isinstance(sc.sensing.interferers.noise, GaussianConfig)
    assert Scenario.from_dict(yaml.safe_load(sc.to_yaml())) == sc  # its fields are written
    sim = Simulation(sc)
    pos = sim.state.position
    per = sim.sensing.observe(0.0, pos, sim.state.velocity, np.zeros((0, 3))).perceptions()
    np.testing.assert_allclose(per[0].neighbor_positions, [pos[1] - pos[0] + [0.5, 0, 0]])
    np.testing.assert_allclose(per[1].neighbor_positions, [pos[0] - pos[1] + [0.5, 0, 0]])
    with pytest.raises(ParamsError, match=r"noise\.sigma = .*a setting of: gaussian"):
        Scenario.from_dict(
            {
                "swarm": {"positions": [[0.0, 0.0, 3.0]]},
                "sensing": {"neighbors": {"noise": {"model": "test-bias", "sigma": 1.0}}},
            }
        )


@pytest.mark.parametrize("engine", ["batch", "reference"])
def test_a_registered_error_model_steers_a_run(bias_registered, engine):
    # both agents see the other 1 m further along +x than it is: the pair drifts to +x;
    # without the bias the forces have no x component at all
    biased = run(_pair([1.0, 0.0, 0.0], engine)).final_positions
    unbiased = run(_pair([0.0, 0.0, 0.0], engine)).final_positions
    assert np.all(biased[:, 0] > 0.005)
    np.testing.assert_array_equal(unbiased[:, 0], 0.0)


def test_the_uvdar_sensor_given_the_positions_senses_what_it_senses_from_the_vectors(
    monkeypatch,
):
    # a large swarm's UVDAR sensor takes each pair's relative position from the positions
    # (no (P, 3) vectors from the search): the same run, bit for bit, at any size
    from shoal.world.sensors import localization, uvdar

    sc = load_scenario("open-flock", ["swarm.n=200", "duration=1.5"])
    given = []
    sense = uvdar.UvdarSensor.sense

    def spied(self, owner, target, relative, *args, **kw):  # type: ignore[no-untyped-def]
        given.append(relative is None)
        return sense(self, owner, target, relative, *args, **kw)

    monkeypatch.setattr(uvdar.UvdarSensor, "sense", spied)
    vectors = run(sc).final_positions
    assert given and not any(given)  # below POSITIONS_AGENTS: the search's vectors
    given.clear()
    monkeypatch.setattr(localization, "POSITIONS_AGENTS", 0)
    positions = run(sc).final_positions
    assert any(given)  # the neighbour sensor given the positions (not the interferer's)
    assert positions.tobytes() == vectors.tobytes()
