"""The batch engine against the reference path (one SwarmController per agent).

Side by side: one world (sensing, physics and interferers of a reference-engine Simulation)
feeds the same perceptions to both deciders each step; each has its own radio (Radio with the
heap, ArrayRadio with arrays) drawing from identical random streams. Every step the two must
agree: inboxes, desired positions (to 1e-9 m; in practice bit for bit), modes, messages (the
same list in the same order) and protocol events (the same multiset).
"""

from __future__ import annotations

import itertools
from collections import Counter

import numpy as np
import pytest

from shoal.boundary import MessageBatch
from shoal.onboard.batch import EVENT_KINDS, BatchController
from shoal.onboard.batch.estimation import MERGE_SCALE
from shoal.sim.engines import BatchOnboard
from shoal.sim.scenario import Scenario, builtin_scenarios, load_scenario
from shoal.sim.simulate import Simulation, run
from shoal.world.radio import ArrayRadio


def _clone(rng: np.random.Generator) -> np.random.Generator:
    twin = np.random.Generator(type(rng.bit_generator)())
    twin.bit_generator.state = rng.bit_generator.state
    return twin


def _scenario(seed: int, n: int, noise: bool, steps: int, **extra) -> Scenario:
    rng = np.random.default_rng(seed)
    interferers = [
        {"strategy": "pursue_nearest", "frame": "swarm", "start": [-14.0, 3.0, 0.0]},
        {
            "strategy": "waypoints",
            "frame": "swarm",
            "start": [25.0, -5.0, 0.0],
            "waypoints": [[0.0, 0.0, 0.0], [60.0, 10.0, 0.0]],
            "pauses": [1.0, 0.0],
            "speed": 1.8,
        },
    ]
    dims = extra.pop("dims", 2)
    if extra.pop("three", False):
        interferers.append(
            {"strategy": "pursue_centroid", "frame": "swarm", "start": [0.0, 30.0, 0.0]}
        )
    sensing = {
        "neighbors": {"dropout": 0.1 if noise else 0.0},
        "interferers": {"dropout": 0.2 if noise else 0.0},
    }
    if noise:
        sensing["neighbors"]["noise"] = {"sigma": 0.05, "range_fraction": 0.1}
        sensing["interferers"]["noise"] = {"sigma": 0.2}
        sensing["neighbors"]["latency"] = 0.1
    data = {
        "name": "equivalence",
        "seed": seed,
        "duration": steps * 0.1,
        "swarm": {
            "n": n,
            "generator": {
                "kind": "disc" if dims == 2 else "ball",
                "min_spacing": 2.0,
                "center": [0.0, 0.0, 3.0],
            },
        },
        "dimensions": dims,
        "params": {"protocol": {"heartbeat_period": 0.5, "origin_expiry": 1.2}},
        "sensing": sensing,
        "radio": {
            "latency": float(rng.choice([0.1, 0.2, 0.3])),
            "drop_probability": 0.15 if noise else 0.0,
            "range": float(rng.choice([5.0, 8.0])),
        },
        "interferers": interferers,
        "engine": "reference",
    }
    for key, value in extra.items():
        merged = {**data.get(key, {})}
        for sub, v in value.items():
            merged[sub] = {**merged.get(sub, {}), **v} if isinstance(v, dict) else v
        data[key] = merged
    return Scenario.from_dict(data)


def _side_by_side(sc: Scenario, steps: int) -> dict[str, int]:
    """The reference engine's Simulation runs the world; a batch engine with a radio of its
    own (the same random stream) decides beside it, on the same perceptions, every step."""
    sim = Simulation(sc)
    batch = BatchOnboard(sim.n, sc.params, sc.controller, events=True)
    aradio = ArrayRadio(
        sc.radio, sim.n, sc.params.neighbor_radius, sim.dt, _clone(sim.radio.rng), sim.search
    )
    seen = Counter()
    for _ in range(steps):
        obs, _ = sim.sense()
        inbox_ref = sim.communicate()
        inbox_b = aradio.deliver(sim.step_index)
        assert np.array_equal(inbox_b.start, inbox_ref.start)
        assert inbox_b.messages.to_messages() == inbox_ref.messages.to_messages()
        ref = sim.decide(obs, inbox_ref)
        out = batch.decide(sim.state.position, sim.state.velocity, obs, inbox_b)
        np.testing.assert_allclose(out.desired_positions, ref.desired_positions, rtol=0, atol=1e-9)
        assert np.array_equal(out.modes, ref.modes)
        assert out.messages.to_messages() == ref.messages.to_messages()
        assert _events(out.events) == _events(ref.events)
        sim.transmit(ref)
        aradio.send(sim.step_index, sim.state.position, out.messages)
        sim.act(ref)
        seen.update(int(m) for m in ref.modes)
        seen["messages"] += len(ref.messages)
        seen["in_flight"] = max(seen["in_flight"], aradio.in_flight)
        seen.update(ref.events.kinds().tolist())
        assert sim.radio.sent == aradio.sent and sim.radio.dropped == aradio.dropped
    seen["gated"] = batch.controller.estimator.gated
    assert seen["gated"] == sum(c.estimator.gated for c in sim.onboard.controllers)
    assert batch.controller.dropped == sum(c.dropped for c in sim.onboard.controllers)
    return seen


def _events(ev) -> Counter:
    return Counter(
        (int(a), EVENT_KINDS[c], int(o), float(ts))
        for a, c, o, ts in zip(ev.agent, ev.kind, ev.origin, ev.timestamp, strict=True)
    )


CASES = [
    # (seed, n, noise, steps, extra)
    (1, 12, False, 160, {}),
    (2, 40, True, 160, {}),
    (3, 90, False, 120, {"three": True}),
    (4, 150, True, 100, {"three": True}),
    (5, 60, True, 140, {"radio": {"bandwidth_bps": 40.0}}),
    (6, 30, False, 140, {"controller": {"interferer_as_obstacle": True}}),
    (7, 50, True, 120, {"sensing": {"neighbors": {"velocity": "ground_truth"}}}),
    (8, 250, False, 60, {}),
]


# the two largest swarms (90 and 150 agents, three interferers) with the slow tests
@pytest.mark.parametrize(
    ("seed", "n", "noise", "steps", "extra"),
    [pytest.param(*c, marks=pytest.mark.slow) if c[1] in (90, 150) else c for c in CASES],
)
def test_batch_decides_as_the_reference(seed, n, noise, steps, extra):
    seen = _side_by_side(_scenario(seed, n, noise, steps, **extra), steps)
    # the cases exercise what they are meant to: modes change, messages fly
    assert seen[1] > 0 and seen[2] > 0 and seen["messages"] > 0 and seen["in_flight"] > 0


@pytest.mark.slow
def test_the_protocol_cases_are_all_exercised():
    total = Counter()
    for seed, n, noise, steps, extra in CASES[:3]:
        total += _side_by_side(_scenario(seed, n, noise, steps, **extra), steps)
    for kind in ("stored", "refreshed", "cleared", "discarded", "expired", "resent_clear"):
        assert total[kind] > 0, kind


def test_evasion_off_and_a_frozen_3d_swarm():
    sc = _scenario(9, 40, False, 80, controller={"evasion": False})
    _side_by_side(sc, 80)
    sc = _scenario(10, 40, True, 80, swarm={"frozen": True}, dims=3)
    _side_by_side(sc, 80)


# the three longest (shock50 in 3-D and planar, open-flock's 100 agents) with the slow tests
@pytest.mark.parametrize(
    "name",
    [
        pytest.param(s, marks=pytest.mark.slow)
        if s in ("shock50", "shock50-planar", "open-flock")
        else s
        for s in sorted(builtin_scenarios())
    ],
)
def test_shipped_scenarios_end_in_the_same_place(name):
    results = {}
    for engine in ("reference", "batch"):
        results[engine] = run(load_scenario(name, [f"engine={engine}"]))
    ref, bat = results["reference"], results["batch"]
    np.testing.assert_allclose(bat.final_positions, ref.final_positions, rtol=0, atol=1e-9)
    assert np.array_equal(bat.final_modes, ref.final_modes)
    for key in ("messages_sent", "messages_delivered", "messages_dropped", "t_e", "collisions"):
        assert bat.metrics[key] == ref.metrics[key], key


def test_same_seed_same_batch_run_bit_for_bit():
    sc = _scenario(11, 60, True, 50)
    sc = Scenario.from_dict({**sc.model_dump(mode="json"), "engine": "batch"})
    a, b = run(sc), run(sc)
    assert np.array_equal(a.final_positions, b.final_positions)
    assert a.metrics == {**b.metrics, "wall_time_s": a.metrics["wall_time_s"]}


def test_event_logs_agree(tmp_path):
    import pyarrow.parquet as pq

    logs = {}
    for engine in ("reference", "batch"):
        sc = _scenario(12, 30, True, 60)
        sc = Scenario.from_dict({**sc.model_dump(mode="json"), "engine": engine})
        run(sc, out_dir=tmp_path / engine)
        table = pq.read_table(tmp_path / engine / "events.parquet").to_pylist()
        logs[engine] = Counter(
            tuple(sorted((k, None if v != v else v) for k, v in r.items())) for r in table
        )
    assert logs["batch"] == logs["reference"]
    assert sum(logs["batch"].values()) > 0


def test_message_batch_round_trip():
    batch = MessageBatch.from_messages([])
    assert len(batch) == 0 and batch.to_messages() == []


@pytest.mark.slow
def test_batch_gates_the_neighbour_filter_as_the_reference():
    # the outlier gate at the filter's default noise (0.05 m) under 10 % range errors: many
    # readings dropped, the same ones, on both engines
    gate = {"controller": {"estimator": {"gate": 16.27, "min_dt": 0.01}}}
    seen = _side_by_side(_scenario(9, 40, True, 100, **gate), 100)
    assert seen["gated"] > 100 and seen[1] > 0 and seen[2] > 0


def test_the_parallel_kernels_give_the_serial_run(monkeypatch):
    # From PARALLEL_MIN agents every kernel runs its multi-core variant (and the filter bank
    # its two-pass merge): forced on for a small swarm, the run must be the same bit for bit.
    import shoal.jit

    sc = _scenario(13, 60, True, 50)
    sc = Scenario.from_dict({**sc.model_dump(mode="json"), "engine": "batch"})
    serial = run(sc)
    monkeypatch.setattr(shoal.jit, "PARALLEL_MIN", 1)
    parallel = run(sc)
    assert np.array_equal(parallel.final_positions, serial.final_positions)
    assert np.array_equal(parallel.final_modes, serial.final_modes)
    assert parallel.metrics == {**serial.metrics, "wall_time_s": parallel.metrics["wall_time_s"]}
    assert serial.metrics["messages_delivered"] > 0


@pytest.mark.slow
def test_the_parallel_loops_hand_their_bodies_the_serial_loops_signature(monkeypatch):
    # The force kernel's and the tracker's parallel loops call a body of their own that the
    # serial loop calls too: the loop's index goes to it as int64 from both (numba types a
    # prange index unsigned, and the body would compile again for uint64). The parallel
    # variants are compiled anew here, without the cache (a variant loaded from the cache
    # does not type its calls), and the run goes through them.
    import numba

    import shoal.jit
    from shoal.onboard.batch import forces
    from shoal.world.vehicles import kernels

    duals = (forces.mode_forces, kernels.tracker_follow)  # the kernels a run's step calls
    for dual in duals:
        fresh = numba.njit(parallel=True, nogil=True, error_model="numpy", cache=False)
        monkeypatch.setattr(dual, "parallel", fresh(dual.parallel.py_func))
    monkeypatch.setattr(shoal.jit, "PARALLEL_MIN", 1)
    sc = _scenario(13, 60, True, 20)
    run(Scenario.from_dict({**sc.model_dump(mode="json"), "engine": "batch"}))
    for dual in duals:
        assert dual.parallel.signatures  # the run took the parallel variant
    for body in (forces._force_part, kernels._tracker_block):
        assert body.signatures and {sig[0] for sig in body.signatures} == {numba.types.int64}


def test_the_in_place_filter_bank_gives_the_same_run(monkeypatch):
    # A large filter bank is merged in place in blocks of agents: forced on for a small swarm
    # (every bank large, blocks of 4 agents), the run must be the same bit for bit.
    from shoal.onboard.batch import estimation

    sc = _scenario(13, 60, True, 50)
    sc = Scenario.from_dict({**sc.model_dump(mode="json"), "engine": "batch"})
    fresh = run(sc)
    monkeypatch.setattr(estimation, "SPARE_BYTES", 0)
    monkeypatch.setattr(estimation, "MERGE_BLOCK_AGENTS", 4)
    merged = run(sc)
    assert np.array_equal(merged.final_positions, fresh.final_positions)
    assert np.array_equal(merged.final_modes, fresh.final_modes)
    assert merged.metrics == {**fresh.metrics, "wall_time_s": merged.metrics["wall_time_s"]}


@pytest.mark.parametrize(
    ("parallel", "release", "gate"),
    [
        (parallel, release, gate)
        if not (gate and parallel)
        else pytest.param(parallel, release, gate, marks=pytest.mark.slow)  # a compilation
        for gate in (False, True)
        for release in (False, True)
        for parallel in (False, True)
    ],
)
def test_filter_bank_follows_per_agent_estimators(monkeypatch, parallel, release, gate):
    # The merged filter bank against one NeighborVelocityEstimator per agent, on random
    # observation streams: neighbours gained and lost, unseen past the track timeout and seen
    # again, agents (or whole steps) without observations. ``release``: every bank counts as
    # large, so it is merged in place in blocks of agents (new buffers where it grew past
    # their slack), from either end of its buffers. ``gate``: with the outlier gate, which
    # drops some of the readings (the same ones) on both.
    import shoal.jit
    from shoal.onboard.batch import estimation
    from shoal.onboard.controller import ControllerConfig
    from shoal.onboard.estimation import NeighborVelocityEstimator

    if release:
        monkeypatch.setattr(estimation, "SPARE_BYTES", 0)
        monkeypatch.setattr(estimation, "MERGE_BLOCK_AGENTS", 4)
    n = 30
    if parallel:  # the sizing pass and the parallel merge, from MERGE_SCALE * PARALLEL_MIN
        monkeypatch.setattr(shoal.jit, "PARALLEL_MIN", 1)
        n = MERGE_SCALE + 10
    rng = np.random.default_rng(7)
    # a measurement noise of 4 m: the random readings (4 m apart) pass the gate or not
    filt = {"gate": 3.0, "min_dt": 0.05, "measurement_noise": 4.0} if gate else {}
    soon = np.random.default_rng(8)  # with the gate: some steps 0.01 s after the last
    batch = BatchController(n, config=ControllerConfig(estimator=filt), events=False)
    refs = [NeighborVelocityEstimator(batch.config.estimator) for _ in range(n)]
    gated = 0
    pools = [set(rng.choice(n, 5, replace=False).tolist()) for _ in range(n)]
    time = 0.0
    places = []  # (buffers, first row) of a large bank after each step
    readings = 0
    for step in range(120):
        time += 0.1 * (int(rng.integers(25, 40)) if rng.random() < 0.05 else 1)
        if gate and soon.random() < 0.1:
            time -= 0.09  # below min_dt
        owners, ids = [], []
        quiet = rng.random() < 0.05
        for a in range(n):
            if rng.random() < 0.3:
                pools[a].add(int(rng.integers(n)))
            if rng.random() < 0.2 and pools[a]:
                pools[a].discard(rng.choice(sorted(pools[a])))
            if quiet or rng.random() < 0.05:
                continue
            seen = sorted(i for i in pools[a] if rng.random() < 0.8)
            owners += [a] * len(seen)
            ids += seen
        owner = np.array(owners, dtype=np.int64)
        o_start = np.searchsorted(owner, np.arange(n + 1)).astype(np.int64)
        ids = np.array(ids, dtype=np.int64)
        rel = rng.normal(size=(len(ids), 3)) * 4
        est = batch.estimator.update(time, o_start, ids, rel)
        assert est.shape == (len(ids), 3) and est.dtype == np.float64
        passed = batch.estimator.passed
        assert (passed is None) == (not gate)
        readings += len(ids)
        for a in range(n):
            lo, hi = o_start[a], o_start[a + 1]
            want, ok = refs[a].filter(time, ids[lo:hi], rel[lo:hi])
            assert np.array_equal(est[lo:hi], want), (step, a)
            assert ok.all() if passed is None else np.array_equal(passed[lo:hi], ok), (step, a)
            gated += int(len(ok) - ok.sum())
            tracked = batch.estimator.tracked_ids(a)
            assert np.array_equal(tracked, np.sort(refs[a].tracked_ids)), (step, a)
        assert (batch.estimator._spare is None) == (release and step > 0), step
        if release and step > 0:
            bank = batch.estimator
            places.append((id(bank._buf[0]), bank._base))
            assert np.shares_memory(bank.ids, bank._buf[0]), step
    if release:  # merged in place, into the back and into the front of the same buffers
        kept = [base for (a, _), (b, base) in itertools.pairwise(places) if a == b]
        assert {base > 0 for base in kept} == {True, False}
    assert gated == batch.estimator.gated == sum(r.gated for r in refs)
    if gate:  # some readings dropped, most kept
        assert 0.05 * readings < gated < 0.5 * readings


def test_a_copied_filter_bank_merged_in_place_goes_on_as_the_original(monkeypatch):
    # A checkpoint (a pickle) of a bank merged in place holds the bank, not its buffers'
    # slack, and the restored bank's next merges give the original's values.
    import pickle

    from shoal.onboard.batch import estimation

    monkeypatch.setattr(estimation, "SPARE_BYTES", 0)
    monkeypatch.setattr(estimation, "MERGE_BLOCK_AGENTS", 2)
    n, rng = 12, np.random.default_rng(3)
    bank = BatchController(n, events=False).estimator

    def step(b, time, seed):
        r = np.random.default_rng(seed)
        owner = np.sort(r.integers(n, size=40))
        ids = np.concatenate(
            [np.sort(r.choice(n, np.sum(owner == a), replace=False)) for a in range(n)]
        )
        o_start = np.searchsorted(owner, np.arange(n + 1)).astype(np.int64)
        return b.update(time, o_start, ids, r.normal(size=(40, 3)))

    for k in range(6):
        step(bank, 0.1 * k, int(rng.integers(1 << 30)))
    assert bank._buf is not None and len(bank._buf[0]) > len(bank.ids)
    data = pickle.dumps(bank)
    assert len(data) < bank._buf[0].nbytes + bank._buf[1].nbytes
    copy = pickle.loads(data)
    assert copy._buf is None and np.array_equal(copy.ids, bank.ids)
    assert np.array_equal(copy.rows, bank.rows)
    for k in range(6, 12):
        seed = int(rng.integers(1 << 30))
        assert np.array_equal(step(copy, 0.1 * k, seed), step(bank, 0.1 * k, seed)), k
        assert np.array_equal(copy.ids, bank.ids) and np.array_equal(copy.rows, bank.rows)


def test_both_engines_log_a_steps_expiries_in_the_order_of_their_origins(tmp_path):
    """Records of one agent expiring in one step: the reference's come in the order its
    records were stored, the batch engine's in its hash table's slot order, unless both are
    logged by origin; the two event logs are then equal row for row (hostile-neighbour,
    from step 47)."""
    from shoal.sim.recording import read_table

    over = ["duration=6", "seed=7202", "interferers.0.start=[-0.6196,-0.7849,0.0]"]
    rows = {}
    for engine in ("reference", "batch"):
        run(load_scenario("hostile-neighbour", [*over, f"engine={engine}"]), tmp_path / engine)
        rows[engine] = read_table(tmp_path / engine, "events").to_pylist()
    pick = ("step", "kind", "agent", "other", "origin", "present")
    assert [tuple(r[k] for k in pick) for r in rows["batch"]] == [
        tuple(r[k] for k in pick) for r in rows["reference"]
    ]
    expired = [
        (r["step"], r["agent"], r["origin"]) for r in rows["batch"] if r["kind"] == "expired"
    ]
    assert len(expired) > len(set((s, a) for s, a, _ in expired))  # some expire together
    assert expired == sorted(expired)
