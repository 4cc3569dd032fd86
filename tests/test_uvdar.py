"""The UVDAR sensor model: detection probability, field of view, occlusion, identification delay,
errors, determinism, configuration and both engines."""

import math
from collections import Counter

import numpy as np
import pyarrow.parquet as pq
import pytest

from shoal.onboard.params import ParamsError
from shoal.sim.scenario import load_scenario
from shoal.sim.simulate import run
from shoal.world.sensors import (
    CameraConfig,
    DetectionConfig,
    LocalizationConfig,
    Sensing,
    SensingConfig,
    UvdarConfig,
    UvdarError,
    UvdarErrorConfig,
    UvdarSensor,
    detection_probability,
    make_error_model,
    uvdar,
)

DT = 0.1
NO_ERR = UvdarErrorConfig(range_fraction=0.0, range_fraction_two=0.0, bearing_std=0.0)

#: the shipped evasion scenario with the ideal sensor instead of its UVDAR model
IDEAL = ["sensing.neighbors.uvdar=null", "sensing.interferers.uvdar=null"]


def _uv(**kw):
    base = {"marker_dropout": 0.0, "decode_time": 0.0, "errors": NO_ERR}
    base.update(kw)
    return UvdarConfig(**base)


def _sensing(uv, seed=0, body_radius=0.3, nb_range=20.0, planar=True, **kw):
    cfg = SensingConfig(
        neighbors=LocalizationConfig(range=nb_range, uvdar=uv, **kw),
        interferers=DetectionConfig(),
    )
    return Sensing(cfg, 8.0, DT, np.random.default_rng(seed), planar, body_radius=body_radius)


def _pairs(obs):
    return set(zip(obs.neighbor_owner.tolist(), obs.neighbor_id.tolist(), strict=True))


def _observe(s, pos, vel=None, step=0):
    vel = np.zeros_like(pos) if vel is None else vel
    return s.observe(step * DT, pos, vel, np.zeros((0, 3)))


# -- detection probability --------------------------------------------------------------------


def test_detection_probability_is_one_inside_zero_past_the_max_and_monotone():
    d = np.linspace(0.0, 20.0, 2001)
    p = detection_probability(d, 12.0, 15.0)
    assert np.all(p[d <= 12.0] == 1.0) and np.all(p[d >= 15.0] == 0.0)
    assert np.all(np.diff(p) <= 0.0)
    assert np.all((p > 0) & (p < 1) == ((d > 12.0) & (d < 15.0)))
    assert detection_probability(np.array(13.5), 12.0, 15.0) == pytest.approx(0.5)
    # continuous: no step larger than the steepest slope, pi / (2 * 3 m), times the spacing
    assert np.max(np.abs(np.diff(p))) <= math.pi / 6 * 0.01 + 1e-12


@pytest.mark.parametrize("distance", [11.0, 12.75, 13.5, 14.25, 15.5])
def test_measured_detection_rate_matches_p(distance):
    p_pairs = 20000
    sensor = UvdarSensor(_uv(), 12.0, 15.0, DT, planar=True)
    owner = np.arange(p_pairs)
    rel = np.tile([distance, 0.0, 0.0], (p_pairs, 1))
    heading = np.zeros(p_pairs)
    keep, _ = sensor.sense(owner, owner, rel, heading, heading, p_pairs, np.random.default_rng(3))
    expected = float(detection_probability(np.array(distance), 12.0, 15.0))
    assert keep.mean() == pytest.approx(expected, abs=0.015)


def test_the_kept_pairs_ids_are_32_bit_and_too_many_targets_are_refused():
    sensor = UvdarSensor(_uv(), 12.0, 15.0, DT, planar=True)
    owner = np.array([0, 0, 1, 2], dtype=np.int64)
    target = np.array([1, 2, 0, 1], dtype=np.int64)
    rel = np.tile([5.0, 0.0, 0.0], (4, 1))
    heading = np.zeros(3)
    rng = np.random.default_rng(3)
    for _ in range(sensor.decode_steps + 1):  # the tracks decoded: pairs reported
        keep, measured = sensor.sense(owner, target, rel, heading, heading, 3, rng)
    k_owner, k_target, k_rel = sensor.publish(owner, target, measured, keep, np.zeros((3, 3)), 3)
    assert keep.any() and k_owner.dtype == k_target.dtype == np.int32
    assert k_owner.tolist() == owner[keep].tolist() and k_target.tolist() == target[keep].tolist()
    assert len(k_rel) == int(keep.sum())
    with pytest.raises(ValueError, match=r"2147483648 targets; at most 2147483647 of each"):
        sensor.sense(owner, target, rel, heading, heading, 2**31, rng)
    with pytest.raises(ValueError, match=r"neither the relative positions nor the positions"):
        sensor.sense(owner, target, None, heading, heading, 3, rng)


def test_interferer_ranges_scale_with_the_detection_range():
    cfg = SensingConfig(interferers=DetectionConfig(range=24.0, uvdar=UvdarConfig()))
    s = Sensing(cfg, 8.0, DT, np.random.default_rng(0))
    assert (s._it_uvdar.full_range, s._it_uvdar.max_range) == (24.0, 30.0)
    cfg = SensingConfig(interferers=DetectionConfig(uvdar=UvdarConfig(max_range=13.0)))
    s = Sensing(cfg, 8.0, DT, np.random.default_rng(0))
    assert (s._it_uvdar.full_range, s._it_uvdar.max_range) == (12.0, 13.0)


def test_marker_dropout_gives_the_derived_loss_rate():
    # 2 markers in view (target heading along the line of sight): lost when either is missed
    q, p_pairs = 0.2, 40000
    sensor = UvdarSensor(_uv(marker_dropout=q), 12.0, 15.0, DT, planar=True)
    owner = np.arange(p_pairs)
    rel = np.tile([5.0, 0.0, 0.0], (p_pairs, 1))
    zero = np.zeros(p_pairs)
    keep, _ = sensor.sense(owner, owner, rel, zero, zero, p_pairs, np.random.default_rng(1))
    assert keep.mean() == pytest.approx((1 - q) ** 2, abs=0.01)
    # 3 markers in view (target heading 45 degrees off): lost when two or three are missed
    sensor = UvdarSensor(_uv(marker_dropout=q), 12.0, 15.0, DT, planar=True)
    keep, _ = sensor.sense(
        owner, owner, rel, zero, np.full(p_pairs, math.pi / 4), p_pairs, np.random.default_rng(1)
    )
    assert keep.mean() == pytest.approx(1 - 3 * q**2 * (1 - q) - q**3, abs=0.01)


# -- field of view ----------------------------------------------------------------------------


def test_a_target_in_a_blind_sector_is_never_seen_and_the_heading_follows_the_velocity():
    front = (CameraConfig(azimuth=0.0, half_angle=math.radians(60)),)
    s = _sensing(_uv(cameras=front))
    pos = np.array([[0.0, 0.0, 3.0], [-4.0, 0.0, 3.0], [4.0, 0.5, 3.0]])
    vel = np.array([[1.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    for k in range(50):
        seen = _pairs(_observe(s, pos, vel, k))
        assert (0, 1) not in seen and (0, 2) in seen  # behind agent 0, in front of it
    # agent 0 turns round: now agent 1 is ahead, agent 2 behind
    vel[0] = [-1.0, 0.0, 0.0]
    seen = _pairs(_observe(s, pos, vel, 50))
    assert (0, 1) in seen and (0, 2) not in seen
    # below the heading speed the last heading stays
    vel[0] = [0.05, 0.0, 0.0]
    assert (0, 1) in _pairs(_observe(s, pos, vel, 51))


def test_the_default_cameras_see_all_round_in_the_plane():
    s = _sensing(_uv())
    angles = np.linspace(0, 2 * np.pi, 36, endpoint=False)
    pos = np.vstack([[0.0, 0.0, 3.0], np.column_stack([5 * np.cos(angles), 5 * np.sin(angles),
                                                       np.full(36, 3.0)])])  # fmt: skip
    pos[1:, :2] *= 1 + np.arange(36)[:, None] * 0.02  # no two targets on one line of sight
    seen = _pairs(_observe(s, pos))
    assert all((0, t) in seen for t in range(1, 37))


# -- occlusion --------------------------------------------------------------------------------


def test_a_target_exactly_behind_another_is_hidden_one_beside_is_not():
    pos = np.array([[0.0, 0.0, 3.0], [2.0, 0.0, 3.0], [4.0, 0.0, 3.0], [4.0, 1.0, 3.0]])
    s = _sensing(_uv(occlusion=True), body_radius=0.3)
    seen = _pairs(_observe(s, pos))
    assert (0, 1) in seen and (0, 2) not in seen and (0, 3) in seen
    assert (2, 0) not in seen and (1, 0) in seen  # symmetric, and nothing between 1 and 0
    s = _sensing(_uv(occlusion=False), body_radius=0.3)
    assert (0, 2) in _pairs(_observe(s, pos))


def test_a_hidden_target_gives_no_bearing_only_sighting_either():
    # 0 looks along +x at 1 (2 m) and 2 (4 m, exactly behind 1); 3 is beside, at 4 m, with
    # one marker lost (every draw of its second and third markers fails): a bearing only
    cfg = UvdarConfig(filter={}, bearing_only=True, occlusion=True, marker_dropout=0.5,
                      decode_time=0.0, errors=NO_ERR)  # fmt: skip
    sensor = UvdarSensor(cfg, 12.0, 15.0, DT, True, 0.3)
    pos = np.array([[0.0, 0.0, 3.0], [2.0, 0.0, 3.0], [4.0, 0.0, 3.0], [4.0, 1.5, 3.0]])
    i, j = np.array([0, 0, 0]), np.array([1, 2, 3])
    rel = pos[j] - pos[i]
    heading = np.zeros(4)

    class Draws:  # detection always, the marker draws per pair: all kept, all kept, one kept
        def random(self, size=None):
            if size == (3, 3):
                return np.array([[0.9, 0.9, 0.9], [0.9, 0.9, 0.9], [0.9, 0.1, 0.1]])
            return np.zeros(size)

        def standard_normal(self, size=None):
            return np.zeros(size)

    keep, _ = sensor.sense(i, j, rel, heading, heading, 4, Draws(), occluders=(i, j, rel))
    assert keep.tolist() == [True, False, False]  # 2 is hidden, 3 has one marker left
    assert sensor.bearing.tolist() == [False, False, True]  # the hidden 2 is no bearing


def test_an_agent_hides_the_interferer_behind_it():
    uv = _uv(occlusion=True)
    cfg = SensingConfig(interferers=DetectionConfig(uvdar=uv))
    s = Sensing(cfg, 8.0, DT, np.random.default_rng(0), True, body_radius=0.3)
    pos = np.array([[0.0, 0.0, 3.0], [2.0, 0.0, 3.0], [0.0, 3.0, 3.0]])
    obs = s.observe(0.0, pos, np.zeros((3, 3)), np.array([[6.0, 0.0, 3.0]]))
    assert obs.interferer_owner.tolist() == [1, 2]


# -- identification delay ---------------------------------------------------------------------


def _presence(s, schedule):
    """Observe two agents 5 m apart, the target out of range where ``schedule`` is False."""
    out = []
    for k, present in enumerate(schedule):
        pos = np.array([[0.0, 0.0, 3.0], [5.0 if present else 50.0, 0.0, 3.0]])
        out.append((0, 1) in _pairs(_observe(s, pos, step=k)))
    return out


def test_a_new_target_is_reported_exactly_after_the_decode_time():
    s = _sensing(_uv(decode_time=0.3), nb_range=20.0)
    got = _presence(s, [False, False] + [True] * 6)
    assert got == [False, False, False, False, False, True, True, True]


def test_a_short_gap_keeps_the_track_a_long_one_needs_decoding_again():
    s = _sensing(_uv(decode_time=0.3, track_timeout=1.0))
    # seen 5 steps, lost 1.0 s (10 steps: within the timeout), back
    got = _presence(s, [True] * 5 + [False] * 9 + [True] * 2)
    assert got[:5] == [False, False, False, True, True] and got[14:] == [True, True]
    s = _sensing(_uv(decode_time=0.3, track_timeout=1.0))
    # lost 1.1 s (11 steps unseen before the return): the code must be decoded again
    got = _presence(s, [True] * 5 + [False] * 11 + [True] * 4)
    assert got[16:] == [False, False, False, True]


# -- errors -----------------------------------------------------------------------------------


def _stats(model, distance, n=40000, seed=0):
    rel = np.tile([distance, 0.0, 0.0], (n, 1))
    out = model.apply(rel, np.random.default_rng(seed))
    return out - rel


def test_uvdar_error_bearing_precise_distance_std_proportional_planar_stays_planar():
    model = UvdarError(UvdarErrorConfig(), planar=True)
    for d in (2.0, 8.0):
        err = _stats(model, d)
        assert np.std(err[:, 0]) == pytest.approx(0.1 * d, rel=0.03)  # along the line of sight
        assert np.std(err[:, 1] / d) == pytest.approx(0.012, rel=0.03)  # bearing, rad
        assert np.all(err[:, 2] == 0.0)
    err3 = _stats(UvdarError(UvdarErrorConfig(), planar=False), 8.0)
    assert np.std(err3[:, 2] / 8.0) == pytest.approx(0.012, rel=0.03)
    two = UvdarError(UvdarErrorConfig(), True).apply_markers(
        np.tile([8.0, 0.0, 0.0], (40000, 1)), np.zeros(40000, bool), np.random.default_rng(0)
    )
    assert np.std(two[:, 0] - 8.0) == pytest.approx(0.2 * 8.0, rel=0.03)
    assert model.apply(np.zeros((0, 3)), np.random.default_rng(0)).shape == (0, 3)


def test_uvdar_error_is_registered_and_usable_alone():
    model = make_error_model(UvdarErrorConfig(), planar=True)
    assert isinstance(model, UvdarError)
    sc = load_scenario("evasion", [*IDEAL, "sensing.neighbors.noise.model=uvdar", "duration=1"])
    assert isinstance(sc.sensing.neighbors.noise, UvdarErrorConfig)
    assert run(sc).metrics["steps_run"] == 10


def test_uvdar_sensor_measurements_carry_the_error():
    uv = UvdarConfig(marker_dropout=0.0, decode_time=0.0)
    s = _sensing(uv, nb_range=20.0)
    pos = np.array([[0.0, 0.0, 3.0], [10.0, 0.0, 3.0]])
    errs = []
    for k in range(400):
        obs = _observe(s, pos, step=k)
        errs.append(obs.neighbor_rel[obs.neighbor_owner == 0][0] - (pos[1] - pos[0]))
    errs = np.array(errs)
    assert 0.7 < np.std(errs[:, 0]) < 2.3  # 0.1 d or 0.2 d, d = 10 m
    assert np.std(errs[:, 1]) < 0.2 and np.all(errs[:, 2] == 0)


# -- determinism, configuration, engines ------------------------------------------------------


def test_same_seed_same_observations():
    uv = UvdarConfig(occlusion=True)
    rng = np.random.default_rng(7)
    pos = rng.uniform(-6, 6, (30, 3))
    vel = rng.normal(size=(30, 3))

    def go(seed):
        s = _sensing(uv, seed=seed, planar=False)
        return [_observe(s, pos + k * DT * vel, vel, k) for k in range(8)]

    a, b, c = go(1), go(1), go(2)
    for x, y in zip(a, b, strict=True):
        assert np.array_equal(x.neighbor_owner, y.neighbor_owner)
        assert np.array_equal(x.neighbor_id, y.neighbor_id)
        assert np.array_equal(x.neighbor_rel, y.neighbor_rel)
    assert any(
        len(x.neighbor_rel) != len(z.neighbor_rel)
        or not np.array_equal(x.neighbor_rel, z.neighbor_rel)
        for x, z in zip(a, c, strict=True)
    )


@pytest.mark.parametrize(
    ("override", "field"),
    [
        ("sensing.neighbors.uvdar.marker_dropout=1.5", "marker_dropout"),
        ("sensing.interferers.uvdar.decode_time=-1", "decode_time"),
        ("sensing.neighbors.uvdar.max_range=-3", "max_range"),
        ("sensing.neighbors.uvdar.errors.bearing_std=-0.1", "bearing_std"),
        ("sensing.neighbors.uvdar.cameras=[{azimuth: 0, half_angle: 0}]", "half_angle"),
        ("sensing.neighbors.uvdar.cameras=[]", "cameras"),
        ("sensing.neighbors.uvdar.occlusion=3", "occlusion"),
        ("sensing.neighbors.uvdar.colour=1", "colour"),
    ],
)
def test_bad_values_give_one_line_errors_naming_the_field(override, field):
    with pytest.raises(ParamsError) as err:
        load_scenario("evasion", [override])
    assert field in str(err.value) and "\n" not in str(err.value)


def test_ranges_out_of_order_and_noise_with_uvdar_are_rejected():
    with pytest.raises(ParamsError, match=r"max_range .* must exceed full_range") as err:
        load_scenario(
            "evasion",
            ["sensing.neighbors.uvdar.full_range=10", "sensing.neighbors.uvdar.max_range=9"],
        )
    assert "\n" not in str(err.value)
    with pytest.raises(ParamsError, match="remove noise"):
        load_scenario(
            "evasion", ["sensing.neighbors.uvdar={}", "sensing.neighbors.noise.sigma=0.1"]
        )
    # an explicit max_range below the interferer sensor's scaled full range
    with pytest.raises(ValueError, match="max_range"):
        cfg = SensingConfig(
            interferers=DetectionConfig(range=24.0, uvdar=UvdarConfig(max_range=20))
        )
        Sensing(cfg, 8.0, DT, np.random.default_rng(0))


def test_a_sensor_without_uvdar_dumps_as_before():
    sc = load_scenario("evasion", IDEAL)
    assert "uvdar" not in sc.to_yaml()
    dumped = sc.model_dump(mode="json")["sensing"]
    assert "uvdar" not in dumped["neighbors"] and "uvdar" not in dumped["interferers"]
    on = load_scenario("evasion", [*IDEAL, "sensing.neighbors.uvdar={}"]).model_dump(mode="json")
    assert on["sensing"]["neighbors"]["uvdar"]["decode_time"] == 0.3


def test_both_engines_give_identical_runs_with_uvdar(tmp_path):
    sets = [
        "sensing.neighbors.uvdar={occlusion: true}",
        "sensing.interferers.uvdar={}",
        "duration=25",
        "seed=3",
    ]
    tables = {}
    for engine in ("reference", "batch"):
        out = tmp_path / engine
        run(load_scenario("evasion", [*sets, f"engine={engine}"]), out_dir=out)
        tables[engine] = {p.name: pq.read_table(p) for p in sorted(out.glob("*.parquet"))}
    assert tables["reference"].keys() == tables["batch"].keys() and tables["batch"]
    for name, table in tables["reference"].items():
        if name == "events.parquet":  # the same events, in an engine's own order
            assert _multiset(table) == _multiset(tables["batch"][name]) and table.num_rows
        else:  # bit for bit, NaN equal to NaN
            assert _values(table) == _values(tables["batch"][name]), name


def _values(table):
    return {k: [None if v != v else v for v in col] for k, col in table.to_pydict().items()}


def _multiset(table):
    return Counter(
        tuple(sorted((k, None if v != v else v) for k, v in r.items())) for r in table.to_pylist()
    )


# -- the compiled sensor against its numpy code ------------------------------------------------


def _senses_as(via, sensor, keep, measured, args, bits, pos, after, **kw):  # type: ignore
    """``via`` given the positions ``pos`` (its ``relative`` None in ``args``), on a generator
    of ``bits``, senses what ``sensor`` sensed from the pairs' vectors: the same pairs kept,
    the same bits and tracks, its generator left at ``after`` (the sensor's)."""
    g = np.random.Generator(bits)
    k, m = via.sense(*args, g, positions=(pos, pos), **kw)
    np.testing.assert_equal(g.bit_generator.state, after)
    np.testing.assert_array_equal(k, keep)
    assert m.tobytes() == measured.tobytes()
    np.testing.assert_array_equal(via.three, sensor.three)
    np.testing.assert_array_equal(via.bearing, sensor.bearing)
    assert via._keys.tolist() == sensor._keys.tolist()
    assert via._last.tolist() == sensor._last.tolist()


@pytest.mark.parametrize(
    "planar, kw",
    [
        (True, {}),
        (False, {}),
        (True, {"occlusion": True, "marker_dropout": 0.2, "decode_time": 0.2}),
        (False, {"errors": {"range_fraction": 0, "range_fraction_two": 0, "bearing_std": 0}}),
        (True, {"marker_dropout": 0.2, "filter": {"validation_updates": 2}}),
        (
            False,
            {
                "marker_dropout": 0.3,
                "occlusion": True,
                "filter": {"validation_updates": 2},
                "bearing_only": True,
            },
        ),
        (
            False,
            {
                "cameras": (
                    CameraConfig(azimuth=0.3, half_angle=0.8),
                    CameraConfig(azimuth=2.0, elevation=0.4, half_angle=1.1),
                ),
                "track_timeout": 0.2,
            },
        ),
        (  # more cameras than the kernel spells out: their tests in a loop
            True,
            {
                "cameras": tuple(
                    CameraConfig(azimuth=a, elevation=0.2 * a, half_angle=0.5)
                    for a in (0.0, 1.2, 2.4, -1.2, -2.4)
                )
            },
        ),
    ],
)
@pytest.mark.parametrize("bits", [np.random.PCG64, np.random.MT19937])
@pytest.mark.parametrize("in_place", [False, True])
def test_the_compiled_sensor_gives_the_bits_of_its_numpy_code(planar, kw, bits, in_place,
                                                              monkeypatch):  # fmt: skip
    """On PCG64 (the simulation's generator) the kernel makes the draws from its state; on
    another generator (as an ensemble's per-replica draws) the sensor draws them with numpy.
    ``in_place``: every step's identification tracks merged in place (as those of a large
    swarm are), in the buffers of the last step's where they fit."""
    from uvdar_numpy import NumpyUvdarSensor

    if in_place:
        monkeypatch.setattr(uvdar, "IN_PLACE_TRACKS", 0)
    reused = fresh = 0

    cfg = UvdarConfig(**kw)
    new = UvdarSensor(cfg, 12.0, 15.0, DT, planar, 0.3, 0.05)
    ref = NumpyUvdarSensor(cfg, 12.0, 15.0, DT, planar, 0.3, 0.05)
    # the same sensor given the positions, not the pairs' relative vectors
    via = UvdarSensor(cfg, 12.0, 15.0, DT, planar, 0.3, 0.05)
    draws = np.random.default_rng(7)
    n = 30
    reported = bearings = 0
    for step in range(20):
        pos = draws.uniform(-8.0, 8.0, (n, 3))
        if planar:  # level, and on some steps at heights a planar sensor leaves out
            pos[:, 2] = 3.0 + (draws.uniform(-1.0, 1.0, n) if step % 4 == 1 else 0.0)
        pos[3] = pos[4]  # a pair at distance 0
        i, j = np.nonzero(~np.eye(n, dtype=bool))
        sel = draws.random(len(i)) < 0.7  # pairs come and go: tracks start, continue, expire
        if step % 2:  # targets out of order within an observer: the full sort
            sel[: 2 * n] = False
            i, j = np.concatenate([i[sel], [0, 0]]), np.concatenate([j[sel], [9, 5]])
        else:
            i, j = i[sel], j[sel]
        if step < 2 or 10 <= step < 14:  # no pair in range: at the start, and long enough for
            i, j = i[:0], j[:0]  # the tracks to expire (then the kernels are not called)
        rel = pos[j] - pos[i]
        heading = draws.uniform(-4.0, 4.0, n)
        seed = int(draws.integers(1 << 30))
        args = (i, j, rel, heading, heading, n)
        g_new, g_ref = np.random.Generator(bits(seed)), np.random.Generator(bits(seed))
        before = new._buffers[0].ctypes.data if new._buffers is not None else None
        k_new, m_new = new.sense(*args, g_new, occluders=(i, j, rel))
        k_ref, m_ref = ref.sense(*args, g_ref, occluders=(i, j, rel))
        _senses_as(via, new, k_new, m_new, (i, j, None, *args[3:]), bits(seed), pos,
                   g_new.bit_generator.state, occluders=(i, j, rel))  # fmt: skip
        if new._buffers is not None and len(i):
            assert new._keys.ctypes.data == new._buffers[0].ctypes.data  # at their front
            reused += new._buffers[0].ctypes.data == before
            fresh += new._buffers[0].ctypes.data != before
        assert new._keys.tolist() == ref._keys.tolist()
        assert new._start.tolist() == ref._start.tolist()
        assert new._last.tolist() == ref._last.tolist()
        # the kernel's own draws (pcg64) leave the generator where numpy's calls leave it
        np.testing.assert_equal(g_new.bit_generator.state, g_ref.bit_generator.state)
        np.testing.assert_array_equal(k_new, k_ref)
        assert m_new.tobytes() == m_ref.tobytes()
        np.testing.assert_array_equal(new.bearing, ref.bearing)
        bearings += int(new.bearing.sum())
        # what it hands on: compacted by the kernel, by numpy indexing in the numpy sensor
        for a, b in zip(
            new.publish(i, j, m_new, k_new, pos, n), ref.publish(i, j, m_ref, k_ref, pos, n),
            strict=True,
        ):  # fmt: skip
            assert a.dtype == b.dtype and a.tobytes() == b.tobytes()
        reported += int(k_new.sum())
    assert reported > 100  # the comparison saw reported pairs, not only empty steps
    assert bearings > 10 or not cfg.bearing_only  # and bearing-only sightings where they are on
    # in place: merged in the last step's buffers, and into new ones where they did not fit
    assert (reused > 3 and fresh > 1) if in_place else reused == fresh == 0


def test_the_one_call_sensor_step_gives_the_bits_of_its_numpy_code(monkeypatch):
    """On PCG64 without occlusion, a step whose geometry leaves nothing to numpy (no pair in
    the detection's fall-off band, no aspect at a band edge) is one kernel call (geometry and
    report); a step with band pairs goes on from that call's geometry as before. Both give the
    numpy code's bits, draws and tracks."""
    from shoal.world.sensors import uvdar_kernels
    from uvdar_numpy import NumpyUvdarSensor

    calls = Counter()
    for name in ("sense_plain", "geometry", "report_plain"):
        kernel = getattr(uvdar_kernels, name)

        def counted(*args, _kernel=kernel, _name=name):
            out = _kernel(*args)
            one_call = _name == "sense_plain" and out[0] == out[1] == 0
            calls[_name, "plain" if one_call else "b"] += 1
            return out

        monkeypatch.setattr(uvdar_kernels, name, counted)
    cfg = UvdarConfig(marker_dropout=0.2, decode_time=0.2, track_timeout=0.3)
    new = UvdarSensor(cfg, 12.0, 15.0, DT, True, 0.3, 0.05)
    ref = NumpyUvdarSensor(cfg, 12.0, 15.0, DT, True, 0.3, 0.05)
    via = UvdarSensor(cfg, 12.0, 15.0, DT, True, 0.3, 0.05)  # given the positions
    draws = np.random.default_rng(21)
    n = 25
    for step in range(16):
        half = 4.0 if step % 5 < 3 else 7.0  # in a box of 8 m no pair is 12 m apart
        pos = draws.uniform(-half, half, (n, 3))
        pos[:, 2] = 3.0
        i, j = np.nonzero(~np.eye(n, dtype=bool))
        sel = draws.random(len(i)) < 0.8
        i, j = i[sel], j[sel]
        rel = pos[j] - pos[i]
        heading = draws.uniform(-4.0, 4.0, n)
        seed = int(draws.integers(1 << 30))
        g_new, g_ref = np.random.default_rng(seed), np.random.default_rng(seed)
        k_new, m_new = new.sense(i, j, rel, heading, heading, n, g_new)
        k_ref, m_ref = ref.sense(i, j, rel, heading, heading, n, g_ref)
        calls_before = calls.copy()
        _senses_as(via, new, k_new, m_new, (i, j, None, heading, heading, n),
                   np.random.PCG64(seed), pos, g_new.bit_generator.state)  # fmt: skip
        calls = calls_before  # the counts are of the sensor given the vectors
        np.testing.assert_equal(g_new.bit_generator.state, g_ref.bit_generator.state)
        np.testing.assert_array_equal(k_new, k_ref)
        assert m_new.tobytes() == m_ref.tobytes()
        np.testing.assert_array_equal(new.three, ref.three)
        assert new._keys.tolist() == ref._keys.tolist()
        assert new._start.tolist() == ref._start.tolist()
        assert new._last.tolist() == ref._last.tolist()
        for a, b in zip(
            new.publish(i, j, m_new, k_new, pos, n), ref.publish(i, j, m_ref, k_ref, pos, n),
            strict=True,
        ):  # fmt: skip
            assert a.dtype == b.dtype and a.tobytes() == b.tobytes()
    # one call on the steps in the box, the call and report_plain on the others; geometry
    # alone only where the band's lists grew (the pass redone in the larger lists)
    assert calls["sense_plain", "plain"] > 5 and calls["sense_plain", "b"] > 3
    assert calls["report_plain", "b"] == calls["sense_plain", "b"]
    assert 0 < calls["geometry", "b"] < calls["sense_plain", "b"]


def test_an_aspect_at_a_band_edge_is_decided_by_numpys_arccos():
    """Targets whose aspect lies within a few 1e-16 rad of an edge of the three-marker band:
    the kernel leaves them to numpy's arccos, so they are counted as the numpy code counts
    them (three markers or two: the distance error's fraction)."""
    from shoal.world.sensors import uvdar, uvdar_kernels
    from uvdar_numpy import NumpyUvdarSensor

    lo, hi = uvdar.THREE_MARKER_BAND
    edges = np.array([lo, hi, lo + np.pi / 2, hi + np.pi / 2])
    nudge = np.arange(-4, 5) * 1e-16
    heading = np.concatenate([[0.0], (edges[:, None] + nudge).ravel()])  # observer 0, targets
    n = len(heading)
    i = np.zeros(n - 1, dtype=np.intp)
    j = np.arange(1, n, dtype=np.intp)
    rel = np.zeros((n - 1, 3))
    rel[:, 0] = 5.0  # every target 5 m ahead along +x: its aspect is its heading
    cfg = UvdarConfig(marker_dropout=0.0, decode_time=0.0)
    new = UvdarSensor(cfg, 12.0, 15.0, DT, True)
    ref = NumpyUvdarSensor(cfg, 12.0, 15.0, DT, True)
    unsure = np.zeros(n, dtype=np.int64)
    b, u = uvdar_kernels.geometry(
        i, j, rel, np.cos(heading), np.sin(heading), np.cos(heading), np.sin(heading),
        new._axes, new._cos_half, uvdar._EPS, 12.0, 15.0, uvdar._ASPECT_EDGES,
        uvdar._ASPECT_MARGIN, np.empty(n - 1), np.empty(n - 1, dtype=np.uint8),
        np.zeros(0, dtype=np.int64), np.zeros(0), unsure, np.zeros(n),
    )  # fmt: skip
    assert b == 0  # 5 m: none in the detection's fall-off band
    assert unsure[:u].tolist() == list(range(n - 1))  # every aspect left to numpy
    g_new, g_ref = np.random.default_rng(3), np.random.default_rng(3)
    k_new, m_new = new.sense(i, j, rel, heading, heading, n, g_new)
    k_ref, m_ref = ref.sense(i, j, rel, heading, heading, n, g_ref)
    np.testing.assert_array_equal(k_new, k_ref)
    assert m_new.tobytes() == m_ref.tobytes()
    np.testing.assert_array_equal(new.three, ref.three)
    assert 0 < new.three.sum() < n - 1  # both sides of the edges occur


def test_the_identification_merges_with_one_signature():
    # identify merges the seen pairs in their order, else sorted (owners out of order): both
    # calls pass ``ordered`` as a bool, never as a literal True or False (each literal
    # compiles the merge again). identify is compiled anew, without the cache (a kernel loaded
    # from the cache does not type its calls).
    import numba

    from shoal.world.sensors import uvdar_kernels

    fresh = numba.njit(nogil=True, error_model="numpy", cache=False)(uvdar_kernels.identify.py_func)
    none32 = np.zeros(0, dtype=np.int32)
    for owner in ([0, 0, 1, 2], [2, 0, 1, 0]):  # in order, then not
        owner = np.array(owner, dtype=np.int64)
        target = np.array([1, 2, 0, 1], dtype=np.int64)
        keep, keys = fresh(
            owner, target, np.ones(4, dtype=np.bool_), 3, 5, 0, 2, np.zeros(0, dtype=np.int64),
            none32, none32, np.zeros(0, dtype=np.int64), none32, none32,
        )[:2]  # fmt: skip
        assert keep.all() and keys.tolist() == sorted((owner * 3 + target).tolist())
    assert {str(sig[7]) for sig in uvdar_kernels._merge.signatures} == {"bool"}


# -- UVDAR's filtered estimates ------------------------------------------------------------------


def _tracks(**kw):
    from shoal.world.sensors import UvdarFilterConfig, UvdarTracks

    return UvdarTracks(UvdarFilterConfig(**kw), UvdarErrorConfig(), DT)


def _feed(tracks, seen, rel, observer):
    """One step: the rows of ``rel`` (M, 3) where ``seen`` are readings of pairs (0, row)."""
    rows = np.nonzero(seen)[0]
    return tracks.step(
        np.zeros(len(rows), dtype=np.intp), rows.astype(np.intp), rel[rows],
        np.ones(len(rows), dtype=bool), observer, len(rel),
    )  # fmt: skip


def test_a_track_is_published_after_the_validation_updates_and_smooths_the_readings():
    tracks = _tracks(validation_updates=10)
    truth = np.array([[8.0, 0.0, 0.0]])
    noise = np.random.default_rng(1)
    raw, est = [], []
    for step in range(300):
        reading = truth + UvdarError(UvdarErrorConfig(), planar=True).apply(truth, noise)
        owner, target, rel = _feed(tracks, [True], reading, np.zeros((1, 3)))
        if step < 10:  # the first reading starts the track; 10 corrections validate it
            assert len(owner) == 0
        else:
            assert owner.tolist() == [0] and target.tolist() == [0]
            raw.append(reading[0, 0])
            est.append(rel[0, 0])
    raw_err, est_err = np.std(np.array(raw) - 8.0), np.std(np.array(est) - 8.0)
    assert 0.6 < raw_err < 1.0  # 10 % of 8 m
    assert est_err < 0.75 * raw_err  # the filter averages


def test_an_unseen_track_is_predicted_until_its_timeout_then_identified_anew():
    tracks = _tracks(validation_updates=2, timeout=0.5, tentative_timeout=0.2)
    rel = np.array([[5.0, 1.0, 0.0]])
    observer = np.zeros((1, 3))
    for _ in range(4):
        _feed(tracks, [True], rel, observer)
    published = [len(_feed(tracks, [False], rel, observer)[0]) for _ in range(8)]
    assert published == [1, 1, 1, 1, 1, 0, 0, 0]  # 5 steps = 0.5 s, then gone
    # seen again: a new track, published after 2 corrections again
    assert [len(_feed(tracks, [True], rel, observer)[0]) for _ in range(4)] == [0, 0, 1, 1]


def test_the_estimate_lives_in_the_observers_odometry_frame():
    """The observer's own motion does not look like target motion: a static target seen by a
    moving observer keeps its world position in the filter, so the relative estimate follows
    the observer at once."""
    tracks = _tracks(validation_updates=0)
    target = np.array([6.0, 2.0, 0.0])
    for step in range(30):
        observer = np.array([[0.2 * step, 0.0, 0.0]])
        rel = (target - observer).reshape(1, 3)
        _, _, est = _feed(tracks, [True], rel, observer)
    np.testing.assert_allclose(est[0], rel[0], atol=1e-9)


def test_constant_velocity_tracks_an_approaching_target_without_lag():
    lags = {}
    for model in ("constant_position", "constant_velocity"):
        tracks = _tracks(model=model, validation_updates=0)
        for step in range(100):
            rel = np.array([[20.0 - 0.18 * step, 1.0, 0.0]])  # 1.8 m/s closer each second
            _, _, est = _feed(tracks, [True], rel, np.zeros((1, 3)))
        lags[model] = est[0, 0] - rel[0, 0]
    assert lags["constant_position"] > 0.02  # the constant-position filter trails behind
    assert abs(lags["constant_velocity"]) < 0.1 * lags["constant_position"]


def test_the_filter_option_off_dumps_as_before_and_bad_values_are_refused():
    assert "filter" not in load_scenario("evasion").to_yaml()
    with pytest.raises(ParamsError, match="validation_updates"):
        load_scenario("evasion", ["sensing.neighbors.uvdar.filter={validation_updates: -1}"])
    with pytest.raises(ParamsError, match="model"):
        load_scenario("evasion", ["sensing.interferers.uvdar.filter={model: magic}"])


def test_both_engines_see_the_same_filtered_estimates(tmp_path):
    sets = [
        "sensing.neighbors.uvdar.filter={}",
        "sensing.interferers.uvdar.filter={model: constant_velocity}",
        "duration=25",
        "seed=2",
    ]
    _engines_agree(tmp_path, sets)


def test_both_engines_see_the_same_match_level_estimates(tmp_path):
    sets = [
        "sensing.neighbors.uvdar.filter={match_level: true}",
        "sensing.interferers.uvdar.filter={match_level: true, model: constant_velocity}",
        "duration=25",
        "seed=2",
    ]
    _engines_agree(tmp_path, sets)


def _engines_agree(tmp_path, sets):
    """Both engines write the same tables for ``evasion`` with the overrides ``sets``."""
    tables = {}
    for engine in ("reference", "batch"):
        out = tmp_path / engine
        run(load_scenario("evasion", [*sets, f"engine={engine}"]), out_dir=out)
        tables[engine] = {p.name: pq.read_table(p) for p in sorted(out.glob("*.parquet"))}
    for name, table in tables["reference"].items():
        if name == "events.parquet":
            assert _multiset(table) == _multiset(tables["batch"][name]) and table.num_rows
        else:
            assert _values(table) == _values(tables["batch"][name]), name


# -- the reported covariance and bearing-only sightings ----------------------------------------


def test_a_larger_reported_covariance_makes_the_filter_trail_further():
    """UVDAR's filter weights each reading with the covariance the pose calculator reports;
    reported larger than the readings' spread (the public simulator reports its ellipsoid's
    semi-axes), it trusts them less and lags an approaching target more."""
    from shoal.world.sensors import UvdarFilterConfig, UvdarTracks

    lags = []
    for cov in (None, UvdarErrorConfig(range_fraction=0.3, range_fraction_two=0.6)):
        cfg = UvdarFilterConfig(validation_updates=0, covariance=cov)
        tracks = UvdarTracks(cfg, cfg.covariance or UvdarErrorConfig(), DT)
        for step in range(100):
            rel = np.array([[20.0 - 0.18 * step, 1.0, 0.0]])
            _, _, est = _feed(tracks, [True], rel, np.zeros((1, 3)))
        lags.append(est[0, 0] - rel[0, 0])
    assert lags[0] > 0.02 and lags[1] > 1.5 * lags[0]
    scen = load_scenario("evasion", ["sensing.interferers.uvdar.filter={}"])
    assert "covariance" not in scen.to_yaml()


def test_the_match_level_correction_is_uvdars_formula():
    """One correction with ``match_level``, against UVDAR's ``correctWithMeasurement`` written
    out: the reading's covariance divided by its overlap exp(-m^2 / 2) with the predicted
    track, then the track's covariance widened by its smallest eigenvalue times the overlap."""
    tracks = _tracks(validation_updates=0, match_level=True)
    observer = np.zeros((1, 3))
    z0, z1 = np.array([[8.0, 1.0, 0.0]]), np.array([[7.2, 1.3, 0.0]])
    _feed(tracks, [True], z0, observer)
    _, _, est = _feed(tracks, [True], z1, observer)

    def reading_cov(z):
        d = np.linalg.norm(z)
        u = z / d
        v_r, v_b = (0.1 * d) ** 2, (0.012 * d) ** 2  # UvdarErrorConfig(), three markers
        return (v_r - v_b) * np.outer(u, u) + v_b * np.eye(3)

    p = reading_cov(z0[0]) + DT * np.diag(tracks.q_pos)  # started at z0, predicted one step
    r = reading_cov(z1[0])
    innov = z1[0] - z0[0]
    match = math.exp(-0.5 * innov @ np.linalg.inv(p + r) @ innov)
    gain = p @ np.linalg.inv(p + r / match)
    want_x = z0[0] + gain @ innov
    want_p = (np.eye(3) - gain) @ p
    want_p = 0.5 * (want_p + want_p.T)
    want_p += np.eye(3) * np.linalg.eigvalsh(want_p)[0] * match
    assert 0.05 < match < 0.9  # the formula's both branches matter for this reading
    np.testing.assert_allclose(est[0], want_x, rtol=1e-12)
    np.testing.assert_allclose(tracks.covariance[0, :3, :3], want_p, rtol=1e-10, atol=1e-14)


def test_the_match_level_shrugs_off_an_outlier_and_follows_consistent_readings():
    observer = np.zeros((1, 3))
    moved = {}
    for on in (False, True):
        tracks = _tracks(validation_updates=0, match_level=on)
        for _ in range(20):
            _feed(tracks, [True], np.array([[8.0, 0.0, 0.0]]), observer)
        _, _, est = _feed(tracks, [True], np.array([[5.0, 0.0, 0.0]]), observer)  # 3 m short
        moved[on] = 8.0 - est[0, 0]
    assert moved[False] > 1.0  # a plain Kalman correction follows the outlier by more than 1 m
    assert moved[True] < 0.1 * moved[False]
    # readings that agree with the track: the same correction as a plain filter, nearly
    tracks = _tracks(validation_updates=0, match_level=True)
    for _ in range(20):
        _, _, est = _feed(tracks, [True], np.array([[8.0, 0.0, 0.0]]), observer)
    np.testing.assert_allclose(est[0], [8.0, 0.0, 0.0], atol=1e-9)
    plain = load_scenario("evasion", ["sensing.interferers.uvdar.filter={}"])
    assert "match_level" not in plain.to_yaml()
    assert "match_level: true" in load_scenario(
        "evasion", ["sensing.interferers.uvdar.filter={match_level: true}"]
    ).to_yaml()


def test_bearing_sightings_are_the_seen_pairs_without_a_full_estimate():
    from shoal.world.sensors.uvdar import bearing_sightings

    dist = np.array([5.0, 5.0, 5.0, 13.0, 16.0, 5.0])
    in_view = np.array([True, True, True, True, True, False])
    # marker draws: all left / one left (two-marker aspect) / none left / all left ...
    u_mark = np.array([[0.9] * 3, [0.9, 0.0, 0.0], [0.0] * 3, [0.9] * 3, [0.9] * 3, [0.9] * 3])
    angle = np.zeros(6)  # head-on: two markers visible, the third is not in view
    seen = np.array([True, False, False, False, False, False])  # the full estimates
    got = bearing_sightings(dist, in_view, u_mark, angle, seen, 0.05, 15.0)
    assert got.tolist() == [False, True, False, True, False, False]


def test_a_bearing_only_sighting_turns_the_estimate_but_not_its_distance_and_keeps_it():
    from shoal.world.sensors import UvdarFilterConfig, UvdarTracks

    cfg = UvdarFilterConfig(validation_updates=0, timeout=0.3)
    tracks = UvdarTracks(cfg, UvdarErrorConfig(), DT)
    observer = np.zeros((1, 3))
    for _ in range(5):
        _feed(tracks, [True], np.array([[8.0, 0.0, 0.0]]), observer)
    # the target is seen 20 degrees off with a wrong (meaningless) distance, ten times
    bearing = 3.0 * np.array([[math.cos(0.35), math.sin(0.35), 0.0]])
    one = np.zeros(1, dtype=np.intp)
    for _ in range(10):  # longer than the 0.3 s timeout: the sightings keep the track
        out = tracks.step(one[:0], one[:0], np.zeros((0, 3)), np.zeros(0, bool), observer, 1)
        owner, _, rel = tracks.bearing_update(one, one, bearing, observer, *out)
        assert owner.tolist() == [0]
    angle = math.atan2(rel[0, 1], rel[0, 0])
    assert 0.3 < angle < 0.36  # turned onto the bearing
    assert np.linalg.norm(rel[0]) == pytest.approx(8.0, rel=0.05)  # the distance kept
    # a sighting of an identity without a track is dropped
    owner, _, _ = tracks.bearing_update(one + 0, one + 1, bearing, observer, *out)
    assert owner.tolist() == [0]


def test_bearing_only_needs_the_filter_and_is_off_by_default():
    assert "bearing_only" not in load_scenario("evasion").to_yaml()
    with pytest.raises(ParamsError, match=r"bearing_only needs uvdar\.filter"):
        load_scenario("evasion", ["sensing.interferers.uvdar.bearing_only=true"])
    scen = load_scenario(
        "evasion",
        ["sensing.interferers.uvdar.filter={}", "sensing.interferers.uvdar.bearing_only=true"],
    )
    assert scen.sensing.interferers.uvdar.bearing_only


def test_both_engines_see_the_same_bearing_only_corrections(tmp_path):
    sets = [
        "sensing.neighbors.uvdar={filter: {}, bearing_only: true, marker_dropout: 0.3}",
        "sensing.interferers.uvdar={filter: {}, bearing_only: true, marker_dropout: 0.3}",
        "duration=25",
        "seed=1",
    ]
    _engines_agree(tmp_path, sets)


def _both_sensors(nb_speed=0.1, it_speed=0.1, seed=4):
    cfg = SensingConfig(
        neighbors=LocalizationConfig(range=20.0, uvdar=UvdarConfig(heading_speed=nb_speed)),
        interferers=DetectionConfig(range=24.0, uvdar=UvdarConfig(heading_speed=it_speed)),
    )
    return Sensing(cfg, 8.0, DT, np.random.default_rng(seed), True, body_radius=0.3)


def test_both_uvdar_sensors_share_the_observers_headings_and_see_what_separate_ones_see():
    import copy

    shared = _both_sensors()
    assert shared._it_uvdar.observer_heading is shared._nb_uvdar.observer_heading
    apart = _both_sensors()
    apart._it_uvdar.observer_heading = copy.deepcopy(apart._nb_uvdar.observer_heading)
    other = _both_sensors(it_speed=0.5)  # other headings: each sensor its own
    assert other._it_uvdar.observer_heading is not other._nb_uvdar.observer_heading
    g = np.random.default_rng(8)
    pos = g.uniform(-15, 15, (30, 3))
    ipos = np.array([[20.0, 0.0, 3.0], [-5.0, 18.0, 3.0]])
    seen = 0
    for k in range(40):
        vel = g.normal(0, 1.0, (30, 3)) * (k % 7 != 3)  # some steps below the heading speed
        pos, ipos = pos + vel * DT, ipos + np.array([-0.4, 0.1, 0.0])
        a = shared.observe(k * DT, pos, vel, ipos)
        b = apart.observe(k * DT, pos, vel, ipos)
        for field in ("neighbor_owner", "neighbor_id", "neighbor_rel", "interferer_owner",
                      "interferer_id", "interferer_rel"):  # fmt: skip
            assert getattr(a, field).tobytes() == getattr(b, field).tobytes()
        seen += len(a.interferer_owner)
    assert seen > 0 and shared.rng.random() == apart.rng.random()


def test_a_pickled_sensor_leaves_its_scratch_behind_and_senses_the_same():
    import pickle

    g = np.random.default_rng(12)
    n = 40
    pos = g.uniform(-9.0, 9.0, (n, 3))
    i, j = np.nonzero(~np.eye(n, dtype=bool))
    rel, heading = pos[j] - pos[i], g.uniform(-3.0, 3.0, n)
    sensor = UvdarSensor(UvdarConfig(), 12.0, 15.0, DT, True)
    sensor.sense(i[:50], j[:50], rel[:50], heading, heading, n, np.random.default_rng(1))
    assert len(sensor._edges[0]) > 0  # the band pairs' list, kept for the next step
    copy = pickle.loads(pickle.dumps(sensor))
    assert getattr(copy, "_edges", None) is None  # scratch: not pickled
    for s in (sensor, copy):
        k, m = s.sense(i, j, rel, heading, heading, n, np.random.default_rng(2))
        s.result = (k.tobytes(), m.tobytes(), s._start.tobytes(), s._last.tobytes())
    assert sensor.result == copy.result
    assert sensor._start.dtype == sensor._last.dtype == np.int32  # steps: 4 bytes a track


def test_headings_follow_the_horizontal_velocity_as_numpy_computes_them_bit_for_bit():
    """The compiled headings update gives numpy's ``arctan2`` above the heading speed, keeps
    the last heading below it (and for a NaN velocity), and hands out numpy's ``cos`` and
    ``sin`` of the headings."""
    import pickle

    from shoal.world.sensors.uvdar import _Headings

    g = np.random.default_rng(11)
    h = _Headings(0.3)
    expected = np.zeros(50)
    for k in range(12):
        vel = g.normal(0.0, 0.5, (50, 3)) * g.choice([1e-3, 1.0, 40.0], (50, 1))
        vel[k] = np.nan
        moving = np.hypot(vel[:, 0], vel[:, 1]) > 0.3
        expected[moving] = np.arctan2(vel[moving, 1], vel[moving, 0])
        got = h.update(vel)
        assert got is h.value and got.tobytes() == expected.tobytes()
        cos, sin = h.trig()
        assert cos.tobytes() == np.cos(expected).tobytes()
        assert sin.tobytes() == np.sin(expected).tobytes()
        assert 0 < moving.sum() < 50
        # from the displacement over a period: (pos - last) / period, numpy's bits
        last, period = g.normal(0.0, 3.0, (50, 3)), 0.1
        pos = last + vel * period
        moved = _Headings(0.3)
        moved.value, moved._cos, moved._sin = h.value.copy(), np.empty(50), np.empty(50)
        plain = _Headings(0.3)
        plain.value = h.value.copy()
        assert moved.update_moved(pos, last, period).tobytes() == (
            plain.update((pos - last) / period).tobytes()
        )  # fmt: skip
        assert moved.trig()[0].tobytes() == plain.trig()[0].tobytes()
        assert moved.trig()[1].tobytes() == plain.trig()[1].tobytes()
    assert len(_Headings(0.3).update(np.zeros((0, 3)))) == 0  # no bodies (no interferer)
    assert len(_Headings(0.3).update_moved(np.zeros((2, 3)), np.zeros((2, 3)), 0.1)) == 2
    h.update(vel[:7])  # another number of bodies: headings from 0 again
    assert len(h.value) == len(h.trig()[0]) == 7
    old = pickle.loads(pickle.dumps(h))
    del old._cos, old._sin
    old.__dict__["_trig"] = None  # as pickled by an older shoal: cosines made on demand
    restored = pickle.loads(pickle.dumps(old))
    assert restored.trig()[1].tobytes() == np.sin(h.value).tobytes()
    assert restored.update(vel[:7]).tobytes() == h.update(vel[:7]).tobytes()
