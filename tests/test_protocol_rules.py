"""The two rule sets of the alarm protocol, ``protocol.rules: paper | robust``.

``paper`` is the paper's rules exactly (section 4, "Transition between modes": a message with
an already stored name is not forwarded; no heartbeat, no expiry); ``robust`` adds shoal's
refresh forwarding, heartbeat and expiry (``docs/protocol.md``, "Rule sets"). The one-agent
tests run on both engines (the reference :class:`AlarmProtocol` and the batch kernel through
``tests/kernel_protocol.py``), as in ``tests/test_protocol.py``; then small simulations: the
lost clear end to end, and both engines bit for bit under ``paper``.
"""

from __future__ import annotations

import numpy as np
import pyarrow.parquet as pq
import pytest

from kernel_protocol import KernelProtocol
from shoal.onboard.params import ParamsError, ProtocolParams, SwarmParams
from shoal.onboard.protocol import AlarmProtocol, Message, Mode, OriginRecord
from shoal.sim.scenario import Scenario, load_scenario
from shoal.sim.simulate import run

D_E1, D_E2 = 8.0, 10.0
DT = 0.1
PAPER = ProtocolParams(rules="paper")
ROBUST = ProtocolParams()


@pytest.fixture(params=["reference", "batch"])
def make(request):
    """The protocol of one agent on either engine: ``make(agent_id, params)``."""
    return AlarmProtocol if request.param == "reference" else KernelProtocol


def step(agent, t, dist=(), inbox=()):
    return agent.step(t, list(dist), list(inbox), D_E1, D_E2)


def alarm(sender, origin, ts):
    return Message(sender, origin, ts, True)


def clear(sender, origin, ts):
    return Message(sender, origin, ts, False)


def kinds(events):
    return [e.kind for e in events]


def times(start, stop, dt=DT):
    """Control step times from ``start`` to ``stop`` (excluded), s, rounded like a clock."""
    return [round(start + k * dt, 10) for k in range(round((stop - start) / dt))]


def test_robust_is_the_default():
    assert ProtocolParams().rules == "robust"
    assert SwarmParams().protocol.rules == "robust"


# --------------------------------------------------------------------------------------------
# rule 2: a refresh is stored, and forwarded only under robust


@pytest.mark.parametrize("rules", ["paper", "robust"])
def test_refresh_forwarded_only_under_robust(make, rules):
    a = make(1, ProtocolParams(rules=rules))
    step(a, 0.0)
    _, out, events = step(a, 0.1, inbox=[alarm(2, 5, 3.0)])
    assert out == [alarm(1, 5, 3.0)] and kinds(events) == ["stored"]
    mode, out, events = step(a, 0.2, inbox=[alarm(2, 5, 4.0)])
    assert mode == Mode.PASSIVE
    # the same event either way: the stored timestamp is updated
    assert kinds(events) == ["refreshed"]
    assert a.records[5] == OriginRecord(4.0, True, 0.2)
    assert out == ([alarm(1, 5, 4.0)] if rules == "robust" else [])
    # older or equal: discarded under both
    _, out, events = step(a, 0.3, inbox=[alarm(3, 5, 4.0), alarm(3, 5, 3.5)])
    assert out == [] and kinds(events) == ["discarded", "discarded"]
    assert a.records[5].timestamp == 4.0


def test_paper_alarm_after_a_clear_is_forwarded_again(make):
    # a record without alarm is "not stored": the next alarm of that origin is news
    a = make(1, PAPER)
    step(a, 0.0, inbox=[alarm(2, 5, 3.0)])
    mode, out, events = step(a, 0.1, inbox=[clear(2, 5, 3.5)])
    assert mode == Mode.NORMAL and out == [clear(1, 5, 3.5)] and kinds(events) == ["cleared"]
    mode, out, events = step(a, 0.2, inbox=[alarm(2, 5, 4.0)])
    assert mode == Mode.PASSIVE and out == [alarm(1, 5, 4.0)] and kinds(events) == ["stored"]


def test_paper_clears_spread_as_under_robust(make):
    # rule 4: a newer clear of a stored alarm is forwarded once; a clear of nothing stored
    # is kept, not forwarded
    a = make(1, PAPER)
    step(a, 0.0, inbox=[alarm(2, 5, 3.0), clear(2, 6, 1.0)])
    assert a.records[6] == OriginRecord(1.0, False, 0.0)
    _, out, _ = step(a, 0.1, inbox=[clear(2, 5, 3.5), clear(3, 5, 3.5)])
    assert out == [clear(1, 5, 3.5)]
    assert a.mode == Mode.NORMAL


def test_paper_answers_its_own_stale_alarm(make):
    # rule 6 is the paper's own rule: unchanged
    a = make(0, PAPER)
    step(a, 0.0, dist=[5.0])
    step(a, 0.1, dist=[])
    _, out, events = step(a, 0.2, inbox=[alarm(3, 0, 0.0)])
    assert out == [clear(0, 0, 0.2)] and kinds(events) == ["resent_clear"]


# --------------------------------------------------------------------------------------------
# rule 7: no heartbeat under paper


def test_paper_sends_no_heartbeat(make):
    idle = make(2, PAPER)
    assert all(step(idle, t)[1] == [] for t in times(0.0, 100.0))
    active = make(0, PAPER)
    sent = [m for t in times(0.0, 100.0) for m in step(active, t, dist=[5.0])[1]]
    assert sent == [alarm(0, 0, 0.0)]  # one alarm for a 100 s Active phase
    assert step(active, 100.0)[1] == [clear(0, 0, 100.0)]
    assert all(step(active, t)[1] == [] for t in times(100.1, 110.0))


def test_robust_heartbeat_for_contrast(make):
    idle = make(2, ROBUST)
    assert sum(len(step(idle, t)[1]) for t in times(0.0, 100.0)) == 100  # one per second
    active = make(0, ROBUST)
    sent = [m for t in times(0.0, 10.0) for m in step(active, t, dist=[5.0])[1]]
    assert sent == [alarm(0, 0, float(k)) for k in range(10)]


# --------------------------------------------------------------------------------------------
# rule 8: nothing expires under paper


def test_paper_stuck_passive_stays_passive_for_1000_s(make):
    a = make(1, PAPER)
    step(a, 0.0, inbox=[alarm(2, 5, 0.0)])
    for t in times(0.1, 1000.0, dt=0.5):
        mode, out, events = step(a, t)
        assert mode == Mode.PASSIVE and out == [] and events == []
    assert a.records == {5: OriginRecord(0.0, True, 0.0)}
    assert a.tombstones == {}
    # the origin's clear still releases it, however late
    assert step(a, 1000.0, inbox=[clear(2, 5, 999.0)])[0] == Mode.NORMAL
    for t in times(1000.1, 1100.0, dt=0.5):
        step(a, t)
    assert 5 in a.records and a.tombstones == {}  # a record without alarm is kept too


def test_robust_releases_the_stuck_agent_after_the_expiry(make):
    a = make(1, ROBUST)  # origin_expiry 3 s
    step(a, 0.0, inbox=[alarm(2, 5, 0.0)])
    for t in times(0.1, 3.0):
        assert step(a, t)[0] == Mode.PASSIVE
    mode, _, events = step(a, 3.0)
    assert mode == Mode.NORMAL and kinds(events) == ["expired"]


# --------------------------------------------------------------------------------------------
# the protections under paper


def test_paper_has_no_age_limit(make):
    # without expiry nothing is forgotten, so no tombstone is needed against late copies and
    # an alarm delayed beyond `tombstone` (60 s) is still the paper's alarm
    for params, taken in ((PAPER, True), (ROBUST, False)):
        a = make(1, params)
        _, out, _ = step(a, 100.0, inbox=[alarm(2, 5, 20.0)])
        assert (out == [alarm(1, 5, 20.0)]) is taken
        assert a.rejected == (0 if taken else 1)


def test_paper_keeps_the_horizon_and_the_bounds(make):
    a = make(1, ProtocolParams(rules="paper", max_accepted=2, max_origins=3))
    _, out, _ = step(a, 0.0, inbox=[alarm(2, 5, 1e9), alarm(2, 6, float("inf"))])
    assert out == [] and a.rejected == 2  # timestamp_horizon, non-finite
    _, out, _ = step(a, 0.1, inbox=[alarm(2, o, 0.0) for o in (7, 8, 9)])
    assert out == [alarm(1, 7, 0.0), alarm(1, 8, 0.0)] and a.rejected == 3  # max_accepted
    step(a, 0.2, inbox=[alarm(2, o, 0.1) for o in (9, 10)])
    assert sorted(a.records) == [8, 9, 10] and a.evicted == 1  # max_origins


# --------------------------------------------------------------------------------------------
# simulations


def lost_clear(rules: str, seed: int, engine: str = "batch") -> Scenario:
    """Two frozen agents 3 m apart; an interferer comes within 7 m of agent 0 only (Active),
    stays 2 s and leaves; every delivered copy is lost with probability 0.4."""
    return Scenario.from_dict({
        "name": "lost-clear",
        "seed": seed,
        "duration": 20.0,
        "dimensions": 2,
        "swarm": {"positions": [[0.0, 0.0, 3.0], [3.0, 0.0, 3.0]], "frozen": True},
        "params": {"protocol": {"rules": rules}},
        "radio": {"range": 5.0, "latency": 0.1, "drop_probability": 0.4},
        "interferers": [{
            "strategy": "waypoints", "frame": "world", "start": [-20.0, 0.0, 3.0],
            "waypoints": [[-7.0, 0.0, 3.0], [-40.0, 0.0, 3.0]], "pauses": [2.0, 0.0],
            "speed": 2.0,
        }],
        "engine": engine,
    })  # fmt: skip


@pytest.mark.slow
def test_a_lost_clear_holds_passive_under_paper_and_expires_under_robust():
    expiry_steps = round(ROBUST.origin_expiry / DT)
    stuck = []
    for seed in range(30):
        paper = run(lost_clear("paper", seed)).timeseries
        robust = run(lost_clear("robust", seed)).timeseries
        for ts in (paper, robust):
            assert ts["n_active"].max() == 1  # agent 0 detects, agent 1 does not
        # robust: every agent Normal at most an expiry after the last Active step
        last_active = np.flatnonzero(robust["n_active"])[-1]
        assert not robust["n_passive"][last_active + expiry_steps + 2 :].any(), seed
        assert robust["n_normal"][-1] == 2
        if paper["n_passive"][-1]:
            stuck.append(seed)
            # Passive from the alarm to the end of the run, long after the detector's clear
            after = np.flatnonzero(paper["n_active"])[-1] + 1
            first = np.flatnonzero(paper["n_passive"])[0]
            assert paper["n_passive"][first:].tolist() == [1] * (len(paper["n_passive"]) - first)
            assert len(paper["n_passive"]) - after > 2 * expiry_steps
    # the clear (one broadcast, no repeat) is lost often enough to be seen in 30 seeds
    assert stuck


def _tables(folder):
    return {f.name: pq.read_table(f) for f in sorted(folder.glob("*.parquet"))}


def _same_table(a, b) -> bool:
    """Same schema, rows and values, in the same order (NaN equal to NaN)."""
    if a.schema != b.schema or a.num_rows != b.num_rows:
        return False
    for name in a.column_names:
        x, y = a.column(name).to_numpy(), b.column(name).to_numpy()
        same = np.array_equal(x, y, equal_nan=True) if x.dtype.kind == "f" else np.all(x == y)
        if not same:
            return False
    return True


def test_both_engines_bit_identical_under_paper(tmp_path):
    data = {
        "name": "paper-noisy",
        "seed": 12,
        "duration": 16.0,
        "dimensions": 2,
        "swarm": {"n": 12, "generator": {"kind": "disc", "min_spacing": 2.0,
                                         "center": [0.0, 0.0, 3.0]}},
        "params": {"protocol": {"rules": "paper"}},
        "sensing": {
            "neighbors": {"dropout": 0.1, "latency": 0.1,
                          "noise": {"sigma": 0.05, "range_fraction": 0.1}},
            "interferers": {"dropout": 0.2, "noise": {"sigma": 0.2}},
        },
        "radio": {"latency": 0.2, "drop_probability": 0.15, "range": 5.0},
        "interferers": [
            {"strategy": "pursue_nearest", "frame": "swarm", "start": [-14.0, 3.0, 0.0]},
            {"strategy": "waypoints", "frame": "swarm", "start": [25.0, -5.0, 0.0],
             "waypoints": [[0.0, 0.0, 0.0], [60.0, 10.0, 0.0]], "pauses": [1.0, 0.0],
             "speed": 1.8},
        ],
    }  # fmt: skip
    results = {}
    for engine in ("reference", "batch"):
        results[engine] = run(Scenario.from_dict({**data, "engine": engine}), tmp_path / engine)
    ref, bat = _tables(tmp_path / "reference"), _tables(tmp_path / "batch")
    assert ref.keys() == bat.keys() and "events.parquet" in ref
    for name in ref:
        assert _same_table(ref[name], bat[name]), name
    assert np.array_equal(results["batch"].final_positions, results["reference"].final_positions)
    # the run exercises what differs: refreshes kept without forwarding, no expiry
    events = ref["events.parquet"].column("kind").to_pylist()
    assert events.count("refreshed") > 0 and events.count("stored") > 0
    assert "expired" not in events


def test_shock50_propagates_alike_under_both_rule_sets():
    # one alarm flood and one clear flood: forwarded refreshes and heartbeats add messages,
    # not speed
    keys = ("alarm_start_step", "alarm_steps", "clear_start_step", "clear_steps")
    got = {}
    for rules in ("paper", "robust"):
        m = run(load_scenario("shock50", [f"protocol.rules={rules}"])).metrics
        got[rules] = m
        assert m["alarm_steps"] is not None and m["clear_steps"] is not None
    assert [got["paper"][k] for k in keys] == [got["robust"][k] for k in keys]
    assert got["paper"]["messages_sent"] < got["robust"]["messages_sent"] / 5


# --------------------------------------------------------------------------------------------
# validation


def test_an_unknown_rule_set_is_one_line_naming_the_field():
    with pytest.raises(ParamsError) as err:
        load_scenario("evasion", ["protocol.rules=bogus"])
    text = str(err.value)
    assert "\n" not in text and "protocol.rules" in text and "'bogus'" in text
    assert "'paper'" in text and "'robust'" in text
    with pytest.raises(ParamsError, match=r"^parameters: protocol\.rules = 'bogus'"):
        SwarmParams.from_dict({"protocol": {"rules": "bogus"}})


def test_the_rule_set_is_read_from_a_scenario():
    sc = load_scenario("open-flock", ["protocol.rules=paper"])
    assert sc.params.protocol.rules == "paper"
    assert load_scenario("open-flock").params.protocol.rules == "robust"
    assert load_scenario("shock50", ["protocol.rules=robust"]).params.protocol.rules == "robust"
