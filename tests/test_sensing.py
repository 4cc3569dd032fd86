import numpy as np
import pytest

from shoal.sensors import DetectionConfig, LocalizationConfig, NoiseConfig, Sensing, SensingConfig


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
