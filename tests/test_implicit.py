"""The implicit channel: signals recognised after the symbol time (world side) and the implicit
rules I1-I4 (onboard, both engines); ``docs/implicit.md``."""

from __future__ import annotations

import dataclasses
from types import SimpleNamespace
from typing import ClassVar

import numpy as np
import pyarrow.parquet as pq
import pytest

from shoal.boundary import (
    Decision,
    MessageBatch,
    Mode,
    Observations,
    ProtocolEvents,
    Signal,
    row_starts,
)
from shoal.onboard.batch.implicit import BatchImplicit
from shoal.onboard.implicit import ImplicitConfig, ImplicitRules
from shoal.onboard.params import ParamsError
from shoal.sim.scenario import Scenario, load_scenario
from shoal.sim.simulate import SignalRecognition, Simulation, replaced, run

D_E1, D_E2 = 8.0, 10.0
DT = 0.1
S = 20  # symbol steps at 0.5 bps and 0.1 s


# -- the world side: recognition ---------------------------------------------------------------


def test_symbol_steps_round_the_symbol_time_up_to_control_periods():
    assert ImplicitConfig().symbol_steps(DT) == S
    assert ImplicitConfig(bandwidth_bps=0.3).symbol_steps(DT) == 34  # 3.33 s
    assert ImplicitConfig(bandwidth_bps=100.0).symbol_steps(DT) == 1
    # the default refractory period: max(2 symbol times, track timeout) + one control period
    assert ImplicitConfig().refractory_time(DT) == pytest.approx(4.1)
    assert ImplicitConfig(bandwidth_bps=5.0).refractory_time(DT) == pytest.approx(3.1)
    assert ImplicitConfig(refractory=0.0).refractory_time(DT) == 0.0


def test_a_change_is_recognised_after_exactly_the_symbol_time():
    rec = SignalRecognition(3, S)
    rec.show(4, np.array([0, 1, 0], dtype=np.int8))  # agent 1 raises its alarm at step 4
    seen = []
    for step in range(5, 60):
        seen.append(rec.recognise(step)[1])
        rec.show(step, np.array([0, 1, 0], dtype=np.int8))
    first = 5 + seen.index(Signal.ALARM)
    assert first == 4 + S and all(seen[first - 5 :])
    assert not rec.recognise(60)[[0, 2]].any()
    rec.show(60, np.zeros(3, dtype=np.int8))  # and falls again: recognised S steps later
    assert [rec.recognise(k)[1] for k in (60 + S - 1, 60 + S)] == [1, 0]


def test_a_blip_shorter_than_the_symbol_time_is_never_recognised():
    rec = SignalRecognition(2, S)
    shown = np.zeros(2, dtype=np.int8)
    for step in range(200):
        # agent 0 blinks alarm for S - 1 steps out of every S + 5; agent 1 holds alarm from 150
        shown[0] = 1 if step % (S + 5) < S - 1 else 0
        shown[1] = 1 if step >= 150 else 0
        stable = rec.recognise(step).copy()
        rec.show(step, shown.copy())
        assert stable[0] == 0
        assert stable[1] == (1 if step >= 150 + S else 0)


def test_the_compiled_recognition_gives_what_the_array_rules_give():
    """``show`` and ``attach`` on the simulator's arrays (int8 signals, int64 ids: one compiled
    pass each) against the same calls on other dtypes (numpy's path), on random signals."""
    rng = np.random.default_rng(5)
    fast, slow = SignalRecognition(6, 3), SignalRecognition(6, 3)
    ids = np.array([1, 0, 5, 5, 2, 4, 3], dtype=np.int64)
    obs = Observations.empty(0.0, 6)
    values = set()
    for step in range(300):
        shown = (rng.random(6) < (0.9 if step % 40 < 20 else 0.1)).astype(np.int8)
        fast.show(step, shown)
        slow.show(step, shown.astype(np.int16))
        a = fast.attach(step, dataclasses.replace(obs, neighbor_id=ids)).neighbor_signal
        b = slow.attach(step, dataclasses.replace(obs, neighbor_id=ids.astype(np.int32)))
        np.testing.assert_array_equal(a, b.neighbor_signal)
        assert a.dtype == b.neighbor_signal.dtype == np.int8
        values.add(tuple(a))
    np.testing.assert_array_equal(fast.since, slow.since)
    assert len(values) > 5  # the recognised signals changed, not only at the start


def test_signals_shown_from_the_modes_are_those_the_decision_displays():
    """``show_decision`` (the modes' alarm signals in one compiled pass) against ``show`` of
    ``Decision.displayed_signals()``, on random modes; a decision with its own signals shows
    those; and ``replaced`` builds the observations ``dataclasses.replace`` builds."""
    rng = np.random.default_rng(11)
    fast, slow = SignalRecognition(7, 2), SignalRecognition(7, 2)

    def decision(modes, signals=None):
        z = np.zeros((7, 3))
        return Decision(z, modes, MessageBatch.empty(), ProtocolEvents.empty(), z, signals)

    changed = 0
    for step in range(200):
        modes = rng.integers(0, 3, 7).astype(np.int8) if step % 30 < 15 else np.zeros(7, np.int8)
        signals = None
        if step % 50 == 49:  # a user's controller: its own signals, whatever the modes
            signals = (rng.random(7) < 0.5).astype(np.int8)
        fast.show_decision(step, decision(modes, signals))
        slow.show(step, decision(modes, signals).displayed_signals().astype(np.int16))
        np.testing.assert_array_equal(fast.displayed, slow.displayed)
        np.testing.assert_array_equal(fast.since, slow.since)
        changed += int((fast.since == step).any())
    assert changed > 20  # the signals changed often, not only at the start
    modes = np.array([0, 1, 2, 0, 2, 1, 0], dtype=np.int8)
    fast.show_decision(200, decision(modes))
    np.testing.assert_array_equal(fast.displayed, [0, 1, 1, 0, 1, 1, 0])
    obs = Observations.empty(1.5, 7)
    ids = np.arange(7, dtype=np.int8)
    assert replaced(obs, neighbor_signal=ids) == dataclasses.replace(obs, neighbor_signal=ids)
    got = replaced(obs, neighbor_signal=ids, gnss=np.ones((7, 3)))
    assert got.neighbor_signal is ids and got.gnss.shape == (7, 3) and obs.neighbor_signal is None
    with pytest.raises(dataclasses.FrozenInstanceError):
        got.time = 2.0  # type: ignore[misc]


def _chain(n=5, spacing=4.0, gaps=(), pause=12.0, duration=30.0, **extra):
    """A frozen chain, localisation and radio ranges just over the spacing: agent 0 detects
    an interferer that waits ``pause`` s and leaves."""
    xs, x = [], 0.0
    for k in range(n):
        xs.append(x)
        x += spacing + (gaps[k] if k < len(gaps) else 0.0)
    data = {
        "name": "chain",
        "duration": duration,
        "dimensions": 2,
        "swarm": {"positions": [[v, 0.0, 2.0] for v in xs], "frozen": True},
        "radio": {"range": spacing + 0.5, "latency": 0.1},
        "sensing": {"interferers": {"range": 7.0}, "neighbors": {"range": spacing + 0.5}},
        "interferers": [
            {
                "strategy": "waypoints",
                "start": [-5.0, 0.0, 2.0],
                "waypoints": [[-5.0, 0.0, 2.0], [-60.0, 0.0, 2.0]],
                "pauses": [pause, 0.0],
                "speed": 2.0,
            }
        ],
    }
    for key, value in extra.items():  # section__field__sub=value
        *path, last = key.split("__")
        target = data
        for part in path:
            target = target.setdefault(part, {})
        target[last] = value
    return Scenario.from_dict(data)


def _mode_steps(sc: Scenario, steps: int):
    """Modes (steps, N) and each step's observations."""
    sim = Simulation(sc)
    modes, seen = [], []
    for _ in range(steps):
        rec = sim.step()
        seen.append(rec.observations)
        modes.append(rec.modes.copy())
    return np.array(modes), seen


def _first(modes, agent, after=0, alarmed=True):
    col = modes[after:, agent]
    hit = np.flatnonzero(col != Mode.NORMAL) if alarmed else np.flatnonzero(col == Mode.NORMAL)
    return after + int(hit[0]) if len(hit) else None


def test_a_neighbour_not_localised_is_not_seen():
    # agent 3 is 4.8 m from agent 2, beyond the 4.5 m localisation range: it never sees the
    # alarm, and the signals appear only in the rows where an agent localises a neighbour.
    sc = _chain(n=4, gaps=(0.0, 0.0, 0.8), controller__channel="implicit")
    modes, seen = _mode_steps(sc, 120)
    assert _first(modes, 2) == 2 * S and (modes[:, 3] == Mode.NORMAL).all()
    for obs in seen:
        assert 3 not in obs.neighbor_id and len(obs.neighbor_signal) == len(obs.neighbor_id)
    # every row carries the observed agent's recognised signal, read at that step
    sim = Simulation(sc)
    for _ in range(60):
        obs, _ = sim.sense()
        assert np.array_equal(obs.neighbor_signal, sim.signals.stable[obs.neighbor_id])
        per = obs.perceptions()
        starts = row_starts(obs.neighbor_owner, sim.n)
        for j, p in enumerate(per):
            assert np.array_equal(
                p.neighbor_signals, obs.neighbor_signal[starts[j] : starts[j + 1]]
            )
        sim.act(sim.decide(obs, sim.communicate()))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_dropped_observation_carries_no_signal(seed):
    # half the localisations dropped: agent 1 adopts agent 0 at the first step, from the
    # recognition on, at which its sensing still reports agent 0
    sc = _chain(n=2, controller__channel="implicit", sensing__neighbors__dropout=0.5, seed=seed)
    modes, seen = _mode_steps(sc, 60)
    looks = [0 in obs.neighbor_id[obs.neighbor_owner == 1] for obs in seen]
    assert _first(modes, 1) == S + looks[S:].index(True)
    assert not all(looks)


@pytest.mark.parametrize("engine", ["reference", "batch"])
def test_a_frozen_chain_alarms_and_clears_one_hop_per_symbol_time(engine, tmp_path):
    sc = _chain(controller__channel="implicit", engine=engine)
    res = run(sc, tmp_path)
    table = pq.read_table(tmp_path / "agents.parquet").to_pydict()
    modes = np.array(table["mode"]).reshape(-1, 5)
    assert [_first(modes, k) for k in range(5)] == [0, S, 2 * S, 3 * S, 4 * S]
    c = _first(modes, 0, after=1, alarmed=False)  # the detector's all-clear
    assert c is not None and c > 4 * S
    assert [_first(modes, k, after=4 * S, alarmed=False) for k in range(5)] == [
        c + k * S for k in range(5)
    ]
    assert (modes[c + 4 * S :] == Mode.NORMAL).all()
    assert res.metrics["messages_sent"] == 0  # no radio message on the implicit channel
    ev = pq.read_table(tmp_path / "events.parquet").to_pydict()
    kinds = [(k, a, o) for k, a, o in zip(ev["kind"], ev["agent"], ev["origin"], strict=True)]
    # each agent's parent is its predecessor, stored once and cleared once
    assert [(a, o) for k, a, o in kinds if k == "stored"] == [(k, k - 1) for k in range(1, 5)]
    assert [(a, o) for k, a, o in kinds if k == "cleared"] == [(k, k - 1) for k in range(1, 5)]


def test_the_refractory_period_prevents_the_echo():
    default = _mode_steps(_chain(controller__channel="implicit"), 300)[0]
    echo = _mode_steps(
        _chain(controller__channel="implicit", controller__implicit__refractory=0.0), 300
    )[0]
    assert (default[-50:] == Mode.NORMAL).all()
    # without it the detector re-adopts its still-alarmed child at once (its own fall lasts
    # one step, a blip never recognised), the child keeps it: a cycle, never Normal again
    assert (echo[-50:] != Mode.NORMAL).all()
    c = _first(echo, 0, after=1, alarmed=False)
    assert echo[c + 1, 0] == Mode.PASSIVE


# -- the onboard rules, on both engines --------------------------------------------------------


class _Twins:
    """One agent's ImplicitRules and a one-agent BatchImplicit, fed the same inputs; every
    step must decide the same mode and events."""

    def __init__(self, **cfg):
        self.config = ImplicitConfig(**cfg)
        self.ref = ImplicitRules(0, self.config, DT)
        self.bat = BatchImplicit(1, self.config, DT)

    def step(self, time, ids=(), signals=(), distances=(), elsewhere=False):
        ids = np.asarray(ids, dtype=np.int64)
        sig = np.asarray(signals, dtype=np.int8)
        mode, events = self.ref.step(time, list(distances), ids, sig, D_E1, D_E2, elsewhere)
        irel = np.array([[d, 0.0, 0.0] for d in distances]).reshape(-1, 3)
        modes, ev = self.bat.step(
            time, np.array([0, len(ids)]), ids, sig, np.array([0, len(irel)]), irel, D_E1, D_E2,
            np.array([elsewhere]),
        )  # fmt: skip
        assert int(modes[0]) == int(mode)
        got = [
            (k, int(o), float(t))
            for k, o, t in zip(ev.kinds(), ev.origin, ev.timestamp, strict=True)
        ]
        assert got == [(e.kind, e.origin, e.timestamp) for e in events]
        assert list(self.ref.parents) == list(self.bat.state.parent_id[0, : len(self.ref.parents)])
        assert self.ref.overflow == self.bat.state.overflow[0]
        return mode, [(e.kind, e.origin) for e in events]


def test_i1_active_from_own_detection_and_i2_parents_adopted_only_while_normal():
    t = _Twins()
    assert t.step(0.0, [3, 4], [0, 0]) == (Mode.NORMAL, [])
    assert t.step(0.1, [3, 4], [1, 0]) == (Mode.PASSIVE, [("stored", 3)])
    # a neighbour whose alarm rises after ours is a child or parallel: never a parent
    assert t.step(0.2, [3, 4], [1, 1]) == (Mode.PASSIVE, [])
    assert t.step(0.3, [3, 4], [1, 1], distances=[7.0]) == (Mode.ACTIVE, [])
    assert t.step(0.4, [3, 4], [1, 1], distances=[9.0]) == (Mode.ACTIVE, [])  # below d_E2
    assert t.step(0.5, [3, 4], [1, 1], distances=[11.0]) == (Mode.PASSIVE, [])  # parent left
    assert t.step(0.6, [3, 4], [0, 1]) == (Mode.NORMAL, [("cleared", 3)])
    # refractory: 4 is still alarmed, ignored until 0.6 + 4.1 s
    assert t.step(4.6, [4], [1]) == (Mode.NORMAL, [])
    assert t.step(4.8, [4], [1]) == (Mode.PASSIVE, [("stored", 4)])


def test_active_without_parents_returns_to_normal_and_is_refractory():
    t = _Twins()
    assert t.step(0.0, [], [], distances=[5.0]) == (Mode.ACTIVE, [])
    assert t.step(1.0, [2], [1], distances=[5.0]) == (Mode.ACTIVE, [])  # Active: no adoption
    assert t.step(1.1, [2], [1]) == (Mode.NORMAL, [])
    assert t.step(5.1, [2], [1]) == (Mode.NORMAL, [])  # refractory until 1.1 + 4.1 s
    assert t.step(5.2, [2], [1]) == (Mode.PASSIVE, [("stored", 2)])


def test_a_lost_parent_expires_after_the_track_timeout():
    t = _Twins()
    assert t.step(1.0, [5, 6], [1, 1]) == (Mode.PASSIVE, [("stored", 5), ("stored", 6)])
    for k in range(1, 30):  # parent 6 still localised, 5 not any longer
        assert t.step(1.0 + k * DT, [6], [1]) == (Mode.PASSIVE, [])
    assert t.step(4.0, [6], [1]) == (Mode.PASSIVE, [("expired", 5)])
    assert t.step(4.1, [], []) == (Mode.PASSIVE, [])
    assert t.step(6.9, [], []) == (Mode.PASSIVE, [])
    assert t.step(7.0, [], []) == (Mode.NORMAL, [("expired", 6)])


def test_parent_slots_overflow_and_order():
    t = _Twins(max_parents=2)
    assert t.step(0.0, [9, 4, 7], [1, 1, 1]) == (Mode.PASSIVE, [("stored", 9), ("stored", 4)])
    assert t.ref.overflow == 1
    # erasing the first parent keeps the second in its place; the agent stays Passive
    assert t.step(0.1, [9, 4, 7], [0, 1, 1]) == (Mode.PASSIVE, [("cleared", 9)])
    assert t.step(0.2, [4, 7], [0, 1]) == (Mode.NORMAL, [("cleared", 4)])


def test_both_is_passive_while_the_protocol_says_so_and_adopts_only_while_normal():
    t = _Twins()
    assert t.step(0.0, [1], [0], elsewhere=True) == (Mode.PASSIVE, [])
    assert t.step(0.1, [1], [1], elsewhere=True) == (Mode.PASSIVE, [])  # displayed alarm
    assert t.step(0.2, [1], [1], elsewhere=False) == (Mode.NORMAL, [])  # no parent: Normal
    assert t.step(0.3, [1], [1]) == (Mode.NORMAL, [])  # and refractory


def _first_alarms(sc):
    modes = _mode_steps(sc, 140)[0]
    return [_first(modes, k) for k in range(modes.shape[1])]


def test_both_channels_alarm_where_either_reaches():
    # agents 0-2 are linked by radio and localisation; agent 3 is 6 m from agent 2: beyond the
    # radio (4.5 m), within the localisation range (6.5 m); agent 4 is 4 m from agent 3.
    common = {"gaps": (0.0, 0.0, 2.0), "sensing__neighbors__range": 6.5}
    radio = _first_alarms(_chain(**common))
    implicit = _first_alarms(_chain(**common, controller__channel="implicit"))
    both = _first_alarms(_chain(**common, controller__channel="both"))
    assert radio == [0, 1, 2, None, None]
    assert implicit == [0, S, 2 * S, 3 * S, 4 * S]
    # radio where it reaches; agent 3 recognises agent 2's alarm (shown from step 2), agent 4
    # agent 3's (it sends no radio alarm: it stores no origin)
    assert both == [0, 1, 2, 2 + S, 2 + 2 * S]


def test_both_returns_to_normal_when_both_channels_clear():
    common = {"gaps": (0.0, 0.0, 2.0), "sensing__neighbors__range": 6.5}
    modes = _mode_steps(_chain(**common, controller__channel="both"), 300)[0]
    c = _first(modes, 0, after=1, alarmed=False)
    normal = [_first(modes, k, after=60, alarmed=False) for k in range(5)]
    assert normal == [c, c + 1, c + 2, c + 2 + S, c + 2 + 2 * S]
    assert (modes[-20:] == Mode.NORMAL).all()


# -- both engines, whole runs ------------------------------------------------------------------


def _noisy12(channel: str, engine: str) -> Scenario:
    return Scenario.from_dict(
        {
            "name": "noisy12",
            "seed": 5,
            "duration": 40.0,
            "swarm": {
                "n": 12,
                "generator": {"kind": "disc", "min_spacing": 2.0, "center": [0.0, 0.0, 3.0]},
            },
            "dimensions": 2,
            "controller": {"channel": channel, "implicit": {"bandwidth_bps": 1.0}},
            "params": {"protocol": {"heartbeat_period": 0.5, "origin_expiry": 1.2}},
            "sensing": {
                "neighbors": {
                    "dropout": 0.1,
                    "latency": 0.1,
                    "noise": {"sigma": 0.05, "range_fraction": 0.1},
                },
                "interferers": {"dropout": 0.2, "noise": {"sigma": 0.2}},
            },
            "radio": {"latency": 0.2, "drop_probability": 0.15, "range": 8.0},
            "interferers": [
                {
                    "strategy": "waypoints",
                    "frame": "swarm",
                    "start": [25.0, -5.0, 0.0],
                    "waypoints": [[0.0, 0.0, 0.0], [60.0, 10.0, 0.0]],
                    "pauses": [1.0, 0.0],
                    "speed": 1.8,
                }
            ],
            "engine": engine,
        }
    )


def _same(a, b) -> bool:
    """Two tables hold the same values (NaN equal to NaN: missing floats are NaN)."""
    if a.schema != b.schema or a.num_rows != b.num_rows:
        return False
    for name in a.column_names:
        x, y = a.column(name).to_numpy(), b.column(name).to_numpy()
        nan = x.dtype.kind == "f"
        if not np.array_equal(x, y, equal_nan=nan):
            return False
    return True


def _tables_equal(tmp_path, make):
    for engine in ("reference", "batch"):
        run(make(engine), tmp_path / engine)
    for name in ("agents", "interferers", "events"):
        a = pq.read_table(tmp_path / "reference" / f"{name}.parquet")
        b = pq.read_table(tmp_path / "batch" / f"{name}.parquet")
        assert _same(a, b), name
    return pq.read_table(tmp_path / "batch" / "agents.parquet").to_pydict(), pq.read_table(
        tmp_path / "batch" / "events.parquet"
    ).to_pydict()


@pytest.mark.parametrize("channel", [pytest.param("implicit", marks=pytest.mark.slow), "both"])
def test_the_engines_agree_bit_for_bit_on_a_noisy_swarm(channel, tmp_path):
    agents, events = _tables_equal(tmp_path, lambda e: _noisy12(channel, e))
    modes = np.array(agents["mode"]).reshape(-1, 12)
    kinds = set(events["kind"])
    assert {"stored", "cleared"} <= kinds  # the rules ran
    assert (modes == Mode.PASSIVE).any() and (modes == Mode.ACTIVE).any()
    assert (modes[-1] == Mode.NORMAL).all()  # and the swarm came back to Normal


@pytest.mark.slow
def test_the_engines_agree_bit_for_bit_on_shock50(tmp_path):
    agents, _ = _tables_equal(
        tmp_path, lambda e: load_scenario("shock50", ["controller.channel=implicit", f"engine={e}"])
    )
    modes = np.array(agents["mode"]).reshape(-1, 50)
    assert (modes != Mode.NORMAL).any(axis=0).all()  # every agent alarmed at some step
    assert (modes[-1] == Mode.NORMAL).all()


def test_the_radio_channel_ignores_the_implicit_settings(tmp_path):
    # channel radio: the implicit rules do not run; their settings change nothing
    base = ["duration=20", "sensing.neighbors.dropout=0.1"]
    run(load_scenario("evasion", base), tmp_path / "a")
    odd = ["controller.implicit.bandwidth_bps=50", "controller.implicit.refractory=0"]
    run(load_scenario("evasion", [*base, "controller.channel=radio", *odd]), tmp_path / "b")
    for name in ("agents", "events"):
        a = pq.read_table(tmp_path / "a" / f"{name}.parquet")
        assert _same(a, pq.read_table(tmp_path / "b" / f"{name}.parquet"))


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("controller.channel=optical", "controller.channel = 'optical': Input should be 'radio'"),
        ("controller.implicit.bandwidth_bps=0", "controller.implicit.bandwidth_bps = 0"),
        ("controller.implicit.bandwidth_bps=5000", "less than or equal to 1000"),
        ("controller.implicit.bandwidth_bps=1e-300", "greater than or equal to 0.001"),
        ("controller.implicit.track_timeout=-1", "controller.implicit.track_timeout = -1"),
        ("controller.implicit.refractory=-0.5", "controller.implicit.refractory = -0.5"),
        ("controller.implicit.max_parents=0", "controller.implicit.max_parents = 0"),
        ("controller.implicit.max_parents=2.5", "controller.implicit.max_parents = 2.5"),
        ("controller.implicit.track_timeout=true", "got a boolean"),
        ("controller.implicit.symbol=2", "controller.implicit.symbol: unknown field"),
    ],
)
def test_bad_values_are_named(override, message):
    with pytest.raises(ParamsError, match=message.replace(".", r"\.")) as err:
        load_scenario("evasion", [override])
    assert "\n" not in str(err.value)


class _Beacon:
    """A user's controller that holds still and signals alarm (agent 0 only), whatever its
    mode; it records the signals it perceives."""

    seen: ClassVar[list] = []

    def __init__(self, agent_id, params, config):
        self.agent_id = agent_id

    def step(self, odometry, perception, inbox):
        _Beacon.seen.append((self.agent_id, perception.neighbor_ids, perception.neighbor_signals))
        signal = Signal.ALARM if self.agent_id == 0 else Signal.NORMAL
        return SimpleNamespace(
            desired_position=odometry.position, mode=Mode.NORMAL, messages=(), signal=signal
        )


def test_a_user_controller_may_signal_its_own_way():
    _Beacon.seen = []
    ideal = ["sensing.neighbors.uvdar=null", "sensing.interferers.uvdar=null"]  # seen at once
    run(load_scenario("evasion", ["duration=3", *ideal]), controller=_Beacon)
    steps = [s for s in _Beacon.seen if s[0] == 1]
    for k, (_, ids, signals) in enumerate(steps):
        # agent 0 shows alarm from step 0 on (its mode stays Normal): seen from step S
        assert dict(zip(ids.tolist(), signals.tolist(), strict=True)) == {0: int(k >= S), 2: 0}


def test_a_bad_signal_is_named():
    class Bad(_Beacon):
        def step(self, odometry, perception, inbox):
            out = super().step(odometry, perception, inbox)
            return SimpleNamespace(**{**vars(out), "signal": 7 if self.agent_id == 2 else 0})

    with pytest.raises(ParamsError, match="controller of agent 2 returned signal 7"):
        run(load_scenario("evasion", ["duration=1"]), controller=Bad)
