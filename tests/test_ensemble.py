"""Ensembles: each replica's metrics are its single run's, bit for bit, for every feature,
and no replica reads another; the kernels against their single-run twins; shapes."""

from __future__ import annotations

import math

import numpy as np
import pytest

from shoal.onboard.controller import ControllerOutput
from shoal.onboard.controller_template import TemplateController
from shoal.onboard.equations import min_row_norm
from shoal.onboard.params import ParamsError
from shoal.sim.ensemble import Ensemble, group_shapes, run_ensemble
from shoal.sim.ensemble_kernels import (
    replica_counts,
    replica_cross_pairs,
    replica_min_norm,
    replica_pairs,
)
from shoal.sim.metrics import SERIES, MetricsAccumulator, MetricsConfig
from shoal.sim.metrics.core import replica_measure
from shoal.sim.replicas import ReplicaDraws, ReplicaSearch, ReplicaView
from shoal.sim.scenario import builtin_scenarios, load_scenario
from shoal.sim.simulate import run
from shoal.world import pcg64
from shoal.world.interferers import Interferers
from shoal.world.interferers.waypoints import WaypointsFleet
from shoal.world.neighbors import CellListSearch, cross_pairs

VOLATILE = {"wall_time_s"}


def _same(a, b) -> bool:
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return type(a) is type(b) and a == b


def _differences(single: dict, ensemble: dict) -> dict:
    keys = (set(single) | set(ensemble)) - VOLATILE
    missing = object()
    return {
        k: (single.get(k, missing), ensemble.get(k, missing))
        for k in sorted(keys)
        if not _same(single.get(k, missing), ensemble.get(k, missing))
    }


def _check_against_single_runs(scenarios) -> Ensemble:
    ens = Ensemble(scenarios)
    got = ens.run()
    assert len(got) == len(scenarios)
    for sc, metrics in zip(scenarios, got, strict=True):
        diff = _differences(run(sc).metrics, metrics)
        assert not diff, f"seed {sc.seed}: {diff}"
    return ens


# -- bit-identity with single runs ---------------------------------------------------------

@pytest.mark.parametrize("name", sorted(builtin_scenarios()))
def test_every_shipped_scenario_matches_its_single_runs(name):
    scenarios = [load_scenario(name, ["duration=8", f"seed={s}"]) for s in (0, 1, 2)]
    _check_against_single_runs(scenarios)


NOISY = {
    "ideal sensors, gaussian noise, dropout": [
        "sensing.neighbors.uvdar=null", "sensing.interferers.uvdar=null",
        "sensing.neighbors.noise.sigma=0.1", "sensing.neighbors.noise.range_fraction=0.05",
        "sensing.neighbors.noise.lateral_fraction=0.02", "sensing.neighbors.dropout=0.2",
        "sensing.interferers.dropout=0.1", "sensing.interferers.noise.sigma=0.2",
    ],
    "uvdar with dropout, lossy radio": [
        "sensing.neighbors.dropout=0.2", "sensing.interferers.dropout=0.1",
        "radio.drop_probability=0.3",
    ],
    "latencies, occlusion": [
        "sensing.neighbors.latency=0.2", "sensing.interferers.latency=0.1",
        "sensing.neighbors.uvdar.occlusion=true", "radio.latency=0.3",
        "radio.drop_probability=0.1",
    ],
    "uvdar error model alone, true velocities": [
        "sensing.neighbors.uvdar=null", "sensing.neighbors.noise={model: uvdar}",
        "sensing.neighbors.velocity=ground_truth",
    ],
    "uvdar's filtered estimates, dropout": [
        "sensing.neighbors.uvdar.filter={}", "sensing.interferers.uvdar.filter={}",
        "sensing.neighbors.dropout=0.2",
    ],
    "uvdar's filtered estimates with the match level": [
        "sensing.neighbors.uvdar.filter={match_level: true}",
        "sensing.interferers.uvdar.filter={match_level: true}",
    ],
    "robust rules, lossy radio": ["params.protocol.rules=robust", "radio.drop_probability=0.2"],
}  # fmt: skip


@pytest.mark.parametrize("variant", sorted(NOISY))
def test_noisy_variants_match_their_single_runs(variant):
    scenarios = [
        load_scenario("evasion", ["duration=20", *NOISY[variant], f"seed={s}"]) for s in (3, 4, 5)
    ]
    _check_against_single_runs(scenarios)


def test_a_lossy_radio_on_a_settled_50_agent_swarm_matches():
    scenarios = [
        load_scenario("shock50-planar", ["duration=6", "radio.drop_probability=0.3", f"seed={s}"])
        for s in (1, 2)
    ]
    _check_against_single_runs(scenarios)


def test_a_frozen_swarm_matches():
    scenarios = [
        load_scenario("evasion", ["duration=25", "swarm.frozen=true", f"seed={s}"]) for s in (0, 1)
    ]
    _check_against_single_runs(scenarios)


# -- no crossing between replicas ----------------------------------------------------------


def test_a_replica_does_not_depend_on_the_others():
    noisy = ["duration=20", "radio.drop_probability=0.3", "sensing.neighbors.dropout=0.1"]

    def scenario(seed):
        return load_scenario("evasion", [*noisy, f"seed={seed}"])

    alone = Ensemble([scenario(7)]).run()[0]
    first = Ensemble([scenario(7), scenario(1), scenario(2)]).run()
    other = Ensemble([scenario(11), scenario(12), scenario(7), scenario(13)]).run()
    assert not _differences(alone, first[0])
    assert not _differences(alone, other[2])
    # the replicas do differ: the test would see a leak
    assert _differences(first[0], first[1])


# -- features that single runs have ---------------------------------------------------------


@pytest.mark.parametrize(
    "overrides",
    [
        ["engine=reference"],
        ["controller.channel=implicit"],
        ["radio.bandwidth_bps=0.5"],
        ["radio.signing_key=secretsecret"],
        ["record.metrics=[message_load]"],
        ["world.ground=0.0", "world.ceiling=5.0"],
    ],
)
def test_every_feature_runs_in_the_ensemble(overrides):
    scenarios = [load_scenario("evasion", ["duration=3", *overrides, f"seed={s}"]) for s in (0, 1)]
    _check_against_single_runs(scenarios)


def test_a_user_controller_runs_per_agent_in_every_replica():
    scenarios = [load_scenario("evasion", ["duration=3", f"seed={s}"]) for s in (0, 1)]
    got = Ensemble(scenarios, controller=TemplateController).run()
    for sc, metrics in zip(scenarios, got, strict=True):
        assert not _differences(run(sc, controller=TemplateController).metrics, metrics)


def test_a_bad_controller_output_names_its_replica():
    built = []

    class Broken(TemplateController):
        def step(self, odometry, perception, inbox):
            out = super().step(odometry, perception, inbox)
            if self.broken:
                out = ControllerOutput(np.full(3, np.nan), out.mode, (), out.force, out.terms)
            return out

    def factory(agent_id, params, config):  # built replica by replica, agent by agent
        ctrl = Broken(agent_id, params, config)
        ctrl.broken = len(built) == 4  # replica 1's agent 1
        built.append(ctrl)
        return ctrl

    scenarios = [load_scenario("evasion", ["duration=1", f"seed={s}"]) for s in (0, 7, 1)]
    with pytest.raises(ParamsError) as err:
        Ensemble(scenarios, controller=factory).run()
    assert str(err.value).startswith(
        "replica 1 (seed 7): the controller of agent 1 returned desired_position"
    )


# -- shapes --------------------------------------------------------------------------------


def test_shapes_are_grouped_in_order():
    scenarios = [
        load_scenario("evasion", ["seed=0"]),
        load_scenario("no-evasion", ["seed=0"]),
        load_scenario("evasion", ["seed=5", "name=other"]),
        load_scenario("evasion", ["swarm.vehicle.max_speed=3.0"]),
        load_scenario("no-evasion", ["seed=2"]),
    ]
    assert group_shapes(scenarios) == [[0, 2], [1, 4], [3]]


def test_incompatible_shapes_are_rejected_with_the_field():
    a = load_scenario("evasion", ["seed=0"])
    b = load_scenario("evasion", ["seed=1", "swarm.vehicle.max_speed=3.0"])
    with pytest.raises(ParamsError, match=r"scenario 1 differs .* swarm\.vehicle\.max_speed"):
        Ensemble([a, b])
    with pytest.raises(ParamsError, match="no scenarios"):
        Ensemble([])


def test_run_ensemble_splits_shapes_and_jobs():
    scenarios = [load_scenario("evasion", ["duration=2", f"seed={s}"]) for s in range(3)]
    scenarios.insert(1, load_scenario("no-evasion", ["duration=2"]))
    one = run_ensemble(scenarios, jobs=1)
    two = run_ensemble(scenarios, jobs=2)
    assert [m["scenario"] for m in one] == ["evasion", "no-evasion", "evasion", "evasion"]
    for sc, a, b in zip(scenarios, one, two, strict=True):
        assert not _differences(run(sc).metrics, a)
        assert not _differences(a, b)
    with pytest.raises(ParamsError, match="jobs"):
        run_ensemble(scenarios, jobs=0)


# -- the pieces against their single-run twins ---------------------------------------------


def _replicas(rng, reps, n, planar):
    pos = rng.uniform(-12, 12, size=(reps * n, 3))
    pos[: n // 2] = pos[0]  # coincident agents in replica 0
    if planar:
        pos[:, 2] = 3.0
    return pos


@pytest.mark.parametrize("planar", [True, False])
def test_replica_search_gives_each_replicas_cell_list_pairs(planar):
    rng = np.random.default_rng(3)
    reps, n = 7, 9
    pos = _replicas(rng, reps, n, planar)
    i, j, rel = ReplicaSearch(n).pairs_relative(pos, 8.0)
    for r in range(reps):
        mine = (i >= r * n) & (i < (r + 1) * n)
        assert np.all((j[mine] >= r * n) & (j[mine] < (r + 1) * n))
        ci, cj, crel = CellListSearch().pairs_relative(pos[r * n : (r + 1) * n], 8.0)
        np.testing.assert_array_equal(i[mine] - r * n, ci)
        np.testing.assert_array_equal(j[mine] - r * n, cj)
        assert rel[mine].tobytes() == np.ascontiguousarray(crel).tobytes()


def test_the_replica_verlet_list_answers_as_a_fresh_search():
    rng = np.random.default_rng(11)
    reps, n = 5, 12
    pos = _replicas(rng, reps, n, planar=False)
    search = ReplicaSearch(n, skin=1.0)
    for step in range(40):
        pos = pos + rng.uniform(-0.2, 0.2, size=pos.shape) * (1 + 20 * (step == 25))
        for radius in (6.0, 8.0):
            got = search.pairs_relative(pos, radius)
            want = replica_pairs(pos, n, radius)
            for a, b in zip(got, want, strict=True):
                assert a.tobytes() == b.tobytes(), (step, radius)


def test_replica_cross_pairs_and_minimum_norms_are_per_replica():
    rng = np.random.default_rng(4)
    reps, n, m = 5, 4, 3
    agents = rng.uniform(-10, 10, size=(reps * n, 3))
    targets = rng.uniform(-10, 10, size=(reps * m, 3))
    a, q = replica_cross_pairs(agents, n, targets, m, 9.0)
    rel = targets[q] - agents[a]
    closest = replica_min_norm(rel, a, n, reps)
    for r in range(reps):
        mine = (a >= r * n) & (a < (r + 1) * n)
        ca, cq = cross_pairs(agents[r * n : (r + 1) * n], targets[r * m : (r + 1) * m], 9.0)
        np.testing.assert_array_equal(a[mine] - r * n, ca)
        np.testing.assert_array_equal(q[mine] - r * m, cq)
        assert closest[r] == min_row_norm(np.ascontiguousarray(rel[mine]))
    np.testing.assert_array_equal(replica_counts(a, n, reps), np.bincount(a // n, minlength=reps))
    with pytest.raises(ValueError, match="sorted"):
        replica_counts(a[::-1].copy(), n, reps)
    with pytest.raises(ValueError, match="beyond"):
        replica_counts(np.array([0, reps * n], dtype=np.intp), n, reps)


@pytest.mark.parametrize("inline", [True, False])
def test_replica_draws_are_each_generators_own_stream(monkeypatch, inline):
    """Stepped inline on each generator's state, or (a state whose layout in memory is not
    one known) through numpy's own calls: the same values either way."""
    if not inline:
        monkeypatch.setattr(pcg64, "addresses", lambda rng: None)
    seeds = [5, 6, 7]
    draws = ReplicaDraws([np.random.default_rng(s) for s in seeds])
    own = [np.random.default_rng(s) for s in seeds]
    counts = np.array([2, 0, 3])
    draws.split(counts)
    u = draws.random((5, 3))
    g = draws.standard_normal(5)
    want_u = np.concatenate([own[0].random((2, 3)), own[2].random((3, 3))])
    want_g = np.concatenate([own[0].standard_normal(2), own[2].standard_normal(3)])
    assert u.tobytes() == want_u.tobytes() and g.tobytes() == want_g.tobytes()
    draws.split(np.array([0, 2, 0]))  # replica 1 drew nothing so far: its stream's start
    assert draws.standard_normal(2).tobytes() == own[1].standard_normal(2).tobytes()
    draws.split(np.array([4000, 1, 1000]))  # more than the words drawn ahead
    got = draws.random((5001, 2))
    want = np.concatenate([g.random((c, 2)) for g, c in zip(own, [4000, 1, 1000], strict=True)])
    assert got.tobytes() == want.tobytes()
    draws.split(np.array([3000, 0, 20000]))
    got = draws.standard_normal(23000)
    want = np.concatenate([own[0].standard_normal(3000), own[2].standard_normal(20000)])
    assert got.tobytes() == want.tobytes()  # 23,000 normals reach the ziggurat's tail too
    # each generator is where its own draws left it: nothing drawn ahead
    assert [g.random() for g in draws.generators] == [g.random() for g in own]
    with pytest.raises(RuntimeError, match="rows per replica"):
        draws.random(4)


def test_replica_measure_is_each_replicas_accumulator():
    rng = np.random.default_rng(8)
    reps, n, m = 6, 5, 2
    cfg = MetricsConfig(8.0, body_radius=0.5, group_radius=6.0, control_period=0.1,
                        capture_radius=2.5)  # fmt: skip
    accs = [MetricsAccumulator(cfg, n) for _ in range(reps)]
    prev_c = np.zeros((reps, n * (n - 1) // 2 + 1), dtype=np.int64)
    prev_k = np.zeros((reps, n * m + 1), dtype=np.int64)
    counts_c, counts_k = np.zeros(reps, dtype=np.int64), np.zeros(reps, dtype=np.int64)
    rows = np.zeros((4, reps, len(SERIES)))
    strict = 1.0 - 1e-12
    for step in range(4):
        pos = rng.uniform(-4, 4, size=(reps * n, 3)) * (1 + 10 * (step == 2))  # lonely agents
        vel = rng.normal(size=(reps * n, 3))
        intr = rng.uniform(-4, 4, size=(reps * m, 3))
        modes = rng.integers(0, 3, size=reps * n).astype(np.int8)
        replica_measure(
            n, pos, vel, intr, modes, 6.0, 6.0 * strict, 1.0 * strict, 2.5 * strict, 1e-6,
            prev_c, counts_c, prev_k, counts_k, rows[step],
        )  # fmt: skip
        rows[step, :, 0], rows[step, :, 1] = step * 0.1, step
        for r, acc in enumerate(accs):
            sl = slice(r * n, (r + 1) * n)
            acc.update(step, step * 0.1, pos[sl], vel[sl], modes[sl], intr[r * m : (r + 1) * m],
                       False)  # fmt: skip
    for r, acc in enumerate(accs):
        twin = MetricsAccumulator(cfg, n)
        twin.extend(rows[:, r])
        want, got = acc.timeseries(), twin.timeseries()
        for name in SERIES:
            assert want[name].tobytes() == got[name].tobytes(), name
        assert acc.summary() == twin.summary()
    assert rows[:, :, list(SERIES).index("contacts")].sum() > 0  # contacts were exercised
    assert rows[:, :, list(SERIES).index("captures")].sum() > 0


def test_waypoints_fleet_flies_as_separate_containers():
    configs = [
        [{"strategy": "waypoints", "start": [0.0, 0.0, 2.0], "speed": 1.5, "start_time": 0.35,
          "waypoints": [[3.0, 0.0, 2.0], [3.0, 2.0, 2.5], [0.0, 0.0, 2.0]],
          "pauses": [0.5, 0.0, 1.0]},
         {"strategy": "waypoints", "start": [1.0, 1.0, 1.0], "speed": 1.8, "frame": "swarm",
          "waypoints": [[-2.0, 0.0, 0.0]]}],
        [{"strategy": "waypoints", "start": [5.0, 0.0, 2.0], "speed": 1.0,
          "waypoints": [[5.0, 0.3, 2.0], [4.0, 0.0, 2.0]], "pauses": [0.25, 0.0]},
         {"strategy": "waypoints", "start": [0.0, 0.0, 0.0], "speed": 2.0,
          "waypoints": [[1.0, 1.0, 1.0]]}],
    ]  # fmt: skip
    centroids = [np.array([0.5, 0.5, 2.0]), np.array([-1.0, 2.0, 3.0])]
    singles = [Interferers(c, 2.0, 2.0, ctr) for c, ctr in zip(configs, centroids, strict=True)]
    fleet = WaypointsFleet(
        [s for c in singles for s in c.strategies],
        np.concatenate([c.state.position for c in singles]),
    )
    for step in range(80):
        time = step * 0.1
        for c in singles:
            c.command(time, np.zeros((0, 3)))
            c.advance(0.01, 10)
        fleet.advance(time, 0.01, 10)
        want = np.concatenate([c.state.position for c in singles])
        assert fleet.state.position.tobytes() == want.tobytes(), step
    assert singles[0].strategies[0].index == 2  # the pauses and the later legs were flown


PURSUE = (
    'interferers.0={{"strategy": "pursue_nearest", "frame": "swarm", "start": [{x}, {y}, 0.0], '
    '"speed_ratio": {ratio}, "stop_time": 15.0}}'
)


def test_replicas_may_differ_in_their_interferers_settings():
    """A sweep's random approach directions and speed grid run as one ensemble."""
    pursuit = [
        load_scenario("evasion", ["duration=20", f"seed={k}", PURSUE.format(x=x, y=y, ratio=ratio)])
        for k, (x, y, ratio) in enumerate([(-30.0, 5.0, 0.9), (10.0, -28.0, 0.6), (0.0, 30.0, 1.0)])
    ]
    assert len(group_shapes(pursuit)) == 1
    _check_against_single_runs(pursuit)
    waypoints = [
        load_scenario("evasion", ["duration=20", f"seed={k}", f"interferers.0.speed={v}"])
        for k, v in enumerate([1.2, 1.8])
    ]
    _check_against_single_runs(waypoints)
    two = load_scenario("evasion", ["duration=20", "seed=1"])
    data = two.model_dump(mode="json")
    data["interferers"] = data["interferers"] * 2
    from shoal.sim.scenario import Scenario

    with pytest.raises(ParamsError, match="the number of interferers"):
        Ensemble([waypoints[0], Scenario.from_dict(data)])


def test_replica_search_of_large_swarms_is_each_replicas_cell_list():
    """Above VECTOR_AGENTS one cell list over the shifted replicas: each replica's pairs,
    order and relative vectors are its own cell list's, none across replicas."""
    rng = np.random.default_rng(3)
    n, reps = 90, 4
    pos = rng.uniform(-12.0, 12.0, size=(n * reps, 3))  # the replicas overlap in space
    pos[n : 2 * n, 2] = 0.0  # one flat swarm
    search = ReplicaSearch(n)
    for step in range(3):
        pos += rng.normal(0.0, 0.4 * step, size=pos.shape)  # a Verlet list, then a new search
        for radius in (5.0, 3.0):
            i, j, rel = search.pairs_relative(pos, radius)
            assert np.all(i // n == j // n)
            for r in range(reps):
                mine = i // n == r
                ci, cj, crel = CellListSearch().pairs_relative(pos[r * n : (r + 1) * n], radius)
                np.testing.assert_array_equal(i[mine] - r * n, ci)
                np.testing.assert_array_equal(j[mine] - r * n, cj)
                assert rel[mine].tobytes() == crel.tobytes()


@pytest.mark.parametrize("n", [9, 90])
def test_a_replica_view_gives_the_replicas_own_cell_list_pairs(n):
    """A replica's recorder search (ReplicaView): its block of the ensemble search's answer,
    filtered at a smaller radius, or its own search for other positions or a larger radius;
    each time the pairs and order of the replica's own cell list."""
    rng = np.random.default_rng(4)
    reps = 3
    pos = rng.uniform(-10.0, 10.0, size=(n * reps, 3))
    search = ReplicaSearch(n)
    views = [ReplicaView(search, r) for r in range(reps)]
    for _ in range(3):
        pos = pos + rng.normal(0.0, 0.3, size=pos.shape)
        search.pairs(pos, 6.0)
        for r, view in enumerate(views):
            own = pos[r * n : (r + 1) * n].copy()
            assert search.replica_pairs(r, own, 6.5) is None  # wider than the answer
            for radius, p in ((6.0, own), (4.0, own), (6.5, own), (6.0, own + 0.01)):
                got = view.pairs(p, radius)
                want = CellListSearch().pairs(p, radius)
                for a, b in zip(got, want, strict=True):
                    assert a.dtype == b.dtype == np.int32, (r, radius)
                    assert a.tobytes() == b.tobytes(), (r, radius)
