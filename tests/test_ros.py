"""shoal over ROS 1: the wire encodings, a node fed malformed messages, the node's parameter
errors, and software in the loop (``shoal ros launch``) against the in-process run.

The tests that need ROS start their own roscore on a free localhost port and stop it; they
are skipped, saying why, only where rospy cannot be imported. The parameter-error test needs
no ROS."""

from __future__ import annotations

import math
import os
import re
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import yaml

from shoal.boundary import Message, ProtocolEvent
from shoal.ros import wire
from shoal.sim.recording import read_table
from shoal.sim.scenario import load_scenario
from shoal.sim.simulate import run

ROOT = Path(__file__).resolve().parents[1]


def _ros():
    try:
        return wire.import_ros()
    except wire.RosUnavailable as err:
        pytest.skip(f"ROS 1 is not importable here: {err}")


def _env(**extra: str) -> dict[str, str]:
    """The environment of a child process: this tree's shoal first on the path."""
    env = {**os.environ, **extra}
    env["PYTHONPATH"] = os.pathsep.join(
        p for p in (str(ROOT / "src"), env.get("PYTHONPATH", "")) if p
    )
    return env


@pytest.fixture(scope="module")
def master():
    """A roscore of this module on a free localhost port: its URI."""
    _ros()
    from shoal.ros.world import roscore

    old = os.environ.pop("ROS_MASTER_URI", None)
    try:
        with roscore(lambda _s: None) as uri:
            os.environ["ROS_MASTER_URI"] = uri
            yield uri
    finally:
        os.environ.pop("ROS_MASTER_URI", None)
        if old is not None:
            os.environ["ROS_MASTER_URI"] = old


# -- the wire: what a node and the world exchange --------------------------------------------


def test_alarms_cross_the_wire_bit_for_bit_and_bad_ones_are_refused():
    ros = _ros()
    msgs = [
        Message(2, 1, 17.100000000000001, True, (0.1, -2.5, 3.0000000000000004)),
        Message(0, 0, 3.3, False),
    ]
    label, back = wire.read_alarms(wire.alarms_msg(ros, msgs, "alarms@17100000000"), 3)
    assert label == "alarms@17100000000" and back == msgs
    assert wire.read_alarms(wire.alarms_msg(ros, []), 3) == ("alarms", [])

    def bad(rows, n=3, k=None):
        m = wire.alarms_msg(ros, [Message(0, 0, 1.0, True)])
        m.data = list(rows)
        if k is not None:
            m.layout.dim[0].size = k
        with pytest.raises(wire.Malformed):
            wire.read_alarms(m, n)

    bad([0, 0, 1.0, 1, math.nan, math.nan])  # six values for one row of seven
    bad([0, 5, 1.0, 1, math.nan, math.nan, math.nan])  # origin 5 of 3 agents
    bad([0.5, 0, 1.0, 1, math.nan, math.nan, math.nan])  # not an id
    bad([0, 0, math.inf, 1, math.nan, math.nan, math.nan])  # timestamp
    bad([0, 0, 1.0, 0.5, math.nan, math.nan, math.nan])  # present neither 0 nor 1
    bad([0, 0, 1.0, 1, 1.0, math.nan, math.nan])  # half a position
    bad([0, 0, 1.0, 1, math.nan, math.nan, math.nan] * 2, k=3)  # three rows announced


def test_clouds_cross_the_wire_bit_for_bit_and_bad_ones_are_refused():
    ros = _ros()
    rng = np.random.default_rng(4)
    rel = rng.normal(size=(4, 3)) * 7
    cols = {"x": rel[:, 0], "y": rel[:, 1], "z": rel[:, 2], "id": np.array([3.0, 0, 7, 1])}
    got = wire.read_cloud(wire.cloud_msg(ros, 1_500_000_000, "uav0/base_link", cols),
                          ("x", "y", "z", "id"), 50.0)  # fmt: skip
    assert got.ns == 1_500_000_000
    for k, v in cols.items():
        np.testing.assert_array_equal(got.value[k], v)
    empty = wire.read_cloud(wire.cloud_msg(ros, 0, "f", {k: v[:0] for k, v in cols.items()}),
                            ("x", "y", "z", "id"), 50.0)  # fmt: skip
    assert len(empty.value["x"]) == 0
    with pytest.raises(wire.Malformed, match="max_range"):
        wire.read_cloud(wire.cloud_msg(ros, 0, "f", cols), ("x", "y", "z", "id"), 5.0)
    with pytest.raises(wire.Malformed, match="without the field"):
        wire.read_cloud(wire.cloud_msg(ros, 0, "f", {"x": rel[:, 0]}), ("x", "y", "z", "id"), 50)
    m = wire.cloud_msg(ros, 0, "f", cols)
    m.data = m.data[:-8]
    with pytest.raises(wire.Malformed, match="layout"):
        wire.read_cloud(m, ("x", "y", "z", "id"), 50.0)
    nan = dict(cols, y=np.array([0.0, math.nan, 0, 0]))
    with pytest.raises(wire.Malformed, match="non-finite"):
        wire.read_cloud(wire.cloud_msg(ros, 0, "f", nan), ("x", "y", "z", "id"), 50.0)
    events = [ProtocolEvent("stored", 2, 17.100000000000001)]
    st = wire.read_status(wire.status_msg(ros, 5, "uav1", 2, {"dropped": 4}, events))
    assert st.ns == 5 and st.value == (2, {"dropped": 4}, events)


def _fake_ros():
    """Just enough of rospy's message classes for the wire's encoders and a node's
    publish, where ROS is absent."""
    from types import SimpleNamespace as NS

    def odometry():
        def vec():
            return NS(x=0.0, y=0.0, z=0.0)

        return NS(header=NS(), pose=NS(pose=NS(position=vec(), orientation=NS(w=0.0))),
                  twist=NS(twist=NS(linear=vec())))  # fmt: skip

    return NS(
        Float64MultiArray=lambda: NS(layout=NS(dim=[]), data=[]),
        MultiArrayDimension=lambda label, size, stride: NS(label=label, size=size, stride=stride),
        KeyValue=lambda key, value: NS(key=key, value=value),
        DiagnosticArray=lambda: NS(header=NS()),
        DiagnosticStatus=NS,
        UInt8=int,
        PoseStamped=lambda: NS(header=NS(), pose=NS(position=NS(), orientation=NS())),
        PointCloud2=lambda: NS(header=NS()),
        PointField=lambda name, offset, datatype, count: NS(
            name=name, offset=offset, datatype=datatype, count=count
        ),
        Odometry=odometry,
        rospy=NS(Time=lambda secs, nsecs: NS(secs=secs, nsecs=nsecs), is_shutdown=lambda: False),
    )


@pytest.mark.parametrize("signal", [257.0, -255.0, 1.7, 1e12])
def test_a_node_drops_a_neighbour_whose_signal_is_no_signal_and_never_wraps_it(signal):
    from shoal.boundary import Mode
    from shoal.ros.node import NodeConfig, OnboardNode

    config = NodeConfig.model_validate({"n_agents": 3, "controller": {"channel": "implicit"}})
    fake = _fake_ros()

    def node_seeing(sig):
        node = OnboardNode(0, config, fake)
        node.on_odometry(wire.odometry_msg(fake, 0, "world", "uav0", [0, 0, 3], [0, 0, 0]))
        cols = {"x": [3.0, -3.0], "y": [0.0, 0.0], "z": [0.0, 0.0], "id": [1.0, 2.0],
                "signal": [sig, 0.0]}  # fmt: skip
        node.on_neighbors(wire.cloud_msg(fake, 0, "uav0", cols))
        return node, node.step(0, 0.0)

    node, out = node_seeing(1.0)  # neighbour 1 signals an alarm: the agent is Passive
    assert out.mode == Mode.PASSIVE and out.dropped == 0
    node, out = node_seeing(signal)  # 257 would wrap onto 1, 1.7 truncate to it
    assert out.mode == Mode.NORMAL and out.dropped == 1 == node.controller.dropped
    assert node.counters["dropped"] == 0  # the cloud itself was good: its row is dropped
    assert np.isfinite(out.desired_position).all()


def _fed_node(lockstep=False, **fields):
    """A node of agent 1 of 3 on the fake ROS, fed one odometry at t = 1 s."""
    from shoal.ros.node import NodeConfig, OnboardNode

    config = NodeConfig.model_validate({"n_agents": 3, "lockstep": lockstep, **fields})
    fake = _fake_ros()
    node = OnboardNode(1, config, fake)
    node.on_odometry(wire.odometry_msg(fake, 10**9, "world", "uav1", [0, 0, 3], [0, 0, 0]))
    return node, fake


@pytest.mark.parametrize("given", [("vx",), ("vx", "vz"), ("vy", "vz")])
def test_a_cloud_with_only_some_velocity_fields_is_dropped_and_counted(given):
    node, fake = _fed_node()
    cols = {"x": [3.0], "y": [0.0], "z": [0.0], "id": [2.0], **{v: [5.0] for v in given}}
    with pytest.raises(wire.Malformed, match="velocities come as all of vx, vy, vz or none"):
        wire.read_cloud(wire.cloud_msg(fake, 0, "f", cols), ("x", "y", "z", "id"), 50.0)
    node.on_neighbors(wire.cloud_msg(fake, 10**9, "uav1", cols))
    assert node.counters["dropped"] == 1 and node.neighbors is None
    whole = dict(cols, vx=[5.0], vy=[0.0], vz=[0.0])
    node.on_neighbors(wire.cloud_msg(fake, 10**9, "uav1", whole))  # all three: used
    out = node.step(10**9, 1.0)
    assert node.counters["dropped"] == 1 and out.dropped == 0
    assert out.terms["alignment"][0] > 0  # the neighbour's 5 m/s along x reached alignment


def test_a_node_counts_alarms_that_spoof_its_id_and_drops_its_own_echoes():
    node, fake = _fed_node()
    out = node.step(10**9, 1.0)
    assert out.messages  # its heartbeat: a clear of its own
    node.publish({k: SimpleNamespace(publish=lambda _m: None)
                  for k in ("alarm_out", "status", "mode", "reference")}, 10**9, out)  # fmt: skip
    node.on_alarms(wire.alarms_msg(fake, list(out.messages)))  # its echo
    assert node.counters["spoofed"] == 0 and node.inbox == [("alarms", [])]
    forged = Message(1, 1, 0.5, True)  # its id as sender, never sent by it
    node.on_alarms(wire.alarms_msg(fake, [forged, Message(0, 0, 0.9, True)]))
    assert node.counters["spoofed"] == 1
    assert node.inbox[-1] == ("alarms", [Message(0, 0, 0.9, True)])  # the others stay


def test_a_lock_step_node_drops_batches_labelled_beyond_its_horizon():
    node, fake = _fed_node(lockstep=True, inbox_horizon=10, input_timeout=0.01)
    step = 10**8  # the control period, 0.1 s

    def batch(k):
        return wire.alarms_msg(fake, [Message(0, 0, 1.0, True)], f"alarms@{10**9 + k * step}")

    node.on_alarms(batch(10))  # ten steps after the odometry: kept
    node.on_alarms(batch(11))  # beyond the horizon
    node.on_alarms(wire.alarms_msg(fake, [], f"alarms@{10**30}"))
    assert node.counters["inbox_dropped"] == 2 and len(node.inbox) == 1
    node.take_inputs(10**9 + 5 * step)  # a tick (its inputs not there: timed out) moves it on
    assert node.counters["input_timeouts"] == 1
    node.on_alarms(batch(15))
    assert node.counters["inbox_dropped"] == 2 and len(node.inbox) == 2
    for k in range(6, 15):  # at most inbox_horizon batches wait
        node.on_alarms(batch(k))
    assert len(node.inbox) == 10 and node.counters["inbox_dropped"] == 1 + 2


def test_the_world_drops_outbox_messages_whose_sender_is_not_the_node():
    import threading

    from shoal.ros.world import RosWorld, _Answers

    world = RosWorld.__new__(RosWorld)  # its callbacks only: no ROS graph
    world.n, world.cv, world._clock_ns, world.log = 3, threading.Condition(), None, lambda _s: 0
    world.answers = [_Answers() for _ in range(3)]
    world.counters = {"dropped": 0, "wrong_sender": 0}
    fake = _fake_ros()
    sent = [Message(2, 0, 1.0, True), Message(0, 0, 1.0, True), Message(2, 2, 1.0, False)]
    world._on_outbox(wire.alarms_msg(fake, sent, "alarms@100"), 2)
    assert world.counters == {"dropped": 0, "wrong_sender": 1}
    assert world.answers[2].outbox[100] == [sent[0], sent[2]]


# -- a node fed malformed and out-of-range messages -------------------------------------------


def test_a_node_drops_malformed_messages_counts_them_and_keeps_running(master, tmp_path):
    ros = _ros()
    rospy = ros.rospy
    # the file and the parameter server together: max_range and n_agents come from the
    # server (the out-of-range cloud and the alarm naming origin 9 are dropped only so)
    params = tmp_path / "node.yaml"
    params.write_text(yaml.safe_dump({"controller": {"control_period": 0.1}}))
    rospy.init_node("shoal_test", anonymous=True, disable_signals=True)
    rospy.set_param("/uav1/shoal_controller/max_range", 100.0)
    rospy.set_param("/uav1/shoal_controller/n_agents", 3)
    node = subprocess.Popen(
        [sys.executable, "-m", "shoal.cli", "ros", "node", "--id", "1", "--params", str(params)],
        env=_env(ROS_MASTER_URI=master, ROS_NAMESPACE="/uav1", ROS_IP="127.0.0.1"),
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, start_new_session=True,
    )  # fmt: skip
    try:
        statuses: list = []
        refs: list = []
        rospy.Subscriber("/uav1/shoal/status", ros.DiagnosticArray,
                         lambda m: statuses.append(wire.read_status(m)))  # fmt: skip
        rospy.Subscriber("/uav1/reference", ros.PoseStamped, refs.append)
        odo = rospy.Publisher("/uav1/odometry", ros.Odometry, queue_size=10)
        nb = rospy.Publisher("/uav1/uvdar/neighbors", ros.PointCloud2, queue_size=10)
        alarm = rospy.Publisher("/swarm/alarm", ros.Float64MultiArray, queue_size=10)

        def wait(what, cond, timeout=60.0):
            end = time.monotonic() + timeout
            while not cond():
                assert node.poll() is None, node.stdout.read().decode()
                assert time.monotonic() < end, f"timed out waiting for {what}"
                time.sleep(0.05)

        wait("the node", lambda: odo.get_num_connections() and nb.get_num_connections()
             and alarm.get_num_connections())  # fmt: skip
        now = wire.ns_of(rospy.get_rostime())
        odo.publish(wire.odometry_msg(ros, now, "world", "uav1", [1.0, 2.0, 3.0], [0, 0, 0]))
        wait("a first reference", lambda: len(refs) > 0)
        p = refs[-1].pose.position
        assert (p.x, p.y, p.z) == pytest.approx((1.0, 2.0, 3.0), abs=0.5)
        far = {"x": [500.0], "y": [0.0], "z": [0.0], "id": [0.0]}
        nb.publish(wire.cloud_msg(ros, now, "uav1", far))  # out of range (max_range 100 m)
        broken = wire.cloud_msg(ros, now, "uav1", {"x": [1.0], "y": [0.0], "z": [0.0],
                                                    "id": [0.0]})  # fmt: skip
        broken.data = broken.data[:5]
        nb.publish(broken)  # malformed layout
        bad = wire.alarms_msg(ros, [Message(0, 0, 1.0, True)])
        bad.data = bad.data[:3]
        alarm.publish(bad)  # malformed
        alarm.publish(wire.alarms_msg(ros, [Message(0, 9, 1.0, True)]))  # origin 9 of 3
        nan = wire.odometry_msg(ros, now, "world", "uav1", [math.nan, 0, 0], [0, 0, 0])
        odo.publish(nan)  # non-finite
        wait(f"five drops ({statuses[-1].value[1] if statuses else None})",
             lambda: statuses and statuses[-1].value[1]["dropped"] == 5)  # fmt: skip
        ticks = statuses[-1].value[1]["ticks"]
        # ... and it keeps running, on the last good inputs, and takes a good alarm
        alarm.publish(wire.alarms_msg(ros, [Message(0, 0, now / 1e9, True)]))
        wait("more ticks", lambda: statuses[-1].value[1]["ticks"] >= ticks + 5)
        assert statuses[-1].value[1]["dropped"] == 5
        assert node.poll() is None
        kinds = {e.kind for s in statuses for e in s.value[2]}
        assert "stored" in kinds  # the good alarm reached the protocol: an origin stored
        assert all(np.isfinite([r.pose.position.x for r in refs]))
    finally:
        node.terminate()
        out = node.communicate(timeout=30)[0].decode()
        rospy.delete_param("/uav1/shoal_controller")
    assert out.count("dropped a malformed") == 5, out


def test_node_parameter_errors_are_one_line(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump({"params": {"neighbor_radius": -1.0}}))
    res = subprocess.run(
        [sys.executable, "-m", "shoal.cli", "ros", "node", "--id", "0", "--params", str(bad)],
        env=_env(), capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert res.returncode == 2, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "neighbor_radius" in lines[0], res.stderr
    bad.write_text(yaml.safe_dump({"lockstep": True, "input_timeout": 0}))
    res = subprocess.run(
        [sys.executable, "-m", "shoal.cli", "ros", "node", "--id", "0", "--params", str(bad)],
        env=_env(), capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert res.returncode == 2 and "input_timeout" in res.stderr, res.stderr


@pytest.mark.parametrize(
    ("agent", "doc", "line"),
    [
        ("3", {"n_agents": 3},
         "error: --id 3 is not an agent of a swarm of 3 (an integer in [0, 3))"),
        ("2147483648", {}, "error: --id 2147483648 is not an agent of a swarm (an integer in "
                           "[0, 2147483648))"),
    ],
)  # fmt: skip
def test_a_node_outside_the_swarm_is_refused_in_one_line(tmp_path, agent, doc, line):
    params = tmp_path / "node.yaml"
    params.write_text(yaml.safe_dump(doc))
    res = subprocess.run(
        [sys.executable, "-m", "shoal.cli", "ros", "node", "--id", agent, "--params", str(params)],
        env=_env(ROS_MASTER_URI="http://127.0.0.1:9"), capture_output=True, text=True,
        timeout=120,
    )  # fmt: skip
    assert res.returncode == 2, res.stderr
    assert res.stderr.strip().splitlines() == [line]


def test_node_parameter_errors_from_the_parameter_server_are_one_line(master, tmp_path):
    ros = _ros()
    ros.rospy.init_node("shoal_test", anonymous=True, disable_signals=True)
    ros.rospy.set_param("/uav2/shoal_controller/input_timeout", -1.0)
    try:
        res = subprocess.run(
            [sys.executable, "-m", "shoal.cli", "ros", "node", "--id", "2"],
            env=_env(ROS_MASTER_URI=master, ROS_NAMESPACE="/uav2", ROS_IP="127.0.0.1"),
            capture_output=True, text=True, timeout=120,
        )  # fmt: skip
    finally:
        ros.rospy.delete_param("/uav2/shoal_controller")
    assert res.returncode == 2, res.stdout + res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "input_timeout" in lines[0], res.stderr


def test_scenarios_ros_cannot_carry_are_refused_in_one_line(tmp_path):
    _ros()
    res = subprocess.run(
        [sys.executable, "-m", "shoal.cli", "ros", "launch", "evasion", "--set",
         "sensing.gnss={}", "--out", str(tmp_path / "x")],
        env=_env(), capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert res.returncode == 2, res.stdout + res.stderr
    assert "sensing.gnss" in res.stderr and len(res.stderr.strip().splitlines()) == 1


@pytest.mark.slow  # over 10 s on a quiet machine
def test_world_runs_against_nodes_started_by_hand(master, tmp_path):
    """``shoal ros world`` with three ``shoal ros node`` processes started as docs/ros.md
    says (namespace /uav<j>, the lock-step parameters): the in-process run's tables."""
    _ros()
    from shoal.ros.world import node_config_for

    sc = load_scenario("evasion", ["duration=3"])
    params = tmp_path / "node.yaml"
    params.write_text(yaml.safe_dump(node_config_for(sc, 3)))
    doc = yaml.safe_load(params.read_text())
    assert doc["lockstep"] is True and doc["n_agents"] == 3
    assert doc["topics"] == {"alarm_in": "radio/inbox", "alarm_out": "radio/outbox"}
    world = subprocess.Popen(
        [sys.executable, "-m", "shoal.cli", "ros", "world", "evasion", "--duration", "3",
         "--out", str(tmp_path / "sitl")],
        env=_env(ROS_MASTER_URI=master), stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
        text=True,
    )  # fmt: skip
    head = []
    for line in world.stdout:  # the world has set /use_sim_time: the nodes may start
        head.append(line)
        if "waiting for the nodes" in line:
            break
    nodes = [
        subprocess.Popen(
            [
                sys.executable,
                "-m",
                "shoal.cli",
                "ros",
                "node",
                "--id",
                str(j),
                "--params",
                str(params),
            ],
            env=_env(ROS_MASTER_URI=master, ROS_NAMESPACE=f"/uav{j}"),
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            start_new_session=True,
        )
        for j in range(3)
    ]
    try:
        out = "".join(head) + world.communicate(timeout=240)[0]
    finally:
        for p in nodes:
            p.terminate()
            p.wait(30)
        if world.poll() is None:
            world.kill()
    assert world.returncode == 0, out
    inproc = run(sc, tmp_path / "in-process")
    a, b = read_table(tmp_path / "sitl", "agents"), read_table(tmp_path / "in-process", "agents")
    assert a.equals(b)  # no NaN in the agents table
    assert inproc.metrics["steps_run"] == 30


# -- software in the loop -----------------------------------------------------------------------


@pytest.mark.slow  # over 10 s on a quiet machine
def test_sitl_launch_decides_as_the_in_process_run(tmp_path):
    """3 nodes + the world over a roscore of the launcher's own: the run folder's tables
    equal the in-process run's; the roscore it started is gone afterwards."""
    _ros()
    from shoal.ros.world import master_running

    overrides = ["duration=14", "interferers.0.start=[-22.0, 1.0, 3.0]"]
    inproc = run(load_scenario("evasion", overrides), tmp_path / "in-process")
    env = _env()
    env.pop("ROS_MASTER_URI", None)
    res = subprocess.run(
        [sys.executable, "-m", "shoal.cli", "ros", "launch", "evasion", "--duration", "14",
         "--set", "interferers.0.start=[-22.0, 1.0, 3.0]", "--out", str(tmp_path / "sitl")],
        env=env, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert res.returncode == 0, res.stdout + res.stderr
    uri = re.search(r"started roscore at (\S+)", res.stdout + res.stderr)
    assert uri is not None, res.stdout
    assert not master_running(uri.group(1))  # stopped on the way out
    sitl = tmp_path / "sitl"
    assert {p.name for p in (tmp_path / "in-process").iterdir()} <= {p.name for p in sitl.iterdir()}
    for name in ("agents", "interferers", "events", "timeseries"):
        a, b = read_table(sitl, name), read_table(tmp_path / "in-process", name)
        assert a.schema.equals(b.schema) and a.num_rows == b.num_rows > 0, name
        for c in a.column_names:
            x, y = (t.column(c).to_numpy(zero_copy_only=False) for t in (a, b))
            assert np.array_equal(x, y, equal_nan=x.dtype.kind == "f"), (name, c)
    import json

    doc = json.loads((sitl / "ros.json").read_text())
    assert doc["steps"] == 140 and doc["reference_timeouts"] == 0 and doc["dropped"] == 0
    metrics = json.loads((sitl / "metrics.json").read_text())
    assert metrics["status"] == "complete"
    assert metrics["metrics"]["t_ed"] == inproc.metrics["t_ed"]
    assert inproc.metrics["t_d"] is not None and not math.isnan(inproc.metrics["t_d"])
    assert (read_table(sitl, "agents").column("mode").to_numpy() > 0).any()


@pytest.mark.slow  # over 10 s on a quiet machine
def test_launch_stops_what_it_started_on_ctrl_c(tmp_path):
    """SIGINT mid-run: exit 130, the run folder says interrupted, and the roscore and the
    node processes the launcher started are gone."""
    _ros()
    import json
    import signal

    from shoal.ros.world import master_running

    env = _env()
    env.pop("ROS_MASTER_URI", None)
    proc = subprocess.Popen(
        [sys.executable, "-m", "shoal.cli", "ros", "launch", "evasion", "--duration", "600",
         "--out", str(tmp_path / "sitl")],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    lines: list[str] = []
    try:
        for line in proc.stdout:
            lines.append(line)
            if "running" in line:
                break
        # some steps into the run: a step recorded (progress.json comes after one), then a
        # second more; a fixed second alone can pass before the first step on a loaded machine
        deadline = time.monotonic() + 60
        while not (tmp_path / "sitl" / "progress.json").exists() and time.monotonic() < deadline:
            time.sleep(0.01)
        time.sleep(1.0)
        proc.send_signal(signal.SIGINT)
        rest = proc.communicate(timeout=60)[0]
    finally:
        if proc.poll() is None:
            proc.kill()
    out = "".join(lines) + rest
    assert proc.returncode == 130, out
    uri = re.search(r"started roscore at (\S+)", out).group(1)
    pids = [int(p) for p in re.search(r"pids ([\d, ]+)\)", out).group(1).split(", ")]
    assert not master_running(uri)
    for pid in pids:
        with pytest.raises(ProcessLookupError):
            os.kill(pid, 0)
    doc = json.loads((tmp_path / "sitl" / "metrics.json").read_text())
    assert doc["status"] == "interrupted" and 0 < doc["steps_run"] < 6000
