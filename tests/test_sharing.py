"""Alarms that share the detected interferer's position in a common GNSS frame."""

from __future__ import annotations

import numpy as np
import pytest

from shoal.boundary import Inbox, Message, MessageBatch
from shoal.onboard.sharing import alarm_position, share, share_batch
from shoal.sim.recording import read_table
from shoal.sim.scenario import load_scenario
from shoal.sim.simulate import run
from shoal.world.sensors.gnss import Gnss, GnssConfig


def test_gnss_bias_is_stationary_correlated_and_planar_when_asked():
    cfg = GnssConfig(bias_std=1.5, bias_time=60.0, noise_std=0.0)
    g = Gnss(cfg, 20_000, 0.1, np.random.default_rng(0), planar=True)
    pos = np.zeros((20_000, 3))
    first = g.fix(pos)
    for _ in range(99):
        last = g.fix(pos)
    assert first[:, 2].max() == 0 and last[:, 2].max() == 0
    assert np.std(first[:, :2]) == pytest.approx(1.5, rel=0.02)
    assert np.std(last[:, :2]) == pytest.approx(1.5, rel=0.02)  # stays stationary
    lag = np.corrcoef(first[:, 0], last[:, 0])[0, 1]
    assert lag == pytest.approx(np.exp(-99 * 0.1 / 60.0), abs=0.02)
    a = Gnss(GnssConfig(), 3, 0.1, np.random.default_rng(5), planar=False).fix(pos[:3])
    b = Gnss(GnssConfig(), 3, 0.1, np.random.default_rng(5), planar=False).fix(pos[:3])
    assert np.array_equal(a, b) and np.all(a[:, 2] != 0)


def test_what_each_message_shares():
    gnss = np.array([10.0, 0.0, 3.0])
    rel = np.array([[5.0, 0.0, 0.0], [-2.0, 1.0, 0.0]])
    assert alarm_position(gnss, rel) == (8.0, 1.0, 3.0)  # the nearest interferer
    assert alarm_position(gnss, np.zeros((0, 3))) is None
    heard = [Message(4, 7, 1.5, True, (1.0, 2.0, 3.0)), Message(5, 7, 1.5, True, (9.0, 9.0, 9.0))]
    out = share(
        2,
        [Message(2, 2, 2.0, True), Message(2, 7, 1.5, True), Message(2, 2, 2.0, False),
         Message(2, 8, 1.0, True)],
        gnss, rel, heard,
    )  # fmt: skip
    assert [m.info for m in out] == [(8.0, 1.0, 3.0), (1.0, 2.0, 3.0), None, None]


def test_the_batch_form_shares_the_same():
    gnss = np.array([[0.0, 0.0, 0.0], [10.0, 0.0, 3.0], [0.0, 5.0, 0.0]])
    irel = np.array([[5.0, 0.0, 0.0], [-2.0, 1.0, 0.0]])
    i_start = np.array([0, 0, 2, 2])  # agent 1 sees both interferers
    inbox_msgs = [Message(0, 0, 1.0, True, (7.0, 7.0, 7.0))]
    inbox = Inbox.from_dict(3, {2: inbox_msgs})
    sent = [Message(1, 1, 2.0, True), Message(2, 0, 1.0, True), Message(0, 0, 2.0, False)]
    got = share_batch(MessageBatch.from_messages(sent), gnss, i_start, irel, inbox)
    ref = share(1, [sent[0]], gnss[1], irel, []) + share(2, [sent[1]], gnss[2], irel[:0],
                                                            inbox_msgs)  # fmt: skip
    assert got.to_messages()[:2] == ref
    assert got.info_of(2) is None


@pytest.fixture(scope="module")
def flights(tmp_path_factory):
    root = tmp_path_factory.mktemp("flight")
    out = {}
    for engine in ("batch", "reference"):
        sc = load_scenario("real-flight", ["duration=30", f"engine={engine}"])
        run(sc, root / engine)
        out[engine] = root / engine
    return out


def test_both_engines_share_the_same_positions_near_the_truth(flights):
    a = read_table(flights["batch"], "shared")
    b = read_table(flights["reference"], "shared")
    assert a.num_rows > 10 and a.equals(b)
    steps = np.array(a.column("step"))
    shared = np.column_stack([np.array(a.column(c)) for c in "xyz"])
    it = read_table(flights["batch"], "interferers")
    cols = [np.array(it.column(c)) for c in ("step", "x", "y", "z")]
    truth = {int(s): (x, y, z) for s, x, y, z in zip(*cols, strict=True)}
    origin_rows = np.array(a.column("agent")) == np.array(a.column("origin"))
    err = np.linalg.norm(shared - np.array([truth[int(s)] for s in steps]), axis=1)
    # GNSS error (1.5 m bias, 0.2 m noise) plus UVDAR's 10 % range error at up to 8 m
    assert 0 < err.min() and err.max() < 10.0  # GNSS and UVDAR errors, metres, not more
    # a forwarded copy repeats its origin's position
    ts = np.array(a.column("timestamp"))
    for k in np.flatnonzero(~origin_rows):
        same = (
            origin_rows
            & (ts == ts[k])
            & (np.array(a.column("origin")) == a.column("origin")[k].as_py())
        )
        assert np.array_equal(shared[same][0], shared[k])


def test_without_errors_the_shared_position_is_the_interferer(tmp_path):
    exact = [
        "duration=30", 'sensing.gnss={"bias_std": 0.0, "noise_std": 0.0}',
        "sensing.neighbors.uvdar=null", "sensing.interferers.uvdar=null",
    ]  # fmt: skip
    run(load_scenario("real-flight", exact), tmp_path / "r")
    a = read_table(tmp_path / "r", "shared")
    it = read_table(tmp_path / "r", "interferers")
    assert a.num_rows > 0
    steps = np.array(a.column("step"))
    pos = np.column_stack([np.array(it.column(c)) for c in "xyz"])
    shared = np.column_stack([np.array(a.column(c)) for c in "xyz"])
    own = np.array(a.column("agent")) == np.array(a.column("origin"))
    assert np.allclose(shared[own], pos[steps[own]], atol=1e-9)


def test_no_gnss_no_shared_positions(tmp_path):
    sc = load_scenario("evasion", ["duration=30"])
    run(sc, tmp_path / "r")
    assert read_table(tmp_path / "r", "shared").num_rows == 0
    assert not (tmp_path / "r" / "shared.parquet").exists()


def test_a_shared_position_costs_bandwidth_on_both_radios():
    from shoal.world.radio import ArrayRadio, Radio, RadioConfig

    cfg = RadioConfig(range=10.0, latency=0.0, bandwidth_bps=100.0)
    pos = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    plain = cfg.bits_per_message(2)
    assert cfg.bits_per_message(2, with_position=True) == plain + 48
    for cls in (Radio, ArrayRadio):
        arrivals = {}
        for info in (None, (1.0, 2.0, 3.0)):
            radio = cls(cfg, 2, 8.0, 0.1, np.random.default_rng(0))
            radio.send(0, pos, [Message(0, 0, 0.0, True, info)])
            step = next(k for k in range(1, 100) if len(radio.deliver(k)))
            arrivals[info is None] = step
        # 17 vs 65 bits at 100 bit/s: 0.17 s vs 0.65 s
        assert arrivals[True] == 2 and arrivals[False] == 7, cls
        radio = cls(cfg, 2, 8.0, 0.1, np.random.default_rng(0))
        radio.send(0, pos, [Message(0, 0, 0.0, True, (1.0, 2.0, 3.0))])
        got = [radio.deliver(k) for k in range(1, 10)]
        box = next(g for g in got if len(g))
        assert box.of(1)[0].info == (1.0, 2.0, 3.0)
