"""Run and sweep folders under attack: hostile files, two writers, damaged parts, refused
resumes that leave the folder alone."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from shoal.cli import app
from shoal.onboard.params import ParamsError
from shoal.sim.recording import TABLES, read_table
from shoal.sim.runs import FolderBusy, folder_state, hold_folder, run_status
from shoal.sim.scenario import load_scenario
from shoal.sim.simulate import CHECKPOINT, load_checkpoint, run

SMALL = ["duration=3", "record.chunk_steps=7"]
ARGS = [f"--set={o}" for o in SMALL]


def _cli(*args: str):
    res = CliRunner().invoke(app, list(args))
    return res.exit_code, res.output


def _one_line_refusal(code: int, out: str, *needles: str) -> None:
    assert code == 2, out
    lines = [line for line in out.strip().splitlines() if line.strip()]
    assert len(lines) == 1, out
    assert "Traceback" not in out
    for n in needles:
        assert n in out, out


@pytest.fixture(scope="module")
def complete(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("complete") / "run"
    run(load_scenario("evasion", SMALL), folder)
    return folder


def _interrupt(sc, folder: Path, at: int) -> None:
    """Run ``sc`` into ``folder`` and stop it as Ctrl-C would after step ``at``."""

    def stop(k, n):
        if k == at:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run(sc, folder, progress=stop)


def _copy(src: Path, dst: Path) -> Path:
    import shutil

    shutil.copytree(src, dst)
    return dst


# -- 1: every folder file read bounded, regular files only ------------------------------------


@pytest.mark.parametrize("name", ["metrics.json", "scenario.yaml"])
def test_a_folder_file_that_is_dev_zero_is_refused_at_once(complete, tmp_path, name):
    folder = _copy(complete, tmp_path / "r")
    (folder / name).unlink()
    (folder / name).symlink_to("/dev/zero")
    start = time.monotonic()
    code, out = _cli("run", "evasion", "--out", str(folder), *ARGS)
    assert time.monotonic() - start < 20  # not reading gigabytes
    _one_line_refusal(code, out, name, "not a regular file")


def test_a_fifo_as_progress_or_checkpoint_is_refused(complete, tmp_path):
    folder = _copy(complete, tmp_path / "r")
    (folder / "progress.json").unlink()
    os.mkfifo(folder / "progress.json")
    with pytest.raises(ParamsError, match=r"progress.json.*not a regular file"):
        read_table(folder, "agents")
    os.mkfifo(folder / CHECKPOINT)
    with pytest.raises(ParamsError, match=r"checkpoint.pkl.*not a regular file"):
        load_checkpoint(folder, load_scenario("evasion", SMALL))


@pytest.mark.parametrize(
    ("content", "match"),
    [
        (b"\xff\xfe garbage", "not UTF-8"),
        (b"[1, 2]", "not a sweep folder's spec"),
    ],
)
def test_a_damaged_sweep_spec_is_refused_in_one_line(tmp_path, content, match):
    from shoal.studies.sweeps import SweepSpec, sweep

    s = SweepSpec.model_validate({"name": "t", "scenario": "evasion", "set": ["duration=1"]})
    (tmp_path / "sw").mkdir()
    (tmp_path / "sw" / "spec.yaml").write_bytes(content)
    with pytest.raises(ParamsError, match=match):
        sweep(s, tmp_path / "sw", jobs=1)


def test_a_damaged_part_of_a_studys_rows_is_named_with_the_way_on(tmp_path):
    """A part of a sweep's (or a study's) rows cut short: refused naming it; deleted, the
    same command computes its rows again."""
    from shoal.studies.sweeps import SweepSpec, read_runs, sweep
    from shoal.studies.sweeps.optimize import _stored

    s = SweepSpec.model_validate(
        {"name": "t", "scenario": "evasion", "set": ["duration=1"], "seeds": 4, "chunk": 2}
    )
    whole = read_runs(sweep(s, tmp_path / "whole", jobs=1).folder).drop_columns(["wall_time_s"])
    folder = _copy(tmp_path / "whole", tmp_path / "cut")
    part = sorted((folder / "runs.parquet").glob("part-*.parquet"))[0]
    part.write_bytes(part.read_bytes()[:100])
    for read in (lambda: sweep(s, folder, jobs=1), lambda: read_runs(folder)):
        with pytest.raises(ParamsError, match=f"{part.name}': a damaged part .*delete it and run"):
            read()
    part.unlink()
    sweep(s, folder, jobs=1)
    assert repr(read_runs(folder).drop_columns(["wall_time_s"]).to_pylist()) == repr(
        whole.to_pylist()
    )
    (tmp_path / "study" / "evaluations.parquet").mkdir(parents=True)
    (tmp_path / "study" / "evaluations.parquet" / "part-000000.parquet").write_bytes(b"PAR1")
    with pytest.raises(ParamsError, match=r"part-000000\.parquet': a damaged part"):
        _stored(tmp_path / "study")


def test_a_checkpoint_of_the_wrong_type_is_refused(complete, tmp_path):
    import pickle

    folder = _copy(complete, tmp_path / "r")
    (folder / CHECKPOINT).write_bytes(pickle.dumps([1, 2, 3]))
    with pytest.raises(ParamsError, match="not a shoal checkpoint"):
        load_checkpoint(folder, load_scenario("evasion", SMALL))


def test_a_checkpoint_cut_short_is_refused_naming_the_way_out(tmp_path):
    """A checkpoint cut short (a full disk, a copy stopped): one line that says what to do."""
    folder = tmp_path / "r"
    _interrupt(load_scenario("evasion", SMALL), folder, 30)
    data = (folder / CHECKPOINT).read_bytes()
    (folder / CHECKPOINT).write_bytes(data[: len(data) // 2])
    before = {p.name: p.read_bytes() for p in folder.iterdir() if p.is_file()}
    code, out = _cli("run", "evasion", "--out", str(folder), "--resume", *ARGS)
    # the refusal is the only line: no "shoal: resuming ..." header before it
    _one_line_refusal(code, out, "checkpoint.pkl: cannot read the checkpoint", "--force")
    assert out.startswith("error:"), out
    assert {p.name: p.read_bytes() for p in folder.iterdir() if p.is_file()} == before


# -- 2: one writer per folder -------------------------------------------------------------------


def _hold_elsewhere(folder: Path) -> subprocess.Popen:
    """Another process, holding ``folder``'s writer lock until it is killed."""
    code = (
        "import sys, time; from shoal.sim.runs import hold_folder\n"
        f"with hold_folder({str(folder)!r}):\n"
        "    print('held', flush=True); time.sleep(60)\n"
    )
    holder = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    assert holder.stdout.readline().strip() == "held"
    return holder


def test_a_second_study_or_reproduction_is_refused_naming_the_holders_pid(tmp_path):
    """shoal optimize, adversary and reproduce hold their folder's lock, as a sweep does: a
    second process (a second spec, or --force) cannot write beside the first."""
    from shoal.studies.reproduce import reproduce
    from shoal.studies.sweeps.adversary import adversary, load_adversary_spec
    from shoal.studies.sweeps.optimize import load_optimize_spec, optimize

    folder = tmp_path / "study"
    holder = _hold_elsewhere(folder)
    try:
        for force in (False, True):
            with pytest.raises(FolderBusy, match=f"pid {holder.pid}.*this study now"):
                optimize(load_optimize_spec("evasion-gains"), folder, force=force)
            with pytest.raises(FolderBusy, match=f"pid {holder.pid}.*this study now"):
                adversary(load_adversary_spec("evasion-worst"), folder, force=force)
        with pytest.raises(FolderBusy, match=f"pid {holder.pid}.*this reproduction now"):
            reproduce(folder, seeds=1, duration_scale=0.01)
        assert sorted(p.name for p in folder.iterdir()) == [".lock"]  # nothing written
    finally:
        holder.kill()
        holder.wait()


def test_a_second_writer_is_refused_naming_the_holders_pid(tmp_path):
    folder = tmp_path / "r"
    holder = _hold_elsewhere(folder)
    try:
        with pytest.raises(FolderBusy, match=f"pid {holder.pid}"):
            with hold_folder(folder):
                pass
        code, out = _cli("run", "evasion", "--out", str(folder), *ARGS)
        _one_line_refusal(code, out, f"pid {holder.pid}", "another shoal process")
    finally:
        holder.kill()
        holder.wait()
    with hold_folder(folder), hold_folder(folder):  # the holder gone: free, and re-entrant
        pass


def test_the_lock_file_survives_force_and_does_not_count_as_content(tmp_path):
    folder = tmp_path / "r"
    with hold_folder(folder):
        pass
    sc = load_scenario("evasion", SMALL)
    assert folder_state(folder, sc) == "empty"
    code, out = _cli("run", "evasion", "--out", str(folder), *ARGS, "--force")
    assert code == 0, out
    assert (folder / ".lock").read_text().strip().isdigit()


# -- 3: status is evidence ----------------------------------------------------------------------


def _truncate(path: Path) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])


@pytest.mark.parametrize("damage", ["truncate", "empty", "delete", "table", "foreign"])
def test_a_complete_folder_with_a_damaged_part_is_not_reused(complete, tmp_path, damage):
    folder = _copy(complete, tmp_path / "r")
    part = folder / "agents.parquet" / "part-000001.parquet"
    if damage == "truncate":
        _truncate(part)
    elif damage == "empty":
        part.write_bytes(b"")
    elif damage == "delete":
        part.unlink()
    elif damage == "table":
        import shutil

        shutil.rmtree(folder / "events.parquet")
    else:
        (folder / "agents.parquet" / "part-xyz.parquet").write_bytes(b"x")
    assert folder_state(folder, load_scenario("evasion", SMALL)) == "damaged"
    code, out = _cli("run", "evasion", "--out", str(folder), *ARGS)
    _one_line_refusal(code, out, "--force")
    code, out = _cli("run", "evasion", "--out", str(folder), *ARGS, "--force")
    assert code == 0, out
    assert folder_state(folder, load_scenario("evasion", SMALL)) == "same"


def test_metrics_edited_to_complete_is_not_believed(tmp_path):
    folder = tmp_path / "r"
    sc = load_scenario("evasion", SMALL)

    _interrupt(sc, folder, at=12)
    doc = json.loads((folder / "metrics.json").read_text())
    doc["status"] = "complete"
    (folder / "metrics.json").write_text(json.dumps(doc))
    assert folder_state(folder, sc) == "damaged"
    del doc["metrics"]
    (folder / "metrics.json").write_text(json.dumps(doc))
    code, out = _cli("run", "evasion", "--out", str(folder), *ARGS)
    _one_line_refusal(code, out, "metrics.json")


def test_a_resume_over_a_damaged_part_is_refused_and_leaves_metrics_alone(tmp_path):
    folder = tmp_path / "r"
    sc = load_scenario("evasion", [*SMALL, "record.checkpoint_seconds=0.000001"])

    _interrupt(sc, folder, at=20)
    _truncate(folder / "agents.parquet" / "part-000000.parquet")
    before = (folder / "metrics.json").read_bytes()
    with pytest.raises(ParamsError, match=r"part-000000.parquet.*damaged.*--force"):
        run(sc, folder, resume=True)
    assert (folder / "metrics.json").read_bytes() == before  # a refused resume writes nothing
    assert run_status(folder)["status"] == "interrupted"
    assert run_status(folder)["steps_run"] == 20


def test_a_resume_without_a_checkpoint_starts_over_and_equals_the_whole_run(
    complete, tmp_path
):
    folder = tmp_path / "r"
    sc = load_scenario("evasion", SMALL)

    _interrupt(sc, folder, at=10)
    (folder / CHECKPOINT).unlink()  # as a kill before the first checkpoint leaves it
    result = run(sc, folder, resume=True)
    assert result.metrics["steps_run"] == 30
    for name in TABLES:
        a, b = read_table(folder, name), read_table(complete, name)
        assert a.schema == b.schema and a.num_rows == b.num_rows
        for col in a.column_names:
            x, y = a.column(col).to_numpy(), b.column(col).to_numpy()
            assert np.array_equal(x, y, equal_nan=x.dtype.kind == "f"), (name, col)


def test_the_first_chunk_writes_a_checkpoint_at_default_settings(tmp_path):
    folder = tmp_path / "r"
    sc = load_scenario("evasion", SMALL)
    seen = []

    def watch(k, n):
        seen.append((folder / CHECKPOINT).exists())

    run(sc, folder, progress=watch)
    assert seen[6] and not seen[5]  # written with the first chunk (7 steps), not later
    assert not (folder / CHECKPOINT).exists()  # and gone once complete


def test_progress_lists_each_parts_rows(complete):
    doc = json.loads((complete / "progress.json").read_text())
    for name, rows in doc["rows"].items():
        parts = sorted((complete / f"{name}.parquet").glob("part-*.parquet"))
        assert [pq.read_metadata(p).num_rows for p in parts] == rows


def test_read_table_of_a_run_stopped_before_its_first_part(tmp_path):
    folder = tmp_path / "r"
    sc = load_scenario("evasion", SMALL)

    _interrupt(sc, folder, at=1)
    # a run stopped with no part on disk yet: every table reads, empty, with its columns
    import shutil

    for name in TABLES:
        shutil.rmtree(folder / f"{name}.parquet")
        (folder / f"{name}.parquet").mkdir()
    assert read_table(folder, "timeseries").num_rows == 0
    assert "min_agent_distance" in read_table(folder, "timeseries").column_names


# -- 8: semantic checks of sweeps ---------------------------------------------------------------


def test_seed_in_vary_is_refused():
    from shoal.studies.sweeps import SweepSpec

    with pytest.raises(Exception, match=r"vary 'seed'.*cannot be varied"):
        SweepSpec.model_validate(
            {"name": "t", "scenario": "evasion", "vary": [{"path": "seed", "values": [1, 2]}]}
        )


def test_a_sweep_into_a_run_folder_is_refused(complete, tmp_path):
    from shoal.studies.sweeps import SweepSpec, sweep

    folder = _copy(complete, tmp_path / "r")
    s = SweepSpec.model_validate({"name": "t", "scenario": "evasion", "set": ["duration=1"]})
    with pytest.raises(ParamsError, match="holds a run folder"):
        sweep(s, folder, jobs=1)
    assert not (folder / "spec.yaml").exists()


def _tree(folder: Path) -> dict:
    """Every file's bytes but the writer's lock (``.lock``: who takes it leaves it)."""
    return {p: p.read_bytes() for p in folder.rglob("*") if p.is_file() and p.name != ".lock"}


def _results_folders(complete: Path, tmp_path: Path) -> dict[Path, str]:
    """A run folder, a sweep's, a study's and a reproduction's in ``tmp_path``, and their kinds."""
    run_dir = _copy(complete, tmp_path / "run")
    sweep_dir, study_dir, rep_dir = tmp_path / "sweep", tmp_path / "study", tmp_path / "rep"
    (sweep_dir / "runs.parquet").mkdir(parents=True)
    (sweep_dir / "spec.yaml").write_text("fingerprint: x\nspec: {}\n")
    (study_dir / "evaluations.parquet").mkdir(parents=True)
    (study_dir / "spec.yaml").write_text("fingerprint: x\nspec: {}\n")
    _copy(complete, rep_dir / "no-evasion" / "seed-0")
    return {run_dir: "run", sweep_dir: "sweep", study_dir: "study", rep_dir: "reproduction"}


def _container_commands() -> dict:
    """``sweep``, ``optimize`` and ``reproduce`` into a folder (``--force`` or not)."""
    from shoal.studies.reproduce import reproduce
    from shoal.studies.sweeps import SweepSpec, sweep
    from shoal.studies.sweeps.optimize import load_optimize_spec, optimize

    tiny = SweepSpec.model_validate({"name": "t", "scenario": "evasion", "set": ["duration=1"]})
    return {
        "sweep": lambda f, force: sweep(tiny, f, jobs=1, force=force),
        "study": lambda f, force: optimize(load_optimize_spec("evasion-gains"), f, force=force),
        "reproduction": lambda f, force: reproduce(f, seeds=1, duration_scale=0.01),
    }


def test_no_container_command_writes_inside_another_commands_results(complete, tmp_path):
    """A folder inside a sweep (its ``runs/``, its ``report/``), a study, a reproduction (an
    experiment's folder) or a run is refused by ``sweep``, ``optimize``, ``adversary`` and
    ``reproduce`` alike, naming the folder it lies in, and nothing is written."""
    from shoal.sim.runs import enclosing_results

    kinds = _results_folders(complete, tmp_path)
    (tmp_path / "rep" / ".lock").write_text("")  # a reproduction holds its folder's lock
    _copy(complete, tmp_path / "mine" / "runs" / "seed-3")  # run folders named seed-N
    (tmp_path / "sweep" / "report").mkdir()
    (tmp_path / "sweep" / "report" / "report.md").write_text("# a sweep's report\n")
    inside = {
        tmp_path / "sweep" / "runs": "sweep", tmp_path / "sweep" / "report": "sweep",
        tmp_path / "study" / "worst": "study", tmp_path / "rep" / "no-evasion": "reproduction",
        tmp_path / "rep" / "evasion" / "seed-0": "reproduction",
        tmp_path / "run" / "agents.parquet": "run",
    }  # fmt: skip
    for folder in (tmp_path / "free", tmp_path / "mine" / "sweep", *kinds):  # not inside
        assert enclosing_results(folder) is None, folder
    before = {f: _tree(f) for f in kinds}
    from shoal.studies.sweeps.adversary import adversary, load_adversary_spec

    commands = _container_commands()
    spec = load_adversary_spec("evasion-worst")
    commands["adversary"] = lambda f, force: adversary(spec, f, force=force)
    for mine, command in commands.items():
        for folder, kind in inside.items():
            for force in (False, True):
                with pytest.raises(ParamsError, match=f"lies inside an? .*{kind[:4]}") as err:
                    command(folder, force)
                assert str(folder.parent if kind != "reproduction" else tmp_path / "rep") in (
                    str(err.value)
                ), (mine, folder)
                assert "choose another folder" in str(err.value)
    assert {f: _tree(f) for f in kinds} == before
    assert not (tmp_path / "study" / "worst").exists()
    assert not (tmp_path / "rep" / "evasion").exists()


def test_no_command_writes_into_another_commands_results(complete, tmp_path):
    """A run folder, a sweep's, a study's and a reproduction's: each command refuses the
    others' (``--force`` too), changing nothing, so that their files never mix."""
    from shoal.sim.runs import folder_kind
    from shoal.studies.sweeps.adversary import adversary, load_adversary_spec

    kinds = _results_folders(complete, tmp_path)
    assert {f: folder_kind(f) for f in kinds} == kinds
    assert folder_kind(tmp_path / "none") is None and folder_kind(tmp_path) is None
    before = {f: _tree(f) for f in kinds}
    commands = _container_commands()
    adversary_spec = load_adversary_spec("evasion-worst")

    def shoal_run(folder: Path, force: bool) -> None:  # the CLI: --force empties run folders only
        code, out = _cli("run", "evasion", "--out", str(folder), *ARGS, *(["--force"] * force))
        _one_line_refusal(code, out, "not a run; choose another folder")
        raise ParamsError(out.strip())

    commands["run"] = shoal_run
    for mine, command in commands.items():
        for folder, kind in kinds.items():
            if kind == mine:
                continue
            for force in (False, True):
                with pytest.raises(ParamsError, match=f"holds an? .*{kind[:4]}.*, not a"):
                    command(folder, force)
                if mine == "study":
                    with pytest.raises(ParamsError, match="not a study"):
                        adversary(adversary_spec, folder, force=force)
    assert {f: _tree(f) for f in kinds} == before


def test_force_never_empties_a_folder_of_other_files(tmp_path, monkeypatch):
    """A working directory (or any folder of files no shoal command wrote) given as the
    output of ``run``, ``sweep`` or ``optimize`` with ``--force`` is refused in one line and
    left as it is: ``--force`` empties only a folder of shoal's results."""
    from shoal.sim.runs import clear_folder

    home = tmp_path / "home"
    (home / "src").mkdir(parents=True)
    (home / "notes.txt").write_text("mine")
    (home / "src" / "code.py").write_text("x = 1\n")
    before = _tree(home)
    monkeypatch.chdir(home)
    for out in (str(home), ".", ""):
        code, text = _cli("run", "evasion", "--out", out, *ARGS, "--force")
        _one_line_refusal(code, text, "holds files of no shoal command (notes.txt, src)")
    commands = _container_commands()
    for name in ("sweep", "study"):
        with pytest.raises(ParamsError, match="--force empties only a folder of shoal's results"):
            commands[name](home, True)
    assert not (home / ".lock").exists()  # refused before the lock: nothing written there
    with pytest.raises(ParamsError, match="holds files of no shoal command"):
        clear_folder(home)
    assert _tree(home) == before
    code, text = _cli("run", "evasion", "--out", str(home / "src"), *ARGS)  # without --force
    _one_line_refusal(code, text, "holds files of no shoal command (code.py), not a run")
    assert _tree(home) == before
    # a working directory with the user's own scenario file (no run's header) is no run
    (home / "scenario.yaml").write_text("name: mine\n")
    before = _tree(home)
    code, text = _cli("run", "evasion", "--out", str(home), *ARGS, "--force")
    _one_line_refusal(code, text, "holds files of no shoal command (notes.txt, scenario.yaml")
    with pytest.raises(ParamsError, match="holds files of no shoal command"):
        clear_folder(home)
    assert _tree(home) == before
    # nor with another tool's metrics.json beside it (no shoal version in it)
    (home / "metrics.json").write_text('{"status": "done", "accuracy": 0.9}')
    before = _tree(home)
    code, text = _cli("run", "evasion", "--out", str(home), *ARGS, "--force")
    _one_line_refusal(code, text, "holds files of no shoal command (metrics.json, notes.txt")
    assert _tree(home) == before


def test_agents_outside_the_altitude_limits_are_refused():
    with pytest.raises(ParamsError, match=r"swarm\.positions\[0\] starts at z = 3 m, outside"):
        load_scenario("evasion", ["world.ground=10"])
    with pytest.raises(ParamsError, match=r"swarm\.positions\[2\].*outside"):
        load_scenario("evasion", ["world.ceiling=10", "swarm.positions.2.2=9.9"])
    load_scenario("evasion", ["world.ground=2"])  # 3 m is above 2 m + the body radius


def _bad_schema_folder(complete: Path, tmp_path: Path) -> Path:
    import pyarrow as pa

    folder = _copy(complete, tmp_path / "bad")
    pq.write_table(pa.table({"q": [1, 2]}), folder / "agents.parquet" / "part-000000.parquet")
    return folder


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["run", "evasion", "--set", "interferers.²=1"], "interferers.²=1"),
        (["sweep", "S", "--executor", "dask", "--scheduler", "not a url"], "--scheduler"),
        (["export", "R", "--to", "mcap", "--out", "/nonexistent-i25/x.mcap"], "does not exist"),
        (["export", "BAD", "--to", "mcap"], "part-000000.parquet"),
        (["plot", "BAD"], "part-000000.parquet"),
        (["animate", "R", "--speed", "inf"], "--speed"),
        (["animate", "R", "--speed", "nan"], "--speed"),
        (["animate", "R", "--trail", "nan"], "--trail"),
        (["animate", "R", "--fps", "1e-300"], "--fps"),
        (["animate", "R", "--from", "nan"], "--from"),
    ],
)
def test_bad_input_exits_2_in_one_line_naming_it(complete, tmp_path, args, needle):
    spec = tmp_path / "s.yaml"
    spec.write_text("name: s\nscenario: evasion\nset: [duration=1]\n")
    folders = {"R": str(complete), "S": str(spec)}
    if "BAD" in args:
        folders["BAD"] = str(_bad_schema_folder(complete, tmp_path))
    argv = [folders.get(a, a) for a in args]
    code, out = _cli(*argv)
    _one_line_refusal(code, out, needle)
    assert not Path("/nonexistent-i25").exists()


@pytest.mark.parametrize("content", [b"[1, 2]", b"spec: [1]"])
def test_sweep_report_refuses_a_spec_of_the_wrong_type(tmp_path, content):
    (tmp_path / "sw").mkdir()
    (tmp_path / "sw" / "spec.yaml").write_bytes(content)
    code, out = _cli("sweep-report", str(tmp_path / "sw"))
    _one_line_refusal(code, out, "spec.yaml")


TEMPLATE = "shoal.onboard.controller_template:TemplateController"


def test_a_run_of_another_controller_is_neither_reused_nor_resumed(complete, tmp_path):
    from shoal.onboard.controller_template import TemplateController

    # the built-in controller's complete run is no run of a user's controller factory
    before = (complete / "metrics.json").read_bytes()
    code, out = _cli("run", "evasion", *ARGS, "--out", str(complete), "--controller", TEMPLATE)
    _one_line_refusal(
        code, out, "holds a run of the built-in controller, not of the controller "
        "TemplateController; choose another folder or add --force",
    )  # fmt: skip
    assert (complete / "metrics.json").read_bytes() == before
    # a user controller's run names it from its start (a killed run too) ...
    sc = load_scenario("evasion", SMALL)
    folder = tmp_path / "user"
    named = []

    def stop(k, n):
        named.append(run_status(folder).get("controller"))
        if k == 10:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run(sc, folder, progress=stop, controller=TemplateController)
    assert set(named) == {"TemplateController"}
    # ... and is resumed with that factory only
    code, out = _cli("run", "evasion", *ARGS, "--out", str(folder), "--resume")
    _one_line_refusal(
        code, out, "nothing to resume there (it holds a run of the controller "
        "TemplateController, not of the built-in controller)",
    )  # fmt: skip
    with pytest.raises(ParamsError, match="not of the built-in controller: nothing to resume"):
        run(sc, folder, resume=True)
    assert run_status(folder)["status"] == "interrupted"
    assert run(sc, folder, resume=True, controller=TemplateController).status == "complete"
    assert folder_state(folder, sc, TemplateController) == "same"
    assert folder_state(folder, sc) == "other"


def test_a_foreign_table_among_a_sweeps_runs_is_refused_naming_it(complete, tmp_path):
    import shutil

    spec = tmp_path / "s.yaml"
    spec.write_text("name: s\nscenario: evasion\nset: [duration=1]\nseeds: 2\n")
    sweep = ["sweep", str(spec), "--out", str(tmp_path / "sw"), "--no-report", "--jobs", "1"]
    code, out = _cli(*sweep)
    assert code == 0, out
    part = sorted((tmp_path / "sw" / "runs.parquet").glob("part-*.parquet"))[-1]
    # a run folder's table copied over a part: once counted as rows of runs without an index
    shutil.copy(sorted((complete / "timeseries.parquet").glob("part-*.parquet"))[0], part)
    for argv in (sweep, ["sweep-report", str(tmp_path / "sw")]):
        code, out = _cli(*argv)
        _one_line_refusal(
            code, out, f"{part.name}': not a part of a sweep's runs (no column run, point, "
            "seed, status)",
        )  # fmt: skip
    assert not (tmp_path / "sw" / "report").exists()
