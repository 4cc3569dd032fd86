"""Export a run folder for robotics log viewers: MCAP for Foxglove and Lichtblick, rosbags
for RViz, ``rosbag play`` and ``ros2 bag play``.

:func:`export_mcap` writes one ``.mcap`` file (through ``foxglove-sdk``, headless) with
the conventions Foxglove documents for its panels:

=================  ==========================  ==============================================
topic              schema (encoding)           content
=================  ==========================  ==============================================
``/swarm``         ``foxglove.SceneUpdate``    per recorded step, one scene entity per agent
                   (protobuf)                  (``agent/<id>``: a sphere of the body's
                                               diameter, coloured by mode; metadata ``mode``)
                                               and per interferer (``interferer/<id>``, red)
``/events``        ``foxglove.Log`` (protobuf) one log message per row of ``events.parquet``
                                               (``name`` = the kind, ``message`` says who and
                                               what, ``line`` = the control step)
``/metrics``       ``shoal.Metrics`` (JSON)    per control step, every series of
                                               ``timeseries.parquet`` (plottable, e.g.
                                               ``/metrics.n_active``)
``/world``         ``foxglove.SceneUpdate``    once, at time 0, when the run has static
                   (protobuf)                  obstacles (``obstacles.json``): one entity
                                               ``obstacles`` of lifetime 0 (it stays) with a
                                               grey cylinder per pole and a cube per box or
                                               wall (:func:`obstacle_solids`)
=================  ==========================  ==============================================

:func:`read_mcap` reads every topic back (protobuf and JSON), as the recipe of
docs/visualisation.md does.

Every message's log time and timestamp is the simulated time (ns from 0), so a viewer plays
the run from 1970-01-01T00:00:00 on. The scene's frame is ``world`` (x, y, z in m, z up).
Only what was recorded is exported (a run with ``record.events: false`` has no ``/events``);
nothing is simulated. Needs the ``viz`` extra (``pip install 'shoal[viz]'``).

:func:`export_rosbag` writes a ROS 1 bag (``.bag``) or a ROS 2 bag (a folder, SQLite 3
storage) with standard message types only (through ``rosbags``, pure Python: no ROS
installation is needed to write or read one), one message per recorded step and topic unless
said otherwise:

=========================  =========================  ========================================
topic                      type                       content
=========================  =========================  ========================================
``/uav<j>/odometry``       ``nav_msgs/Odometry``      agent ``j``'s position (m) and velocity
                                                      (m/s) in ``world`` (x, y, z, z up);
                                                      ``child_frame_id`` ``uav<j>/base_link``,
                                                      orientation identity (the simulated
                                                      bodies have no attitude, so the twist
                                                      is the same in both frames)
``/interferer<r>/odometry``  ``nav_msgs/Odometry``    interferer ``r``'s, the same way
``/uav<j>/mode``           ``std_msgs/UInt8``         the mode (0 Normal, 1 Active, 2
                                                      Passive): the first step's, then one
                                                      message per change (latched in ROS 1)
``/world/obstacles``       ``visualization_msgs/``    once, at time 0 (latched in ROS 1), when
                           ``MarkerArray``            the run has static obstacles: a CYLINDER
                                                      marker per pole, a CUBE per box or wall
                                                      (namespace ``obstacles``, lifetime 0)
``/events``                ``rosgraph_msgs/Log``      one log message per row of
                           (ROS 1),                   ``events.parquet``, as on the MCAP
                           ``rcl_interfaces/Log``     ``/events`` topic (``name`` = the kind,
                           (ROS 2)                    ``msg`` says who and what, ``line`` =
                                                      the control step)
=========================  =========================  ========================================

Every stamp and log time is the run's simulated time (ns from 0). Needs the ``ros`` extra
(``pip install 'shoal[ros]'``).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = [
    "EVENT_LEVELS",
    "ROSBAG_FORMATS",
    "ExportInfo",
    "export_mcap",
    "export_rosbag",
    "json_decoder_factory",
    "obstacle_solids",
    "read_mcap",
]

FRAME = "world"
MODE_NAMES = ("Normal", "Active", "Passive")
#: RGBA in [0, 1], the colours of the animations and figures
MODE_RGBA = ((0.122, 0.467, 0.706, 1.0), (1.0, 0.498, 0.055, 1.0), (0.08, 0.08, 0.08, 1.0))
INTERFERER_RGBA = (0.839, 0.153, 0.157, 1.0)
OBSTACLE_RGBA = (0.55, 0.55, 0.55, 0.9)
#: How far above the highest recorded agent an obstacle without a top is drawn [m].
OPEN_TOP_MARGIN = 5.0
#: foxglove.Log level of each event kind (the rest are Info)
EVENT_LEVELS = {"detect": "Warning", "discarded": "Debug", "deliver": "Debug"}


@dataclass(frozen=True)
class ExportInfo:
    """What :func:`export_mcap` wrote: the file and the messages per topic."""

    path: Path
    messages: dict[str, int]


def _ns(t: float) -> int:
    """Simulated time [s] as integer nanoseconds (MCAP log times)."""
    return round(float(t) * 1e9)


def _stamp(timestamp_type, t: float):
    """A foxglove Timestamp of simulated time ``t`` [s]."""
    ns = _ns(t)
    return timestamp_type(sec=ns // 1_000_000_000, nsec=ns % 1_000_000_000)


def obstacle_solids(run_dir: Path, z_top: float) -> list[tuple]:
    """The static obstacles of a run folder (``obstacles.json``) as solids to draw:
    ``("cylinder", x, y, zc, dx, dy, h, yaw)`` for a pole and ``("cube", ...)`` for a box or
    wall, centre (x, y, zc) m, size (dx, dy, h) m, yaw rad. An obstacle without a top is
    drawn up to ``z_top`` m, one without a bottom from ``min(0, z_top - 1)``; none for a run
    without obstacles. The ground plane is not drawn (the viewers' grid is it)."""
    from shoal.world.obstacles import ObstacleWorld

    f = run_dir / "obstacles.json"
    if not f.is_file():
        return []
    import json

    world = ObstacleWorld.from_doc(json.loads(f.read_text()))
    floor = min(0.0, z_top - 1.0)

    def span(bottom: float, top: float) -> tuple[float, float]:
        lo = bottom if math.isfinite(bottom) else floor
        hi = top if math.isfinite(top) else max(z_top, lo + 1.0)
        return (lo + hi) / 2, max(hi - lo, 0.01)

    out = []
    for x, y, r, bottom, top in world.cylinders:
        zc, h = span(bottom, top)
        out.append(("cylinder", float(x), float(y), zc, 2 * float(r), 2 * float(r), h, 0.0))
    for x, y, yaw, hx, hy, bottom, top in world.boxes:
        zc, h = span(bottom, top)
        out.append(("cube", float(x), float(y), zc, 2 * float(hx), 2 * float(hy), h, float(yaw)))
    return out


def _yaw_quaternion(yaw: float) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a rotation by ``yaw`` rad about z."""
    return 0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)


def json_decoder_factory():
    """A decoder factory for ``mcap.reader.make_reader`` that decodes JSON channels (the
    ``/metrics`` topic) to dicts; with ``mcap_protobuf.decoder.DecoderFactory`` for the
    protobuf ones, every topic of an exported file decodes."""
    import json

    from mcap.decoder import DecoderFactory

    class JsonDecoderFactory(DecoderFactory):
        def decoder_for(self, message_encoding, schema):
            return json.loads if message_encoding == "json" else None

    return JsonDecoderFactory()


def read_mcap(path: str | Path, topics: Sequence[str] | None = None):
    """Every message of an MCAP file, decoded: yields ``(topic, log_time_ns, message)``
    (a protobuf message, or a dict for a JSON topic), in log-time order; ``topics``: only
    these."""
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory as ProtobufDecoderFactory

    with open(path, "rb") as f:
        factories = [ProtobufDecoderFactory(), json_decoder_factory()]
        reader = make_reader(f, decoder_factories=factories)
        for _schema, channel, message, decoded in reader.iter_decoded_messages(topics=topics):
            yield channel.topic, message.log_time, decoded


def _event_text(kind: str, agent: int, other: int, origin: int, ts: float, present: bool) -> str:
    if kind == "mode":
        return f"agent {agent}: {MODE_NAMES[origin]} -> {MODE_NAMES[other]}"
    if kind in ("detect", "lose"):
        verb = "detects" if kind == "detect" else "loses"
        return f"agent {agent} {verb} interferer {other}"
    alarm = f"origin {origin} at {ts:.2f} s, {'present' if present else 'clear'}"
    if kind == "send":
        return f"agent {agent} sends {alarm}"
    if kind == "deliver":
        return f"agent {agent} receives from {other}: {alarm}"
    return f"agent {agent} {kind} origin {origin} (timestamp {ts:.2f} s)"


def export_mcap(
    run_dir: str | Path,
    out: str | Path | None = None,
    *,
    events: Sequence[str] | None = None,
    log: Callable[[str], None] | None = None,
) -> ExportInfo:
    """Write ``run_dir`` as an MCAP file (default ``RUN_DIR/run.mcap``); see the module
    docstring for the topics.

    ``events``: the event kinds to export (default every recorded one). ``log`` gets a line
    now and then. An existing file is replaced (the new one is written beside it, then
    renamed). Returns the path and the message count per topic.
    """
    import foxglove
    from foxglove.channels import LogChannel, SceneUpdateChannel
    from foxglove.messages import (
        Color,
        CubePrimitive,
        CylinderPrimitive,
        Duration,
        KeyValuePair,
        Log,
        LogLevel,
        Pose,
        Quaternion,
        SceneEntity,
        SceneUpdate,
        SpherePrimitive,
        Timestamp,
        Vector3,
    )

    from shoal.sim.recording import read_table, staged_output
    from shoal.view.animate import scenario_facts

    run_dir = Path(run_dir)
    path = Path(out) if out is not None else run_dir / "run.mcap"
    if path.suffix.lower() != ".mcap":
        raise ValueError(f"--out {path}: the file must end in .mcap")
    say = log or (lambda _s: None)
    name, body_radius, _ = scenario_facts(run_dir)
    agents = _recorded_agents(run_dir)
    inter = read_table(run_dir, "interferers")
    series = read_table(run_dir, "timeseries")
    has_events = (run_dir / "events.parquet").exists()
    ev = read_table(run_dir, "events") if has_events else None
    path.parent.mkdir(parents=True, exist_ok=True)
    # under a name of this process's own, renamed into place when whole: two exports of one
    # file at once never write into each other's
    with staged_output(path) as tmp:
        counts = {"/swarm": 0, "/events": 0, "/metrics": 0}
        z_agents = agents.column("z").to_numpy()
        solids = obstacle_solids(run_dir, float(z_agents.max(initial=0.0)) + OPEN_TOP_MARGIN)
        ctx = foxglove.Context()
        try:
            writer = foxglove.open_mcap(tmp, context=ctx)
        except OSError as err:  # the SDK's errors name no file: name it
            raise type(err)(err.errno, err.strerror or str(err), str(tmp)) from None
        try:
            scene = SceneUpdateChannel("/swarm", context=ctx)
            events_ch = LogChannel("/events", context=ctx)
            cols = series.column_names
            metrics_ch = foxglove.Channel(
                "/metrics",
                schema={
                    "title": "shoal.Metrics",
                    "type": "object",
                    "properties": {
                        c: {"type": "boolean"}
                        if series.schema.field(c).type == "bool"
                        else {"type": ["number", "null"]}
                        for c in cols
                    },
                },
                context=ctx,
                metadata={"scenario": name},
            )
            # --- the scene: one update per recorded step ------------------------------------
            a = {c: agents.column(c).to_numpy() for c in ("time", "step", "x", "y", "z", "mode")}
            steps, starts = np.unique(a["step"], return_index=True)
            n = agents.num_rows // max(len(steps), 1)
            i = {c: inter.column(c).to_numpy() for c in ("x", "y", "z")}
            m = inter.num_rows // max(len(steps), 1) if inter.num_rows else 0
            d = 2.0 * body_radius
            size, isize = Vector3(x=d, y=d, z=d), Vector3(x=2 * d, y=2 * d, z=2 * d)
            colors = [Color(r=c[0], g=c[1], b=c[2], a=c[3]) for c in MODE_RGBA]
            icolor = Color(r=INTERFERER_RGBA[0], g=INTERFERER_RGBA[1], b=INTERFERER_RGBA[2], a=1.0)
            upright = Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)
            mode_tags = [[KeyValuePair(key="mode", value=name)] for name in MODE_NAMES]

            def sphere(
                x: float, y: float, z: float, scale: Vector3, color: Color
            ) -> SpherePrimitive:
                where = Pose(position=Vector3(x=x, y=y, z=z), orientation=upright)
                return SpherePrimitive(pose=where, size=scale, color=color)

            if solids:  # --- the static world: one entity that stays ----------------------
                grey = Color(r=OBSTACLE_RGBA[0], g=OBSTACLE_RGBA[1], b=OBSTACLE_RGBA[2],
                             a=OBSTACLE_RGBA[3])  # fmt: skip
                cylinders, cubes = [], []
                for kind, x, y, zc, dx, dy, h, yaw in solids:
                    qx, qy, qz, qw = _yaw_quaternion(yaw)
                    where = Pose(position=Vector3(x=x, y=y, z=zc),
                                 orientation=Quaternion(x=qx, y=qy, z=qz, w=qw))  # fmt: skip
                    prim = {"pose": where, "size": Vector3(x=dx, y=dy, z=h), "color": grey}
                    if kind == "cylinder":
                        cylinders.append(CylinderPrimitive(bottom_scale=1.0, top_scale=1.0, **prim))
                    else:
                        cubes.append(CubePrimitive(**prim))
                world_ch = SceneUpdateChannel("/world", context=ctx)
                world_ch.log(
                    SceneUpdate(entities=[SceneEntity(
                        timestamp=_stamp(Timestamp, 0.0), frame_id=FRAME, id="obstacles",
                        lifetime=Duration(sec=0, nsec=0), frame_locked=True,
                        cylinders=cylinders, cubes=cubes,
                        metadata=[KeyValuePair(key="obstacles", value=str(len(solids)))],
                    )]),
                    log_time=0,
                )  # fmt: skip
                counts["/world"] = 1
            say(f"exporting {len(steps)} steps of {n} agents and {m} interferer(s) to {path}")
            for s, row0 in enumerate(starts):
                t = float(a["time"][row0])
                stamp = _stamp(Timestamp, t)
                xs, ys, zs = (a[c][row0 : row0 + n].tolist() for c in ("x", "y", "z"))
                ms = a["mode"][row0 : row0 + n].tolist()
                ents = [
                    SceneEntity(
                        timestamp=stamp,
                        frame_id=FRAME,
                        id=f"agent/{j}",
                        metadata=mode_tags[ms[j]],
                        spheres=[sphere(xs[j], ys[j], zs[j], size, colors[ms[j]])],
                    )
                    for j in range(n)
                ]
                for r in range(m):
                    q = s * m + r
                    ents.append(
                        SceneEntity(
                            timestamp=stamp,
                            frame_id=FRAME,
                            id=f"interferer/{r}",
                            spheres=[
                                sphere(
                                    float(i["x"][q]),
                                    float(i["y"][q]),
                                    float(i["z"][q]),
                                    isize,
                                    icolor,
                                )
                            ],
                        )
                    )
                scene.log(SceneUpdate(entities=ents), log_time=_ns(t))
                counts["/swarm"] += 1
                if s and s % 200 == 0:
                    say(f"  step {s}/{len(steps)}")
            # --- the events -----------------------------------------------------------------
            if ev is not None and ev.num_rows:
                kinds = ev.column("kind").to_numpy(zero_copy_only=False)
                keep = np.ones(len(kinds), dtype=bool)
                if events is not None:
                    keep = np.isin(kinds, list(events))
                e = {
                    c: ev.column(c).to_numpy(zero_copy_only=False)[keep]
                    for c in ("time", "step", "agent", "other", "origin", "timestamp", "present")
                }
                kinds = kinds[keep]
                level_of = {k: getattr(LogLevel, v) for k, v in EVENT_LEVELS.items()}
                say(f"exporting {len(kinds):,} events")
                for r in range(len(kinds)):
                    t = float(e["time"][r])
                    kind = str(kinds[r])
                    text = _event_text(
                        kind, int(e["agent"][r]), int(e["other"][r]), int(e["origin"][r]),
                        float(e["timestamp"][r]), bool(e["present"][r]),
                    )  # fmt: skip
                    events_ch.log(
                        Log(
                            timestamp=_stamp(Timestamp, t),
                            level=level_of.get(kind, LogLevel.Info),
                            message=text,
                            name=kind,
                            file="",
                            line=int(e["step"][r]),
                        ),
                        log_time=_ns(t),
                    )
                    counts["/events"] += 1
            # --- the metric series ----------------------------------------------------------
            data = {c: series.column(c).to_numpy(zero_copy_only=False) for c in cols}
            for r in range(series.num_rows):
                row = {}
                for c in cols:
                    v = data[c][r]
                    if isinstance(v, np.bool_ | bool):
                        row[c] = bool(v)
                    else:
                        fv = float(v)
                        row[c] = fv if math.isfinite(fv) else None
                        if np.issubdtype(type(v), np.integer):
                            row[c] = int(v)
                metrics_ch.log(row, log_time=_ns(data["time"][r]))
                counts["/metrics"] += 1
        finally:
            writer.close()
    return ExportInfo(path, counts)


def _marker_array(T, solids: list[tuple], head, ros1: bool):
    """A visualization_msgs/MarkerArray of the obstacle ``solids`` (:func:`obstacle_solids`)."""
    Marker = T["visualization_msgs/msg/Marker"]
    Point, Quat, Vec3 = (T[f"geometry_msgs/msg/{k}"] for k in ("Point", "Quaternion", "Vector3"))
    Pose, Color = T["geometry_msgs/msg/Pose"], T["std_msgs/msg/ColorRGBA"]
    Duration = T["builtin_interfaces/msg/Duration"]
    r, g, b, alpha = OBSTACLE_RGBA
    markers = []
    for k, (kind, x, y, zc, dx, dy, h, yaw) in enumerate(solids):
        qx, qy, qz, qw = _yaw_quaternion(yaw)
        fields = {
            "header": head, "ns": "obstacles", "id": k,
            "type": Marker.CYLINDER if kind == "cylinder" else Marker.CUBE, "action": Marker.ADD,
            "pose": Pose(position=Point(x=x, y=y, z=zc), orientation=Quat(x=qx, y=qy, z=qz, w=qw)),
            "scale": Vec3(x=dx, y=dy, z=h), "color": Color(r=r, g=g, b=b, a=alpha),
            "lifetime": Duration(sec=0, nanosec=0), "frame_locked": True, "points": [],
            "colors": [], "text": "", "mesh_resource": "", "mesh_use_embedded_materials": False,
        }  # fmt: skip
        if not ros1:  # ROS 2's Marker has texture and mesh file fields too
            Image = T["sensor_msgs/msg/CompressedImage"]
            Mesh = T["visualization_msgs/msg/MeshFile"]
            fields.update(
                texture_resource="", uv_coordinates=[],
                texture=Image(header=head, format="", data=np.zeros(0, np.uint8)),
                mesh_file=Mesh(filename="", data=np.zeros(0, np.uint8)),
            )  # fmt: skip
        markers.append(Marker(**fields))
    return T["visualization_msgs/msg/MarkerArray"](markers=markers)


#: the rosbag formats of :func:`export_rosbag`
ROSBAG_FORMATS = ("rosbag1", "rosbag2")
#: rosgraph_msgs/Log (ROS 1) and rcl_interfaces/Log (ROS 2) levels of the event kinds
_ROS_LEVELS = {
    "rosbag1": {"Debug": 1, "Info": 2, "Warning": 4},
    "rosbag2": {"Debug": 10, "Info": 20, "Warning": 30},
}


def _recorded_agents(run_dir: Path):
    """The agents table of ``run_dir``; a ``ValueError`` when it holds no recorded step (a run
    stopped before its first part was written): there is nothing to export."""
    from shoal.sim.recording import read_table

    agents = read_table(run_dir, "agents")
    if agents.num_rows == 0:
        raise ValueError(f"{run_dir}: agents.parquet holds no recorded step (nothing to export)")
    return agents


def _columns(table, names: Sequence[str]) -> dict[str, np.ndarray]:
    return {c: table.column(c).to_numpy(zero_copy_only=False) for c in names}


def export_rosbag(
    run_dir: str | Path,
    fmt: str = "rosbag1",
    out: str | Path | None = None,
    *,
    events: Sequence[str] | None = None,
    log: Callable[[str], None] | None = None,
) -> ExportInfo:
    """Write ``run_dir`` as a rosbag; see the module docstring for the topics.

    ``fmt``: ``rosbag1`` (one ``.bag`` file, default ``RUN_DIR/run.bag``) or ``rosbag2`` (a
    folder, default ``RUN_DIR/run_rosbag2``). ``events``: the event kinds to export (default
    every recorded one). An existing bag is replaced (the new one is written beside it, then
    renamed). Returns the path and the message count per topic.
    """
    from rosbags.typesys import Stores, get_typestore

    from shoal.sim.recording import read_table, staged_output

    if fmt not in ROSBAG_FORMATS:
        raise ValueError(f"--to {fmt}: the rosbag formats are {', '.join(ROSBAG_FORMATS)}")
    ros1 = fmt == "rosbag1"
    run_dir = Path(run_dir)
    if out is not None:
        path = Path(out)
    else:
        path = run_dir / ("run.bag" if ros1 else "run_rosbag2")
    if ros1 and path.suffix.lower() != ".bag":
        raise ValueError(f"--out {path}: a ROS 1 bag must end in .bag")
    say = log or (lambda _s: None)
    store = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    T = store.types
    agents = _recorded_agents(run_dir)
    inter = read_table(run_dir, "interferers")
    ev = read_table(run_dir, "events") if (run_dir / "events.parquet").exists() else None
    a = _columns(agents, ("time", "step", "agent", "x", "y", "z", "vx", "vy", "vz", "mode"))
    i = _columns(inter, ("time", "interferer", "x", "y", "z", "vx", "vy", "vz"))
    path.parent.mkdir(parents=True, exist_ok=True)

    Time = T["builtin_interfaces/msg/Time"]
    Header = T["std_msgs/msg/Header"]
    Point, Quat, Vec3 = (T[f"geometry_msgs/msg/{k}"] for k in ("Point", "Quaternion", "Vector3"))
    Pose, Twist = T["geometry_msgs/msg/Pose"], T["geometry_msgs/msg/Twist"]
    PoseCov, TwistCov = (T[f"geometry_msgs/msg/{k}WithCovariance"] for k in ("Pose", "Twist"))
    Odometry, UInt8 = T["nav_msgs/msg/Odometry"], T["std_msgs/msg/UInt8"]
    log_type = "rosgraph_msgs/msg/Log" if ros1 else "rcl_interfaces/msg/Log"
    Log = T[log_type]
    zero_cov = np.zeros(36)
    upright = Quat(x=0.0, y=0.0, z=0.0, w=1.0)
    serialize = store.serialize_ros1 if ros1 else store.serialize_cdr

    def stamp(t: float):
        ns = _ns(t)
        return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)

    def header(t: float, frame: str):
        if ros1:
            return Header(seq=0, stamp=stamp(t), frame_id=frame)
        return Header(stamp=stamp(t), frame_id=frame)

    def odometry(t: float, child: str, cols: dict, r: int):
        where = Point(x=float(cols["x"][r]), y=float(cols["y"][r]), z=float(cols["z"][r]))
        vel = Vec3(x=float(cols["vx"][r]), y=float(cols["vy"][r]), z=float(cols["vz"][r]))
        return Odometry(
            header=header(t, FRAME),
            child_frame_id=child,
            pose=PoseCov(pose=Pose(position=where, orientation=upright), covariance=zero_cov),
            twist=TwistCov(
                twist=Twist(linear=vel, angular=Vec3(x=0.0, y=0.0, z=0.0)),
                covariance=zero_cov,
            ),
        )

    # under a name of this process's own (a ROS 2 bag names its database after its folder:
    # the final name, in a staging folder), renamed into place when whole
    with staged_output(path) as tmp:
        counts: dict[str, int] = {}
        if ros1:
            from rosbags.rosbag1 import Writer as Writer1

            writer = Writer1(tmp)
        else:
            from rosbags.rosbag2 import Writer as Writer2

            writer = Writer2(tmp, version=8)
        conns: dict[str, object] = {}

        def conn(topic: str, msgtype: str, latched: bool = False):
            if topic not in conns:
                extra = {"latching": 1} if (ros1 and latched) else {}
                conns[topic] = writer.add_connection(topic, msgtype, typestore=store, **extra)
                counts[topic] = 0
            return conns[topic]

        def write(topic: str, msgtype: str, t: float, msg, latched: bool = False) -> None:
            writer.write(conn(topic, msgtype, latched), _ns(t), serialize(msg, msgtype))
            counts[topic] += 1

        writer.open()
        try:
            solids = obstacle_solids(run_dir, float(a["z"].max(initial=0.0)) + OPEN_TOP_MARGIN)
            if solids:
                write("/world/obstacles", "visualization_msgs/msg/MarkerArray", 0.0,
                      _marker_array(T, solids, header(0.0, FRAME), ros1), latched=True)  # fmt: skip
            n_steps = len(np.unique(a["step"]))
            per_step = agents.num_rows // max(n_steps, 1)
            say(f"exporting {n_steps} steps of {per_step} agents to {path}")
            last_mode: dict[int, int] = {}
            for r in range(agents.num_rows):
                t, j = float(a["time"][r]), int(a["agent"][r])
                write(f"/uav{j}/odometry", "nav_msgs/msg/Odometry", t,
                      odometry(t, f"uav{j}/base_link", a, r))  # fmt: skip
                mode = int(a["mode"][r])
                if last_mode.get(j) != mode:
                    write(f"/uav{j}/mode", "std_msgs/msg/UInt8", t, UInt8(data=mode), latched=True)
                    last_mode[j] = mode
            for r in range(inter.num_rows):
                t, k = float(i["time"][r]), int(i["interferer"][r])
                write(f"/interferer{k}/odometry", "nav_msgs/msg/Odometry", t,
                      odometry(t, f"interferer{k}/base_link", i, r))  # fmt: skip
            if ev is not None and ev.num_rows:
                e = _columns(ev, ("time", "step", "kind", "agent", "other", "origin", "timestamp",
                                  "present"))  # fmt: skip
                levels = _ROS_LEVELS[fmt]
                kept = 0
                for r in range(ev.num_rows):
                    kind = str(e["kind"][r])
                    if events is not None and kind not in events:
                        continue
                    t = float(e["time"][r])
                    text = _event_text(
                        kind, int(e["agent"][r]), int(e["other"][r]), int(e["origin"][r]),
                        float(e["timestamp"][r]), bool(e["present"][r]),
                    )  # fmt: skip
                    fields = {
                        "level": levels[EVENT_LEVELS.get(kind, "Info")], "name": kind,
                        "msg": text, "file": "", "function": "", "line": int(e["step"][r]),
                    }  # fmt: skip
                    if ros1:
                        msg = Log(header=header(t, FRAME), topics=[], **fields)
                    else:
                        msg = Log(stamp=stamp(t), **fields)
                    write("/events", log_type, t, msg)
                    kept += 1
                say(f"exported {kept:,} events")
        finally:
            writer.close()
    return ExportInfo(path, counts)
