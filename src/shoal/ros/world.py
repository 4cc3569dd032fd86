"""shoal's simulator as a ROS 1 world, software in the loop (``shoal ros world``), and the
launcher of a whole SITL run (``shoal ros launch``).

The world is :func:`shoal.sim.simulate.run` with one remote controller per UAV
(:class:`RemoteController`): the decide phase of each control step, for UAV ``j`` at time
``t``, publishes ``/clock`` (``t``, once per step), the UAV's odometry, its perception (with
the scenario's sensor errors: the world's :class:`~shoal.world.sensors.Sensing` made it) and the
batch of radio messages the scenario's radio model delivers to it now, then waits for the
node's outputs stamped ``t``: its alarm batch, its status (mode and protocol events) and its
reference. The sense, radio, act and record phases are the in-process simulator's own, so
the run folder is the one ``shoal run`` writes (plus ``ros.json``: the world's counters).

Lock-step: the world advances a control step only when every node answered that step, or
after ``reference_timeout`` wall seconds; a UAV whose node did not answer holds its last
reference and mode and sends nothing, and the step is counted (``reference_timeouts``). With
no timeout the SITL run decides exactly as the in-process run (the same inputs reach the
same controller code, floats carried bit for bit), so their tables are equal; each timeout
is one UAV's step decided differently (docs/ros.md, "Tolerance"). A message in a node's
outbox whose sender is not that node is dropped and counted (``wrong_sender``).

==================================  ==================================  ==================
topic                               type                                direction (world)
==================================  ==================================  ==================
``/clock``                          ``rosgraph_msgs/Clock``             out
``/uav<j>/odometry``                ``nav_msgs/Odometry``               out
``/uav<j>/uvdar/neighbors``         ``sensor_msgs/PointCloud2``         out
``/uav<j>/uvdar/interferers``       ``sensor_msgs/PointCloud2``         out
``/uav<j>/radio/inbox``             ``std_msgs/Float64MultiArray``      out (the radio)
``/uav<j>/radio/outbox``            ``std_msgs/Float64MultiArray``      in (to the radio)
``/uav<j>/shoal/status``            ``diagnostic_msgs/DiagnosticArray`` in
``/uav<j>/reference``               ``geometry_msgs/PoseStamped``       in
==================================  ==================================  ==================
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time as _wall
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from shoal.boundary import Message, Mode, ProtocolEvent
from shoal.onboard.controller import ControllerConfig, SwarmController
from shoal.onboard.params import ParamsError, SwarmParams
from shoal.ros import wire

__all__ = [
    "RemoteController",
    "RemoteOutput",
    "RosWorld",
    "free_port",
    "launch",
    "node_config_for",
    "run_world",
]

WORLD_FRAME = "world"


@dataclass(frozen=True)
class RemoteOutput:
    """What a node answered for one step (the fields :class:`~shoal.sim.engines.PerAgentOnboard`
    reads)."""

    desired_position: np.ndarray
    mode: Mode
    messages: tuple[Message, ...]
    events: tuple[ProtocolEvent, ...] = ()


@dataclass
class _Answers:
    """A node's outputs, keyed by their stamp (ns)."""

    reference: dict[int, np.ndarray] = field(default_factory=dict)
    outbox: dict[int, list[Message]] = field(default_factory=dict)
    status: dict[int, tuple[int, dict, list]] = field(default_factory=dict)

    def complete(self, ns: int) -> bool:
        return ns in self.reference and ns in self.outbox and ns in self.status

    def forget_before(self, ns: int) -> None:
        for d in (self.reference, self.outbox, self.status):
            for k in [k for k in d if k < ns]:
                del d[k]


def _ns(t: float) -> int:
    return round(float(t) * 1e9)


class RosWorld:
    """The world's side of the ROS graph for ``n`` UAVs: ``rospy.init_node('shoal_world')``,
    the publishers and subscribers of the module docstring, ``/use_sim_time`` set."""

    def __init__(
        self,
        n: int,
        reference_timeout: float = 5.0,
        log: Callable[[str], None] | None = None,
    ) -> None:
        self.ros = ros = wire.import_ros()
        rospy = ros.rospy
        self.n = n
        self.reference_timeout = reference_timeout
        self.log = log or (lambda _s: None)
        rospy.init_node("shoal_world", anonymous=False, disable_signals=True)
        rospy.set_param("/use_sim_time", True)
        self.cv = threading.Condition()
        self.answers = [_Answers() for _ in range(n)]
        self.counters = {
            "steps": 0, "reference_timeouts": 0, "late": 0, "dropped": 0, "wrong_sender": 0,
        }  # fmt: skip
        self.clock_pub = rospy.Publisher("/clock", ros.Clock, queue_size=10)
        self.pubs: list[dict[str, Any]] = []
        self.subs: list[Any] = []
        for j in range(n):
            p = f"/uav{j}/"
            self.pubs.append({
                "odometry": rospy.Publisher(p + "odometry", ros.Odometry, queue_size=100),
                "neighbors": rospy.Publisher(p + "uvdar/neighbors", ros.PointCloud2,
                                             queue_size=100),
                "interferers": rospy.Publisher(p + "uvdar/interferers", ros.PointCloud2,
                                               queue_size=100),
                "inbox": rospy.Publisher(p + "radio/inbox", ros.Float64MultiArray,
                                         queue_size=100),
            })  # fmt: skip
            self.subs += [
                rospy.Subscriber(p + "reference", ros.PoseStamped, self._on_reference,
                                 callback_args=j, tcp_nodelay=True),
                rospy.Subscriber(p + "radio/outbox", ros.Float64MultiArray, self._on_outbox,
                                 callback_args=j, tcp_nodelay=True),
                rospy.Subscriber(p + "shoal/status", ros.DiagnosticArray, self._on_status,
                                 callback_args=j, tcp_nodelay=True),
            ]  # fmt: skip
        self._clock_ns: int | None = None
        self.factory_calls = 0
        #: called when a node is late; may raise (a node process that exited)
        self.alive: Callable[[], None] | None = None
        #: the last counters each node reported (ticks, dropped, input_timeouts)
        self.node_counters: list[dict[str, int]] = [{} for _ in range(n)]

    # -- the nodes' answers ---------------------------------------------------------------
    def _drop(self, j: int, what: str, err: Exception) -> None:
        with self.cv:
            self.counters["dropped"] += 1
        self.log(f"world: dropped a malformed {what} from uav{j} ({err})")

    def _put(self, j: int, kind: str, ns: int, value: Any) -> None:
        with self.cv:
            if self._clock_ns is not None and ns < self._clock_ns:
                self.counters["late"] += 1
                return
            getattr(self.answers[j], kind)[ns] = value
            self.cv.notify_all()

    def _on_reference(self, msg, j: int) -> None:
        p = msg.pose.position
        ref = np.array([p.x, p.y, p.z], dtype=float)
        if not np.all(np.isfinite(ref)):
            self._drop(j, "reference", ValueError(f"non-finite {ref}"))
            return
        self._put(j, "reference", wire.ns_of(msg.header.stamp), ref)

    def _on_outbox(self, msg, j: int) -> None:
        try:
            label, messages = wire.read_alarms(msg, self.n)
            if not label.startswith("alarms@"):
                raise wire.Malformed(f"an outbox batch labelled {label!r}, not alarms@<ns>")
            ns = int(label[7:])
        except (wire.Malformed, ValueError) as err:
            self._drop(j, "alarm batch", err)
            return
        forged = [m for m in messages if m.sender != j]
        if forged:  # a node sends as itself (it forwards others' alarms with itself as sender)
            with self.cv:
                self.counters["wrong_sender"] += len(forged)
            senders = sorted({m.sender for m in forged})
            self.log(f"world: dropped {len(forged)} message(s) from uav{j}'s outbox that give "
                     f"another sender ({', '.join(map(str, senders[:5]))})")  # fmt: skip
            messages = [m for m in messages if m.sender == j]
        self._put(j, "outbox", ns, messages)

    def _on_status(self, msg, j: int) -> None:
        try:
            st = wire.read_status(msg)
        except wire.Malformed as err:
            self._drop(j, "status", err)
            return
        self._put(j, "status", st.ns, st.value)

    # -- start-up -------------------------------------------------------------------------
    def wait_for_nodes(self, timeout: float, alive: Callable[[], None] | None = None) -> None:
        """Block until every node is connected both ways (``timeout`` wall s at most;
        ``alive`` is called meanwhile and may raise, e.g. when a node process died)."""
        deadline = _wall.monotonic() + timeout
        while True:
            missing = [
                j for j in range(self.n)
                if any(p.get_num_connections() == 0 for p in self.pubs[j].values())
                or any(s.get_num_connections() == 0 for s in self.subs[3 * j : 3 * j + 3])
            ]  # fmt: skip
            if not missing and self.clock_pub.get_num_connections() >= self.n:
                return
            if alive is not None:
                alive()
            if _wall.monotonic() > deadline:
                raise RuntimeError(
                    f"the nodes of uav {', '.join(map(str, missing)) or '(clock)'} did not "
                    f"connect within {timeout:g} s"
                )
            _wall.sleep(0.1)

    # -- the decide phase, one UAV --------------------------------------------------------
    def factory(self, scenario) -> Callable[[int, SwarmParams, ControllerConfig], Any]:
        """The controller factory for :func:`shoal.sim.simulate.run`: in-process controllers for
        a settle phase (the simulator restarts the onboard state after it), remote ones
        afterwards."""
        settling = scenario.swarm.settle > 0

        def make(agent_id: int, params: SwarmParams, config: ControllerConfig):
            self.factory_calls += 1
            if settling and self.factory_calls <= self.n:
                return SwarmController(agent_id, params, config, n_agents=self.n)
            return RemoteController(self, agent_id)

        make.__qualname__ = "shoal.ros.RemoteController"
        return make

    def exchange(self, j: int, odometry, perception, inbox: list[Message]) -> RemoteOutput | None:
        """Publish UAV ``j``'s inputs for ``perception.time`` and wait for its answer; None
        when it did not come within ``reference_timeout``."""
        ros = self.ros
        ns = _ns(perception.time)
        with self.cv:
            new_step = self._clock_ns != ns
            self._clock_ns = ns
        if new_step:
            for a in self.answers:
                with self.cv:
                    a.forget_before(ns)
            clock = ros.Clock()
            clock.clock = wire.time_of(ros, ns)
            self.clock_pub.publish(clock)
            self.counters["steps"] += 1
        pubs = self.pubs[j]
        child = f"uav{j}/base_link"
        pubs["inbox"].publish(wire.alarms_msg(ros, list(inbox), f"alarms@{ns}"))
        pubs["odometry"].publish(
            wire.odometry_msg(ros, ns, WORLD_FRAME, child, odometry.position, odometry.velocity)
        )
        rel = np.asarray(perception.neighbor_positions, dtype=float).reshape(-1, 3)
        cols = {"x": rel[:, 0], "y": rel[:, 1], "z": rel[:, 2],
                "id": np.asarray(perception.neighbor_ids, dtype=float)}  # fmt: skip
        if perception.neighbor_velocities is not None:
            v = np.asarray(perception.neighbor_velocities, dtype=float).reshape(-1, 3)
            cols.update(vx=v[:, 0], vy=v[:, 1], vz=v[:, 2])
        if perception.neighbor_signals is not None:
            cols["signal"] = np.asarray(perception.neighbor_signals, dtype=float)
        pubs["neighbors"].publish(wire.cloud_msg(ros, ns, child, cols))
        it = np.asarray(perception.interferer_positions, dtype=float).reshape(-1, 3)
        icols = {"x": it[:, 0], "y": it[:, 1], "z": it[:, 2],
                 "id": np.arange(len(it), dtype=float)}  # fmt: skip
        pubs["interferers"].publish(wire.cloud_msg(ros, ns, child, icols))
        answers = self.answers[j]
        deadline = _wall.monotonic() + self.reference_timeout
        with self.cv:
            while not answers.complete(ns):
                left = deadline - _wall.monotonic()
                if left <= 0:
                    if self.alive is not None:
                        self.alive()
                    self.counters["reference_timeouts"] += 1
                    self.log(f"world: uav{j} did not answer step t = {perception.time:.3f} s")
                    return None
                self.cv.wait(min(left, 0.5))
            ref = answers.reference.pop(ns)
            messages = answers.outbox.pop(ns)
            mode, counters, events = answers.status.pop(ns)
            self.node_counters[j] = counters
        return RemoteOutput(ref, Mode(mode), tuple(messages), tuple(events))


class RemoteController:
    """One UAV's controller, run by its node over ROS (the simulator steps it like any
    controller object). A step its node does not answer holds the last reference (at first:
    the UAV's position) and mode, and sends nothing."""

    def __init__(self, world: RosWorld, agent_id: int) -> None:
        self.world = world
        self.agent_id = agent_id
        self.last: RemoteOutput | None = None

    def step(self, odometry, perception, inbox):
        out = self.world.exchange(self.agent_id, odometry, perception, inbox)
        if out is None:
            held = self.last
            return RemoteOutput(
                held.desired_position if held is not None else np.array(odometry.position),
                held.mode if held is not None else Mode.NORMAL,
                (),
            )
        self.last = out
        return out


def _refuse_unsupported(scenario) -> None:
    if scenario.sensing.gnss is not None:
        raise ParamsError(
            "sensing.gnss: the GNSS-like fix is not carried over ROS; run this scenario "
            "in-process (shoal run) or set sensing.gnss=null"
        )


def run_world(
    scenario,
    out_dir: str | Path | None,
    *,
    reference_timeout: float = 5.0,
    startup_timeout: float = 120.0,
    log: Callable[[str], None] | None = None,
    world: RosWorld | None = None,
    alive: Callable[[], None] | None = None,
):
    """Run ``scenario`` as the ROS world (the nodes run elsewhere: ``shoal ros node`` or
    :func:`launch`); write the run folder to ``out_dir`` and ``ros.json`` there. Returns the
    :class:`~shoal.sim.simulate.RunResult`."""
    from shoal.sim.simulate import run

    _refuse_unsupported(scenario)
    n = _swarm_size(scenario)
    say = log or (lambda _s: None)
    if world is None:
        world = RosWorld(n, reference_timeout=reference_timeout, log=say)
    say(f"world: waiting for the nodes of {n} UAVs")
    world.alive = alive
    world.wait_for_nodes(startup_timeout, alive)
    say("world: every node is connected; running")
    try:
        result = run(scenario, out_dir, controller=world.factory(scenario))
    finally:
        if out_dir is not None and Path(out_dir).is_dir():
            doc = {
                "nodes": n, "reference_timeout_s": reference_timeout, **world.counters,
                "node_counters": {f"uav{j}": c for j, c in enumerate(world.node_counters)},
            }  # fmt: skip
            (Path(out_dir) / "ros.json").write_text(json.dumps(doc, indent=2) + "\n")
    return result, dict(world.counters)


def _swarm_size(scenario) -> int:
    return int(scenario.swarm.count)


def node_config_for(scenario, n: int) -> dict[str, Any]:
    """The node parameter document of a SITL run of ``scenario`` (every UAV the same)."""
    return {
        "n_agents": n,
        "params": scenario.params.model_dump(mode="json"),
        "controller": scenario.controller.model_dump(mode="json"),
        "lockstep": True,
        "topics": {"alarm_in": "radio/inbox", "alarm_out": "radio/outbox"},
    }


def free_port() -> int:
    """A TCP port free on localhost now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def master_running(uri: str | None) -> bool:
    """Does a ROS master answer at ``uri``?"""
    if not uri:
        return False
    import xmlrpc.client

    try:
        with xmlrpc.client.ServerProxy(uri) as proxy:
            socket.setdefaulttimeout(2.0)
            code, _, _ = proxy.getPid("/shoal_probe")
            return code == 1
    except (OSError, xmlrpc.client.Error):
        return False
    finally:
        socket.setdefaulttimeout(None)


def _stop(procs: list[subprocess.Popen], grace: float = 10.0) -> None:
    """SIGINT each process group we started, then SIGKILL what is left after ``grace``."""
    for p in procs:
        if p.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(p.pid, signal.SIGINT)
    deadline = _wall.monotonic() + grace
    for p in procs:
        try:
            p.wait(max(0.1, deadline - _wall.monotonic()))
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(p.pid, signal.SIGKILL)
            p.wait()


@contextlib.contextmanager
def roscore(log: Callable[[str], None]) -> Iterator[str]:
    """The ROS master to use: ``ROS_MASTER_URI``'s if one answers there, else a ``roscore``
    started on a free localhost port (and stopped on exit). Yields its URI."""
    uri = os.environ.get("ROS_MASTER_URI")
    if master_running(uri):
        log(f"using the ROS master at {uri}")
        yield str(uri)
        return
    port = free_port()
    uri = f"http://127.0.0.1:{port}"
    env = {**os.environ, "ROS_MASTER_URI": uri, "ROS_IP": "127.0.0.1"}
    env.pop("ROS_HOSTNAME", None)
    proc = subprocess.Popen(
        ["roscore", "-p", str(port)], env=env, start_new_session=True,
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
    )  # fmt: skip
    try:
        deadline = _wall.monotonic() + 30.0
        while not master_running(uri):
            if proc.poll() is not None:
                err = proc.stderr.read().decode(errors="replace") if proc.stderr else ""
                raise RuntimeError(f"roscore exited ({proc.returncode}): {err.strip()[-300:]}")
            if _wall.monotonic() > deadline:
                raise RuntimeError("roscore did not answer within 30 s")
            _wall.sleep(0.1)
        log(f"started roscore at {uri}")
        yield uri
    finally:
        _stop([proc])


def node_command(agent_id: int, params_file: str) -> list[str]:
    """The command line of UAV ``agent_id``'s node process (this interpreter)."""
    return [sys.executable, "-m", "shoal.cli", "ros", "node", "--id", str(agent_id),
            "--params", params_file]  # fmt: skip


def launch(
    scenario,
    out_dir: str | Path,
    *,
    reference_timeout: float = 5.0,
    startup_timeout: float = 120.0,
    log: Callable[[str], None] | None = None,
):
    """A whole SITL run: the ROS master (:func:`roscore`), the world (in this process) and
    one node process per UAV (namespace ``/uav<j>``, :func:`node_config_for`); everything
    started here is stopped on return, error or Ctrl-C. Returns the world's result and
    counters (:func:`run_world`)."""
    say = log or (lambda _s: None)
    _refuse_unsupported(scenario)
    n = _swarm_size(scenario)
    out = Path(out_dir)
    nodes: list[subprocess.Popen] = []
    with roscore(say) as uri, tempfile.TemporaryDirectory(prefix="shoal-ros-") as tmp:
        os.environ["ROS_MASTER_URI"] = uri
        params_file = str(Path(tmp) / "node.yaml")
        Path(params_file).write_text(yaml.safe_dump(node_config_for(scenario, n)))
        world = RosWorld(n, reference_timeout=reference_timeout, log=say)
        logs = []
        try:
            for j in range(n):
                env = {**os.environ, "ROS_NAMESPACE": f"/uav{j}", "ROS_MASTER_URI": uri}
                env.setdefault("ROS_IP", "127.0.0.1")
                fh = open(Path(tmp) / f"uav{j}.log", "w+b")
                logs.append(fh)
                nodes.append(subprocess.Popen(
                    node_command(j, params_file), env=env, start_new_session=True,
                    stdout=fh, stderr=subprocess.STDOUT,
                ))  # fmt: skip
            say(f"started {n} node processes (pids {', '.join(str(p.pid) for p in nodes)})")

            def alive() -> None:
                for j, p in enumerate(nodes):
                    if p.poll() is not None:
                        logs[j].seek(0)
                        tail = logs[j].read().decode(errors="replace").strip().splitlines()
                        raise RuntimeError(
                            f"the node of uav{j} exited ({p.returncode}): "
                            f"{tail[-1] if tail else 'no output'}"
                        )

            return run_world(
                scenario, out, reference_timeout=reference_timeout,
                startup_timeout=startup_timeout, log=say, world=world, alive=alive,
            )  # fmt: skip
        finally:
            _stop(nodes)
            world.ros.rospy.signal_shutdown("the run is over")
            for fh in logs:
                fh.close()
