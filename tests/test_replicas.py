"""One simulation of R replicas: each replica's run folder and metrics are its single run's,
bit for bit, for every shipped scenario; replicas never read one another."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from shoal.onboard.params import ParamsError
from shoal.sim.recording import read_table
from shoal.sim.replicas import Layout, Parts, check_shapes
from shoal.sim.scenario import builtin_scenarios, load_scenario
from shoal.sim.simulate import Simulation, run, run_replicas

TABLES = ("agents", "interferers", "events", "timeseries", "shared")
#: Short runs (and settle phases) keep the test quick; every feature still acts in them.
SHORT = {"duration": 3.0, "settle": 2.0}


def _short(name: str, extra: list[str]) -> list[str]:
    base = load_scenario(name)
    over = [f"duration={min(base.duration, SHORT['duration'])}"]
    if base.swarm.settle > 0:
        over.append(f"swarm.settle={SHORT['settle']}")
    if any(f.start for f in base.faults if hasattr(f, "start")):
        over += [f"faults.{k}.start=1.0" for k, _ in enumerate(base.faults)]
    return over + extra


def _variants(name: str) -> list[list[str]]:
    """Six replicas: seeds 0-5; the last three with other interferer starts."""
    base = load_scenario(name)
    out = []
    for seed in range(6):
        over = [f"seed={seed}"]
        if seed >= 3 and base.interferers:
            x, y, z = base.interferers[0].start
            over.append(f"interferers.0.start=[{x - seed},{y + 0.5 * seed},{z}]")
        out.append(over)
    return out


def _metrics(path) -> dict:
    doc = json.loads(path.read_text())
    doc.pop("wall_time_s")
    return doc


def _same_table(a, b) -> str:
    if a.schema != b.schema:
        return f"schemas {a.schema} vs {b.schema}"
    if a.num_rows != b.num_rows:
        return f"{a.num_rows} vs {b.num_rows} rows"
    for col in a.column_names:
        x, y = a.column(col).to_numpy(), b.column(col).to_numpy()
        same = np.array_equal(x, y, equal_nan=True) if x.dtype.kind == "f" else bool(np.all(x == y))
        if not same:
            return f"column {col} differs"
    return ""


def _assert_same_folders(single, replica) -> None:
    assert _metrics(single / "metrics.json") == _metrics(replica / "metrics.json")
    for table in TABLES:
        diff = _same_table(read_table(single, table), read_table(replica, table))
        assert not diff, f"{replica.name} {table}: {diff}"


def _assert_same_metrics(a: dict, b: dict) -> None:
    keys = (set(a) | set(b)) - {"wall_time_s"}
    for k in sorted(keys):
        x, y = a[k], b[k]
        if isinstance(x, float) and math.isnan(x):
            assert isinstance(y, float) and math.isnan(y), k
        else:
            assert x == y, (k, x, y)


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(builtin_scenarios()))
@pytest.mark.parametrize("engine", ["batch", "reference"])
def test_every_replica_of_a_shipped_scenario_is_its_single_run(name, engine, tmp_path):
    if engine == "reference" and name not in ("evasion", "faults", "hostile-neighbour"):
        pytest.skip("the reference engine: three scenarios keep the test short")
    scenarios = [
        load_scenario(name, _short(name, [*v, f"engine={engine}"])) for v in _variants(name)
    ]
    folders = [tmp_path / f"replica-{k}" for k in range(len(scenarios))]
    results = run_replicas(scenarios, folders)
    for k, (sc, res) in enumerate(zip(scenarios, results, strict=True)):
        single = run(sc, out_dir=tmp_path / f"single-{k}")
        _assert_same_folders(tmp_path / f"single-{k}", folders[k])
        _assert_same_metrics(single.metrics, res.metrics)
        np.testing.assert_array_equal(single.final_positions, res.final_positions)
    # metrics only (the replicas measured together where they can be)
    for sc, res in zip(scenarios, run_replicas(scenarios), strict=True):
        _assert_same_metrics(res.metrics, run(sc).metrics)


def test_a_replica_does_not_depend_on_the_others():
    a = [load_scenario("evasion", [f"seed={s}", "duration=4"]) for s in (1, 2, 3)]
    b = [load_scenario("evasion", [f"seed={s}", "duration=4"]) for s in (7, 2, 9)]
    ra, rb = run_replicas(a), run_replicas(b)
    _assert_same_metrics(ra[1].metrics, rb[1].metrics)
    assert ra[0].metrics["seed"] == 1 and rb[0].metrics["seed"] == 7


def test_replicas_of_other_shapes_are_refused_with_the_field():
    a = load_scenario("evasion", ["duration=2"])
    b = load_scenario("evasion", ["duration=2", "radio.drop_probability=0.3"])
    with pytest.raises(ParamsError, match=r"radio\.drop_probability"):
        check_shapes([a, b])
    with pytest.raises(ParamsError, match=r"2 replicas need 2 run folders \(or None\)"):
        Simulation([a, a], out_dir=[None])


def test_the_layout_keeps_ids_apart_and_in_order():
    lay = Layout(n=4, m=1, replicas=3)
    ids = np.array([-1, 0, 3, 4, 9])  # -1 and >= N name no agent (forged ids)
    for r in range(3):
        g = lay.to_global(ids, r)
        assert np.all(np.diff(g) > 0)  # order kept
        assert np.all((g[1:3] >= 4 * r) & (g[1:3] < 4 * r + 4))
        assert g[0] == -1 and np.all(g[3:] >= 12)  # still no agent of any replica
        np.testing.assert_array_equal(lay.to_local(g, r), ids)


@pytest.mark.parametrize("engine", ["batch", "reference"])
def test_replicas_may_differ_in_their_onboard_parameters(engine, tmp_path):
    """A gain sweep or an optimiser's population: one simulation, each replica its gains."""
    gains = [(12.0, 2.0), (30.0, 2.0), (12.0, 2.0), (12.0, 2.0), (6.0, 4.0), (6.0, 4.0)]
    scenarios = [
        load_scenario("evasion", [
            "duration=6", f"seed={k}", f"engine={engine}", f"params.escape.k={k_e}",
            f"params.passive.gain={g}", "radio.drop_probability=0.3",
            f"params.following.d={1.0 + k % 2}", f"params.escape.d_e2={12.0 if k == 5 else 10.0}",
        ])
        for k, (k_e, g) in enumerate(gains)
    ]  # fmt: skip
    if engine == "batch":  # one controller for the first five (their own parameter rows);
        # the last's escape distance d_E2 is the protocol's, which one controller shares
        assert len(Simulation(scenarios[:5]).onboard.controller._rows) == 5
        assert len(Simulation(scenarios[:4]).onboard.controller._rows) == 4
        assert isinstance(Simulation(scenarios).onboard, Parts)
    folders = [tmp_path / f"replica-{k}" for k in range(len(scenarios))]
    for k, (sc, res) in enumerate(zip(scenarios, run_replicas(scenarios, folders), strict=True)):
        _assert_same_metrics(run(sc, out_dir=tmp_path / f"single-{k}").metrics, res.metrics)
        _assert_same_folders(tmp_path / f"single-{k}", folders[k])
    for sc, res in zip(scenarios, run_replicas(scenarios), strict=True):
        _assert_same_metrics(run(sc).metrics, res.metrics)
    other = load_scenario(
        "evasion", ["duration=6", f"engine={engine}", "params.neighbor_radius=9.0"]
    )
    with pytest.raises(ParamsError, match=r"params\.neighbor_radius"):
        check_shapes([scenarios[0], other])


CHASERS = {
    "intercept": [{"strategy": "intercept", "frame": "swarm", "start": [-30.0, 2.0, 0.0],
                   "speed_ratio": 0.95, "start_time": 1.0, "stop_time": 9.0}],
    "pursue_nearest": [{"strategy": "pursue_nearest", "frame": "swarm", "start": [-25, -5, 0],
                        "level": False, "speed_ratio": 0.9}],
    "pursue_centroid": [{"strategy": "pursue_centroid", "frame": "swarm", "start": [-25, 5, 0],
                         "speed_ratio": 0.9}],
    "approach": [{"strategy": "approach", "frame": "swarm", "start": [-1.0, 0.0, 0.0],
                  "outside": 20.0, "speed": 2.0}],
    "pincer": [{"strategy": "pincer", "start": [-30.0, 0.0, 3.0], "index": k} for k in (0, 1)],
}  # fmt: skip


@pytest.mark.parametrize("strategy", sorted(CHASERS))
def test_every_strategy_flies_over_replicas_as_in_its_single_runs(strategy):
    """Replicas with other starts (and speeds), an agent lost (no lost agent is a target)."""
    scenarios = []
    for k in range(5):
        configs = [dict(c) for c in CHASERS[strategy]]
        for c in configs:
            c["start"] = [c["start"][0] - 2 * k, c["start"][1] + k, c["start"][2]]
            if "speed_ratio" in c:
                c["speed_ratio"] = 0.8 + 0.04 * k
        over = [
            f"seed={k}", "duration=10", f"interferers={json.dumps(configs)}",
            'faults=[{"kind": "agent_loss", "count": 1, "start": 4.0}]',
        ]  # fmt: skip
        scenarios.append(load_scenario("evasion", over))
    for sc, res in zip(scenarios, run_replicas(scenarios), strict=True):
        _assert_same_metrics(run(sc).metrics, res.metrics)


def test_a_recorded_sweep_writes_each_run_folder_from_its_ensemble(tmp_path, monkeypatch):
    from shoal.studies.sweeps import SweepSpec, sweep
    from shoal.studies.sweeps.execute import base_scenario, scenario_of

    calls = []
    import shoal.sim.simulate as simulate

    real = simulate.run_replicas
    monkeypatch.setattr(simulate, "run_replicas", lambda *a, **k: calls.append(1) or real(*a, **k))
    spec = SweepSpec.model_validate({
        "name": "t", "scenario": "evasion", "set": ["duration=3"], "seeds": 3, "record": True,
        "chunk": 6, "vary": [{"path": "escape.k", "values": [12, 20]}],
    })  # fmt: skip
    store = sweep(spec, tmp_path / "sw", jobs=1)
    assert calls == [1]  # six runs of two gains: one simulation
    base = base_scenario(spec)
    for r in spec.runs():
        folder = store.folder / "runs" / f"{r.index:07d}"
        run(scenario_of(base, spec.set, r), out_dir=tmp_path / f"single-{r.index}")
        _assert_same_folders(tmp_path / f"single-{r.index}", folder)


def test_forest_replicas_sense_touch_and_avoid_their_own_obstacles(tmp_path):
    """Each replica's forest (its own poles), a wall and a box, noisy obstacle sensing, bodies
    large enough to touch: every replica's metrics, contacts and run folder are its single
    run's, in one simulation whose obstacle parts are vectorised over the replicas."""
    over = [
        "duration=8", "swarm.body_radius=1.2", "world.forest.min_gap=1.0",
        "world.forest.count=200", 'sensing.obstacles.noise={"sigma": 0.05}',
        'world.obstacles=[{"kind": "wall", "start": [-8, -3], "end": [-8, 3]},'
        ' {"kind": "box", "center": [8, 0, 3], "size": [1, 2, 6], "yaw": 0.3}]',
    ]  # fmt: skip
    scenarios = [load_scenario("forest", [f"seed={k}", *over]) for k in range(3)]
    sim = Simulation(scenarios)
    assert type(sim.obstacle_sensing).__name__ == "ReplicaObstacleSensing"
    assert sim.interferers.pool is not None and sim.interferers.pool.avoid_obstacles
    folders = [tmp_path / f"replica-{k}" for k in range(3)]
    results = run_replicas(scenarios, folders)
    collisions = []
    for k, (sc, res) in enumerate(zip(scenarios, results, strict=True)):
        single = run(sc, out_dir=tmp_path / f"single-{k}")
        _assert_same_folders(tmp_path / f"single-{k}", folders[k])
        _assert_same_metrics(single.metrics, res.metrics)
        collisions.append(single.metrics["obstacle_collisions"])
    for sc, res in zip(scenarios, run_replicas(scenarios), strict=True):
        _assert_same_metrics(res.metrics, run(sc).metrics)
    assert max(collisions) > 0 and min(collisions) == 0  # the counts are each replica's


def test_a_replica_logs_its_expiries_in_its_single_runs_order(tmp_path):
    """One agent's records expiring in one step are logged in the order of their origins in
    every replica: the replica's hash table holds the origins under their ids in the
    simulation (and at the capacity every replica shares), so its slot order is not the
    single run's (here replica 1 of a hostile-neighbour ensemble, step 51)."""
    a = load_scenario("hostile-neighbour", ["duration=6", "seed=7038"])
    b = load_scenario(
        "hostile-neighbour", ["duration=6", "seed=7039", "interferers.0.start=[0.9902,-0.1395,0.0]"]
    )
    run(b, out_dir=tmp_path / "single")
    run_replicas([a, b], [tmp_path / "r0", tmp_path / "r1"])
    _assert_same_folders(tmp_path / "single", tmp_path / "r1")
    events = read_table(tmp_path / "r1", "events").to_pylist()
    expired = [(e["step"], e["agent"], e["origin"]) for e in events if e["kind"] == "expired"]
    assert len(expired) > len(set((s, g) for s, g, _ in expired))  # some expire together
    assert expired == sorted(expired)
