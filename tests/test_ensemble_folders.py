"""An ensemble's run folders live the single run's life: locks, status, checkpoints, resume
(``run_replicas``); a sweep stopped in the middle of an ensemble goes on from its checkpoint."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

import shoal.sim.simulate as simulate
from shoal.onboard.params import ParamsError
from shoal.sim.recording import TABLES, read_table
from shoal.sim.runs import FolderBusy, folder_state, run_status
from shoal.sim.scenario import load_scenario
from shoal.sim.simulate import CHECKPOINT, ENSEMBLE_CHECKPOINT, run, run_replicas
from test_run_folders import SMALL, _Crash, _interrupt_at, _same


def _scenarios(k: int = 3):
    return [load_scenario("evasion", [*SMALL, f"seed={s}"]) for s in range(k)]


@pytest.fixture(scope="module")
def singles(tmp_path_factory):
    """Each replica's single run, in its own folder."""
    root = tmp_path_factory.mktemp("singles")
    out = []
    for r, sc in enumerate(_scenarios()):
        res = run(sc, root / f"s{r}")
        out.append((root / f"s{r}", res))
    return out


def _spy_loads(monkeypatch) -> list:
    """The step each ensemble resume went on from (None: it started over)."""
    seen: list = []
    real = simulate._load_ensemble

    def spy(*args):
        sim = real(*args)
        seen.append(None if sim is None else sim.step_index)
        return sim

    monkeypatch.setattr(simulate, "_load_ensemble", spy)
    return seen


def _metrics(res) -> dict:
    return {k: v for k, v in res.metrics.items() if k != "wall_time_s"}


def _check_equal(folders, singles) -> None:
    for folder, (single, _) in zip(folders, singles, strict=True):
        assert run_status(folder)["status"] == "complete"
        for name in TABLES:
            assert _same(read_table(folder, name), read_table(single, name)), (folder, name)
        done = json.loads((folder / "metrics.json").read_text())
        want = json.loads((single / "metrics.json").read_text())
        assert done["metrics"] == want["metrics"]


def test_an_interrupted_ensemble_says_so_in_every_folder_and_resumes(
    tmp_path, singles, monkeypatch
):
    folders = [tmp_path / f"r{r}" for r in range(3)]
    with pytest.raises(KeyboardInterrupt):
        run_replicas(_scenarios(), folders, progress=_interrupt_at(33))
    for r, folder in enumerate(folders):
        doc = run_status(folder)
        assert doc["status"] == "interrupted" and doc["steps_run"] == 33
        assert folder_state(folder, _scenarios()[r]) == "partial"
        last = read_table(folder, "timeseries").column("step").to_numpy().max()
        assert last == 32  # every table written up to the stop, readable
        assert not (folder / CHECKPOINT).exists()
    assert (folders[0] / ENSEMBLE_CHECKPOINT).is_file()  # one checkpoint, in the first folder
    assert not (folders[1] / ENSEMBLE_CHECKPOINT).exists()
    seen = _spy_loads(monkeypatch)
    results = run_replicas(_scenarios(), folders, resume=True)
    assert seen == [33]  # went on from the stop, not from step 0
    assert not (folders[0] / ENSEMBLE_CHECKPOINT).exists()
    _check_equal(folders, singles)
    for res, (_, single) in zip(results, singles, strict=True):
        assert _metrics(res) == _metrics(single)
        assert np.array_equal(res.final_positions, single.final_positions)


def test_a_resume_of_other_replicas_or_of_one_folder_starts_over(
    tmp_path, singles, monkeypatch
):
    folders = [tmp_path / f"r{r}" for r in range(3)]
    with pytest.raises(KeyboardInterrupt):
        run_replicas(_scenarios(), folders, progress=_interrupt_at(20))
    # two of the three: not the ensemble that was saved, so both start over
    seen = _spy_loads(monkeypatch)
    run_replicas(_scenarios(2), folders[:2], resume=True)
    assert seen == [None]
    _check_equal(folders[:2], singles[:2])
    # the third alone, as a single run: its folder has no checkpoint of its own
    res = run(_scenarios()[2], folders[2], resume=True)
    assert res.status == "complete"
    _check_equal(folders[2:], singles[2:])


def test_a_failed_ensemble_marks_every_folder_failed(tmp_path):
    folders = [tmp_path / f"r{r}" for r in range(2)]
    with pytest.raises(RuntimeError, match="motor 3 on fire"):
        run_replicas(_scenarios(2), folders, controller=_Crash)
    for folder in folders:
        doc = run_status(folder)
        assert doc["status"] == "failed" and "motor 3 on fire" in doc["error"]
        assert doc["steps_run"] == 20


def test_run_replicas_refuses_bad_folders(tmp_path):
    with pytest.raises(ParamsError, match="the same run folder"):
        run_replicas(_scenarios(2), [tmp_path / "a", tmp_path / "b" / ".." / "a"])
    run(load_scenario("evasion", [*SMALL, "seed=9"]), tmp_path / "other")
    with pytest.raises(ParamsError, match="holds no run of this scenario to resume"):
        run_replicas(_scenarios(2), [tmp_path / "a", tmp_path / "other"], resume=True)
    assert run_status(tmp_path / "other")["status"] == "complete"  # left as it was
    held = tmp_path / "held"
    code = (
        "import sys, time; from shoal.sim.runs import hold_folder\n"
        "with hold_folder(sys.argv[1]):\n    print('held', flush=True); time.sleep(60)"
    )
    proc = subprocess.Popen([sys.executable, "-c", code, str(held)], stdout=subprocess.PIPE)
    try:
        assert proc.stdout.readline().strip() == b"held"
        with pytest.raises(FolderBusy):  # another process writes it: nothing runs
            run_replicas(_scenarios(2), [tmp_path / "c", held])
    finally:
        proc.kill()
        proc.wait()
    assert not (tmp_path / "c" / "metrics.json").exists()


def test_a_sweep_stopped_inside_an_ensemble_goes_on_from_its_checkpoint(tmp_path, monkeypatch):
    from shoal.studies.sweeps import SweepSpec, sweep

    spec = SweepSpec.model_validate({
        "name": "cut", "scenario": "evasion", "set": SMALL, "record": True, "seeds": 3, "chunk": 3,
    })  # fmt: skip
    real_step = simulate.Simulation.step

    def cut(self):
        if self.replicas == 3 and self.step_index == 40:
            raise KeyboardInterrupt
        real_step(self)

    monkeypatch.setattr(simulate.Simulation, "step", cut)
    with pytest.raises(KeyboardInterrupt):
        sweep(spec, tmp_path / "sw", jobs=1)
    runs = sorted((tmp_path / "sw" / "runs").iterdir())
    assert [run_status(f)["status"] for f in runs] == ["interrupted"] * 3
    monkeypatch.setattr(simulate.Simulation, "step", real_step)
    seen = _spy_loads(monkeypatch)
    store = sweep(spec, tmp_path / "sw", jobs=1)
    assert seen == [40]  # the ensemble went on from where it stopped
    from shoal.studies.sweeps.store import read_runs

    assert store.done() == {0, 1, 2}
    assert read_runs(tmp_path / "sw").column("status").to_pylist() == ["complete"] * 3
    for seed, folder in enumerate(runs):
        single = run(load_scenario("evasion", [*SMALL, f"seed={seed}"]), tmp_path / f"s{seed}")
        assert single.status == "complete"
        _check_equal([folder], [(tmp_path / f"s{seed}", single)])


@pytest.mark.parametrize(
    "name, over",
    [
        ("evasion", ["duration=25"]),  # detections, alarms, all-clears
        ("evasion", ["duration=25", "record.events=[detect,mode,deliver]", "record.every=3"]),
        ("hostile-neighbour", ["duration=15"]),
    ],
)
def test_replicas_recorded_together_write_their_single_runs_tables(name, over, tmp_path):
    scenarios = [load_scenario(name, [*over, f"seed={s}"]) for s in range(3)]
    folders = [tmp_path / f"r{r}" for r in range(3)]
    run_replicas(scenarios, folders)
    kinds = set()
    for r, sc in enumerate(scenarios):
        single = tmp_path / f"s{r}"
        run(sc, single)
        _check_equal([folders[r]], [(single, None)])
        assert (folders[r] / "progress.json").read_text() == (single / "progress.json").read_text()
        kinds |= set(read_table(single, "events").column("kind").to_pylist())
    want = {"detect", "mode", "deliver"} if "evasion" in name else {"deliver", "send"}
    assert want <= kinds  # the runs hold the events they are meant to check


def test_many_folders_raise_the_open_file_limit_or_are_refused_first(tmp_path, monkeypatch):
    import resource

    calls = []
    monkeypatch.setattr(resource, "getrlimit", lambda what: (100, 10_000))
    monkeypatch.setattr(resource, "setrlimit", lambda what, lim: calls.append(lim))
    simulate._room_for_files(3)
    assert calls == [(3 + 256, 10_000)]  # the soft limit raised towards the hard one
    monkeypatch.setattr(resource, "getrlimit", lambda what: (100, 100))
    scenarios = [load_scenario("evasion", [*SMALL, f"seed={s}"]) for s in range(40)]
    folders = [tmp_path / f"r{r}" for r in range(40)]
    with pytest.raises(ParamsError, match=r"40 run folders need as many open files.*at most 100"):
        run_replicas(scenarios, folders)
    assert not any(f.exists() for f in folders)  # refused before any folder was touched


def test_a_stop_while_the_folders_were_prepared_leaves_them_resumable(tmp_path, singles):
    folders = [tmp_path / f"r{r}" for r in range(3)]
    folders[1].mkdir()
    (folders[1] / ".scenario.yaml.tmp").write_text("cut short")  # a kill inside write_atomic
    run_replicas(_scenarios(), folders, resume=True)
    _check_equal(folders, singles)


def test_a_folder_that_cannot_be_prepared_fails_the_ones_before_it(tmp_path, monkeypatch):
    folders = [tmp_path / x for x in "abc"]
    (folders[1] / "metrics.json").mkdir(parents=True)  # b holds what is no run of this scenario
    with pytest.raises(ParamsError, match="holds the results of another scenario"):
        run_replicas(_scenarios(), folders)
    assert not (folders[0] / "metrics.json").exists()  # refused before any folder was touched
    (folders[1] / "metrics.json").rmdir()
    write_json = simulate._write_json

    def full_at_b(path, doc):  # b's status cannot be written
        if path.parent == folders[1] and doc["status"] == "running":
            raise OSError(28, "No space left on device")
        write_json(path, doc)

    monkeypatch.setattr(simulate, "_write_json", full_at_b)
    with pytest.raises(OSError):
        run_replicas(_scenarios(), folders)
    doc = run_status(folders[0])
    assert doc["status"] == "failed" and doc["steps_run"] == 0
    assert not folders[2].exists() or not (folders[2] / "metrics.json").exists()


def test_a_full_disk_at_one_replicas_close_still_ends_the_others(tmp_path, monkeypatch):
    from shoal.sim import recording

    real_close, calls = recording.Recorder.close, []

    def close(self):
        calls.append(1)
        if len(calls) == 1:
            raise OSError(28, "No space left on device")
        return real_close(self)

    monkeypatch.setattr(recording.Recorder, "close", close)
    folders = [tmp_path / x for x in "abc"]
    with pytest.raises(OSError, match="No space left"):
        run_replicas(_scenarios(), folders)
    statuses = [run_status(f)["status"] for f in folders]
    assert statuses == ["failed", "complete", "complete"]


def test_a_damaged_ensemble_checkpoint_starts_the_replicas_over(tmp_path, singles, monkeypatch):
    folders = [tmp_path / f"r{r}" for r in range(3)]
    with pytest.raises(KeyboardInterrupt):
        run_replicas(_scenarios(), folders, progress=_interrupt_at(30))
    (folders[0] / ENSEMBLE_CHECKPOINT).write_bytes(b"not a pickle")
    seen = _spy_loads(monkeypatch)
    run_replicas(_scenarios(), folders, resume=True)
    assert seen == [None]
    _check_equal(folders, singles)


def test_a_resumed_forest_ensemble_keeps_counting_each_replicas_clearance(tmp_path):
    """Each replica's obstacle counters (closest clearance, agents that touched) are views of
    the ensemble's joined ones; a checkpoint's pickle stores them as copies, so a resumed
    ensemble must share them again or its replicas' clearances stop at the checkpoint."""
    over = [*SMALL, "duration=4"]
    scenarios = [load_scenario("forest", [*over, f"seed={s}"]) for s in (7401, 7402)]
    folders = [tmp_path / f"r{r}" for r in range(2)]
    with pytest.raises(KeyboardInterrupt):
        run_replicas(scenarios, folders, progress=_interrupt_at(12))
    run_replicas(scenarios, folders, resume=True)
    for sc, folder in zip(scenarios, folders, strict=True):
        single = run(sc, tmp_path / f"single-{sc.seed}")
        done = json.loads((folder / "metrics.json").read_text())["metrics"]
        key = "obstacle_clearance_per_agent"
        assert done[key] == single.metrics[key]
        assert done == {k: v for k, v in single.metrics.items() if k in done}
