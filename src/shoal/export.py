"""Export a run folder for robotics log viewers: MCAP for Foxglove and Lichtblick.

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
=================  ==========================  ==============================================

Every message's log time and timestamp is the simulated time (ns from 0), so a viewer plays
the run from 1970-01-01T00:00:00 on. The scene's frame is ``world`` (x, y, z in m, z up).
Only what was recorded is exported (a run with ``record.events: false`` has no ``/events``);
nothing is simulated. Needs the ``viz`` extra (``pip install 'shoal[viz]'``).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = ["EVENT_LEVELS", "ExportInfo", "export_mcap"]

FRAME = "world"
MODE_NAMES = ("Normal", "Active", "Passive")
#: RGBA in [0, 1], the colours of the animations and figures
MODE_RGBA = ((0.122, 0.467, 0.706, 1.0), (1.0, 0.498, 0.055, 1.0), (0.08, 0.08, 0.08, 1.0))
INTERFERER_RGBA = (0.839, 0.153, 0.157, 1.0)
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

    from shoal.animate import scenario_facts
    from shoal.recording import read_table

    run_dir = Path(run_dir)
    path = Path(out) if out is not None else run_dir / "run.mcap"
    if path.suffix.lower() != ".mcap":
        raise ValueError(f"--out {path}: the file must end in .mcap")
    say = log or (lambda _s: None)
    name, body_radius, _ = scenario_facts(run_dir)
    agents = read_table(run_dir, "agents")
    inter = read_table(run_dir, "interferers")
    series = read_table(run_dir, "timeseries")
    has_events = (run_dir / "events.parquet").exists()
    ev = read_table(run_dir, "events") if has_events else None
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    if tmp.exists():
        tmp.unlink()
    counts = {"/swarm": 0, "/events": 0, "/metrics": 0}
    ctx = foxglove.Context()
    writer = foxglove.open_mcap(tmp, context=ctx)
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

        def sphere(x: float, y: float, z: float, scale: Vector3, color: Color) -> SpherePrimitive:
            where = Pose(position=Vector3(x=x, y=y, z=z), orientation=upright)
            return SpherePrimitive(pose=where, size=scale, color=color)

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
                                float(i["x"][q]), float(i["y"][q]), float(i["z"][q]), isize, icolor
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
    tmp.replace(path)
    return ExportInfo(path, counts)
