"""One UAV's onboard controller as a ROS 1 node (``shoal ros node --id K``).

The node runs :class:`~shoal.onboard.controller.SwarmController` for agent ``K`` at the configured
rate (``controller.control_period``) on ROS time, so ``/use_sim_time`` works. Each tick it
takes its latest odometry, neighbour and interferer measurements and the alarms received
since the last tick, steps the controller, and publishes (relative names resolve in the
node's namespace, e.g. ``/uav0``):

==========================  ==================================  =============================
topic (config field)        type                                what
==========================  ==================================  =============================
``odometry`` in             ``nav_msgs/Odometry``               own position, velocity
``uvdar/neighbors`` in      ``sensor_msgs/PointCloud2``         relative positions + ids
``uvdar/interferers`` in    ``sensor_msgs/PointCloud2``         relative positions + ids
``/swarm/alarm`` in / out   ``std_msgs/Float64MultiArray``      alarms / clears (own id: below)
``reference`` out           ``geometry_msgs/PoseStamped``       the desired position
``mode`` out (latched)      ``std_msgs/UInt8``                  0 Normal, 1 Active, 2 Passive
``shoal/status`` out        ``diagnostic_msgs/DiagnosticArray`` mode, counters, events
==========================  ==================================  =============================

The encodings are :mod:`shoal.ros.wire`'s. A message that cannot be decoded or is out of
range is logged (``rospy.logwarn``), counted (``dropped`` in the status) and dropped; the
node keeps running. In ``lockstep`` mode (software in the loop against ``shoal ros world``)
a tick waits, up to ``input_timeout`` wall seconds, for the inputs stamped with the tick's
time and for the world's inbox batch of that step, and sends its alarms as one batch per
tick; a tick that waits in vain uses the latest inputs and is counted (``input_timeouts``);
a batch labelled more than ``inbox_horizon`` steps ahead, or one beyond ``inbox_horizon``
waiting batches, is dropped and counted (``inbox_dropped``). A received alarm with the node's
own id as sender is dropped: silently when it is the echo of one the node sent lately
(:data:`SENT_MEMORY`), else counted as a spoof (``spoofed``).

The parameters come from ``--params FILE`` (YAML) and the node's private namespace on the
parameter server (``~params``, ``~controller``, ..., which override the file), validated by
:class:`NodeConfig` (the same :class:`~shoal.onboard.params.SwarmParams` and
:class:`~shoal.onboard.controller.ControllerConfig` as a scenario's). Onboard-side glue: this
module imports nothing of the world.
"""

from __future__ import annotations

import math
import threading
import time as _wall
from collections.abc import Callable
from typing import Any

import numpy as np
from pydantic import Field

from shoal.boundary import Message, Mode, Odometry, Perception
from shoal.config import ConfigModel
from shoal.inputs import load_yaml_file
from shoal.onboard.contract import check_agent_id
from shoal.onboard.controller import ControllerConfig, SwarmController
from shoal.onboard.params import SwarmParams
from shoal.ros import wire

__all__ = [
    "SENT_MEMORY", "NodeConfig", "OnboardNode", "TopicsConfig", "load_node_config", "run_node",
]


class TopicsConfig(ConfigModel):
    """The node's topic names (relative names resolve in the node's namespace)."""

    odometry: str = Field("odometry", min_length=1, description="own odometry (in)")
    neighbors: str = Field("uvdar/neighbors", min_length=1, description="neighbours (in)")
    interferers: str = Field("uvdar/interferers", min_length=1, description="interferers (in)")
    alarm_in: str = Field("/swarm/alarm", min_length=1, description="alarms received (in)")
    alarm_out: str = Field("/swarm/alarm", min_length=1, description="alarms sent (out)")
    reference: str = Field("reference", min_length=1, description="desired position (out)")
    mode: str = Field("mode", min_length=1, description="the mode, latched (out)")
    status: str = Field("shoal/status", min_length=1, description="status and events (out)")


class NodeConfig(ConfigModel):
    """Everything a node is configured with (``--params FILE`` and the parameter server)."""

    n_agents: int | None = Field(
        None, ge=1, le=1_000_000, description="the swarm size, when known (bounds alarm ids)"
    )
    params: SwarmParams = SwarmParams()
    controller: ControllerConfig = ControllerConfig()
    topics: TopicsConfig = TopicsConfig()
    lockstep: bool = Field(
        False,
        description="software in the loop: a tick waits for the inputs stamped with its time",
    )
    input_timeout: float = Field(
        5.0, gt=0, le=600, description="lock-step: the longest a tick waits for its inputs [s]"
    )
    max_range: float = Field(
        1000.0, gt=0, le=1e6, description="a relative measurement farther than this is out of "
        "range and dropped [m]",
    )  # fmt: skip
    frame_id: str = Field("", description="the reference's frame; empty: the odometry's frame")
    inbox_horizon: int = Field(
        100, ge=1, le=1_000_000,
        description="lock-step: an alarm batch labelled more than this many control periods "
        "after the node's latest tick (before the first tick: its latest odometry), or one "
        "arriving while this many batches wait, is dropped and counted (inbox_dropped) [-]",
    )  # fmt: skip


def load_node_config(path: str | None, overrides: dict[str, Any] | None = None) -> NodeConfig:
    """The node's configuration: the YAML file at ``path`` (or nothing), with ``overrides``
    (the parameter server's private namespace) merged over it, key by key. Raises a pydantic
    ``ValidationError`` or :class:`~shoal.onboard.params.ParamsError` (one clear line each)."""
    doc: dict[str, Any] = {}
    if path is not None:
        loaded = load_yaml_file(path, "node parameter file")
        if loaded is None:
            loaded = {}
        if not isinstance(loaded, dict):
            from shoal.onboard.params import ParamsError

            raise ParamsError(f"{path}: a node parameter file is a mapping (params:, ...)")
        doc = loaded

    def merge(base: dict, over: dict) -> dict:
        out = dict(base)
        for k, v in over.items():
            out[k] = merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
        return out

    return NodeConfig.model_validate(merge(doc, overrides or {}))


class OnboardNode:
    """The node's state between the callbacks and the control loop (rospy handles in
    ``ros``, from :func:`shoal.ros.wire.import_ros`). ``log`` gets a line per dropped
    message."""

    def __init__(
        self, agent_id: int, config: NodeConfig, ros, log: Callable[[str], None] | None = None
    ) -> None:
        self.id = int(agent_id)
        self.config = config
        self.ros = ros
        self.log = log or (lambda _s: None)
        self.controller = SwarmController(
            self.id, config.params, config.controller, n_agents=config.n_agents
        )
        self.counters = {
            "ticks": 0, "dropped": 0, "input_timeouts": 0, "inbox_dropped": 0, "spoofed": 0,
        }  # fmt: skip
        self.tick_ns: int | None = None  #: the latest tick's ROS time, ns
        # the rows of the alarms this node sent lately (SENT_MEMORY): an alarm with the
        # node's own id as sender is its echo when it is one of them, else a spoof
        self._sent: dict[tuple, None] = {}
        self.cv = threading.Condition()
        self.odometry: wire.Stamped | None = None
        self.neighbors: wire.Stamped | None = None
        self.interferers: wire.Stamped | None = None
        self.inbox: list[tuple[str, list[Message]]] = []
        self.mode: int | None = None
        self.frame = ""

    # -- callbacks (rospy's receive threads) ----------------------------------------------------
    def _drop(self, what: str, err: Exception) -> None:
        with self.cv:
            self.counters["dropped"] += 1
            n = self.counters["dropped"]
        self.log(f"uav{self.id}: dropped a malformed {what} message ({err}); {n} dropped so far")

    def _store(self, attr: str, what: str, read: Callable[[], wire.Stamped]) -> None:
        try:
            value = read()
        except (wire.Malformed, ValueError, TypeError, AttributeError) as err:
            self._drop(what, err)
            return
        with self.cv:
            setattr(self, attr, value)
            self.cv.notify_all()

    def on_odometry(self, msg) -> None:
        self._store("odometry", "odometry", lambda: wire.read_odometry(msg))

    def _cloud(self, msg) -> wire.Stamped:
        return wire.read_cloud(msg, ("x", "y", "z", "id"), self.config.max_range)

    def on_neighbors(self, msg) -> None:
        self._store("neighbors", "neighbour", lambda: self._cloud(msg))

    def on_interferers(self, msg) -> None:
        self._store("interferers", "interferer", lambda: self._cloud(msg))

    def on_alarms(self, msg) -> None:
        try:
            label, messages = wire.read_alarms(msg, self.config.n_agents)
        except (wire.Malformed, ValueError, TypeError, AttributeError) as err:
            self._drop("alarm", err)
            return
        with self.cv:
            # own echoes on a shared topic are dropped; a spoof of the id is counted
            own = [m for m in messages if m.sender == self.id]
            spoofed = sum(_row_key(m) not in self._sent for m in own)
            self.counters["spoofed"] += spoofed
            if own:
                messages = [m for m in messages if m.sender != self.id]
            ahead = self._beyond_horizon(label)
            if ahead:
                self.counters["inbox_dropped"] += 1
            else:
                self.inbox.append((label, messages))
                self.cv.notify_all()
        if spoofed:
            self.log(f"uav{self.id}: dropped {spoofed} alarm(s) that give this node's id as "
                     "sender and are none it sent")  # fmt: skip
        if ahead:
            self.log(f"uav{self.id}: dropped an alarm batch {ahead}")

    def _beyond_horizon(self, label: str) -> str:
        """Lock-step: why the batch ``label`` is not kept (``inbox_horizon``), or ''. Called
        holding ``cv``."""
        if not self.config.lockstep or not label.startswith("alarms@"):
            return ""
        horizon = self.config.inbox_horizon
        if len(self.inbox) >= horizon:
            return f"while {len(self.inbox)} batches wait (inbox_horizon {horizon})"
        now = self.tick_ns
        if now is None and self.odometry is not None:
            now = self.odometry.ns
        period_ns = self.config.controller.control_period * 1e9
        if now is not None and int(label[7:]) > now + horizon * period_ns:
            return f"labelled {label[:40]}, more than {horizon} steps after {now} ns"
        return ""

    # -- one tick -----------------------------------------------------------------------------
    def _ready(self, ns: int) -> bool:
        label = f"alarms@{ns}"
        return (
            all(s is not None and s.ns == ns for s in (self.odometry, self.neighbors,
                                                       self.interferers))
            and any(lb == label for lb, _ in self.inbox)
        )  # fmt: skip

    def take_inputs(self, ns: int) -> tuple[Any, Any, Any, list[Message]] | None:
        """The inputs of the tick at ``ns``: lock-step, wait for those stamped ``ns`` (up to
        ``input_timeout``); otherwise the latest. None before the first odometry."""
        with self.cv:
            self.tick_ns = ns
            if self.config.lockstep:
                deadline = _wall.monotonic() + self.config.input_timeout
                while not self._ready(ns):
                    left = deadline - _wall.monotonic()
                    if left <= 0 or self.ros.rospy.is_shutdown():
                        self.counters["input_timeouts"] += 1
                        break
                    self.cv.wait(min(left, 0.5))
                label = f"alarms@{ns}"
                inbox = [m for lb, ms in self.inbox if lb == label for m in ms]
                # batches of later steps stay; older ones (a step that timed out) are dropped
                self.inbox = [
                    (lb, ms) for lb, ms in self.inbox
                    if lb.startswith("alarms@") and int(lb[7:]) > ns
                ]  # fmt: skip
            else:
                inbox = [m for _, ms in self.inbox for m in ms]
                self.inbox = []
            if self.odometry is None:
                return None
            return self.odometry, self.neighbors, self.interferers, inbox

    def step(self, ns: int, time: float):
        """One control step at ROS time ``ns`` (controller time ``time`` s); None when there
        is no odometry yet."""
        got = self.take_inputs(ns)
        if got is None:
            return None
        odo, nb, it, inbox = got
        pos, vel, frame = odo.value
        self.frame = frame
        nbv = nb.value if nb is not None else {}
        itv = it.value if it is not None else {}

        def rel(cols):
            if not cols:
                return np.zeros((0, 3))
            return np.stack([cols["x"], cols["y"], cols["z"]], axis=1)

        velocities = None
        if nbv and all(k in nbv for k in ("vx", "vy", "vz")):
            velocities = np.stack([nbv["vx"], nbv["vy"], nbv["vz"]], axis=1)
        signals = None
        if nbv and "signal" in nbv:
            signals = _signals(nbv["signal"])
        perception = Perception(
            time=time,
            neighbor_ids=nbv["id"].astype(np.int64) if nbv else np.zeros(0, np.int64),
            neighbor_positions=rel(nbv),
            interferer_positions=rel(itv),
            neighbor_velocities=velocities,
            neighbor_signals=signals,
        )
        out = self.controller.step(Odometry(pos, vel), perception, inbox)
        self.counters["ticks"] += 1
        return out

    def publish(self, pubs: dict[str, Any], ns: int, out) -> None:
        """Alarms, status (with the events), mode (when it changed), then the reference."""
        ros = self.ros
        with self.cv:  # before they are sent: their echoes may come back at once
            for m in out.messages:
                self._sent[_row_key(m)] = None
            while len(self._sent) > SENT_MEMORY:
                del self._sent[next(iter(self._sent))]
        if self.config.lockstep:
            pubs["alarm_out"].publish(wire.alarms_msg(ros, out.messages, f"alarms@{ns}"))
        else:
            for m in out.messages:
                pubs["alarm_out"].publish(wire.alarms_msg(ros, [m]))
        mode = int(Mode(out.mode))
        with self.cv:
            counters = dict(self.counters)
        # what the controller's input contract dropped, and the steps it held
        # (shoal.onboard.contract)
        counters["readings_dropped"] = self.controller.dropped
        counters["faults"] = self.controller.faults
        counters["clock_resyncs"] = self.controller.resyncs
        pubs["status"].publish(
            wire.status_msg(ros, ns, f"uav{self.id}", mode, counters, out.events)
        )
        if mode != self.mode:
            pubs["mode"].publish(ros.UInt8(mode))
            self.mode = mode
        ref = ros.PoseStamped()
        ref.header.stamp = wire.time_of(ros, ns)
        ref.header.frame_id = self.config.frame_id or self.frame
        p = ref.pose.position
        p.x, p.y, p.z = (float(c) for c in out.desired_position)
        ref.pose.orientation.w = 1.0
        pubs["reference"].publish(ref)


#: How many of its latest alarms a node remembers to tell its echoes from spoofs of its id.
SENT_MEMORY = 4096


def _row_key(m: Message) -> tuple:
    """``m`` as the wire carries it, comparable (NaN, no position, as None)."""
    return tuple(None if math.isnan(v) else v for v in wire.alarm_row(m))


def _signals(column: np.ndarray) -> np.ndarray:
    """The ``signal`` field of a neighbour cloud as integers: a value that is not an integer
    (``1.7``) or lies outside the int8 range of a :class:`~shoal.boundary.Signal` (``257``,
    which a cast would wrap onto 1) becomes -1, which is no signal, so the controller's input
    contract drops that row and counts it (``readings_dropped``)."""
    ok = (column == np.round(column)) & (np.abs(column) <= 127)
    return np.where(ok, column, -1.0).astype(np.int64)


def _sleep_until(rospy, ns: int) -> None:
    """Wait until ROS time reaches ``ns`` (simulated or wall). Not ``rospy.sleep``: at
    simulated time 0 it first waits for the clock to move, then sleeps the whole duration
    from there, one step too long for a world whose clock starts at 0."""
    if rospy.rostime.is_wallclock():
        wait = ns - wire.ns_of(rospy.get_rostime())
        if wait > 0:
            rospy.sleep(wait / 1e9)
        return
    cond = rospy.rostime.get_rostime_cond()
    while wire.ns_of(rospy.get_rostime()) < ns and not rospy.is_shutdown():
        with cond:
            cond.wait(0.5)


def run_node(agent_id: int, params_file: str | None = None, argv: list[str] | None = None) -> None:
    """Start UAV ``agent_id``'s node ``shoal_controller`` (``rospy.init_node``; the namespace
    from ``ROS_NAMESPACE`` or ``__ns:=`` in ``argv``, with any remappings) and run its
    control loop until ROS shuts down.

    The configuration is validated before anything starts: a bad one raises (one line)."""
    ros = wire.import_ros()
    rospy = ros.rospy
    file_config = load_node_config(params_file)  # fail before contacting the master
    check_agent_id(agent_id, file_config.n_agents)
    rospy.init_node("shoal_controller", argv=argv, anonymous=False, disable_signals=False)
    private = rospy.get_param("~", {})
    private = {k: v for k, v in private.items() if k in NodeConfig.model_fields}
    try:
        config = load_node_config(params_file, private) if private else file_config
        check_agent_id(agent_id, config.n_agents)
    except Exception as err:
        rospy.signal_shutdown(f"bad parameters: {err}")
        raise
    node = OnboardNode(agent_id, config, ros, log=rospy.logwarn)
    t = config.topics
    pubs = {
        "alarm_out": rospy.Publisher(t.alarm_out, ros.Float64MultiArray, queue_size=1000),
        "status": rospy.Publisher(t.status, ros.DiagnosticArray, queue_size=1000),
        "mode": rospy.Publisher(t.mode, ros.UInt8, queue_size=10, latch=True),
        "reference": rospy.Publisher(t.reference, ros.PoseStamped, queue_size=1000),
    }
    subs = [
        rospy.Subscriber(t.odometry, ros.Odometry, node.on_odometry, tcp_nodelay=True),
        rospy.Subscriber(t.neighbors, ros.PointCloud2, node.on_neighbors, tcp_nodelay=True),
        rospy.Subscriber(t.interferers, ros.PointCloud2, node.on_interferers, tcp_nodelay=True),
        rospy.Subscriber(t.alarm_in, ros.Float64MultiArray, node.on_alarms, tcp_nodelay=True),
    ]
    period = config.controller.control_period
    rospy.loginfo(
        f"uav{agent_id}: shoal node at {1 / period:g} Hz"
        f"{' (lock-step)' if config.lockstep else ''}, alarms on {t.alarm_in}"
    )
    t0_ns: int | None = None
    n = 0
    try:
        while not rospy.is_shutdown():
            if t0_ns is None:
                if config.lockstep:  # the world's first step: the first odometry's stamp
                    with node.cv:
                        while node.odometry is None and not rospy.is_shutdown():
                            node.cv.wait(0.5)
                        if node.odometry is None:
                            break
                        t0_ns = node.odometry.ns
                else:
                    now = rospy.get_rostime()
                    while now.is_zero() and not rospy.is_shutdown():  # sim time, no clock yet
                        rospy.sleep(0.05)
                        now = rospy.get_rostime()
                    t0_ns = wire.ns_of(now)
            tick_ns = t0_ns + round(n * period * 1e9)
            _sleep_until(rospy, tick_ns)
            # the controller's time: t0 + n * period, the simulator's step * dt when t0 = 0
            out = node.step(tick_ns, t0_ns / 1e9 + n * period)
            n += 1
            if out is not None:
                node.publish(pubs, tick_ns, out)
    except rospy.ROSInterruptException:
        pass
    finally:
        for s in subs:
            s.unregister()
