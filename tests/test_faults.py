"""Faults in the world (shoal.world.faults): each kind's behaviour on both engines, validation, and
runs without faults unchanged."""

from __future__ import annotations

import re

import numpy as np
import pytest
import yaml

from shoal.boundary import Inbox, MessageBatch, Mode
from shoal.onboard.params import ParamsError
from shoal.sim.scenario import Scenario, load_scenario
from shoal.sim.simulate import Simulation
from shoal.world.faults import Faults, MessageFaults

DETECTOR = 9  # the first agent of the faults scenario to detect the interferer (t = 15.1 s;
# 11.1 s as shipped, with UVDAR-like sensing)

#: The scenario as these tests were written for: the paper's model and ideal sensing (it ships
#: the ``scale`` preset and UVDAR-like sensing; the mechanics tested here do not depend on them).
IDEAL_PAPER = [
    "controller.preset=paper", "sensing.neighbors.uvdar=null", "sensing.interferers.uvdar=null",
    "controller.estimator.process_noise=4.0",
]  # fmt: skip


def _scenario(faults, engine="batch", duration=20.0, **extra) -> Scenario:
    doc = load_scenario("faults", IDEAL_PAPER).model_dump(mode="json")
    doc.update(faults=faults, engine=engine, duration=duration, **extra)
    return Scenario.model_validate(doc)


def _records(faults, engine="batch", duration=20.0):
    sim = Simulation(_scenario(faults, engine, duration))
    steps = round(duration / sim.dt)
    return sim, [sim.step() for _ in range(steps)]


def _both(faults, duration=20.0):
    """The step records of both engines, after checking that their runs are identical."""
    out = {}
    for engine in ("batch", "reference"):
        out[engine] = _records(faults, engine, duration)
    (bsim, brec), (rsim, rrec) = out["batch"], out["reference"]
    for b, r in zip(brec, rrec, strict=True):
        assert np.array_equal(b.positions, r.positions), b.time
        assert np.array_equal(b.modes, r.modes), b.time
        assert np.array_equal(b.inbox.start, r.inbox.start), b.time
        assert np.array_equal(b.inbox.messages.timestamp, r.inbox.messages.timestamp), b.time
        assert np.array_equal(b.decision.messages.sender, r.decision.messages.sender), b.time
    assert np.array_equal(bsim.state.position, rsim.state.position)
    return bsim, brec


def test_agent_loss_remove_silences_and_hides_the_agent_on_both_engines():
    sim, recs = _both([{"kind": "agent_loss", "agents": [DETECTOR], "start": 16.0}])
    before = [r for r in recs if r.time < 16.0 - 1e-9]
    after = [r for r in recs if r.time >= 16.0 - 1e-9]
    assert any(r.modes[DETECTOR] == Mode.ACTIVE for r in before)  # lost mid-escape
    held = after[0].positions[DETECTOR]
    for r in after:
        obs = r.observations
        assert DETECTOR not in obs.neighbor_owner and DETECTOR not in obs.neighbor_id
        assert DETECTOR not in obs.interferer_owner
        assert DETECTOR not in r.inbox.receivers()
        assert DETECTOR not in r.decision.messages.sender
        assert r.modes[DETECTOR] == Mode.NORMAL
        assert np.array_equal(r.decision.desired_positions[DETECTOR], held)
    assert np.linalg.norm(sim.state.position[DETECTOR] - held) < 0.5
    assert sim.faults.summary()["agents_lost"] == 1


def test_agent_loss_obstacle_is_still_sensed():
    _, recs = _both([{"kind": "agent_loss", "agents": [DETECTOR], "start": 16.0,
                      "mode": "obstacle"}])  # fmt: skip
    after = [r for r in recs if r.time >= 16.0 - 1e-9]
    assert all(DETECTOR not in r.observations.neighbor_owner for r in after)
    assert all(DETECTOR in r.observations.neighbor_id for r in after)
    assert all(DETECTOR not in r.decision.messages.sender for r in after)


def test_radio_blackout_stops_delivery_to_and_from_the_agents_in_its_window():
    chosen = [0, 1, 2]
    _, recs = _both([{"kind": "radio_blackout", "agents": chosen, "start": 15.5,
                      "stop": 17.5}])  # fmt: skip
    inside = [r for r in recs if 15.5 - 1e-9 <= r.time < 17.5 - 1e-9]
    assert sum(len(r.inbox) for r in inside) > 0  # the others still talk
    for r in inside:
        assert not np.isin(r.inbox.receivers(), chosen).any()
        assert not np.isin(r.decision.messages.sender, chosen).any()
    later = [r for r in recs if r.time >= 17.5]
    assert any(np.isin(r.inbox.receivers(), chosen).any() for r in later)


def test_radio_blackout_in_a_region_silences_the_agents_inside():
    faults = [{"kind": "radio_blackout", "region": {"center": [0, 0, 3], "radius": 1e4},
               "start": 14.0}]  # fmt: skip
    _, recs = _both(faults)
    assert sum(len(r.inbox) for r in recs if r.time < 14.0 - 1e-9) > 0  # heartbeats
    inside = [r for r in recs if r.time >= 14.0 - 1e-9]
    assert all(len(r.inbox) == 0 and len(r.decision.messages) == 0 for r in inside)
    assert any((r.modes == Mode.ACTIVE).any() for r in inside)
    # no alarm message: only the detectors' own sensing sets them Active, no one goes Passive
    assert all((r.modes != Mode.PASSIVE).all() for r in recs)


@pytest.mark.parametrize("what", ["neighbors", "interferers", "both"])
def test_sensor_failure_blinds_the_chosen_sensing(what):
    _, recs = _both([{"kind": "sensor_failure", "agents": [DETECTOR], "what": what,
                      "start": 10.0, "stop": 18.0}])  # fmt: skip
    inside = [r for r in recs if 10.0 - 1e-9 <= r.time < 18.0 - 1e-9]
    nb = [DETECTOR in r.observations.neighbor_owner for r in inside]
    it = [DETECTOR in r.observations.interferer_owner for r in inside]
    assert not any(nb) if what != "interferers" else all(nb)
    if what != "neighbors":
        assert not any(it)
        assert all(r.modes[DETECTOR] != Mode.ACTIVE for r in inside)  # it cannot detect
    else:
        assert any(it)
    assert any(DETECTOR in r.observations.neighbor_owner for r in recs if r.time >= 18.0)


def _inbox():
    # receivers 0 (rows 0-2), 1 (none), 2 (rows 3-4)
    n = 5
    msgs = MessageBatch(
        np.arange(n, dtype=np.int64), np.arange(n, dtype=np.int64) + 10,
        np.arange(n, dtype=float), np.ones(n, dtype=bool),
    )  # fmt: skip
    return Inbox(np.array([0, 3, 3, 5], dtype=np.int64), msgs)


def test_duplication_doubles_each_copy_in_place():
    cfg = MessageFaults(kind="message_faults", duplicate=1.0)
    out = Faults([cfg], 3, np.random.default_rng(0)).deliver(0.0, np.zeros((3, 3)), _inbox())
    assert out.start.tolist() == [0, 6, 6, 10]
    assert out.messages.sender.tolist() == [0, 0, 1, 1, 2, 2, 3, 3, 4, 4]


def test_reordering_moves_rows_within_their_receiver_only():
    cfg = MessageFaults(kind="message_faults", reorder=0.5, agents=[0])
    seen = set()
    faults = Faults([cfg], 3, np.random.default_rng(1))
    for _ in range(40):
        out = faults.deliver(0.0, np.zeros((3, 3)), _inbox())
        assert out.start.tolist() == [0, 3, 3, 5]
        assert sorted(out.messages.sender[:3].tolist()) == [0, 1, 2]
        assert out.messages.sender[3:].tolist() == [3, 4]  # receiver 2 is not hit
        seen.add(tuple(out.messages.sender[:3].tolist()))
    assert len(seen) > 1


def test_message_faults_run_identically_on_both_engines():
    _, recs = _both([{"kind": "message_faults", "duplicate": 0.5, "reorder": 0.5}])
    assert sum(len(r.inbox) for r in recs) > 0
    dup = 0
    for r in recs:
        m = r.inbox.messages
        key = list(zip(r.inbox.receivers(), m.sender, m.origin, m.timestamp, strict=True))
        dup += len(key) - len(set(key))
    assert dup > 0


def test_clock_offset_and_drift_shift_the_timestamps_the_agent_issues():
    offset, drift = 0.5, 0.01
    _, recs = _both([{"kind": "clock", "agents": [DETECTOR], "offset": offset,
                      "drift": drift}])  # fmt: skip
    _, plain = _records([])
    own = 0
    for r, p in zip(recs, plain, strict=True):
        m = r.decision.messages
        mine = (m.sender == DETECTOR) & (m.origin == DETECTOR)
        if r.time < 15.3 and mine.any():  # before any message differs
            pm = p.decision.messages
            pmine = (pm.sender == DETECTOR) & (pm.origin == DETECTOR)
            t = pm.timestamp[pmine]
            np.testing.assert_array_equal(m.timestamp[mine], t + offset + drift * t)
            own += int(mine.sum())
        others = m.origin != DETECTOR
        assert np.all(m.timestamp[others & (m.sender == m.origin)] <= r.time + 1e-9)
    assert own > 0


def test_stuck_alarm_robust_rules_release_the_lost_detector():
    sc = load_scenario("faults", IDEAL_PAPER)
    robust = Simulation(sc)
    paper = Simulation(load_scenario("faults", [*IDEAL_PAPER, "params.protocol.rules=paper"]))
    for sim in (robust, paper):
        for _ in range(round(sc.duration / sc.timing.control_dt)):
            sim.step()
    expiry = sc.params.protocol.origin_expiry
    assert robust.faults.summary()["agents_lost"] == 1
    assert robust.faults.summary()["stuck_alarm_s"] <= expiry
    assert paper.faults.summary()["stuck_alarm_s"] > expiry


@pytest.mark.parametrize(
    ("fault", "message"),
    [
        ({"kind": "agent_loss", "agents": [99]}, "faults[0].agents: id 99 is not an agent"),
        ({"kind": "agent_loss", "count": 13}, "more than the swarm's 12 agents"),
        ({"kind": "agent_loss", "start": 1, "stop": 2}, "a lost agent stays lost"),
        ({"kind": "clock", "start": 5, "stop": 2}, "must be after start"),
        ({"kind": "clock", "agents": [1], "count": 2}, "at most one of agents, count"),
        ({"kind": "message_faults", "duplicate": 1.5}, "duplicate"),
        (
            {"kind": "radio_blackout", "agents": [1], "region": {"center": [0, 0, 0], "radius": 1}},
            "either a region or agents",
        ),
        ({"kind": "sensor_failure", "what": "eyes"}, "what"),
        ({"kind": "meteor"}, "kind"),
    ],
)
def test_bad_faults_are_named(fault, message, tmp_path):
    doc = load_scenario("faults", IDEAL_PAPER).model_dump(mode="json")
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump({**doc, "faults": [fault]}))
    with pytest.raises(ParamsError, match=re.escape(message)) as err:
        load_scenario(path)
    assert "\n" not in str(err.value) and "faults" in str(err.value)


def test_count_and_fraction_draw_from_the_fault_stream():
    a = Simulation(_scenario([{"kind": "agent_loss", "count": 3, "start": 5.0}]))
    b = Simulation(_scenario([{"kind": "agent_loss", "fraction": 0.25, "start": 5.0}]))
    assert a.faults.masks[0].sum() == 3 and b.faults.masks[0].sum() == 3
    assert np.array_equal(a.faults.masks[0], b.faults.masks[0])  # the same stream, same draw
    c = Simulation(_scenario([{"kind": "agent_loss", "count": 3}], seed=1))
    assert not np.array_equal(a.faults.masks[0], c.faults.masks[0])


def test_no_faults_is_the_run_without_the_section():
    sc = load_scenario("faults", [*IDEAL_PAPER, "duration=20"])
    plain = Scenario.model_validate({**sc.model_dump(mode="json"), "faults": []})
    a, b = Simulation(plain), Simulation(load_scenario("evasion", ["duration=1"]))
    assert a.faults is None and b.faults is None
    ra = [a.step() for _ in range(200)]
    # an empty fault list and a message fault with no probability change nothing
    zero = Scenario.model_validate(
        {**plain.model_dump(mode="json"), "faults": [{"kind": "message_faults"}]}
    )
    z = Simulation(zero)
    rz = [z.step() for _ in range(200)]
    for x, y in zip(ra, rz, strict=True):
        assert np.array_equal(x.positions, y.positions) and np.array_equal(x.modes, y.modes)


def test_noisy_sensor_failure_adds_its_error_on_both_engines():
    fault = {"kind": "sensor_failure", "agents": [DETECTOR], "what": "neighbors",
             "effect": "noisy", "sigma": 0.5, "start": 10.0, "stop": 12.0}  # fmt: skip
    _, recs = _both([fault])
    _, clean = _records([])
    diffs, others = [], []
    for r, c in zip(recs, clean, strict=True):
        if r.time < 10.0 - 1e-9:  # identical before the window: the noise draws nothing yet
            assert np.array_equal(r.observations.neighbor_rel, c.observations.neighbor_rel)
            continue
        if r.time >= 10.0 + 1e-9 or len(r.observations.neighbor_rel) == 0:
            break
        mine = r.observations.neighbor_owner == DETECTOR
        same = np.array_equal(r.observations.neighbor_owner, c.observations.neighbor_owner)
        assert same and mine.any()
        d = r.observations.neighbor_rel - c.observations.neighbor_rel
        diffs.append(d[mine])
        others.append(d[~mine])
    assert diffs and 0.05 < np.abs(np.concatenate(diffs)[:, :2]).mean() < 2.0
    assert np.all(np.concatenate(diffs)[:, 2] == 0.0)  # a 2-D run: horizontal error
    assert np.all(np.concatenate(others) == 0.0)  # no one else's rows


def test_noisy_sensor_failure_needs_sigma():
    with pytest.raises(ValueError, match="effect: noisy needs sigma > 0"):
        Scenario.model_validate({**_scenario([]).model_dump(mode="json"), "faults": [
            {"kind": "sensor_failure", "effect": "noisy"}]})  # fmt: skip


def test_a_lost_agent_is_no_longer_pursued():
    """With every agent lost the pursuer has no target and holds; with none lost it chases."""
    chase = [{"strategy": "pursue_nearest", "start": [-30.0, 0.0, 3.0], "speed_ratio": 0.9}]
    moved = {}
    for name, faults in (("kept", []), ("lost", [{"kind": "agent_loss", "start": 0.0}])):
        sim = Simulation(_scenario(faults, duration=12.0, interferers=chase))
        start = sim.interferers.state.position[0].copy()
        for _ in range(50):
            sim.step()
        moved[name] = float(np.linalg.norm(sim.interferers.state.position[0] - start))
    assert moved["kept"] > 5.0 and moved["lost"] == 0.0
