"""The boundary types as standard ROS 1 messages (both directions), and their validation.

=====================  ===================================  ==================================
shoal                  ROS 1 message                        encoding
=====================  ===================================  ==================================
:class:`Odometry`      ``nav_msgs/Odometry``                ``pose.pose.position`` m,
                                                            ``twist.twist.linear`` m/s, both
                                                            in the odometry's (world-aligned)
                                                            frame
neighbours of a        ``sensor_msgs/PointCloud2``          one point per localised
:class:`Perception`                                         neighbour, FLOAT64 fields ``x``,
                                                            ``y``, ``z`` (the relative position
                                                            ``p_i - p_j`` m), ``id``; optional
                                                            ``vx``, ``vy``, ``vz`` (absolute
                                                            velocity m/s, all three or none)
                                                            and ``signal`` (the recognised
                                                            :class:`Signal`)
interferers            ``sensor_msgs/PointCloud2``          FLOAT64 ``x``, ``y``, ``z``, ``id``
:class:`Message` s     ``std_msgs/Float64MultiArray``       ``k`` rows of 7: ``sender``,
                                                            ``origin``, ``timestamp`` s,
                                                            ``present`` (0 / 1), ``x``, ``y``,
                                                            ``z`` (the shared interferer
                                                            position m, NaN: none);
                                                            ``layout.dim[0].label`` is
                                                            ``alarms`` or, for a lock-step
                                                            batch, ``alarms@<ns>`` (the step)
mode, events           ``diagnostic_msgs/DiagnosticArray``  status 0: the node (``values``:
                                                            ``mode``, ``dropped``, ...), then
                                                            one status per protocol event
                                                            (``name`` the kind, ``values``
                                                            ``origin``, ``timestamp``)
=====================  ===================================  ==================================

A message that cannot be decoded, or whose numbers are not finite or out of range, raises
:class:`Malformed`; the receiver logs it, counts it and drops it. Floats are carried as
float64 (and as ``repr`` strings in the diagnostics), so the values arrive bit for bit.
"""

from __future__ import annotations

import math
import os
import sys
from dataclasses import dataclass
from types import SimpleNamespace
from typing import Any

import numpy as np

from shoal.boundary import Message, ProtocolEvent
from shoal.onboard.contract import ID_LIMIT

__all__ = [
    "ALARM_COLUMNS",
    "DEBIAN_DIST_PACKAGES",
    "VELOCITY_FIELDS",
    "Malformed",
    "RosUnavailable",
    "Stamped",
    "alarm_row",
    "alarms_msg",
    "cloud_msg",
    "import_ros",
    "ns_of",
    "odometry_msg",
    "read_alarms",
    "read_cloud",
    "read_odometry",
    "read_status",
    "status_msg",
    "time_of",
]

#: a point cloud's optional velocity fields: all three or none
VELOCITY_FIELDS = ("vx", "vy", "vz")
#: the columns of one alarm row
ALARM_COLUMNS = ("sender", "origin", "timestamp", "present", "x", "y", "z")
#: where Debian's ROS 1 Python packages (python3-rospy, ...) live
DEBIAN_DIST_PACKAGES = "/usr/lib/python3/dist-packages"
_FLOAT64 = 8  # sensor_msgs/PointField.FLOAT64


class Malformed(ValueError):
    """A received message that cannot be used (one line: what and why)."""


class RosUnavailable(ImportError):
    """rospy (ROS 1) cannot be imported."""


def _debian_python_matches() -> bool:
    """Is Debian's python3 the same minor version as this interpreter (so its pure-Python
    ROS packages, and the message modules, import here)?"""
    return os.path.isdir(f"/usr/lib/python{sys.version_info[0]}.{sys.version_info[1]}")


def import_ros() -> SimpleNamespace:
    """``rospy`` and the message classes used here, as one namespace.

    When this interpreter cannot import rospy but Debian's ROS 1 packages are installed for
    the same Python minor version, their folder is appended to ``sys.path`` (after this
    environment's own packages, which keep precedence). Raises :class:`RosUnavailable` with
    the packages to install otherwise.
    """
    try:
        import rospy
    except ImportError:
        if os.path.isdir(os.path.join(DEBIAN_DIST_PACKAGES, "rospy")) and (
            _debian_python_matches()
        ):
            if DEBIAN_DIST_PACKAGES not in sys.path:
                sys.path.append(DEBIAN_DIST_PACKAGES)
    try:
        import rospy
        from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
        from geometry_msgs.msg import PoseStamped
        from nav_msgs.msg import Odometry
        from rosgraph_msgs.msg import Clock
        from sensor_msgs.msg import PointCloud2, PointField
        from std_msgs.msg import Float64MultiArray, MultiArrayDimension, UInt8
    except ImportError as err:
        raise RosUnavailable(
            f"ROS 1 cannot be imported ({err}); on Debian: apt-get install ros-base "
            "python3-rospy python3-nav-msgs python3-geometry-msgs python3-sensor-msgs "
            "python3-diagnostic-msgs (docs/ros.md)"
        ) from None
    return SimpleNamespace(
        rospy=rospy, Odometry=Odometry, PointCloud2=PointCloud2, PointField=PointField,
        Float64MultiArray=Float64MultiArray, MultiArrayDimension=MultiArrayDimension,
        UInt8=UInt8, PoseStamped=PoseStamped, DiagnosticArray=DiagnosticArray,
        DiagnosticStatus=DiagnosticStatus, KeyValue=KeyValue, Clock=Clock,
    )  # fmt: skip


def ns_of(stamp: Any) -> int:
    """A rospy Time as integer nanoseconds."""
    return int(stamp.secs) * 1_000_000_000 + int(stamp.nsecs)


def time_of(ros: SimpleNamespace, ns: int) -> Any:
    """Integer nanoseconds as a rospy Time."""
    return ros.rospy.Time(int(ns) // 1_000_000_000, int(ns) % 1_000_000_000)


@dataclass(frozen=True)
class Stamped:
    """A decoded message and its stamp (ns)."""

    ns: int
    value: Any


# -- odometry -----------------------------------------------------------------------------------


def odometry_msg(ros, ns: int, frame: str, child: str, position, velocity):
    msg = ros.Odometry()
    msg.header.stamp = time_of(ros, ns)
    msg.header.frame_id = frame
    msg.child_frame_id = child
    p, v = msg.pose.pose.position, msg.twist.twist.linear
    p.x, p.y, p.z = (float(c) for c in position)
    v.x, v.y, v.z = (float(c) for c in velocity)
    msg.pose.pose.orientation.w = 1.0
    return msg


def read_odometry(msg) -> Stamped:
    """(ns, (position (3,) m, velocity (3,) m/s, frame)); raises :class:`Malformed`."""
    p, v = msg.pose.pose.position, msg.twist.twist.linear
    pos = np.array([p.x, p.y, p.z], dtype=float)
    vel = np.array([v.x, v.y, v.z], dtype=float)
    if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(vel))):
        raise Malformed(f"odometry with a non-finite position or velocity: {pos}, {vel}")
    return Stamped(ns_of(msg.header.stamp), (pos, vel, msg.header.frame_id))


# -- point clouds -------------------------------------------------------------------------------


def cloud_msg(ros, ns: int, frame: str, columns: dict[str, np.ndarray]):
    """A PointCloud2 of FLOAT64 fields, one point per row of the equal-length ``columns``."""
    names = list(columns)
    rows = len(next(iter(columns.values()))) if names else 0
    data = np.empty((rows, len(names)), dtype="<f8")
    for k, name in enumerate(names):
        data[:, k] = columns[name]
    msg = ros.PointCloud2()
    msg.header.stamp = time_of(ros, ns)
    msg.header.frame_id = frame
    msg.height, msg.width = 1, rows
    msg.fields = [ros.PointField(name, 8 * k, _FLOAT64, 1) for k, name in enumerate(names)]
    msg.is_bigendian = False
    msg.point_step = 8 * len(names)
    msg.row_step = msg.point_step * rows
    msg.is_dense = True
    msg.data = data.tobytes()
    return msg


def read_cloud(msg, required: tuple[str, ...], max_range: float) -> Stamped:
    """(ns, {field: (P,) float64}) of a cloud of FLOAT64 fields; checks the layout, that
    the velocity fields (:data:`VELOCITY_FIELDS`) are all given or none, that every value is
    finite, ``id`` a non-negative integer and ``|(x, y, z)| <= max_range`` m. Raises
    :class:`Malformed`."""
    names = [f.name for f in msg.fields]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise Malformed(f"point cloud gives the field(s) {', '.join(map(repr, twice))} twice")
    missing = [r for r in required if r not in names]
    if missing:
        raise Malformed(f"point cloud without the field(s) {', '.join(missing)}")
    given = [v for v in VELOCITY_FIELDS if v in names]
    if given and len(given) < len(VELOCITY_FIELDS):
        lacking = [v for v in VELOCITY_FIELDS if v not in names]
        raise Malformed(
            f"point cloud gives {', '.join(given)} but not {', '.join(lacking)}: velocities "
            "come as all of vx, vy, vz or none"
        )
    for f in msg.fields:
        if f.datatype != _FLOAT64 or f.count != 1:
            raise Malformed(f"point cloud field {f.name!r} is not one FLOAT64")
    rows = int(msg.width) * int(msg.height)
    step = int(msg.point_step)
    if msg.is_bigendian or step < 8 * len(names) or len(msg.data) != rows * step:
        raise Malformed(
            f"point cloud layout: {rows} points of {step} bytes but {len(msg.data)} bytes"
        )
    raw = np.frombuffer(bytes(msg.data), dtype=np.uint8).reshape(rows, step)
    out = {}
    for f in msg.fields:
        if f.offset + 8 > step:
            raise Malformed(f"point cloud field {f.name!r} beyond the point step")
        out[f.name] = raw[:, f.offset : f.offset + 8].copy().view("<f8").reshape(rows)
    for name, col in out.items():
        if not np.all(np.isfinite(col)):
            raise Malformed(f"point cloud field {name!r} holds a non-finite value")
    ids = out["id"]
    if np.any(ids < 0) or np.any(ids >= ID_LIMIT) or np.any(ids != np.round(ids)):
        raise Malformed(
            f"point cloud ids must be integers in [0, 2**31), got {ids.tolist()[:10]}"
        )
    dist = np.sqrt(out["x"] ** 2 + out["y"] ** 2 + out["z"] ** 2)
    if np.any(dist > max_range):
        raise Malformed(f"a relative position {dist.max():.6g} m away (max_range {max_range} m)")
    return Stamped(ns_of(msg.header.stamp), out)


# -- alarms -------------------------------------------------------------------------------------


def alarms_msg(ros, messages, label: str = "alarms"):
    """A Float64MultiArray of ``messages`` (:class:`Message` s), one row of
    :data:`ALARM_COLUMNS` each."""
    msg = ros.Float64MultiArray()
    k, w = len(messages), len(ALARM_COLUMNS)
    msg.layout.dim = [
        ros.MultiArrayDimension(label, k, k * w),
        ros.MultiArrayDimension(",".join(ALARM_COLUMNS), w, w),
    ]
    data: list[float] = []
    for m in messages:
        data += alarm_row(m)
    msg.data = data
    return msg


def alarm_row(m: Message) -> list[float]:
    """The row of :data:`ALARM_COLUMNS` that carries ``m`` (NaN x, y, z: no position)."""
    x, y, z = m.info if m.info is not None else (math.nan,) * 3
    return [float(m.sender), float(m.origin), float(m.timestamp), float(m.present),
            float(x), float(y), float(z)]  # fmt: skip


def read_alarms(msg, n_agents: int | None) -> tuple[str, list[Message]]:
    """(label, messages) of an alarm array; raises :class:`Malformed` for a bad layout, a
    sender or origin that is not an agent id (in ``[0, n_agents)`` when known), a
    non-finite or negative timestamp, ``present`` not 0 / 1, or a partly given position."""
    dims = list(msg.layout.dim)
    data = np.asarray(msg.data, dtype=float)
    w = len(ALARM_COLUMNS)
    if len(dims) != 2 or dims[1].size != w or len(data) != dims[0].size * w:
        raise Malformed(
            f"alarm array: expected k rows of {w} ({','.join(ALARM_COLUMNS)}), got "
            f"{[d.size for d in dims]} and {len(data)} values"
        )
    label = dims[0].label
    if not (label == "alarms" or (label.startswith("alarms@") and label[7:].isdigit()
                                  and label[7:].isascii())):
        raise Malformed(f"alarm array label {label[:40]!r} is neither alarms nor alarms@<ns>")
    rows = data.reshape(-1, w)
    out = []
    for r in rows:
        sender, origin, ts, present = r[:4]
        for name, v in (("sender", sender), ("origin", origin)):
            if not (math.isfinite(v) and 0 <= v < ID_LIMIT and v == round(v)) or (
                n_agents is not None and v >= n_agents
            ):
                raise Malformed(f"alarm {name} {v!r} is not an agent id")
        if not (math.isfinite(ts) and ts >= 0):
            raise Malformed(f"alarm timestamp {ts!r} s is not a finite non-negative time")
        if present not in (0.0, 1.0):
            raise Malformed(f"alarm present {present!r} is neither 0 nor 1")
        info = r[4:]
        nan = np.isnan(info)
        if (nan.any() and not nan.all()) or np.isinf(info).any():
            raise Malformed(f"alarm position {info.tolist()} is neither three numbers nor none")
        out.append(
            Message(
                int(sender), int(origin), float(ts), bool(present),
                None if nan.all() else (float(info[0]), float(info[1]), float(info[2])),
            )
        )  # fmt: skip
    return label, out


# -- the node's status and protocol events ------------------------------------------------------


def status_msg(ros, ns: int, name: str, mode: int, counters: dict[str, int], events):
    """A DiagnosticArray: the node's status (level 0 Normal, 1 Active / Passive), then one
    status per :class:`ProtocolEvent` of this step."""
    kv = ros.KeyValue
    arr = ros.DiagnosticArray()
    arr.header.stamp = time_of(ros, ns)
    head = ros.DiagnosticStatus()
    head.level = 0 if mode == 0 else 1
    head.name, head.hardware_id = name, name
    head.message = ("Normal", "Active", "Passive")[mode]
    head.values = [kv("mode", str(mode))] + [kv(k, str(v)) for k, v in counters.items()]
    arr.status = [head]
    for e in events:
        st = ros.DiagnosticStatus()
        st.level, st.name, st.hardware_id = 0, e.kind, name
        st.message = f"{e.kind} origin {e.origin} (timestamp {e.timestamp:.3f} s)"
        st.values = [kv("origin", str(int(e.origin))), kv("timestamp", repr(float(e.timestamp)))]
        arr.status.append(st)
    return arr


def read_status(msg) -> Stamped:
    """(ns, (mode, counters, events)) of a node's DiagnosticArray; raises
    :class:`Malformed`."""
    if not msg.status:
        raise Malformed("status array without the node's status")
    try:
        head = {kv.key: kv.value for kv in msg.status[0].values}
        mode = int(head.pop("mode"))
        counters = {k: int(v) for k, v in head.items()}
        events = []
        for st in msg.status[1:]:
            vals = {kv.key: kv.value for kv in st.values}
            events.append(ProtocolEvent(st.name, int(vals["origin"]), float(vals["timestamp"])))
    except (KeyError, ValueError) as err:
        raise Malformed(f"status array: {err}") from None
    if mode not in (0, 1, 2):
        raise Malformed(f"status mode {mode} is not 0, 1 or 2")
    return Stamped(ns_of(msg.header.stamp), (mode, counters, events))
