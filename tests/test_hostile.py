"""Hostile transmitters and signed links: what reaches the agents, counted, on both engines."""

from __future__ import annotations

import numpy as np
import pytest

from shoal.boundary import MessageBatch
from shoal.onboard.params import ParamsError
from shoal.sim.scenario import load_scenario
from shoal.sim.simulate import run
from shoal.world.radio import ArrayRadio, Radio, RadioConfig, signature

KEY = "swarm-secret-key"

#: The scenario as these tests were written for: the paper's model and ideal sensing (it ships
#: the ``scale`` preset and UVDAR-like sensing; the mechanics tested here do not depend on them).
IDEAL_PAPER = [
    "controller.preset=paper", "sensing.neighbors.uvdar=null", "sensing.interferers.uvdar=null",
    "controller.estimator.process_noise=4.0",
]  # fmt: skip


def _scenario(overrides: list[str]):
    """``hostile-neighbour`` with :data:`IDEAL_PAPER`, then ``overrides``."""
    return load_scenario("hostile-neighbour", [*IDEAL_PAPER, *overrides])


def _stuck_seconds(result) -> float:
    """How long some agent stays alarmed (not Normal) after the last genuine Active agent
    (Active comes only from an agent's own detection: it cannot be forged)."""
    ts = result.timeseries
    active = np.flatnonzero(ts["n_active"] > 0)
    last = active[-1] if active.size else -1
    alarmed = np.flatnonzero(ts["n_normal"][last + 1 :] < result.metrics["n_agents"])
    if alarmed.size == 0:
        return 0.0
    return float(ts["time"][last + 1 + alarmed[-1]] - ts["time"][last])


@pytest.mark.slow
@pytest.mark.parametrize("signed", [False, True])
def test_the_engines_agree_under_attack(signed):
    over = ["duration=60", f"radio.signing_key={KEY if signed else 'null'}"]
    ref = run(_scenario([*over, "engine=reference"]))
    bat = run(_scenario([*over, "engine=batch"]))
    np.testing.assert_allclose(bat.final_positions, ref.final_positions, rtol=0, atol=1e-9)
    for key in ("n_active", "n_passive", "n_normal"):
        assert np.array_equal(bat.timeseries[key], ref.timeseries[key]), key
    for key in ("messages_injected", "messages_rejected", "messages_delivered", "t_e"):
        assert bat.metrics[key] == ref.metrics[key], key


def test_signed_links_drop_forgeries_and_replays():
    honest = run(_scenario(["hostile=[]", f"radio.signing_key={KEY}"]))
    attacked = run(_scenario([f"radio.signing_key={KEY}"]))
    assert attacked.metrics["messages_injected"] > 0
    assert attacked.metrics["messages_rejected"] > 0
    assert honest.metrics["messages_rejected"] == 0  # genuine frames always pass
    # nothing forged got through: the swarm behaves as the honest one
    assert np.array_equal(attacked.timeseries["n_passive"], honest.timeseries["n_passive"])
    assert _stuck_seconds(attacked) == _stuck_seconds(honest)


def test_a_stolen_key_signs_forgeries_that_pass():
    hostile = (
        f"hostile=[{{attack: forge, frame: follow, position: [0, 0, 0], origin: 0, "
        f"start_time: 50, period: 1, key: {KEY}}}]"
    )
    honest = run(_scenario([f"radio.signing_key={KEY}", "hostile=[]"]))
    r = run(_scenario([f"radio.signing_key={KEY}", hostile]))
    assert r.metrics["messages_injected"] > 0 and r.metrics["messages_rejected"] == 0
    assert r.metrics["messages_delivered"] > honest.metrics["messages_delivered"]


def test_unsigned_forgery_is_received():
    hostile = (
        "hostile=[{attack: forge, frame: follow, position: [0, 0, 0], origin: 3, "
        "start_time: 50, period: 1}]"
    )
    honest = run(_scenario(["hostile=[]"]))
    r = run(_scenario([hostile]))
    assert r.metrics["messages_rejected"] == 0
    assert r.metrics["messages_delivered"] > honest.metrics["messages_delivered"]
    wrong = run(_scenario([hostile, f"radio.signing_key={KEY}"]))
    assert wrong.metrics["messages_rejected"] > 0


@pytest.mark.parametrize("radio_cls", [Radio, ArrayRadio])
def test_ids_outside_the_swarm_are_malformed(radio_cls):
    pos = np.zeros((3, 3))
    radio = radio_cls(RadioConfig(), 3, 8.0, 0.1, np.random.default_rng(0))
    bad = MessageBatch(
        np.array([0, 7, 1, 2]), np.array([9, 1, -1, 2]), np.array([0.0, 0.0, 0.0, np.inf]),
        np.ones(4, dtype=bool),
    )  # fmt: skip
    radio.inject(0, np.zeros(3), pos, bad)
    inbox = radio.deliver(1)
    assert len(inbox) == 0
    assert radio.malformed == 4 * 3 and radio.injected == 4


def test_both_radios_keep_the_same_well_formed_copies_of_a_mixed_batch():
    """Well-formed and malformed messages in one batch: each receiver keeps the same copies,
    in the same order, on both channels (a sender's own copy is malformed)."""
    pos = np.zeros((3, 3))
    batch = MessageBatch(
        np.array([1, 0, 2, 1, 5]), np.array([1, 0, 2, 2, 0]),
        np.array([0.5, np.nan, 1.5, 2.5, 0.0]), np.array([True, False, True, False, True]),
    )  # fmt: skip
    got = []
    for cls in (Radio, ArrayRadio):
        radio = cls(RadioConfig(), 3, 8.0, 0.1, np.random.default_rng(0))
        radio.inject(0, np.zeros(3), pos, batch)
        got.append((radio.deliver(1).as_dict(), radio.malformed, radio.delivered))
    assert got[0] == got[1]
    inbox, malformed, delivered = got[1]
    assert delivered == 6 and malformed == 3 * 5 - 6
    assert [m.timestamp for m in inbox[0]] == [0.5, 1.5, 2.5]
    assert [m.timestamp for m in inbox[1]] == [1.5]


@pytest.mark.parametrize("radio_cls", [Radio, ArrayRadio])
def test_replayed_frames_are_rejected_by_age_and_order(radio_cls):
    pos = np.array([[0.0, 0, 0], [3.0, 0, 0]])
    cfg = RadioConfig(signing_key=KEY, signing_window=1.0)
    radio = radio_cls(cfg, 2, 8.0, 0.1, np.random.default_rng(0))
    msgs = MessageBatch(np.array([0]), np.array([0]), np.array([0.0]), np.array([True]))
    radio.send(0, pos, msgs)
    frames = radio.last_frames
    assert len(radio.deliver(1).as_dict()[1]) == 1
    links, sigs = frames[1], frames[2]
    assert sigs[0] == signature(KEY.encode(), 0, int(links[0]), 0, 0.0, True)
    radio.inject(2, np.zeros(3), pos, msgs, frames=(links, sigs))  # at once: not newer
    assert radio.deliver(3).as_dict() == {} and radio.rejected >= 1
    fresh = radio_cls(cfg, 2, 8.0, 0.1, np.random.default_rng(0))  # no history: the window
    fresh.inject(30, np.zeros(3), pos, msgs, frames=(links, sigs))
    assert fresh.deliver(31).as_dict() == {} and fresh.rejected == 1  # agent 0: its own id
    forged = radio_cls(cfg, 2, 8.0, 0.1, np.random.default_rng(0))
    forged.inject(0, np.zeros(3), pos, msgs, key=b"not-the-key")
    assert forged.deliver(1).as_dict() == {} and forged.rejected == 1
    assert forged.malformed == 1  # the copy that reached agent 0 claims agent 0 sent it


def test_hostile_configs_are_validated():
    with pytest.raises(ParamsError, match="hostile"):
        load_scenario(
            "hostile-neighbour", [*IDEAL_PAPER, "hostile=[{attack: forge, position: [0, 0]}]"]
        )
    with pytest.raises(ParamsError, match="origins"):
        load_scenario(
            "hostile-neighbour",
            [*IDEAL_PAPER, "hostile=[{attack: flood, position: [0, 0, 0], origins: 0}]"],
        )


@pytest.mark.parametrize("engine", ["batch", pytest.param("reference", marks=pytest.mark.slow)])
def test_without_signing_the_protocol_bounds_the_attacks(engine):
    """Far-future forgeries are dropped by the timestamp horizon; what looks genuine (the
    flood: real ids, current timestamps, until 52 s) holds the swarm no longer than the expiry
    after it stops."""
    r = run(_scenario([f"engine={engine}"]))
    ts, expiry = r.timeseries, r.scenario.params.protocol.origin_expiry
    assert r.metrics["protocol_rejected"] > 0  # the far-future forgeries
    alarmed = ts["time"][ts["n_normal"] < r.metrics["n_agents"]]
    assert alarmed.max() <= 52.0 + expiry + 0.5
    assert ts["n_normal"][-1] == r.metrics["n_agents"]
