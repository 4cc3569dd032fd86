"""``shoal export --to mcap``: the file the ``mcap`` reader opens holds, in Foxglove's
documented schemas, what the Parquet tables hold."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest
from typer.testing import CliRunner

pytest.importorskip("foxglove")
pytest.importorskip("mcap")
pytest.importorskip("mcap_protobuf")

from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from shoal.cli import app
from shoal.sim.recording import read_table
from shoal.sim.scenario import load_scenario
from shoal.sim.simulate import run
from shoal.view.export import MODE_NAMES, MODE_RGBA, export_mcap

runner = CliRunner()


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    root = tmp_path_factory.mktemp("export")
    folder = root / "evasion"
    run(load_scenario("evasion", ["duration=22"]), folder)
    info = export_mcap(folder, root / "evasion.mcap")
    return folder, info


def _table(folder, name):
    t = read_table(folder, name)
    return {c: t.column(c).to_numpy(zero_copy_only=False) for c in t.column_names}


def _read(path, topic):
    """(schema, channel, message, decoded) of every message on ``topic``; JSON topics are
    decoded with json, protobuf ones with their embedded schema."""
    with open(path, "rb") as fh:
        if topic == "/metrics":
            return [
                (schema, channel, message, json.loads(message.data))
                for schema, channel, message in make_reader(fh).iter_messages(topics=[topic])
            ]
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        return [
            (schema, channel, message, decoded)
            for schema, channel, message, decoded in reader.iter_decoded_messages(topics=[topic])
        ]


def test_topics_use_the_schemas_foxglove_documents(exported):
    _, info = exported
    with open(info.path, "rb") as fh:
        summary = make_reader(fh).get_summary()
    by_topic = {
        ch.topic: (
            summary.schemas[ch.schema_id],
            ch,
            summary.statistics.channel_message_counts[cid],
        )
        for cid, ch in summary.channels.items()
    }
    assert by_topic["/swarm"][0].name == "foxglove.SceneUpdate"
    assert by_topic["/events"][0].name == "foxglove.Log"
    assert by_topic["/swarm"][0].encoding == "protobuf" == by_topic["/swarm"][1].message_encoding
    assert by_topic["/metrics"][1].message_encoding == "json"
    assert by_topic["/metrics"][0].encoding == "jsonschema"
    assert {t: c for t, (_, _, c) in by_topic.items()} == info.messages


def test_scene_has_an_entity_per_agent_and_interferer_at_the_recorded_positions(exported):
    folder, info = exported
    agents, inter = _table(folder, "agents"), _table(folder, "interferers")
    steps = np.unique(agents["step"])
    msgs = _read(info.path, "/swarm")
    assert len(msgs) == len(steps) == info.messages["/swarm"]
    n, m = len(np.unique(agents["agent"])), len(np.unique(inter["interferer"]))
    # a step when some agent is not Normal, to check colours of more than one mode
    k = int(agents["step"][agents["mode"] != 0][0])
    _, _, message, scene = msgs[int(np.searchsorted(steps, k))]
    rows = np.flatnonzero(agents["step"] == k)
    t = float(agents["time"][rows[0]])
    assert message.log_time == round(t * 1e9)
    assert len(scene.entities) == n + m
    assert len({int(agents["mode"][r]) for r in rows}) > 1
    for ent, r in zip(scene.entities[:n], rows, strict=True):
        assert ent.id == f"agent/{int(agents['agent'][r])}"
        assert ent.frame_id == "world"
        p = ent.spheres[0].pose.position
        assert (p.x, p.y, p.z) == (agents["x"][r], agents["y"][r], agents["z"][r])
        mode = int(agents["mode"][r])
        c = ent.spheres[0].color
        assert (c.r, c.g, c.b, c.a) == pytest.approx(MODE_RGBA[mode])
        assert {kv.key: kv.value for kv in ent.metadata}["mode"] == MODE_NAMES[mode]
        assert ent.timestamp.seconds + ent.timestamp.nanos * 1e-9 == pytest.approx(t)
    q = int(np.flatnonzero(inter["step"] == k)[0])
    ip = scene.entities[n].spheres[0].pose.position
    assert scene.entities[n].id == "interferer/0"
    assert (ip.x, ip.y, ip.z) == (inter["x"][q], inter["y"][q], inter["z"][q])


def test_events_are_log_messages_in_order(exported):
    folder, info = exported
    events = _table(folder, "events")
    msgs = _read(info.path, "/events")
    assert len(msgs) == len(events["kind"]) == info.messages["/events"]
    assert [d.name for *_, d in msgs] == list(events["kind"])
    assert [mm.log_time for _, _, mm, _ in msgs] == [round(t * 1e9) for t in events["time"]]
    assert [d.line for *_, d in msgs] == list(events["step"])
    first = int(np.flatnonzero(events["kind"] == "mode")[0])
    text = next(d.message for *_, d in msgs if d.name == "mode")
    old, new = MODE_NAMES[int(events["origin"][first])], MODE_NAMES[int(events["other"][first])]
    assert text == f"agent {int(events['agent'][first])}: {old} -> {new}"


def test_metric_series_are_one_json_message_per_step(exported):
    folder, info = exported
    series = _table(folder, "timeseries")
    msgs = _read(info.path, "/metrics")
    assert len(msgs) == len(series["step"]) == info.messages["/metrics"]
    docs = [d for *_, d in msgs]
    assert [d["n_active"] for d in docs] == list(series["n_active"])
    assert [d["step"] for d in docs] == list(series["step"])
    np.testing.assert_allclose(
        [d["min_interferer_distance"] for d in docs], series["min_interferer_distance"]
    )
    assert max(d["n_active"] for d in docs) > 0  # the alarm at 17 s is in the series


def test_cli_export_selects_event_kinds_and_refuses_other_formats(exported, tmp_path):
    folder, _ = exported
    out = tmp_path / "modes.mcap"
    res = runner.invoke(app, ["export", str(folder), "--out", str(out), "--events", "mode,detect"])
    assert res.exit_code == 0, res.output
    kinds = _table(folder, "events")["kind"]
    names = [d.name for *_, d in _read(out, "/events")]
    assert len(names) == int(np.isin(kinds, ["mode", "detect"]).sum()) > 0
    assert set(names) == {"mode", "detect"}
    res = runner.invoke(app, ["export", str(folder), "--to", "rosbag"])
    assert res.exit_code == 2 and "the formats are: mcap" in res.output
    res = runner.invoke(app, ["export", str(folder), "--events", "mode,nope"])
    assert res.exit_code == 2 and "nope not an event kind" in res.output


def test_a_run_without_event_log_exports_no_events(tmp_path):
    folder = tmp_path / "quiet"
    run(load_scenario("evasion", ["duration=3", "record.events=false"]), folder)
    info = export_mcap(folder)
    assert info.path == folder / "run.mcap"
    assert info.messages["/events"] == 0 and info.messages["/swarm"] == 30


def _stopped_before_its_first_part(folder):
    """A run folder as a run killed before it wrote its first part leaves it: the tables'
    folders empty, no progress file."""
    run(load_scenario("evasion", ["duration=1"]), folder)
    for name in ("agents", "interferers", "events", "timeseries"):
        for part in (folder / f"{name}.parquet").iterdir():
            part.unlink()
    (folder / "progress.json").unlink()
    assert read_table(folder, "agents").num_rows == 0
    return folder


@pytest.mark.parametrize("fmt", ["mcap", "rosbag1", "rosbag2"])
def test_a_run_that_recorded_no_step_is_refused_in_one_line(tmp_path, fmt):
    if fmt != "mcap":
        pytest.importorskip("rosbags")
    folder = _stopped_before_its_first_part(tmp_path / "early")
    res = runner.invoke(app, ["export", str(folder), "--to", fmt])
    assert res.exit_code == 2, res.output
    assert res.output.strip().splitlines() == [
        f"error: {folder}: agents.parquet holds no recorded step (nothing to export)"
    ]
    assert not [p for p in folder.iterdir() if p.name.startswith(("run.", "run_", ".run"))]


# -- every topic, the world's obstacles (issue 26) -------------------------------------------


def _docs_recipe() -> str:
    from pathlib import Path

    text = (Path(__file__).parents[1] / "docs" / "visualisation.md").read_text()
    blocks = [b.split("```", 1)[0] for b in text.split("```python\n")[1:]]
    (recipe,) = [b for b in blocks if "iter_decoded_messages" in b]
    return recipe


def test_the_docs_mcap_recipe_reads_every_topic(exported, capsys):
    _, info = exported
    recipe = _docs_recipe()
    assert 'path = "runs/flock/run.mcap"' in recipe
    space: dict = {}
    exec(recipe.replace("runs/flock/run.mcap", str(info.path)), space)
    seen = space["seen"]
    assert dict(seen) == {t: c for t, c in info.messages.items() if c}
    assert set(seen) >= {"/swarm", "/events", "/metrics"}


@pytest.fixture(scope="module")
def forest(tmp_path_factory):
    folder = tmp_path_factory.mktemp("forest") / "forest"
    run(load_scenario("forest", ["duration=0.5"]), folder)
    return folder, json.loads((folder / "obstacles.json").read_text())


def test_the_forest_poles_are_a_static_scene_entity(forest, tmp_path):
    from shoal.view.export import read_mcap

    folder, doc = forest
    info = export_mcap(folder, tmp_path / "f.mcap")
    assert info.messages["/world"] == 1
    world = [(t, m) for topic, t, m in read_mcap(info.path) if topic == "/world"]
    assert len(world) == 1 and world[0][0] == 0
    (entity,) = world[0][1].entities
    assert entity.id == "obstacles" and entity.frame_id == "world"
    assert entity.lifetime.seconds == 0 and entity.lifetime.nanos == 0  # stays
    poles = doc["cylinders"]
    assert len(entity.cylinders) == len(poles) > 0 and not entity.cubes
    z_top = float(read_table(folder, "agents").column("z").to_numpy().max()) + 5.0
    for c, (x, y, r, bottom, top) in zip(entity.cylinders, poles, strict=True):
        assert (c.pose.position.x, c.pose.position.y) == pytest.approx((x, y))
        assert c.size.x == pytest.approx(2 * r) and c.size.y == pytest.approx(2 * r)
        hi = z_top if top is None else top
        assert c.pose.position.z - c.size.z / 2 == pytest.approx(bottom)
        assert c.pose.position.z + c.size.z / 2 == pytest.approx(hi)


def test_a_run_without_obstacles_has_no_world_topic(exported):
    from shoal.view.export import read_mcap

    _, info = exported
    assert "/world" not in info.messages
    assert "/world" not in {topic for topic, _, _ in read_mcap(info.path)}


@pytest.mark.parametrize("fmt", ["rosbag1", "rosbag2"])
def test_the_forest_poles_are_a_marker_array_in_the_rosbags(forest, tmp_path, fmt):
    pytest.importorskip("rosbags")
    from rosbags.highlevel import AnyReader

    from shoal.view.export import export_rosbag

    folder, doc = forest
    out = tmp_path / ("f.bag" if fmt == "rosbag1" else "f_rosbag2")
    info = export_rosbag(folder, fmt, out)
    assert info.messages["/world/obstacles"] == 1
    with AnyReader([info.path]) as reader:
        conns = [c for c in reader.connections if c.topic == "/world/obstacles"]
        assert [c.msgtype for c in conns] == ["visualization_msgs/msg/MarkerArray"]
        ((_, stamp, raw),) = list(reader.messages(connections=conns))
        markers = reader.deserialize(raw, conns[0].msgtype).markers
    assert stamp == 0 and len(markers) == len(doc["cylinders"])
    m = markers[0]
    assert m.type == 3 and m.ns == "obstacles" and m.header.frame_id == "world"  # CYLINDER
    x, y, r = doc["cylinders"][0][:3]
    assert (m.pose.position.x, m.pose.position.y, m.scale.x) == pytest.approx((x, y, 2 * r))


def test_an_unwritable_place_is_named_in_one_line(exported, monkeypatch):
    """The SDK's own error names no file: the refusal names the one it could not write."""
    import foxglove

    def refuse(path, **kwargs):
        raise PermissionError("Operation not permitted (os error 1)")

    folder = exported[0]
    monkeypatch.setattr(foxglove, "open_mcap", refuse)
    res = CliRunner().invoke(app, ["export", str(folder), "--out", str(folder / "x.mcap")])
    lines = [line for line in res.output.splitlines() if line.strip()]
    assert res.exit_code == 2 and len(lines) == 1, res.output
    stage = re.escape(str(folder / ".x.mcap.")) + r"\w+\.tmp/x\.mcap"  # its staging name
    assert re.fullmatch(
        f"error: cannot use {stage}: Operation not permitted \\(os error 1\\)", lines[0]
    ), lines
    assert not list(folder.glob(".x.mcap*"))  # the staging folder went with the error


def test_two_exports_of_one_file_at_once_never_mix(exported, tmp_path, monkeypatch):
    """A second export of the same MCAP file that starts and ends while the first writes:
    each writes under a name of its own, so both succeed and the file left is whole."""
    import shoal.view.export as export

    folder, _ = exported
    path = tmp_path / "run.mcap"
    real, inner = export._ns, []

    def ns(t):  # each message's time: the first export's file is open
        if not inner:
            inner.append(None)
            inner[0] = export_mcap(folder, path)
        return real(t)

    monkeypatch.setattr(export, "_ns", ns)
    outer = export_mcap(folder, path)
    assert inner[0] is not None and outer.messages == inner[0].messages
    assert [p.name for p in tmp_path.iterdir()] == [path.name]
    assert len(_read(path, "/metrics")) == outer.messages["/metrics"]
    assert len(_read(path, "/swarm")) == outer.messages["/swarm"]
