"""A new user's first minutes: missing extras named before any work, the compile notice, the
numba cache message, progress in logs, ``validate`` / ``scenarios --show``, the event-kind
selection, units in the Parquet files, figure labels that do not collide."""

from __future__ import annotations

import importlib.util
import types

import numba
import numpy as np
import pyarrow.parquet as pq
import pytest
import yaml
from typer.testing import CliRunner

import shoal.jit as jit
from shoal import __version__
from shoal.cli import _progress_lines, app
from shoal.sim.recording import read_table
from shoal.sim.scenario import builtin_scenarios, load_scenario
from shoal.sim.simulate import run

runner = CliRunner()


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    folder = tmp_path_factory.mktemp("first") / "evasion"
    run(load_scenario("evasion", ["duration=22"]), folder)
    return folder


def _hide(monkeypatch, *modules):
    real = importlib.util.find_spec

    def find_spec(name, *args, **kwargs):
        if name in modules:
            return None
        return real(name, *args, **kwargs)

    monkeypatch.setattr(importlib.util, "find_spec", find_spec)


@pytest.mark.parametrize(
    ("argv", "hidden", "extra", "named"),
    [
        (["plot", "{run}"], ("matplotlib",), "plot", "matplotlib"),
        (["reproduce", "--out", "{tmp}/rep"], ("markdown",), "plot", "markdown"),
        (
            ["animate", "{run}", "--out", "{tmp}/a.mp4"],
            ("imageio_ffmpeg",),
            "viz",
            "imageio-ffmpeg",
        ),
        (["animate", "{run}", "--out", "{tmp}/a.gif"], ("PIL",), "viz", "pillow"),
        (["export", "{run}", "--out", "{tmp}/a.mcap"], ("foxglove",), "viz", "foxglove-sdk"),
    ],
)
def test_a_missing_extra_is_named_before_any_work(
    monkeypatch, small_run, tmp_path, argv, hidden, extra, named
):
    import shoal.studies.reproduce

    def no_work(*_a, **_k):
        raise AssertionError("the command started its work without its extra")

    monkeypatch.setattr(shoal.studies.reproduce, "reproduce", no_work)
    _hide(monkeypatch, *hidden)
    argv = [a.format(run=small_run, tmp=tmp_path) for a in argv]
    res = runner.invoke(app, argv)
    assert res.exit_code == 2, res.output
    assert f"needs the {extra} extra ({named} not installed)" in res.output
    assert f"pip install 'shoal[{extra}]'" in res.output
    assert "Traceback" not in res.output
    assert not list(tmp_path.iterdir())  # nothing written


def test_the_first_compile_of_a_shoal_kernel_says_so_once(monkeypatch, capsys):
    monkeypatch.setattr(jit, "_said", set())

    def body(x):
        return x + 1

    def make(name):
        return numba.njit(cache=False)(
            types.FunctionType(body.__code__, {"__name__": name}, "f_" + name.replace(".", "_"))
        )

    make("elsewhere")(1)  # not a shoal kernel: no notice
    assert jit.COMPILE_NOTICE not in capsys.readouterr().err
    make("shoal.some_kernels")(1)
    make("shoal.other_kernels")(2)
    assert capsys.readouterr().err.count(jit.COMPILE_NOTICE) == 1


def test_an_unwritable_cache_compiles_without_it_and_names_the_fix(monkeypatch, capsys):
    monkeypatch.setattr(jit, "_said", set())
    real = numba.njit

    def njit(*args, cache=False, **kwargs):
        if cache:
            raise RuntimeError("cannot cache function 'f': no locator available for file 'x.py'")
        return real(*args, cache=cache, **kwargs)

    monkeypatch.setattr(jit.numba, "njit", njit)

    def plus_two(x):
        return x + 2

    kernel = jit.jit(plus_two)
    assert kernel(1) == 3
    err = capsys.readouterr().err
    assert "NUMBA_CACHE_DIR" in err and "cannot write its kernel cache" in err
    jit.jit(plus_two)
    assert "NUMBA_CACHE_DIR" not in capsys.readouterr().err  # said once

    def other(*args, cache=False, **kwargs):
        raise RuntimeError("something else")

    monkeypatch.setattr(jit.numba, "njit", other)
    with pytest.raises(RuntimeError, match="something else"):
        jit.jit(plus_two)


def test_progress_lines_for_logs(capsys):
    now = [0.0]
    update = _progress_lines(600, every=10.0, clock=lambda: now[0])
    for k in range(0, 601, 10):
        now[0] = k * 0.1  # 1 s of wall time per 10 steps
        update(k, 600)
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines[0] == "simulating: 100/600 steps (17 %), about 50 s left"
    assert lines[-1] == "simulating: 600/600 steps (100 %)"
    assert len(lines) == 6  # every 10 s of the 60 s, the last one at the end


def test_run_piped_into_a_log_prints_progress_lines(tmp_path, monkeypatch):
    import shoal.cli as cli

    monkeypatch.setattr(cli, "PROGRESS_SECONDS", 0.0)
    monkeypatch.setattr(cli._progress_lines, "__defaults__", (0.0, None))
    res = runner.invoke(
        app, ["run", "evasion", "--duration", "2", "--set", "swarm.positions=null",
              "--set", "swarm.n=1000", "--set", "swarm.generator.kind=disc",
              "--out", str(tmp_path / "r")],
    )  # fmt: skip
    assert res.exit_code == 0, res.output
    assert "simulating: 20/20 steps (100 %)" in res.output


def test_validate_prints_the_resolved_scenario_or_ok(tmp_path):
    res = runner.invoke(app, ["validate", "open-flock", "--set", "swarm.n=40"])
    assert res.exit_code == 0
    doc = yaml.safe_load(res.output)
    assert res.output.startswith("# ok: open-flock is a valid scenario")
    assert doc["swarm"]["n"] == 40 and doc["timing"]["control_dt"] == 0.1  # defaults filled
    res = runner.invoke(app, ["validate", "open-flock", "--quiet"])
    assert res.exit_code == 0 and res.output.startswith("ok: open-flock is a valid scenario")
    assert "timing" not in res.output


def test_scenarios_show_prints_a_starting_file(tmp_path):
    res = runner.invoke(app, ["scenarios", "--show", "open-flock"])
    assert res.exit_code == 0
    assert res.output == builtin_scenarios()["open-flock"].read_text()
    mine = tmp_path / "my-scenario.yaml"
    mine.write_text(res.output)
    assert runner.invoke(app, ["validate", str(mine), "-q"]).exit_code == 0
    res = runner.invoke(app, ["scenarios", "--show", "nope"])
    assert res.exit_code == 2 and "open-flock" in res.output


def test_record_events_keeps_the_kinds_selected(small_run, tmp_path):
    run(load_scenario("evasion", ["duration=22", "record.events=[mode, detect, send]"]),
        tmp_path / "sel")  # fmt: skip
    full = read_table(small_run, "events")
    sel = read_table(tmp_path / "sel", "events")
    kinds = full.column("kind").to_numpy(zero_copy_only=False)
    keep = np.isin(kinds, ["mode", "detect", "send"])
    assert set(sel.column("kind").to_pylist()) == {"mode", "detect", "send"}
    assert "deliver" in set(kinds)  # the full log has more kinds
    for col in ("step", "agent", "other", "origin"):
        np.testing.assert_array_equal(sel.column(col).to_numpy(), full.column(col).to_numpy()[keep])
    # the simulation is the same
    a, b = read_table(small_run, "agents"), read_table(tmp_path / "sel", "agents")
    assert a.equals(b)
    with pytest.raises(ValueError, match="'dispatch' is not an event kind"):
        load_scenario("evasion", ["record.events=[mode, dispatch]"])
    assert load_scenario("evasion", ["record.events=false"]).record.events is False


def test_parquet_files_carry_units_and_the_version(small_run):
    for table, column, unit in [
        ("agents", "x", "m"), ("agents", "vx", "m/s"), ("events", "timestamp", "s"),
        ("timeseries", "min_interferer_distance", "m"), ("interferers", "time", "s"),
    ]:  # fmt: skip
        part = sorted((small_run / f"{table}.parquet").glob("part-*.parquet"))[0]
        schema = pq.read_schema(part)
        assert schema.metadata[b"shoal_version"] == __version__.encode()
        assert schema.field(column).metadata[b"unit"] == unit.encode()
        assert schema.field("step").metadata is None  # a count has no unit


def test_time_labels_of_a_stopped_interferer_do_not_overlap():
    from shoal.view.plots import _time_labels

    pts = np.array([[-40.0, 1], [-22, 1], [-4, 1], [12, 1], [12, 1], [12.1, 1]])
    labels = _time_labels(pts, np.array([0.0, 10, 20, 30, 40, 50]), min_gap=1.0)
    assert [text for _, text in labels] == ["t=0 s", "t=10 s", "t=20 s", "t=30-50 s"]


def test_report_html_is_one_self_contained_file(tmp_path):
    pytest.importorskip("markdown")
    from shoal.studies.reproduce import _html

    (tmp_path / "ev").mkdir()
    png = b"\x89PNG\r\n\x1a\n" + bytes(range(64))
    (tmp_path / "ev" / "modes.png").write_bytes(png)
    (tmp_path / "report.md").write_text(
        "# report\n\n![modes](ev/modes.png)\n\n![gone](ev/gone.png)\n\n| a | b |\n|---|---|\n"
        "| 1 | 2 |\n"
    )
    _html(tmp_path / "report.md")
    html = (tmp_path / "report.html").read_text()
    import base64

    assert f'src="data:image/png;base64,{base64.b64encode(png).decode()}"' in html
    assert 'src="ev/modes.png"' not in html
    assert 'src="ev/gone.png"' in html  # a missing file stays a link, visibly broken
    assert "<table>" in html
