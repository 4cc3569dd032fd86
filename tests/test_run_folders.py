"""Run folders that survive any stop: the status lifecycle, whole parts, consistent tables,
checkpoints and resume; real signals sent to real processes."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from shoal.onboard.controller_template import TemplateController
from shoal.sim.recording import TABLES, read_table, write_atomic
from shoal.sim.runs import folder_state, run_status
from shoal.sim.scenario import load_scenario
from shoal.sim.simulate import CHECKPOINT, run

SMALL = ["duration=6", "record.chunk_steps=7", "record.checkpoint_seconds=0.000001"]


def _same(a, b) -> bool:
    """Equal tables, NaN equal to NaN (pyarrow's equals says NaN != NaN)."""
    if a.schema != b.schema or a.num_rows != b.num_rows:
        return False
    for name in a.column_names:
        x, y = a.column(name).to_numpy(), b.column(name).to_numpy()
        if not np.array_equal(x, y, equal_nan=x.dtype.kind == "f"):
            return False
    return True


def _tables(folder: Path) -> dict:
    return {name: read_table(folder, name) for name in TABLES}


def _last_steps(folder: Path) -> dict[str, int]:
    """The last step of each table (events: a step may have none, so its bound is checked)."""
    out = {}
    for name, table in _tables(folder).items():
        step = table.column("step").to_numpy()
        out[name] = int(step.max()) if step.size else -1
    return out


def test_a_complete_run_says_so_and_leaves_no_checkpoint(tmp_path):
    sc = load_scenario("evasion", SMALL)
    result = run(sc, tmp_path)
    doc = run_status(tmp_path)
    assert doc["status"] == "complete" and result.status == "complete"
    assert json.loads((tmp_path / "progress.json").read_text())["steps_complete"] == 60
    assert not (tmp_path / CHECKPOINT).exists()
    assert _last_steps(tmp_path)["timeseries"] == _last_steps(tmp_path)["agents"] == 59
    assert folder_state(tmp_path, sc) == "same"


class _Crash(TemplateController):
    def step(self, odometry, perception, inbox):
        if perception.time >= 2.0:
            raise RuntimeError("motor 3 on fire")
        return super().step(odometry, perception, inbox)


def test_a_failed_run_is_recorded_as_failed(tmp_path):
    sc = load_scenario("evasion", SMALL)
    with pytest.raises(RuntimeError, match="motor 3 on fire"):
        run(sc, tmp_path, controller=_Crash)
    doc = run_status(tmp_path)
    assert doc["status"] == "failed"
    assert "RuntimeError: motor 3 on fire" in doc["error"]
    assert doc["steps_run"] == 20
    assert folder_state(tmp_path, sc, _Crash) == "partial"
    assert folder_state(tmp_path, sc) == "other"  # a run of another controller
    last = _last_steps(tmp_path)
    assert last["agents"] == last["timeseries"] == 19  # every step before the failure
    for name in TABLES:  # every part whole
        for part in (tmp_path / f"{name}.parquet").glob("part-*.parquet"):
            pq.read_table(part)


def test_the_cli_refuses_a_partial_folder_and_offers_resume_or_force(tmp_path, monkeypatch):
    from typer.testing import CliRunner

    from shoal.cli import app
    from shoal.sim.simulate import Simulation

    sc = load_scenario("evasion", SMALL)
    act = Simulation.act

    def crash(self, *args, **kwargs):  # the built-in controller's run fails at step 20
        if self.step_index >= 20:
            raise RuntimeError("motor 3 on fire")
        return act(self, *args, **kwargs)

    with monkeypatch.context() as patched, pytest.raises(RuntimeError):
        patched.setattr(Simulation, "act", crash)
        run(sc, tmp_path)
    assert run_status(tmp_path)["status"] == "failed"
    (tmp_path / "stale.png").write_text("x")
    args = ["run", "evasion", "--out", str(tmp_path)] + [f"--set={o}" for o in SMALL]
    res = CliRunner().invoke(app, args)
    assert res.exit_code == 2
    assert "a failed run" in res.output and "--resume" in res.output and "--force" in res.output
    res = CliRunner().invoke(app, [*args, "--force"])
    assert res.exit_code == 0, res.output
    assert not (tmp_path / "stale.png").exists()  # --force empties the folder first
    assert run_status(tmp_path)["status"] == "complete"


def _interrupt_at(step: int):
    def progress(k, n):
        if k == step:
            raise KeyboardInterrupt

    return progress


@pytest.mark.parametrize("engine", ["batch", "reference"])
def test_an_interrupted_run_resumes_to_the_uninterrupted_result(tmp_path, engine):
    sc = load_scenario("evasion", [*SMALL, f"engine={engine}"])
    whole = run(sc, tmp_path / "whole")
    with pytest.raises(KeyboardInterrupt):
        run(sc, tmp_path / "cut", progress=_interrupt_at(33))
    assert run_status(tmp_path / "cut")["status"] == "interrupted"
    assert (tmp_path / "cut" / CHECKPOINT).exists()
    assert _last_steps(tmp_path / "cut")["timeseries"] == 32
    resumed = run(sc, tmp_path / "cut", resume=True)
    assert resumed.status == "complete"
    for name, table in _tables(tmp_path / "whole").items():
        assert _same(table, read_table(tmp_path / "cut", name)), name
    assert np.array_equal(resumed.final_positions, whole.final_positions)
    keep = {k: v for k, v in whole.metrics.items() if k != "wall_time_s"}
    assert {k: resumed.metrics[k] for k in keep} == keep


def test_resume_refuses_another_scenario(tmp_path):
    sc = load_scenario("evasion", SMALL)
    with pytest.raises(KeyboardInterrupt):
        run(sc, tmp_path, progress=_interrupt_at(10))
    from shoal.onboard.params import ParamsError

    with pytest.raises(ParamsError, match="another scenario"):
        run(load_scenario("evasion", [*SMALL, "seed=4"]), tmp_path, resume=True)


def test_a_run_from_step_0_refuses_a_folder_of_another_scenario(tmp_path):
    """``run`` without ``resume`` into a folder of another scenario: refused, the folder as it
    was; never the new run's parts beside the old run's (any Parquet reader would read both)."""
    from shoal.onboard.params import ParamsError

    sc = load_scenario("evasion", SMALL)
    run(sc, tmp_path)  # 60 steps: 9 parts of each table
    before = {p: p.read_bytes() for p in tmp_path.rglob("*") if p.is_file()}
    short = load_scenario("evasion", [*SMALL, "duration=2"])  # 20 steps: 3 parts
    with pytest.raises(ParamsError, match="holds the results of another scenario"):
        run(short, tmp_path)
    assert {p: p.read_bytes() for p in tmp_path.rglob("*") if p.is_file()} == before
    (tmp_path / "obstacles.json").write_text("{}")  # anything without a scenario.yaml
    for name in ("scenario.yaml", "metrics.json"):
        (tmp_path / name).unlink()
    with pytest.raises(ParamsError, match="holds the results of another scenario"):
        run(short, tmp_path)
    # a folder of another controller factory's run of this scenario
    with pytest.raises(RuntimeError, match="motor 3 on fire"):
        run(sc, tmp_path / "crash", controller=_Crash)
    with pytest.raises(ParamsError, match=r"a run of the controller .*_Crash, not of the built-in"):
        run(sc, tmp_path / "crash")
    assert run_status(tmp_path / "crash")["status"] == "failed"


def test_a_run_from_step_0_empties_an_earlier_run_of_its_scenario(tmp_path):
    """``run`` without ``resume`` over an interrupted run of the same scenario starts over:
    its checkpoint goes, and the folder is an uninterrupted run's (read by any reader)."""
    sc = load_scenario("evasion", SMALL)
    whole = tmp_path / "whole"
    run(sc, whole)
    cut = tmp_path / "cut"
    with pytest.raises(KeyboardInterrupt):
        run(sc, cut, progress=_interrupt_at(33))
    (cut / "agents.parquet" / "part-000042.parquet").write_bytes(b"stale")
    assert run(sc, cut).status == "complete"
    assert not (cut / CHECKPOINT).exists()
    for name in TABLES:
        assert sorted(p.name for p in (cut / f"{name}.parquet").iterdir()) == sorted(
            p.name for p in (whole / f"{name}.parquet").iterdir()
        ), name
        assert _same(
            pq.read_table(cut / f"{name}.parquet"), pq.read_table(whole / f"{name}.parquet")
        ), name


def test_finish_run_reads_resumes_or_runs_and_refuses_another_scenario(tmp_path):
    from shoal.onboard.params import ParamsError
    from shoal.sim.simulate import finish_run

    sc = load_scenario("evasion", SMALL)
    whole = run(sc, tmp_path / "whole")
    with pytest.raises(KeyboardInterrupt):
        run(sc, tmp_path / "cut", progress=_interrupt_at(33))
    said: list[str] = []
    metrics = finish_run(sc, tmp_path / "cut", "the cut run", said.append)
    assert said == ["resuming the cut run ..."]
    assert not (tmp_path / "cut" / CHECKPOINT).exists()
    keep = {k: v for k, v in whole.metrics.items() if k != "wall_time_s"}
    assert {k: metrics[k] for k in keep} == keep
    for name, table in _tables(tmp_path / "whole").items():
        assert _same(table, read_table(tmp_path / "cut", name)), name
    said.clear()  # complete: read, not run again
    again = finish_run(sc, tmp_path / "cut", "the cut run", said.append)
    assert said == [] and {k: again[k] for k in keep} == keep
    assert finish_run(sc, tmp_path / "new", "the new run", said.append)["steps_run"] == 60
    assert said == ["running the new run ..."]
    with pytest.raises(ParamsError, match="another scenario than the one expected"):
        finish_run(load_scenario("evasion", [*SMALL, "seed=4"]), tmp_path / "cut", "x",
                   other="the one expected")  # fmt: skip


# -- real signals to real processes ----------------------------------------------------------

SLOW = [
    "open-flock", "--set", "swarm.n=40", "--set", "engine=reference", "--duration", "30",
    "--set", "record.chunk_steps=5", "--set", "record.checkpoint_seconds=0.2",
]  # fmt: skip


def _shoal(*args: str, **kw) -> subprocess.Popen:
    code = "from shoal.cli import main; main()"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    return subprocess.Popen(
        [sys.executable, "-c", code, *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        env=env, **kw,
    )  # fmt: skip


def _check_folder(folder: Path, reference: Path) -> str:
    """Every file readable, every table cut at one step, status truthful; the status."""
    if not (folder / "metrics.json").exists():
        return "none"  # stopped before the run began
    status = run_status(folder)["status"]
    assert status in {"complete", "interrupted", "killed"}, status
    if status == "complete":  # only when it is: every step, the reference's values
        for name in TABLES:
            assert _same(read_table(folder, name), read_table(reference, name)), name
    for name in TABLES:
        for part in (folder / f"{name}.parquet").glob("part-*.parquet"):
            pq.read_table(part)  # whole
    if (folder / "progress.json").exists():
        done = json.loads((folder / "progress.json").read_text())["steps_complete"]
        last = _last_steps(folder)
        assert last["agents"] == last["timeseries"] == done - 1, (last, done)
        assert last["events"] <= done - 1 and last["interferers"] == done - 1
    return status


@pytest.fixture(scope="module")
def reference_run(tmp_path_factory):
    folder = tmp_path_factory.mktemp("whole") / "run"
    proc = _shoal("run", *SLOW, "--out", str(folder))
    assert proc.wait(timeout=300) == 0, proc.stderr.read()
    return folder


# two trials (both signals) by default, the other eighteen with the slow tests
@pytest.mark.parametrize(
    "trial", [t if t < 2 else pytest.param(t, marks=pytest.mark.slow) for t in range(20)]
)
def test_kill_at_a_random_moment(tmp_path, trial, reference_run):
    rng = np.random.default_rng(trial)
    sig = signal.SIGTERM if trial % 2 == 0 else signal.SIGKILL
    folder = tmp_path / "run"
    proc = _shoal("run", *SLOW, "--out", str(folder))
    time.sleep(float(rng.uniform(0.5, 4.5)))
    proc.send_signal(sig)
    code = proc.wait(timeout=120)
    status = _check_folder(folder, reference_run)
    if sig == signal.SIGTERM and status == "interrupted":
        assert code == 130
    if sig == signal.SIGKILL and code != 0 and status != "none":
        assert status in {"killed", "complete"}  # complete: killed after its last write
    if status in {"interrupted", "killed"} and (folder / CHECKPOINT).exists():
        proc = _shoal("run", *SLOW, "--out", str(folder), "--resume")
        assert proc.wait(timeout=300) == 0, proc.stderr.read()
        assert run_status(folder)["status"] == "complete"
        for name in TABLES:
            assert _same(read_table(folder, name), read_table(reference_run, name)), name


def test_a_streamed_write_is_whole_or_leaves_the_old_file(tmp_path):
    # write_atomic with a writer function (how checkpoints are pickled into their file): the
    # bytes it writes, or, when it raises, the previous file untouched and no temporary left
    path = tmp_path / "state.bin"
    write_atomic(path, b"old")
    write_atomic(path, lambda fh: (fh.write(b"new "), fh.write(b"bytes")))
    assert path.read_bytes() == b"new bytes"

    def half(fh):
        fh.write(b"half")
        raise TypeError("cannot pickle this")

    with pytest.raises(TypeError, match="cannot pickle"):
        write_atomic(path, half)
    assert path.read_bytes() == b"new bytes"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["state.bin"]


def test_two_writers_of_one_file_never_share_a_temporary(tmp_path):
    # a writer that is still streaming its file while a second one writes the same path
    # whole: each has its own temporary, so the first still writes its own bytes whole
    path = tmp_path / "state.bin"

    def slow(fh):
        fh.write(b"first ")
        write_atomic(path, b"second")  # another writer, meanwhile
        assert path.read_bytes() == b"second"
        fh.write(b"whole")

    write_atomic(path, slow)
    assert path.read_bytes() == b"first whole"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["state.bin"]
    umask = os.umask(0o022)
    os.umask(umask)
    assert path.stat().st_mode & 0o777 == 0o666 & ~umask  # as open() makes a file


def test_progress_is_synced_at_most_every_sync_seconds_and_at_the_close(tmp_path, monkeypatch):
    # every part renames progress.json into place; the fsync (tens of ms on a shared disk) is
    # paid at the first part, then at most every SYNC_SECONDS, and when the recorder closes
    import shoal.sim.recording as recording

    synced = []
    real = os.fsync

    def fsync(fd):
        synced.append(os.readlink(f"/proc/self/fd/{fd}"))
        real(fd)

    monkeypatch.setattr(recording.os, "fsync", fsync)
    sc = load_scenario("evasion", ["duration=6", "record.chunk_steps=7"])
    progress = lambda: [  # noqa: E731  (write_atomic's temporary names: .progress.json.*.tmp)
        p for p in synced
        if os.path.basename(p).startswith(".progress.json.") and p.endswith(".tmp")
    ]
    run(sc, tmp_path / "a")
    parts = json.loads((tmp_path / "a" / "progress.json").read_text())["parts"]
    assert parts["agents"] >= 8  # 60 steps in parts of 7
    assert len(progress()) == 2  # the first part and the close
    assert json.loads((tmp_path / "a" / "progress.json").read_text())["steps_complete"] == 60
    synced.clear()
    monkeypatch.setattr(recording, "SYNC_SECONDS", 0.0)
    run(sc, tmp_path / "b")
    assert len(progress()) == parts["agents"] + 1  # every part, then the close
    assert _same(read_table(tmp_path / "a", "agents"), read_table(tmp_path / "b", "agents"))


def test_a_signal_while_the_run_writes_its_end_is_said_and_exits_130(tmp_path, monkeypatch):
    """Ctrl-C while ``shoal run`` writes the run's end: the run is kept complete, and the
    command says it was interrupted and exits 130 (the signal is not lost)."""
    from typer.testing import CliRunner

    import shoal.sim.simulate as simulate
    from shoal.cli import app

    real, sent = simulate._finish, []

    def finish(sc, sim, out, status, *args, **kw):
        if status == "complete" and not sent:
            sent.append(1)
            os.kill(os.getpid(), signal.SIGINT)  # deferred to the end of the final write
        return real(sc, sim, out, status, *args, **kw)

    monkeypatch.setattr(simulate, "_finish", finish)
    args = ["run", "evasion", "--out", str(tmp_path)] + [f"--set={o}" for o in SMALL]
    res = CliRunner().invoke(app, args)
    assert sent and res.exit_code == 130, res.output
    assert f"interrupted (SIGINT) as the run ended: the complete run is in {tmp_path}" in (
        res.output
    )
    assert "run folder:" in res.output  # the complete run's summary came first
    assert run_status(tmp_path)["status"] == "complete"
    assert folder_state(tmp_path, load_scenario("evasion", SMALL)) == "same"
    first = res.output
    res = CliRunner().invoke(app, [*args, "--resume"])  # nothing left to do: said, exit 0
    assert res.exit_code == 0, res.output
    assert "already holds this complete run" in res.output and "interrupted" not in res.output

    def table(out: str) -> list[str]:  # the summary's rows
        return [line for line in out.splitlines() if "min_agent_distance" in line]

    assert table(res.output) and table(res.output) == table(first)  # the complete run's summary


def test_a_sigterm_a_library_turned_into_its_own_error_during_the_build_interrupts_the_run(
    tmp_path, signal_in_build
):
    """SIGTERM while the simulation is built (signals act at once there) and a library
    catches the ``KeyboardInterrupt`` to raise its own error: the run is ``interrupted`` (not
    ``failed``), raises ``KeyboardInterrupt``, and its resume gives the uninterrupted run."""
    sc = load_scenario("evasion", ["duration=1"])
    whole = run(sc, tmp_path / "whole")
    signal_in_build(1)
    with pytest.raises(KeyboardInterrupt):
        run(sc, tmp_path / "cut")
    signal_in_build(None)
    doc = run_status(tmp_path / "cut")
    assert (doc["status"], doc["steps_run"], "error" in doc) == ("interrupted", 0, False)
    resumed = run(sc, tmp_path / "cut", resume=True)
    keep = {k: v for k, v in whole.metrics.items() if k != "wall_time_s"}
    assert {k: resumed.metrics[k] for k in keep} == keep
