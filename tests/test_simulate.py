import json

import numpy as np
import pyarrow.parquet as pq
import pytest

from shoal.onboard.protocol import Mode
from shoal.sim.recording import AGENT_SCHEMA, EVENT_SCHEMA
from shoal.sim.scenario import Scenario, load_scenario
from shoal.sim.simulate import initial_positions, run


def _chain_scenario(n=6, spacing=4.0, **extra):
    data = {
        "name": "chain",
        "duration": 3.0,
        "dimensions": 2,
        "swarm": {
            "positions": [[k * spacing, 0.0, 2.0] for k in range(n)],
            "frozen": True,
        },
        "radio": {"range": spacing + 0.5, "latency": 0.1},
        "sensing": {"interferers": {"range": 7.0}},
        "interferers": [
            {
                "strategy": "waypoints",
                "start": [-5.0, 0.0, 2.0],
                "waypoints": [[-5.0, 0.0, 2.0]],
                "speed": 1.0,
            }
        ],
    }
    data.update(extra)
    return Scenario.from_dict(data)


def test_same_seed_same_run_bit_for_bit(tmp_path):
    over = [
        "duration=4",
        "sensing.neighbors.uvdar=null",
        "sensing.neighbors.noise.sigma=0.1",
        "sensing.neighbors.dropout=0.1",
        "radio.drop_probability=0.2",
    ]
    sc = load_scenario("evasion", over)
    a = run(sc, tmp_path / "a")
    b = run(sc, tmp_path / "b")
    for name in ("agents", "interferers", "events"):
        assert pq.read_table(tmp_path / "a" / f"{name}.parquet").equals(
            pq.read_table(tmp_path / "b" / f"{name}.parquet")
        )
    assert np.array_equal(a.final_positions, b.final_positions)
    c = run(load_scenario("evasion", [*over, "seed=1"]))
    assert not np.array_equal(a.final_positions, c.final_positions)


def test_alarm_reaches_agent_k_after_k_deliveries_on_a_frozen_chain(tmp_path):
    sc = _chain_scenario()
    res = run(sc, tmp_path)
    ev = pq.read_table(tmp_path / "events.parquet").to_pydict()
    first = {}
    for kind, agent, new, step in zip(
        ev["kind"], ev["agent"], ev["other"], ev["step"], strict=True
    ):
        if kind == "mode" and new != Mode.NORMAL and agent not in first:
            first[agent] = step
    # agent 0 is 5 m from the interferer: Active at step 0; agent k follows k steps later
    assert first[0] == 0
    for k in range(1, 6):
        assert first[k] == k
    assert res.metrics["alarm_steps"] == 5


def test_frozen_agents_hold_still_and_planar_keeps_altitude(tmp_path):
    res = run(_chain_scenario(), tmp_path)
    t = pq.read_table(tmp_path / "agents.parquet").to_pydict()
    assert set(np.round(t["x"], 12)) == {0.0, 4.0, 8.0, 12.0, 16.0, 20.0}
    assert set(t["vx"]) == {0.0}
    sc = load_scenario("evasion", ["duration=25"])
    res = run(sc)
    assert np.allclose(res.final_positions[:, 2], 3.0)


def test_run_folder_contents_and_schema(tmp_path):
    sc = load_scenario("evasion", ["duration=3"])
    run(sc, tmp_path)
    for f in (
        "scenario.yaml",
        "agents.parquet",
        "interferers.parquet",
        "events.parquet",
        "timeseries.parquet",
        "metrics.json",
    ):
        assert (tmp_path / f).exists(), f
    agents = pq.read_table(tmp_path / "agents.parquet")
    assert agents.schema.equals(AGENT_SCHEMA)
    assert agents.num_rows == 3 * 30
    assert pq.read_table(tmp_path / "events.parquet").schema.equals(EVENT_SCHEMA)
    meta = json.loads((tmp_path / "metrics.json").read_text())
    assert meta["status"] == "complete" and meta["seed"] == 0
    assert "t_s" in meta["metrics"]
    text = (tmp_path / "scenario.yaml").read_text()
    assert text.startswith("# resolved by shoal") and "seed: 0" in text


def test_record_every_decimates(tmp_path):
    sc = load_scenario("evasion", ["duration=3", "record.every=5"])
    run(sc, tmp_path)
    assert pq.read_table(tmp_path / "agents.parquet").num_rows == 3 * 6


def test_interrupted_run_flushes_partial_results(tmp_path):
    sc = load_scenario("evasion", ["duration=10"])

    def stop(k, n):
        if k == 20:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run(sc, tmp_path, progress=stop)
    meta = json.loads((tmp_path / "metrics.json").read_text())
    assert meta["status"] == "interrupted" and meta["steps_run"] == 20
    assert pq.read_table(tmp_path / "agents.parquet").num_rows == 3 * 20


@pytest.mark.parametrize("name", ["evasion", "no-evasion", "enlarged-detection", "open-flock"])
def test_each_scenario_runs(name):
    res = run(
        load_scenario(
            name, ["duration=2", "swarm.n=20"] if name == "open-flock" else ["duration=2"]
        )
    )
    assert res.metrics["n_steps"] == 20
    assert np.all(np.isfinite(res.final_positions))


def test_shock50_runs_settled_and_frozen():
    res = run(load_scenario("shock50", ["duration=1", "swarm.settle=5"]))
    assert res.metrics["n_agents"] == 50
    assert res.metrics["min_agent_distance"] > 0.6


def test_generators_respect_spacing():
    sc = load_scenario("open-flock", ["swarm.n=200"])
    pts = initial_positions(sc.swarm, 2, np.random.default_rng(0))
    d = np.linalg.norm(pts[:, None] - pts[None], axis=2) + np.eye(200) * 1e9
    assert d.min() >= 2.5 and np.allclose(pts[:, 2], 3.0)
    lat = load_scenario("open-flock", ["swarm.n=10", "swarm.generator.kind=lattice"])
    pts = initial_positions(lat.swarm, 2, np.random.default_rng(0))
    assert len(np.unique(pts, axis=0)) == 10


@pytest.mark.parametrize(("name", "seed"), [("forest", 7005), ("shock50-planar", 7370)])
def test_a_jammed_dart_throw_starts_over(name, seed):
    """These seeds' first throws take points that leave no room for the last agents: the
    generator starts over from where the stream is and places every agent; a throw that
    fits at once (seed 0) draws what it always did."""
    from shoal.sim.simulate import seed_streams

    sc = load_scenario(name)
    gen = sc.swarm.generator
    n = sc.swarm.count
    radius = gen.radius or gen.min_spacing * (2.0 * n) ** 0.5
    pts = initial_positions(sc.swarm, 2, np.random.default_rng(seed_streams(seed)[0]))
    rel = pts - np.asarray(gen.center)
    d = np.linalg.norm(pts[:, None] - pts[None], axis=2) + np.eye(n) * 1e9
    assert len(pts) == n and d.min() >= gen.min_spacing
    assert np.linalg.norm(rel, axis=1).max() <= radius
    first = initial_positions(sc.swarm, 2, np.random.default_rng(seed_streams(0)[0]))
    rng = np.random.default_rng(seed_streams(0)[0])
    want = rng.uniform(-radius, radius, size=(max(4 * n, 64), 3))
    want[:, 2] = 0.0
    want = want[np.linalg.norm(want, axis=1) <= radius]
    assert np.array_equal(first[0] - np.asarray(gen.center), want[0])  # the first dart


def test_impossible_generator_is_a_clear_error():
    sets = ["swarm.n=50", "swarm.generator.kind=disc", "swarm.generator.radius=3"]
    with pytest.raises(ValueError, match=r"generator\.radius = 3 m holds at most 7 agents"):
        load_scenario("open-flock", sets)
    # a throw that jams every time (a radius the scenario check lets through) says so too
    from shoal.sim.simulate import _dart_throw

    with pytest.raises(ValueError, match=r"cannot place n = 7 agents with min_spacing = 2\.5 m"):
        _dart_throw(7, 3.0, 2.5, 2, np.random.default_rng(0))


def test_controllers_only_get_their_own_inputs():
    """The decide phase hands each controller odometry, perception and inbox only."""
    import inspect

    from shoal.onboard.controller import SwarmController

    sig = inspect.signature(SwarmController.step)
    assert list(sig.parameters) == ["self", "odometry", "perception", "inbox"]


def test_freed_memory_is_returned_unless_the_user_chose_the_allocator_thresholds():
    import platform

    from shoal.sim.simulate import return_freed_memory

    for chosen in ("MALLOC_MMAP_THRESHOLD_", "MALLOC_TRIM_THRESHOLD_"):
        assert return_freed_memory({chosen: "65536"}) is False, chosen
    # glibc's mallopt accepts both thresholds; another C library has none to set
    assert return_freed_memory({}) is (platform.libc_ver()[0] == "glibc")



_IMPORTS_PROBE = """
import json, sys
import numpy as np
from shoal.sim.scenario import load_scenario
from shoal.sim.simulate import Simulation
from shoal.world.obstacles import ObstacleWorld
sim = Simulation(load_scenario("evasion", ["duration=0.3"]), events=False)
for _ in range(3):
    sim.step()
seen = [sorted(m for m in ("scipy.spatial", "scipy.sparse") if m in sys.modules)]
ObstacleWorld(np.zeros((0, 5)), np.zeros((0, 7)))
seen.append("scipy.spatial" in sys.modules)
pole = ObstacleWorld(np.array([[5.0, 0.0, 0.5, -np.inf, np.inf]]), np.zeros((0, 7)))
seen.append("scipy.spatial" in sys.modules)
print(json.dumps(seen))
"""


def test_a_small_run_without_obstacles_does_not_import_scipy_spatial():
    """scipy.spatial (about a tenth of a small run's start-up) is imported where a k-d tree
    is built (the first obstacle), not for the three agents of ``evasion``."""
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-c", _IMPORTS_PROBE], check=True,
                         capture_output=True, text=True).stdout  # fmt: skip
    assert json.loads(out.strip().splitlines()[-1]) == [[], False, True]
