"""The onboard input contract (shoal.onboard.contract): misuse is one ValueError naming the
argument, a bad reading is dropped and counted, a bad own state holds the last safe reference; the
same in the batch engine; the ROS wire drops what it cannot use. With a Hypothesis property."""

from __future__ import annotations

import dataclasses
import math
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pydantic import ValidationError

from shoal.boundary import Inbox, Message, Mode, Observations, Odometry, Perception
from shoal.onboard import forces
from shoal.onboard.controller import ControllerConfig, SwarmController
from shoal.onboard.params import SwarmParams
from shoal.sim.engines import BatchOnboard, PerAgentOnboard

P = SwarmParams()


def _perception(t=0.0, ids=(1, 2), rel=((3.0, 0, 0), (0, 3.0, 0)), **kw) -> Perception:
    return Perception(
        time=t,
        neighbor_ids=np.array(ids, dtype=np.int64),
        neighbor_positions=np.array(rel, dtype=float).reshape(-1, 3),
        interferer_positions=np.array(kw.pop("intr", np.zeros((0, 3))), dtype=float),
        **kw,
    )


def _odo(pos=(0.0, 0.0, 0.0), vel=(0.0, 0.0, 0.0)) -> Odometry:
    return Odometry(np.array(pos, dtype=float), np.array(vel, dtype=float))


# -- API misuse ---------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("odometry", "perception", "inbox", "name"),
    [
        (_odo(), _perception(ids=(1, 2, 3)), [], "perception.neighbor_positions"),
        (_odo(), _perception(neighbor_velocities=np.zeros((3, 3))), [],
         "perception.neighbor_velocities"),
        (Odometry(np.zeros(2), np.zeros(3)), _perception(), [], "odometry.position"),
        (Odometry(np.zeros(3), np.zeros(3) + 0j), _perception(), [], "odometry.velocity"),
        (_odo(), _perception(), ["alarm"], "inbox[0]"),
        (_odo(), _perception(), "nope", "inbox"),
        (_odo(), "perception", [], "perception"),
        (_odo(), _perception(t=True), [], "perception.time"),
    ],
)  # fmt: skip
def test_misuse_is_one_value_error_naming_the_argument(odometry, perception, inbox, name):
    with pytest.raises(ValueError, match=f"^{name.replace('[', '.').replace(']', '.')}:"):
        SwarmController(0).step(odometry, perception, inbox)


@pytest.mark.parametrize(
    ("agent_id", "n_agents", "match"),
    [
        (3, 3, r"^agent_id: 3 is not an agent of a swarm of 3 \(an integer in \[0, 3\)\)"),
        (-1, None, r"^agent_id: -1 is not an agent of a swarm"),
        (2**31, None, r"^agent_id: 2147483648 is not an agent"),
        (1.0, 3, r"^agent_id: 1\.0 is not an agent"),
        (True, 3, r"^agent_id: True is not an agent"),
        (0, 0, r"^n_agents: 0 is not a swarm size"),
        (0, 2.0, r"^n_agents: 2\.0 is not a swarm size"),
    ],
)
def test_a_controller_outside_its_swarm_is_misuse(agent_id, n_agents, match):
    with pytest.raises(ValueError, match=match):
        SwarmController(agent_id, n_agents=n_agents)
    assert SwarmController(np.int64(2), n_agents=3).agent_id == 2


@pytest.mark.parametrize("ids", [np.array([1.0, 2.0]), np.array([True, False]),
                                 np.array([1 + 0j, 2 + 0j])])  # fmt: skip
def test_ids_of_another_type_are_misuse(ids):
    p = Perception(time=0.0, neighbor_ids=ids, neighbor_positions=np.ones((2, 3)) * 3)
    with pytest.raises(ValueError, match=r"^perception\.neighbor_ids:"):
        SwarmController(0).step(_odo(), p, [])


# -- bad readings: dropped and counted ---------------------------------------------------------


@pytest.mark.parametrize(
    "bad",
    [
        {"rel": ((math.nan, 0, 0), (0, 3.0, 0))},
        {"rel": ((math.inf, 0, 0), (0, 3.0, 0))},
        {"neighbor_velocities": np.array([[math.nan, 0, 0], [0, 0, 0]])},
        # finite but beyond any sensor (its square overflows the separation budget's sums)
        {"neighbor_velocities": np.array([[50.0, 1e300, -54.0], [0, 0, 0]])},
        {"rel": ((2e6, 0, 0), (0, 3.0, 0))},
        {"ids": (0, 2)},  # the agent's own id
        {"ids": (7, 2)},  # outside the swarm of 5
        {"ids": (-1, 2)},
    ],
)
@pytest.mark.parametrize("preset", ["paper", "scale-barrier"])
def test_a_bad_neighbour_row_is_dropped_counted_and_not_propagated(bad, preset):
    ctrl = SwarmController(0, n_agents=5, config=ControllerConfig(preset=preset))
    out = ctrl.step(_odo(), _perception(**bad), [])
    ref = SwarmController(0, n_agents=5, config=ControllerConfig(preset=preset)).step(
        _odo(), _perception(ids=(2,), rel=((0, 3.0, 0),)), []
    )
    assert np.isfinite(out.desired_position).all()
    assert out.dropped == 1 and ctrl.dropped == 1 and out.fault is None
    np.testing.assert_array_equal(out.desired_position, ref.desired_position)


def test_duplicate_ids_drop_every_row_of_that_id():
    out = SwarmController(0).step(_odo(), _perception(ids=(1, 1)), [])
    assert out.dropped == 2
    np.testing.assert_array_equal(out.desired_position, np.zeros(3))


def test_non_finite_interferers_obstacles_and_gnss_are_dropped():
    p = _perception(
        intr=[[math.nan, 0, 0], [6.0, 0, 0]],
        obstacle_positions=np.array([[math.inf, 0, 0]]),
        gnss_position=np.array([math.nan, 0, 0]),
    )
    out = SwarmController(0).step(_odo(), p, [])
    assert out.dropped == 3 and out.mode == Mode.ACTIVE  # the finite interferer still counts
    assert np.isfinite(out.desired_position).all()
    assert all(m.info is None for m in out.messages)


@pytest.mark.parametrize(
    "msg",
    [
        Message(3, 1.5, 0.0, True),
        Message(3, 1, 0.0, 2),
        Message(3, 1, 0.0, "no"),
        Message(3, 1, 0.0, True, (1.0, 2.0)),
        Message(3, 1, math.nan, True),
        Message(3, 1, 0.0, True, (1.0, math.nan, 2.0)),
        Message(True, 1, 0.0, True),
        Message(3, 10**12, 0.0, True),
        Message(3, 9, 0.0, True),  # outside the swarm of 5
        Message(3, 1, 10**400, True),  # a real number no float holds (isfinite would raise)
        Message(3, 1, -(10**400), True),
    ],
)
def test_a_malformed_message_is_dropped_never_forwarded(msg):
    ctrl = SwarmController(0, n_agents=5)
    out = ctrl.step(_odo(), _perception(), [msg])
    assert out.dropped == 1 and out.mode == Mode.NORMAL
    assert all(m.origin == 0 for m in out.messages)  # its own heartbeat only: nothing forwarded


# -- bad own state: hold the last safe reference ----------------------------------------------


@pytest.mark.parametrize(
    ("odo", "t", "why"),
    [
        (_odo(pos=(math.nan, 0, 0)), 0.2, "own position"),
        (_odo(vel=(0, math.inf, 0)), 0.2, "own velocity"),
        # finite, but its reference would not be (inf once the velocity is 1.7e308 m/s)
        (_odo(vel=(1.7e308, -1.7e308, 0)), 0.2, "own velocity not plausible"),
        (_odo(vel=(0, 0, -1.000001e6)), 0.2, "beyond 1e+06 m/s"),
        (_odo(), math.nan, "clock not finite"),
        (_odo(), math.inf, "clock not finite"),
        # beyond the float range: a fault, no OverflowError
        pytest.param(_odo(), 10**400, "clock not finite", id="clock-beyond-float"),
        (_odo(), 0.05, "backwards"),
    ],
)
def test_a_bad_own_state_holds_the_last_safe_reference(odo, t, why):
    ctrl = SwarmController(0)
    first = ctrl.step(_odo(), _perception(t=0.1, intr=[[6.0, 0, 0]]), [])
    assert first.mode == Mode.ACTIVE
    out = ctrl.step(odo, _perception(t=t), [])
    assert why in out.fault and ctrl.faults == 1
    np.testing.assert_array_equal(out.desired_position, first.desired_position)
    assert out.mode == Mode.ACTIVE and out.messages == ()
    again = ctrl.step(_odo(), _perception(t=0.2), [])  # a good state again: on it goes
    assert again.fault is None


def test_before_any_safe_reference_a_finite_position_is_held():
    out = SwarmController(0).step(_odo(pos=(1, 2, 3), vel=(math.nan, 0, 0)), _perception(), [])
    np.testing.assert_array_equal(out.desired_position, [1, 2, 3])
    with pytest.raises(ValueError, match=r"^odometry\.position:"):
        SwarmController(0).step(_odo(pos=(math.nan, 0, 0)), _perception(), [])


# -- the batch engine: the same rules, bit for bit ---------------------------------------------


def _observations() -> Observations:
    nan, inf = math.nan, math.inf
    owner = np.array([0, 0, 0, 1, 1, 2, 2, 2], dtype=np.intp)
    ident = np.array([1, 2, 0, 0, 2, 0, 1, 1], dtype=np.intp)  # 0 sees itself; 2 sees 1 twice
    rel = np.array(
        [[3, 0, 0], [nan, 1, 0], [0, 0, 0], [-3, 0, 0], [0, 3, 0], [2, 2, 0], [0, 4, 0],
         [0, 5, 0]], dtype=float,
    )  # fmt: skip
    return Observations(
        time=0.0, n_agents=3, neighbor_owner=owner, neighbor_id=ident, neighbor_rel=rel,
        interferer_owner=np.array([0, 1], dtype=np.intp), interferer_id=np.zeros(2, np.intp),
        interferer_rel=np.array([[6.0, 0, 0], [inf, 0, 0]]),
    )  # fmt: skip


def test_the_batch_engine_drops_the_same_rows_bit_for_bit():
    obs = _observations()
    pos = np.array([[0.0, 0, 0], [3, 0, 0], [0, 3, 0]])
    vel = np.zeros((3, 3))
    cfg = ControllerConfig()
    batch = BatchOnboard(3, P, cfg)
    ref = PerAgentOnboard(3, P, cfg)
    a = batch.decide(pos, vel, obs, Inbox.empty(3))
    b = ref.decide(pos, vel, obs, Inbox.empty(3))
    np.testing.assert_array_equal(a.desired_positions, b.desired_positions)
    np.testing.assert_array_equal(a.modes, b.modes)
    assert np.isfinite(a.desired_positions).all()
    assert batch.controller.dropped == sum(c.dropped for c in ref.controllers) == 5


def test_the_batch_rules_drop_bad_velocities_signals_and_ids_row_by_row():
    from shoal.onboard.contract import clean_observations

    nan, inf = math.nan, math.inf
    owner = np.array([0, 0, 0, 0, 1, 1, 1, 2, 2], dtype=np.intp)
    ident = np.array([1, 2, 3, -1, 0, 2, 2, 0, 1], dtype=np.intp)  # 3, -1: no such agent
    rel = np.arange(27, dtype=float).reshape(9, 3) + 1.0
    vel = np.zeros((9, 3))
    vel[1, 2] = inf  # row 1: a velocity that is not finite
    vel[4, 0] = 1e300  # row 4: finite, but no sensor reads it
    signal = np.array([0, 1, 1, 1, 1, 2, 2, 9, 1], dtype=np.int8)  # row 7: no such signal
    obs = Observations(
        time=0.0, n_agents=3, neighbor_owner=owner, neighbor_id=ident, neighbor_rel=rel,
        interferer_owner=np.zeros(0, np.intp), interferer_id=np.zeros(0, np.intp),
        interferer_rel=np.zeros((0, 3)), neighbor_vel=vel, neighbor_signal=signal,
    )  # fmt: skip
    clean, dropped = clean_observations(obs)
    kept = [0, 8]  # rows 5 and 6: agent 1 sees agent 2 twice, both go
    assert dropped == 7
    np.testing.assert_array_equal(clean.neighbor_id, ident[kept])
    np.testing.assert_array_equal(clean.neighbor_rel, rel[kept])
    np.testing.assert_array_equal(clean.neighbor_signal, signal[kept])
    rel[0, 0] = nan
    assert clean_observations(dataclasses.replace(obs, neighbor_rel=rel))[1] == 8
    with pytest.raises(ValueError, match="neighbor_signal: not as long"):
        clean_observations(dataclasses.replace(obs, neighbor_signal=signal[:4]))


def test_the_batch_engines_fast_check_passes_only_what_both_checks_pass():
    """``observations_valid`` (the batch engine skips the two checks when it is True) is True
    for a clean perception in the simulator's arrays and False for every kind of bad row,
    misuse or input of other kinds, so the checks still drop or refuse those."""
    from shoal.onboard.contract import observations_valid

    pos, vel = np.zeros((3, 3)), np.zeros((3, 3))
    obs = Observations(
        time=0.5, n_agents=3, neighbor_owner=np.array([0, 0, 1, 2], dtype=np.intp),
        neighbor_id=np.array([1, 2, 0, 1], dtype=np.intp), neighbor_rel=np.ones((4, 3)),
        interferer_owner=np.array([1], dtype=np.intp), interferer_id=np.array([0], np.intp),
        interferer_rel=np.ones((1, 3)), neighbor_signal=np.array([0, 1, 1, 0], dtype=np.int8),
    )  # fmt: skip
    assert observations_valid(pos, vel, obs)
    assert observations_valid(pos, vel, dataclasses.replace(obs, neighbor_signal=None))
    # the UVDAR sensor's 32-bit ids pass as they are, other integer types do not
    i32 = {"neighbor_owner": obs.neighbor_owner.astype(np.int32)}
    i32["neighbor_id"] = obs.neighbor_id.astype(np.int32)
    i32["interferer_owner"] = obs.interferer_owner.astype(np.int32)
    i32["interferer_id"] = obs.interferer_id.astype(np.int32)
    assert observations_valid(pos, vel, dataclasses.replace(obs, **i32))
    i16 = {k: v.astype(np.int16) for k, v in i32.items()}
    assert not observations_valid(pos, vel, dataclasses.replace(obs, **i16))
    nan_rel, nan_irel, nan_pos = np.ones((4, 3)), np.ones((1, 3)), np.zeros((3, 3))
    nan_rel[2, 1] = nan_irel[0, 2] = nan_pos[1, 0] = math.nan
    bad = {
        "a relative position": {"neighbor_rel": nan_rel},
        "an id outside the swarm": {"neighbor_id": np.array([1, 3, 0, 1], dtype=np.intp)},
        "the agent's own id": {"neighbor_id": np.array([1, 2, 1, 1], dtype=np.intp)},
        "an id twice": {"neighbor_id": np.array([1, 1, 0, 1], dtype=np.intp)},
        "a 32-bit id twice": {"neighbor_id": np.array([1, 1, 0, 1], dtype=np.int32)},
        "a 32-bit id outside": {"neighbor_id": np.array([1, 3, 0, 1], dtype=np.int32)},
        "a signal": {"neighbor_signal": np.array([0, 7, 1, 0], dtype=np.int8)},
        "an interferer": {"interferer_rel": nan_irel},
        "a relative position beyond any sensor": {"neighbor_rel": np.full((4, 3), 1e7)},
        "an interferer beyond any sensor": {"interferer_rel": np.full((1, 3), -1e7)},
        "float ids": {"neighbor_id": np.array([1.0, 2.0, 0.0, 1.0])},
        "a short row set": {"neighbor_rel": np.ones((3, 3))},
        "a time": {"time": math.inf},
    }
    for what, change in bad.items():
        assert not observations_valid(pos, vel, dataclasses.replace(obs, **change)), what
    assert not observations_valid(nan_pos, vel, obs)
    assert not observations_valid(pos, nan_pos, obs)
    assert not observations_valid(np.zeros((2, 3)), vel, obs)
    assert not observations_valid(pos.tolist(), vel, obs)
    batch = BatchOnboard(3, P, ControllerConfig())
    batch.decide(pos, vel, dataclasses.replace(obs, neighbor_rel=nan_rel), Inbox.empty(3))
    assert batch.controller.dropped == 1


def test_the_batch_engine_decides_on_32_bit_ids_as_on_64_bit_ones():
    """The UVDAR sensor's int32 ids (taken as they are, not copied) give the decisions and the
    filter bank of the same ids as int64, step after step."""
    rng = np.random.default_rng(5)
    n = 40
    pos = rng.uniform(-10.0, 10.0, (n, 3))
    pos[:, 2] = 2.0
    vel = rng.normal(0.0, 1.0, (n, 3))
    vel[:, 2] = 0.0
    engines = [BatchOnboard(n, P, ControllerConfig()) for _ in range(2)]
    for step in range(4):
        d = pos[None, :, :] - pos[:, None, :]
        near = (np.linalg.norm(d, axis=2) < 8.0) & ~np.eye(n, dtype=bool)
        owner, ident = np.nonzero(near)
        decisions = []
        for dtype, batch in zip((np.int64, np.int32), engines, strict=True):
            obs = Observations(
                time=0.1 * step, n_agents=n, neighbor_owner=owner.astype(dtype),
                neighbor_id=ident.astype(dtype), neighbor_rel=d[owner, ident],
                interferer_owner=np.zeros(0, np.intp), interferer_id=np.zeros(0, np.intp),
                interferer_rel=np.zeros((0, 3)),
            )  # fmt: skip
            decisions.append(batch.decide(pos, vel, obs, Inbox.empty(n)))
        a, b = decisions
        assert np.array_equal(a.desired_positions, b.desired_positions)
        assert np.array_equal(a.forces, b.forces) and np.array_equal(a.modes, b.modes)
        est = [e.controller.estimator for e in engines]
        assert np.array_equal(est[0].rows, est[1].rows) and np.array_equal(est[0].ids, est[1].ids)
        pos = pos + 0.1 * vel
    assert len(est[0].ids) > 0


def test_the_batch_engine_refuses_misuse_naming_the_argument():
    batch = BatchOnboard(3, P, ControllerConfig())
    with pytest.raises(ValueError, match=r"^positions:"):
        batch.decide(np.zeros((2, 3)), np.zeros((3, 3)), _observations(), Inbox.empty(3))
    with pytest.raises(ValueError, match=r"^velocities: agent 1"):
        vel = np.zeros((3, 3))
        vel[1, 0] = math.nan
        batch.decide(np.zeros((3, 3)), vel, _observations(), Inbox.empty(3))
    for t in (math.nan, 10**400):
        with pytest.raises(ValueError, match=r"^obs\.time: .* is not a finite time"):
            obs = dataclasses.replace(_observations(), time=t)
            batch.decide(np.zeros((3, 3)), np.zeros((3, 3)), obs, Inbox.empty(3))


# -- the ROS wire -------------------------------------------------------------------------------


def _alarm_msg(rows, label="alarms"):
    dims = [SimpleNamespace(label=label, size=len(rows)), SimpleNamespace(label="c", size=7)]
    return SimpleNamespace(layout=SimpleNamespace(dim=dims), data=[v for r in rows for v in r])


def _cloud(names, rows):
    data = np.array(rows, dtype="<f8").reshape(len(rows), len(names))
    return SimpleNamespace(
        fields=[SimpleNamespace(name=n, offset=8 * k, datatype=8, count=1)
                for k, n in enumerate(names)],
        width=len(rows), height=1, point_step=8 * len(names), is_bigendian=False,
        data=data.tobytes(), header=SimpleNamespace(stamp=SimpleNamespace(secs=0, nsecs=0)),
    )  # fmt: skip


@pytest.mark.parametrize(
    ("msg", "n_agents", "match"),
    [
        (_alarm_msg([[1, 1, 0.0, 1, math.nan, math.nan, math.nan]], "alarms@xyz"), None, "label"),
        (_alarm_msg([[1e300, 1, 0.0, 1, math.nan, math.nan, math.nan]]), None, "sender"),
        (_alarm_msg([[1, 2**31, 0.0, 1, math.nan, math.nan, math.nan]]), None, "origin"),
    ],
)
def test_the_wire_refuses_alarms_it_cannot_use(msg, n_agents, match):
    from shoal.ros import wire

    with pytest.raises(wire.Malformed, match=match):
        wire.read_alarms(msg, n_agents)
    assert wire.read_alarms(_alarm_msg([[1, 1, 0.0, 1, math.nan, math.nan, math.nan]],
                                       "alarms@100"), None)[0] == "alarms@100"  # fmt: skip


@pytest.mark.parametrize(
    ("names", "rows", "match"),
    [
        (["x", "y", "z", "id"], [[1, 0, 0, 1e300]], "ids"),
        (["x", "y", "z", "id", "x"], [[1, 0, 0, 1, 5]], "twice"),
    ],
)
def test_the_wire_refuses_clouds_it_cannot_use(names, rows, match):
    from shoal.ros import wire

    with pytest.raises(wire.Malformed, match=match):
        wire.read_cloud(_cloud(names, rows), ("x", "y", "z", "id"), 1000.0)


# -- the property -------------------------------------------------------------------------------

_coord = st.floats(-30, 30, allow_nan=False, allow_infinity=False)
_vec = st.tuples(_coord, _coord, _coord)
_bad = st.sampled_from([math.nan, math.inf, -math.inf])


def _reach(speed: float, n_intr: int, n_nb: int) -> float:
    """The farthest the reference can be from the own position: ``|v| dt`` plus the largest
    force any inputs of these sizes give (each term at its largest magnitude), times
    ``k_pa dt^2 / 2``."""
    dt = ControllerConfig().control_period
    gap = np.array([0.0])
    sep = float(forces.separation_magnitude(gap, P, P.separation)[0])
    psep = float(forces.separation_magnitude(gap, P, P.passive_separation)[0])
    coh = float(forces.cohesion_magnitude(np.array([P.neighbor_radius]), P, P.cohesion)[0])
    pcoh = float(
        forces.cohesion_magnitude(np.array([P.neighbor_radius]), P, P.passive_cohesion)[0]
    )
    esc = float(forces.escape_magnitude(gap, P)[0])
    vmax = 30.0 * math.sqrt(3)
    fol = float(forces.following_magnitude(np.array([vmax]), P)[0])
    force = max(sep, psep) + max(coh, pcoh) + vmax + esc * max(n_intr, 1) + abs(fol) + 1.0
    return speed * dt + 0.5 * P.k_pa * force * dt * dt * max(n_nb, 1) + 1e-6


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    own=_vec, own_v=_vec,
    nbs=st.lists(st.tuples(_vec, _vec), max_size=6),
    intr=st.lists(_vec, max_size=2),
    bad_rows=st.lists(st.tuples(st.integers(0, 5), st.integers(0, 2), _bad), max_size=3),
)  # fmt: skip
def test_finite_inputs_give_a_finite_reference_in_reach_and_bad_readings_are_dropped(
    own, own_v, nbs, intr, bad_rows
):
    ids = np.arange(1, len(nbs) + 1, dtype=np.int64)
    rel = np.array([r for r, _ in nbs], dtype=float).reshape(-1, 3)
    vel = np.array([v for _, v in nbs], dtype=float).reshape(-1, 3)
    irel = np.array(intr, dtype=float).reshape(-1, 3)
    ctrl = SwarmController(0, n_agents=len(nbs) + 1)
    p = Perception(time=0.0, neighbor_ids=ids, neighbor_positions=rel,
                   neighbor_velocities=vel, interferer_positions=irel)  # fmt: skip
    out = ctrl.step(_odo(own, own_v), p, [])
    assert np.isfinite(out.desired_position).all() and out.dropped == 0
    away = np.linalg.norm(out.desired_position - np.array(own))
    assert away <= _reach(float(np.linalg.norm(own_v)), len(intr), len(nbs))
    # the same inputs with non-finite entries: those rows are dropped and counted
    broken = {k % len(nbs) for k, _, _ in bad_rows} if len(nbs) else set()
    if not broken:
        return
    rel2 = rel.copy()
    for k, c, v in bad_rows:
        rel2[k % len(nbs), c] = v
    ctrl2 = SwarmController(0, n_agents=len(nbs) + 1)
    p2 = Perception(time=0.0, neighbor_ids=ids, neighbor_positions=rel2,
                    neighbor_velocities=vel, interferer_positions=irel)  # fmt: skip
    out2 = ctrl2.step(_odo(own, own_v), p2, [])
    assert out2.dropped == len(broken) == ctrl2.dropped
    assert np.isfinite(out2.desired_position).all()


def test_the_boundary_records_built_directly_keep_the_dataclass_signature_and_stay_frozen():
    import inspect
    import pickle

    from shoal.boundary import Decision, MessageBatch, direct_init
    from shoal.sim.metrics.base import StepRecord

    for cls in (Observations, MessageBatch, Inbox, Decision, StepRecord):
        names = [f.name for f in dataclasses.fields(cls)]
        assert list(inspect.signature(cls).parameters) == names
    z, i = np.zeros((0, 3)), np.zeros(0, dtype=np.int64)
    obs = Observations(1.5, 4, i, i, z, i, i, z, neighbor_signal=i.astype(np.int8))
    assert (obs.time, obs.n_agents, obs.gnss, obs.neighbor_vel) == (1.5, 4, None, None)
    assert obs.neighbor_signal.dtype == np.int8 and obs.interferer_rel is z
    assert dataclasses.replace(obs, time=2.0).time == 2.0
    assert pickle.loads(pickle.dumps(obs)).n_agents == 4
    with pytest.raises(dataclasses.FrozenInstanceError):
        obs.time = 3.0  # type: ignore[misc]
    with pytest.raises(TypeError, match="missing 1 required positional argument: 'present'"):
        MessageBatch(i, i, z[:, 0])  # type: ignore[call-arg]
    with pytest.raises(TypeError, match="unexpected keyword argument 'nope'"):
        Inbox(i, MessageBatch.empty(), nope=1)  # type: ignore[call-arg]

    @dataclasses.dataclass(frozen=True)
    class WithFactory:
        x: list = dataclasses.field(default_factory=list)

    @dataclasses.dataclass(frozen=True, slots=True)
    class Slotted:
        x: int

    for bad in (WithFactory, Slotted):
        with pytest.raises(TypeError, match="is not a plain frozen dataclass"):
            direct_init(bad)


# -- the clock: a bounded jump ahead, re-synchronisation -------------------------------------


def test_one_far_future_time_is_refused_and_the_clock_goes_on():
    ctrl = SwarmController(0)
    first = ctrl.step(_odo(), _perception(t=12.0), [])
    out = ctrl.step(_odo(), _perception(t=1e9), [])
    assert out.fault.startswith("clock jumped ahead") and "clock_jump 60.0 s" in out.fault
    assert ctrl.faults == 1 and out.messages == ()
    np.testing.assert_array_equal(out.desired_position, first.desired_position)
    for k in range(1, 20):  # every later correct time is taken
        assert ctrl.step(_odo(), _perception(t=12.0 + 0.1 * k), []).fault is None
    assert ctrl.faults == 1 and ctrl.resyncs == 0
    # a jump of at most clock_jump is no fault
    assert ctrl.step(_odo(), _perception(t=70.0), []).fault is None
    assert ctrl.step(_odo(), _perception(t=130.0), []).fault is None


def test_a_clock_that_stays_behind_resynchronises_after_clock_resync_steps():
    ctrl = SwarmController(0, config=ControllerConfig(clock_resync=5))
    ctrl.step(_odo(), _perception(t=1e9, intr=[[6.0, 0, 0]]), [])  # the first time: taken
    assert ctrl.mode == Mode.ACTIVE
    faults = [ctrl.step(_odo(), _perception(t=12.0 + 0.1 * k), []).fault for k in range(6)]
    assert all(f.startswith("clock ran backwards") for f in faults[:4])
    assert faults[4] is None and faults[5] is None  # the fifth in a row: the new clock
    assert ctrl.faults == 4 and ctrl.resyncs == 1
    # the clock-keyed state restarted: the alarm of the old clock is gone, the filters
    # track from the new clock on (finite estimates, no negative time step)
    assert ctrl.mode == Mode.NORMAL and ctrl.protocol.records == {}
    assert (ctrl.estimator._seen <= 12.5).all()


def test_inconsistent_refused_times_never_resynchronise():
    ctrl = SwarmController(0, config=ControllerConfig(clock_resync=3))
    ctrl.step(_odo(), _perception(t=100.0), [])
    for k in range(10):  # behind, but each earlier than the one before: no clock
        assert ctrl.step(_odo(), _perception(t=50.0 - k), []).fault is not None
    for k in range(10):  # ahead, each a jump from the one before
        assert ctrl.step(_odo(), _perception(t=1e4 * (k + 1)), []).fault is not None
    assert ctrl.resyncs == 0 and ctrl.faults == 20
    assert ctrl.step(_odo(), _perception(t=100.1), []).fault is None


@pytest.mark.parametrize(
    ("fields", "match"),
    [
        ({"clock_jump": 0.05}, "shorter than control_period"),
        ({"clock_jump": math.nan}, "clock_jump"),
        ({"clock_jump": 0.0}, "clock_jump"),
        ({"clock_resync": 0}, "clock_resync"),
        ({"clock_resync": True}, "clock_resync"),
    ],
)
def test_the_clock_options_are_validated(fields, match):
    with pytest.raises(ValidationError, match=match):
        ControllerConfig(**fields)


# -- the neighbour filter's outlier gate ---------------------------------------------------------

_FOUR = np.array([[3.0, 0, 0], [0, 3.0, 0], [-3.0, 0, 0], [0, -3.0, 0]])


def _largest_change(config: ControllerConfig, wrong: np.ndarray) -> tuple[float, int]:
    """The largest change of the reference over 20 steps after one wrong reading of neighbour 1
    (``wrong``, m), against the same run without it; and the readings dropped."""
    rng = np.random.default_rng(1)
    noise = rng.normal(0, 0.05, (60, 4, 3))
    refs, dropped = [], 0
    for bad in (False, True):
        ctrl = SwarmController(0, config=config)
        out = []
        for k in range(60):
            rel = _FOUR + noise[k]
            if bad and k == 40:
                rel[0] = wrong
            out.append(ctrl.step(_odo(), _perception(round(0.1 * k, 9), (1, 2, 3, 4), rel), [])
                       .desired_position)  # fmt: skip
        refs.append(np.array(out))
        dropped = ctrl.dropped
    return float(np.linalg.norm(refs[1] - refs[0], axis=1).max()), dropped


def test_a_plausible_outlier_moves_the_reference_only_without_the_gate():
    wrong = np.array([1e5, 0.0, 0.0])  # plausible (within the reading limit), not true
    moved, dropped = _largest_change(ControllerConfig(), wrong)
    assert moved > 10.0 and dropped == 0  # the filter's estimate of neighbour 1 runs away
    gated = ControllerConfig(estimator={"gate": 16.27, "min_dt": 0.01})
    moved, dropped = _largest_change(gated, wrong)
    assert moved < 0.05 and dropped == 1  # the one neighbour missing for a step


def test_a_reading_the_gate_drops_leaves_every_part_of_the_step():
    ctrl = SwarmController(0, config=ControllerConfig(estimator={"gate": 16.27}))
    sig = np.array([0, 0], dtype=np.int64)
    ctrl.step(_odo(), _perception(0.0, neighbor_signals=sig), [])
    ctrl.step(_odo(), _perception(0.1, neighbor_signals=sig), [])
    out = ctrl.step(_odo(), _perception(0.2, rel=((3.0, 0, 0), (0, 6.0, 0)),
                                        neighbor_signals=sig), [])  # fmt: skip
    assert out.dropped == 1 == ctrl.dropped == ctrl.estimator.gated
    only = SwarmController(0).step(_odo(), _perception(0.2, ids=(1,), rel=((3.0, 0, 0),)), [])
    # neighbour 2 (3 m off in 0.1 s) is not in the forces: cohesion of neighbour 1 alone
    np.testing.assert_array_equal(out.terms["cohesion"], only.terms["cohesion"])


def test_the_batch_engine_drops_what_the_gate_drops_and_counts_it():
    from shoal.onboard.batch import BatchController

    config = ControllerConfig(estimator={"gate": 16.27, "min_dt": 0.01})
    batch = BatchController(2, config=config, events=False)
    ref = SwarmController(0, config=config, n_agents=2)
    pos, vel = np.zeros((2, 3)), np.zeros((2, 3))
    for k, x in enumerate([3.0, 3.0, 3.0, 1e5, 3.0]):  # one plausible outlier at step 3
        rel = np.array([[x, 0.0, 0.0], [-3.0, 0.0, 0.0]])
        obs = Observations(
            time=0.1 * k, n_agents=2, neighbor_owner=np.array([0, 1]),
            neighbor_id=np.array([1, 0]), neighbor_rel=rel,
            interferer_owner=np.zeros(0, np.intp), interferer_id=np.zeros(0, np.intp),
            interferer_rel=np.zeros((0, 3)),
        )  # fmt: skip
        got = batch.step(pos, vel, obs, Inbox.empty(2))
        want = ref.step(_odo(), _perception(0.1 * k, (1,), rel[:1]), [])
        np.testing.assert_array_equal(got.desired_positions[0], want.desired_position)
    assert batch.dropped == ref.dropped == batch.estimator.gated == 1
