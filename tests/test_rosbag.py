"""``shoal export --to rosbag1|rosbag2``: the bag ``rosbags`` reads back holds, per topic, one
message per recorded row (odometry), per mode change (modes) and per event (events), with the
values and stamps of the run's Parquet tables. No ROS installation is needed."""

from __future__ import annotations

import numpy as np
import pytest
from typer.testing import CliRunner

pytest.importorskip("rosbags", reason="the rosbag export needs the ros extra (rosbags)")

from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from shoal.cli import app
from shoal.sim.recording import read_table
from shoal.sim.scenario import load_scenario
from shoal.sim.simulate import run
from shoal.view.export import export_rosbag

runner = CliRunner()


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    out = tmp_path_factory.mktemp("rosbag") / "evasion"
    run(load_scenario("evasion", ["duration=22"]), out)
    return out


def _table(folder, name):
    t = read_table(folder, name)
    return {c: t.column(c).to_numpy(zero_copy_only=False) for c in t.column_names}


def _messages(path, fmt):
    """topic -> [(log time ns, message type, decoded message)] in log-time order."""
    store = get_typestore(Stores.ROS1_NOETIC if fmt == "rosbag1" else Stores.ROS2_HUMBLE)
    out: dict[str, list] = {}
    with AnyReader([path], default_typestore=store) as reader:
        for conn, t, raw in reader.messages():
            out.setdefault(conn.topic, []).append(
                (t, conn.msgtype, reader.deserialize(raw, conn.msgtype))
            )
    return out


@pytest.mark.parametrize("fmt", ["rosbag1", "rosbag2"])
def test_bag_holds_the_runs_tables(folder, tmp_path, fmt):
    out = tmp_path / ("run.bag" if fmt == "rosbag1" else "run_bag2")
    info = export_rosbag(folder, fmt, out)
    assert info.path == out and out.exists()
    got = _messages(out, fmt)
    agents, inter, ev = (_table(folder, k) for k in ("agents", "interferers", "events"))
    n = int(agents["agent"].max()) + 1
    assert set(got) == {f"/uav{j}/odometry" for j in range(n)} | {
        f"/uav{j}/mode" for j in range(n)
    } | {"/interferer0/odometry", "/events"}
    assert {k: len(v) for k, v in got.items()} == info.messages
    for j in range(n):
        rows = agents["agent"] == j
        odo = got[f"/uav{j}/odometry"]
        assert len(odo) == rows.sum()
        assert {m for _, m, _ in odo} == {"nav_msgs/msg/Odometry"}
        pos = np.array([[d.pose.pose.position.x, d.pose.pose.position.y,
                         d.pose.pose.position.z] for *_, d in odo])  # fmt: skip
        vel = np.array([[d.twist.twist.linear.x, d.twist.twist.linear.y,
                         d.twist.twist.linear.z] for *_, d in odo])  # fmt: skip
        np.testing.assert_array_equal(pos[:, 0], agents["x"][rows])
        np.testing.assert_array_equal(pos[:, 1], agents["y"][rows])
        np.testing.assert_array_equal(vel[:, 0], agents["vx"][rows])
        stamps = np.array([d.header.stamp.sec + 1e-9 * d.header.stamp.nanosec for *_, d in odo])
        np.testing.assert_allclose(stamps, agents["time"][rows], atol=1e-9)
        assert [t for t, *_ in odo] == [round(x * 1e9) for x in agents["time"][rows]]
        assert odo[0][2].header.frame_id == "world"
        assert odo[0][2].child_frame_id == f"uav{j}/base_link"
        # the modes: the first step's, then one message per change, at the change's time
        modes = agents["mode"][rows]
        change = np.flatnonzero(np.r_[True, modes[1:] != modes[:-1]])
        mode_msgs = got[f"/uav{j}/mode"]
        assert [d.data for *_, d in mode_msgs] == modes[change].tolist()
        assert [t for t, *_ in mode_msgs] == [round(x * 1e9) for x in agents["time"][rows][change]]
    assert len(got["/interferer0/odometry"]) == len(inter["x"])
    ix = [d.pose.pose.position.x for *_, d in got["/interferer0/odometry"]]
    np.testing.assert_array_equal(ix, inter["x"])
    # every event, in order, with its kind, step and time
    logs = got["/events"]
    assert len(logs) == len(ev["kind"]) > 0
    assert [d.name for *_, d in logs] == ev["kind"].tolist()
    assert [d.line for *_, d in logs] == ev["step"].tolist()
    assert [t for t, *_ in logs] == [round(x * 1e9) for x in ev["time"]]
    assert any(d.msg.startswith("agent ") and "->" in d.msg for *_, d in logs)
    # Active / Passive were reached: the run exercised the modes the bag records
    assert (agents["mode"] > 0).any()


def test_cli_writes_both_formats_and_filters_events(folder, tmp_path):
    out = tmp_path / "detect.bag"
    res = runner.invoke(
        app, ["export", str(folder), "--to", "rosbag1", "--out", str(out), "--events", "detect"]
    )
    assert res.exit_code == 0, res.output
    logs = _messages(out, "rosbag1")["/events"]
    kinds = _table(folder, "events")["kind"]
    assert len(logs) == int((kinds == "detect").sum()) > 0
    assert {d.name for *_, d in logs} == {"detect"}
    res = runner.invoke(app, ["export", str(folder), "--to", "rosbag2"])
    assert res.exit_code == 0, res.output
    assert (folder / "run_rosbag2" / "metadata.yaml").exists()
    assert not list(folder.glob(".*tmp*"))  # staged, then renamed
    res = runner.invoke(app, ["export", str(folder), "--to", "rosbag1", "--out", "x.mcap"])
    assert res.exit_code == 2 and "must end in .bag" in res.output
    res = runner.invoke(app, ["export", str(folder), "--to", "rosbag3"])
    assert res.exit_code == 2 and "mcap, rosbag1, rosbag2" in res.output


def test_a_run_without_event_log_exports_no_events_topic(tmp_path):
    folder = tmp_path / "quiet"
    run(load_scenario("evasion", ["duration=2", "record.events=false"]), folder)
    assert not (folder / "events.parquet").exists()
    info = export_rosbag(folder, "rosbag2")
    got = _messages(info.path, "rosbag2")
    assert "/events" not in got and len(got["/uav0/odometry"]) == 20
    assert [d.data for *_, d in got["/uav0/mode"]] == [0]  # Normal throughout: one message


@pytest.mark.parametrize("fmt", ["rosbag1", "rosbag2"])
def test_two_exports_of_one_bag_at_once_never_mix(folder, tmp_path, monkeypatch, fmt):
    """A second export of the same bag that starts and ends while the first writes: each
    writes under a name of its own, so both succeed and the bag left is whole (the last to
    finish), with no staging file beside it."""
    import shoal.view.export as export

    path = tmp_path / ("run.bag" if fmt == "rosbag1" else "run_rosbag2")
    real, inner = export._ns, []

    def ns(t):  # each message's time: the first export's writer is open
        if not inner:
            inner.append(None)
            inner[0] = export_rosbag(folder, fmt, path)
        return real(t)

    monkeypatch.setattr(export, "_ns", ns)
    outer = export_rosbag(folder, fmt, path)
    assert inner[0] is not None and outer.messages == inner[0].messages
    assert [p.name for p in tmp_path.iterdir()] == [path.name]
    got = _messages(path, fmt)
    assert {t: len(m) for t, m in got.items()} == outer.messages
