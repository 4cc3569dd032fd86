"""Sweeps: expansion of a spec, the resumable folder, the executors, the report."""

from __future__ import annotations

import json
import math
import os
import re
import signal
import subprocess
import sys
import time

import numpy as np
import pyarrow.parquet as pq
import pytest
import yaml

from shoal.onboard.params import ParamsError
from shoal.studies.sweeps import SweepSpec, load_sweep_spec, read_runs, sweep
from shoal.studies.sweeps.analysis import binomial_interval, mean_interval, write_report

TINY = ["duration=3"]


def spec(**kw) -> SweepSpec:
    base = {"name": "t", "scenario": "evasion", "set": TINY, "seeds": 2}
    base.update(kw)
    return SweepSpec.model_validate(base)


# -- expansion -------------------------------------------------------------------------------


def test_grid_and_values_expand_to_their_product_with_common_seeds():
    s = spec(
        vary=[
            {"path": "escape.k", "values": [12, 16]},
            {"path": "interferers.0.speed", "grid": {"low": 1.0, "high": 2.0, "num": 3}},
        ],
        seeds=4,
        seed=10,
    )
    runs = s.runs()
    assert s.n_points == 6 and s.n_runs == len(runs) == 24
    assert [r.index for r in runs] == list(range(24))
    assert [r.seed for r in runs[:4]] == [10, 11, 12, 13] == [r.seed for r in runs[-4:]]
    assert runs[4].values == {"escape.k": 12, "interferers.0.speed": 1.5}  # last varies fastest
    assert runs[-1].values == {"escape.k": 16, "interferers.0.speed": 2.0}
    assert runs[5].overrides(["a=1"]) == [
        "a=1",
        "escape.k=12",
        "interferers.0.speed=1.5",
        "seed=11",
    ]


def test_latin_hypercube_hits_every_stratum_once():
    s = spec(
        vary=[{"path": "escape.k", "uniform": {"low": 10.0, "high": 20.0}}],
        samples=20,
        sampler="lhs",
        seeds=1,
    )
    ks = np.array([r.values["escape.k"] for r in s.runs()])
    assert ks.min() >= 10 and ks.max() <= 20
    strata = np.floor((ks - 10) / 0.5).astype(int)  # 20 strata of 0.5
    assert sorted(strata) == list(range(20))


def test_random_draws_are_reproducible_and_per_run_draws_differ():
    v = [{"path": "interferers.0.start", "direction": {"radius": 40, "center": [0, 0, 3]},
          "per": "run"}]  # fmt: skip
    a, b = spec(vary=v, seeds=5).runs(), spec(vary=v, seeds=5).runs()
    assert [r.values for r in a] == [r.values for r in b]
    starts = np.array([r.values["interferers.0.start"] for r in a])
    assert np.allclose(np.hypot(starts[:, 0], starts[:, 1]), 40) and np.all(starts[:, 2] == 3)
    assert len({tuple(s) for s in starts}) == 5
    other = spec(vary=v, seeds=5, draw_seed=1).runs()
    assert [r.values for r in other] != [r.values for r in a]


@pytest.mark.parametrize(
    ("vary", "match"),
    [
        ([{"path": "escape.k"}], "exactly one of"),
        (
            [{"path": "escape.k", "values": [1], "grid": {"low": 0, "high": 1, "num": 2}}],
            "exactly one of",
        ),
        ([{"path": "escape.k", "values": [1], "per": "run"}], "per: run"),
        ([{"path": "bad path!", "values": [1]}], "path"),
        ([{"path": "a", "values": [1]}, {"path": "a", "values": [2]}], "twice"),
        ([{"path": "a", "uniform": {"low": [0, 1], "high": 2}}], "same shape"),
        ([{"path": "a", "values": [1], "colour": "red"}], "colour"),
        ([{"path": "a", "grid": {"low": -1e308, "high": 1e308, "num": 3}}], "overflows"),
        ([{"path": "a", "uniform": {"low": -1e308, "high": 1e308}}], "overflows"),
        ([{"path": "a", "uniform": {"low": [0, -1e308], "high": [1, 1e308]}}], "overflows"),
    ],
)
def test_bad_specs_are_refused(vary, match):
    with pytest.raises(Exception, match=match):
        spec(vary=vary)


def test_spec_file_errors_are_one_line(tmp_path):
    f = tmp_path / "s.yaml"
    f.write_text("scenario: evasion\nseeds: 0\n")
    with pytest.raises(ParamsError) as err:
        load_sweep_spec(f)
    assert "seeds" in str(err.value) and "\n" not in str(err.value)
    with pytest.raises(ParamsError, match="no such file"):
        load_sweep_spec(tmp_path / "nope.yaml")


def test_an_invalid_point_fails_before_anything_runs(tmp_path):
    s = spec(vary=[{"path": "escape.k", "values": [12, -1]}])
    with pytest.raises(ParamsError, match="sweep point 1"):
        sweep(s, tmp_path / "sw", jobs=1)
    assert not (tmp_path / "sw").exists()


# -- the folder, resume ----------------------------------------------------------------------


def test_a_local_sweep_writes_one_row_per_run_and_resumes_without_recomputing(
    tmp_path, monkeypatch
):
    s = spec(vary=[{"path": "escape.k", "values": [12, 16]}], seeds=2, chunk=1)
    store = sweep(s, tmp_path / "sw", jobs=1)
    table = read_runs(store.folder)
    assert table.num_rows == 4
    assert table.column("run").to_pylist() == [0, 1, 2, 3]
    assert table.column("escape.k").to_pylist() == [12, 12, 16, 16]
    assert set(table.column("status").to_pylist()) == {"complete"}
    assert {"min_interferer_distance", "t_s", "wall_time_s"} <= set(table.column_names)
    status = json.loads((store.folder / "status.json").read_text())
    assert status == {"state": "complete", "runs_total": 4, "runs_done": 4, "runs_failed": 0}
    # the same run alone gives the same metrics
    from shoal.sim.scenario import load_scenario
    from shoal.sim.simulate import run

    alone = run(load_scenario("evasion", [*TINY, "escape.k=16", "seed=1"])).metrics
    assert (
        table.slice(3, 1).column("min_interferer_distance")[0].as_py()
        == (alone["min_interferer_distance"])
    )
    # lose one part: a re-run computes that run only
    parts = sorted((store.folder / "runs.parquet").glob("part-*.parquet"))
    lost = pq.read_table(parts[1]).column("run").to_pylist()
    parts[1].unlink()
    ran: list[int] = []
    import shoal.studies.sweeps.execute as ex

    real = ex.run_chunk
    monkeypatch.setattr(
        ex, "run_chunk", lambda b, f, runs, *rest: (ran.extend(x.index for x in runs),
                                                    real(b, f, runs, *rest))[1]
    )  # fmt: skip
    sweep(s, store.folder, jobs=1)
    assert ran == lost
    again = read_runs(store.folder)
    assert again.drop_columns(["wall_time_s"]).equals(table.drop_columns(["wall_time_s"]))


def test_a_folder_of_another_spec_is_refused_naming_the_change(tmp_path):
    sweep(spec(seeds=3), tmp_path / "sw", jobs=1)
    with pytest.raises(ParamsError, match=r"changed: seeds \(3 -> 1\) \(only a spec that adds"):
        sweep(spec(seeds=1), tmp_path / "sw", jobs=1)
    with pytest.raises(ParamsError, match=r"changed: seeds \(3 -> 4\), set"):
        sweep(spec(seeds=4, set=["duration=2"]), tmp_path / "sw", jobs=1)
    sweep(spec(seeds=1), tmp_path / "sw", jobs=1, force=True)
    assert read_runs(tmp_path / "sw").num_rows == 1


def _counting_writes(monkeypatch) -> list[int]:
    """The run indices each sweep writes from now on (what it computed)."""
    from shoal.studies.sweeps.store import SweepStore

    written: list[int] = []
    real = SweepStore.write

    def write(self, rows):
        written.extend(r["run"] for r in rows)
        real(self, rows)

    monkeypatch.setattr(SweepStore, "write", write)
    return written


def test_a_sweep_grown_from_50_to_60_seeds_runs_only_the_10_new_seeds_per_point(
    tmp_path, monkeypatch
):
    v = [{"path": "escape.k", "values": [12, 16]}]
    fast = ["duration=0.5"]
    sweep(spec(vary=v, seeds=50, set=fast), tmp_path / "sw", jobs=1)
    before = read_runs(tmp_path / "sw")
    from shoal.studies.sweeps.store import SweepStore

    # what --dry-run says: every finished run is kept (and nothing is written)
    assert SweepStore(tmp_path / "sw", spec(vary=v, seeds=60, set=fast)).reusable() == 100
    assert read_runs(tmp_path / "sw").equals(before)
    written = _counting_writes(monkeypatch)
    grown = sweep(spec(vary=v, seeds=60, set=fast), tmp_path / "sw", jobs=1)
    points = 2
    assert len(written) == 10 * points
    assert sorted(written) == [p * 60 + k for p in range(points) for k in range(50, 60)]
    table = read_runs(grown.folder)
    assert table.column("run").to_pylist() == list(range(120))
    status = json.loads((grown.folder / "status.json").read_text())
    assert status == {"state": "complete", "runs_total": 120, "runs_done": 120, "runs_failed": 0}
    # the kept rows are the old ones, renumbered; the whole equals a fresh 60-seed sweep
    old = before.drop_columns(["run", "point", "wall_time_s"]).to_pylist()
    kept = table.drop_columns(["run", "point", "wall_time_s"]).to_pylist()
    assert [kept[p * 60 + k] for p in range(2) for k in range(50)] == old
    fresh = sweep(spec(vary=v, seeds=60, set=fast), tmp_path / "fresh", jobs=1)
    assert (
        read_runs(fresh.folder)
        .drop_columns(["wall_time_s"])
        .equals(table.drop_columns(["wall_time_s"]))
    )
    # the same spec again computes nothing
    written.clear()
    sweep(spec(vary=v, seeds=60, set=fast), tmp_path / "sw", jobs=1)
    assert written == []


def test_a_value_added_to_a_values_list_runs_only_its_point(tmp_path, monkeypatch):
    fast = ["duration=0.5"]
    sweep(spec(vary=[{"path": "escape.k", "values": [12, 16]}], seeds=3, set=fast),
          tmp_path / "sw", jobs=1)  # fmt: skip
    written = _counting_writes(monkeypatch)
    grown = spec(vary=[{"path": "escape.k", "values": [12, 14, 16]}], seeds=3, set=fast)
    store = sweep(grown, tmp_path / "sw", jobs=1)
    assert sorted(written) == [3, 4, 5]  # point 1 (k = 14) is the new one
    table = read_runs(store.folder)
    assert table.column("escape.k").to_pylist() == [12] * 3 + [14] * 3 + [16] * 3
    assert table.column("point").to_pylist() == [0] * 3 + [1] * 3 + [2] * 3
    # the old numbering's parts are gone; spec.yaml names where the new one starts
    doc = yaml.safe_load((store.folder / "spec.yaml").read_text())
    parts = sorted(p.name for p in (store.folder / "runs.parquet").iterdir())
    assert parts[0] == f"part-{doc['first_part']:06d}.parquet"


def test_a_growth_stopped_before_its_part_is_renamed_is_finished_by_the_next_open(tmp_path):
    from shoal.studies.sweeps.store import SweepStore

    fast = ["duration=0.5"]
    sweep(spec(seeds=2, set=fast), tmp_path / "sw", jobs=1)
    store = SweepStore(tmp_path / "sw", spec(seeds=3, set=fast))
    store._finish_growth = lambda: None  # stop after the commit (spec.yaml replaced)
    store.open()
    assert read_runs(tmp_path / "sw").num_rows == 0  # the renumbered part is not in place yet
    again = SweepStore(tmp_path / "sw", spec(seeds=3, set=fast))
    again.open()
    assert again.done() == {0, 1}


def test_a_recorded_sweep_does_not_grow(tmp_path):
    sweep(spec(seeds=1, record=True, set=["duration=0.5"]), tmp_path / "sw", jobs=1)
    with pytest.raises(ParamsError, match="record: true does not grow"):
        sweep(spec(seeds=2, record=True, set=["duration=0.5"]), tmp_path / "sw", jobs=1)


def test_runs_folders_on_request(tmp_path):
    store = sweep(spec(seeds=2, record=True), tmp_path / "sw", jobs=1)
    runs = sorted((store.folder / "runs").iterdir())
    assert [p.name for p in runs] == ["0000000", "0000001"]
    assert json.loads((runs[1] / "metrics.json").read_text())["status"] == "complete"


def test_a_signal_mid_chunk_keeps_the_runs_that_finished_and_the_rerun_completes(
    tmp_path, monkeypatch
):
    import pickle

    import shoal.sim.simulate as simulate
    from shoal.sim import stopping
    from shoal.studies.sweeps.execute import ChunkStopped

    s = spec(seeds=3, record=True, ensemble=False, chunk=3, set=["duration=0.5"])
    real = simulate.run
    calls = []

    def signal_in_second_run(*args, **kw):  # a SIGTERM lands as the second run starts
        calls.append(args[1])
        if len(calls) == 2:
            monkeypatch.setattr(stopping, "requested", "SIGTERM")
        return real(*args, **kw)

    monkeypatch.setattr(simulate, "run", signal_in_second_run)
    with pytest.raises(KeyboardInterrupt):
        sweep(s, tmp_path / "sw", jobs=1)
    runs = tmp_path / "sw" / "runs"
    assert read_runs(tmp_path / "sw").column("run").to_pylist() == [0]  # kept, not lost
    assert json.loads((tmp_path / "sw" / "status.json").read_text())["state"] == "interrupted"
    assert json.loads((runs / "0000001" / "metrics.json").read_text())["status"] == "interrupted"
    assert not (runs / "0000002").exists() and len(calls) == 2  # the chunk stopped there
    monkeypatch.setattr(stopping, "requested", None)
    monkeypatch.setattr(simulate, "run", real)
    sweep(s, tmp_path / "sw", jobs=1)
    fresh = sweep(s, tmp_path / "fresh", jobs=1)
    got = read_runs(tmp_path / "sw").drop_columns(["wall_time_s"])
    assert got.num_rows == 3 and got.equals(read_runs(fresh.folder).drop_columns(["wall_time_s"]))
    stop = pickle.loads(pickle.dumps(ChunkStopped([{"run": 4}], "SIGTERM")))  # crosses processes
    assert stop.rows == [{"run": 4}] and str(stop) == "SIGTERM: 1 runs of the chunk finished"


def _error_of_a_stop(monkeypatch, signal_in_build, where: str):
    """Make the second run of a sweep meet a stop that a library turned into its own error:
    ``build``, SIGTERM while the run's simulation is built (``signal_in_build``);
    ``validate``, the command's Ctrl-C (its handler ran) while the run's scenario is
    validated, before the run starts; ``serialize``, a pool worker's SIGTERM (its handler,
    :func:`~shoal.studies.sweeps.execute._worker_signal`) inside a pydantic serializer as the
    run writes its scenario out, which pydantic-core raises as a
    ``PydanticSerializationError``. Returns what puts things back."""
    import pydantic

    import shoal.studies.sweeps.execute as execute
    from shoal.sim import stopping
    from shoal.sim.scenario import Scenario

    if where == "build":
        signal_in_build(2)
        return lambda: signal_in_build(None)
    if where == "serialize":
        real_yaml, dumped = Scenario.to_yaml, []

        class Signalled(pydantic.BaseModel):
            x: int = 0

            @pydantic.field_serializer("x")
            def _x(self, x: int) -> int:
                execute._worker_signal(signal.SIGTERM, None)  # raises KeyboardInterrupt
                return x

        def to_yaml(self):
            dumped.append(self.seed)
            if self.seed == 1 and dumped.count(1) == 1:
                Signalled().model_dump()
            return real_yaml(self)

        monkeypatch.setattr(execute, "_worker_stop", None)
        monkeypatch.setattr(Scenario, "to_yaml", to_yaml)

        def undo_serialize():
            monkeypatch.setattr(Scenario, "to_yaml", real_yaml)
            monkeypatch.setattr(execute, "_worker_stop", None)

        return undo_serialize
    real_of, calls = execute.scenario_of, []

    def validate(base, fixed, r):
        calls.append(r.index)
        if calls.count(1) == 1 and r.index == 1:
            monkeypatch.setattr(stopping, "requested", "SIGINT")
            raise RuntimeError("a schema that could not be built")
        return real_of(base, fixed, r)

    monkeypatch.setattr(execute, "scenario_of", validate)

    def undo():
        monkeypatch.setattr(execute, "scenario_of", real_of)
        monkeypatch.setattr(stopping, "requested", None)

    return undo


@pytest.mark.parametrize("where", ["build", "validate", "serialize"])
def test_a_stop_a_library_turned_into_its_own_error_is_no_failed_run_and_the_rerun_completes(
    tmp_path, monkeypatch, signal_in_build, where
):
    """The run that the stop cut is not written as a failed row (the rerun would keep it and
    never run it): the sweep ends interrupted with the rows of the runs before it, and the
    rerun gives the rows of a sweep without a stop."""
    s = spec(seeds=3, record=True, ensemble=False, chunk=3, set=["duration=0.5"])
    undo = _error_of_a_stop(monkeypatch, signal_in_build, where)
    with pytest.raises(KeyboardInterrupt):
        sweep(s, tmp_path / "sw", jobs=1)
    undo()
    assert read_runs(tmp_path / "sw").column("run").to_pylist() == [0]
    assert json.loads((tmp_path / "sw" / "status.json").read_text())["state"] == "interrupted"
    cut = tmp_path / "sw" / "runs" / "0000001" / "metrics.json"
    assert not cut.exists() or json.loads(cut.read_text())["status"] == "interrupted"
    sweep(s, tmp_path / "sw", jobs=1)
    fresh = sweep(s, tmp_path / "fresh", jobs=1)
    got = read_runs(tmp_path / "sw").drop_columns(["wall_time_s"])
    assert got.column("status").to_pylist() == ["complete"] * 3
    assert got.equals(read_runs(fresh.folder).drop_columns(["wall_time_s"]))


@pytest.mark.parametrize("damage", ["garbage", "version"])
def test_a_stopped_run_whose_checkpoint_cannot_be_resumed_starts_over_in_the_rerun(
    tmp_path, monkeypatch, damage
):
    """A run folder that a stopped sweep left with a checkpoint the rerun cannot resume (cut
    short or damaged on disk, or written by another version of shoal) is run again from step
    0, as a stopped ensemble's is: not kept as a failed row, so that the rerun gives the rows
    of a sweep without a stop."""
    import pickle

    import shoal.sim.simulate as simulate

    s = spec(seeds=3, record=True, ensemble=False, chunk=3, set=["duration=0.5"])
    real = simulate.run

    def stop_second_run(*args, **kw):  # Ctrl-C in the third step of the second run
        def progress(k, n):
            if k == 3:
                raise KeyboardInterrupt("SIGINT")

        return real(*args, progress=progress, **kw) if args[1].name == "0000001" else real(
            *args, **kw
        )

    monkeypatch.setattr(simulate, "run", stop_second_run)
    with pytest.raises(KeyboardInterrupt):
        sweep(s, tmp_path / "sw", jobs=1)
    monkeypatch.setattr(simulate, "run", real)
    checkpoint = tmp_path / "sw" / "runs" / "0000001" / simulate.CHECKPOINT
    if damage == "garbage":
        checkpoint.write_bytes(b"not a pickle")
    else:
        doc = pickle.loads(checkpoint.read_bytes())
        checkpoint.write_bytes(pickle.dumps({**doc, "shoal_version": "0.0.0+other"}))
    sweep(s, tmp_path / "sw", jobs=1)
    fresh = sweep(s, tmp_path / "fresh", jobs=1)
    got = read_runs(tmp_path / "sw").drop_columns(["wall_time_s"])
    assert got.column("status").to_pylist() == ["complete"] * 3
    assert got.equals(read_runs(fresh.folder).drop_columns(["wall_time_s"]))
    assert not checkpoint.exists()


@pytest.mark.parametrize("ensemble", [False, True])
def test_a_signal_during_a_runs_final_write_stops_the_sweep_after_it(
    tmp_path, monkeypatch, ensemble
):
    import shoal.sim.simulate as simulate

    real = simulate._finish
    sent = []

    def finish(sc, sim, out, status, *args, **kw):  # Ctrl-C as the first run writes its end
        if status == "complete" and not sent:
            sent.append(1)
            os.kill(os.getpid(), signal.SIGINT)
        return real(sc, sim, out, status, *args, **kw)

    monkeypatch.setattr(simulate, "_finish", finish)
    vary = [{"path": "escape.k", "values": [12, 16]}] if ensemble else []
    s = spec(seeds=2, record=True, ensemble=ensemble, chunk=4, vary=vary, set=["duration=0.5"])
    with pytest.raises(KeyboardInterrupt):
        sweep(s, tmp_path / "sw", jobs=1)
    kept = read_runs(tmp_path / "sw").column("run").to_pylist()
    # the run (or the ensemble) whose end was being written is complete and kept; no later run
    # started
    assert kept == ([0, 1, 2, 3] if ensemble else [0])
    assert json.loads((tmp_path / "sw" / "status.json").read_text())["state"] == "interrupted"
    assert sorted(p.name for p in (tmp_path / "sw" / "runs").iterdir()) == [
        f"{k:07d}" for k in kept
    ]


@pytest.mark.slow
def test_a_signal_while_a_part_is_written_keeps_every_chunk_that_finished_meanwhile(
    tmp_path, monkeypatch
):
    from shoal.studies.sweeps import store as store_mod

    real = store_mod.SweepStore.write
    calls = []

    def write(self, rows):
        calls.append([r["run"] for r in rows])
        if len(calls) == 1:
            time.sleep(6)  # a slow disk: meanwhile both workers finish more chunks
        if len(calls) == 2:
            os.kill(os.getpid(), signal.SIGINT)  # Ctrl-C while the part is written
        return real(self, rows)

    monkeypatch.setattr(store_mod.SweepStore, "write", write)
    s = spec(seeds=8, chunk=1, record=True, ensemble=False, set=["duration=4"])
    with pytest.raises(KeyboardInterrupt):
        sweep(s, tmp_path / "sw", jobs=2)
    runs = tmp_path / "sw" / "runs"
    complete = {int(d.parent.name) for d in runs.glob("*/metrics.json")
                if json.loads(d.read_text())["status"] == "complete"}  # fmt: skip
    assert len(calls) >= 2 and complete <= set(read_runs(tmp_path / "sw").column("run").to_pylist())


def test_a_signal_as_a_finished_chunk_is_handed_over_keeps_its_rows(tmp_path, monkeypatch):
    """Ctrl-C landing in the sweep's process while it takes a finished chunk's rows from its
    worker (inside ``Future.result``): those rows are written with the others, not lost (the
    chunk's runs are complete in their folders). The pool's worker is a thread here (one: the
    chunks run one after the other), so that the moment can be chosen."""
    import threading
    from concurrent.futures import Future, ThreadPoolExecutor

    import shoal.studies.sweeps.execute as execute

    real = Future.result
    taken = []

    def result(self, timeout=None):
        if threading.current_thread() is threading.main_thread() and not taken:
            taken.append(real(self, timeout))  # the chunk is finished; the signal lands now
            raise KeyboardInterrupt("SIGINT")
        return real(self, timeout)

    monkeypatch.setattr(execute, "_pool", lambda jobs: ThreadPoolExecutor(1))
    monkeypatch.setattr(Future, "result", result)
    s = spec(seeds=4, record=True, ensemble=False, chunk=1, set=["duration=0.5"])
    with pytest.raises(KeyboardInterrupt):
        sweep(s, tmp_path / "sw", jobs=2)
    monkeypatch.setattr(Future, "result", real)
    kept = set(read_runs(tmp_path / "sw").column("run").to_pylist())
    assert taken and {row["run"] for row in taken[0]} <= kept
    assert set(read_runs(tmp_path / "sw").column("status").to_pylist()) == {"complete"}
    runs = tmp_path / "sw" / "runs"
    complete = {int(d.parent.name) for d in runs.glob("*/metrics.json")
                if json.loads(d.read_text())["status"] == "complete"}  # fmt: skip
    assert complete <= kept
    assert json.loads((tmp_path / "sw" / "status.json").read_text())["state"] == "interrupted"


@pytest.mark.slow
def test_kill_minus_nine_loses_no_finished_run_and_the_rerun_completes(tmp_path):
    f = tmp_path / "s.yaml"
    f.write_text(
        yaml.safe_dump(
            {"name": "k", "scenario": "evasion", "set": ["duration=4"], "seeds": 24, "chunk": 1}
        )
    )
    out = tmp_path / "sw"
    cmd = [sys.executable, "-m", "shoal.cli", "sweep", str(f), "--out", str(out), "--jobs", "1",
           "--no-report"]  # fmt: skip
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    parts = out / "runs.parquet"
    deadline = time.monotonic() + 240
    while time.monotonic() < deadline and len(list(parts.glob("part-*.parquet"))) < 3:
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    before = {p.name: pq.read_table(p) for p in parts.glob("part-*.parquet")}
    assert 3 <= len(before) < 24  # killed halfway
    for table in before.values():  # every part written whole
        assert table.num_rows == 1
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, env=env)
    after = {p.name: pq.read_table(p) for p in parts.glob("part-*.parquet")}
    for name, table in before.items():  # kept, not rewritten
        assert after[name].equals(table)
    raw = [r for t in after.values() for r in t.column("run").to_pylist()]
    assert sorted(raw) == list(range(24))  # nothing recomputed, nothing missing
    assert not list(parts.glob(".*.tmp"))


# -- executors -------------------------------------------------------------------------------


@pytest.mark.slow
def test_process_pool_and_dask_give_the_same_rows(tmp_path):
    pytest.importorskip("distributed")
    s = spec(vary=[{"path": "escape.k", "values": [12, 16]}], seeds=3)
    local = sweep(s, tmp_path / "local", jobs=2)
    dask = sweep(s, tmp_path / "dask", executor="dask", jobs=2)
    a = read_runs(local.folder).drop_columns(["wall_time_s"])
    b = read_runs(dask.folder).drop_columns(["wall_time_s"])
    assert a.num_rows == 6 and a.equals(b)


@pytest.mark.slow
def test_a_dask_worker_killed_mid_sweep_loses_nothing(tmp_path):
    distributed = pytest.importorskip("distributed")
    s = spec(seeds=12, chunk=1, set=["duration=6"])
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
    ) as cluster:
        pids = [w.process.process.pid for w in cluster.workers.values()]
        killed: list[int] = []

        def progress(done, total, failed):
            if done >= 1 and not killed:
                os.kill(pids[0], signal.SIGKILL)
                killed.append(pids[0])

        store = sweep(s, tmp_path / "sw", executor="dask", scheduler=cluster.scheduler_address,
                      progress=progress)  # fmt: skip
    assert killed
    got = read_runs(store.folder)
    assert got.column("run").to_pylist() == list(range(12))
    ref = sweep(s, tmp_path / "ref", jobs=1)
    assert got.drop_columns(["wall_time_s"]).equals(
        read_runs(ref.folder).drop_columns(["wall_time_s"])
    )


def test_bad_executor_arguments(tmp_path):
    with pytest.raises(ParamsError, match="--executor"):
        sweep(spec(), tmp_path / "a", executor="slurm")
    with pytest.raises(ParamsError, match="--scheduler needs"):
        sweep(spec(), tmp_path / "a", scheduler="tcp://x:1")


# -- analysis --------------------------------------------------------------------------------


def test_intervals():
    m, lo, hi = mean_interval(np.array([1.0, 2.0, 3.0]))
    assert m == 2.0 and math.isclose(hi - m, 4.302652729911275 / math.sqrt(3), rel_tol=1e-9)
    assert mean_interval(np.array([5.0])) == (5.0, 5.0, 5.0)
    share, lo, hi = binomial_interval(0, 10)
    assert share == 0 and lo == 0 and math.isclose(hi, 0.27753279986288, rel_tol=1e-6)
    assert all(math.isnan(x) for x in binomial_interval(0, 0))


@pytest.mark.slow
def test_the_report_has_every_figure_and_is_self_contained(tmp_path):
    s = spec(vary=[{"path": "escape.k", "values": [12, 16]},
                   {"path": "controller.evasion", "values": [True, False]}], seeds=2)  # fmt: skip
    store = sweep(s, tmp_path / "sw", jobs=1)
    report = write_report(store.folder)
    text = report.read_text()
    assert "8 runs finished: 8 complete, 0 failed." in text
    pngs = {p.name for p in (store.folder / "report").glob("*.png")}
    assert {"min_interferer_distance-vs-escape.k.png", "rates-vs-controller.evasion.png",
            "closest-approach.png"} <= pngs  # fmt: skip
    html = report.with_suffix(".html").read_text()
    assert html.count("data:image/png;base64,") == len(pngs) and ".png)" not in html
    assert "| 12 | controller.evasion=false | 2 |" in text


def test_the_report_of_a_stopped_sweep_says_it_is_partial(tmp_path, monkeypatch):
    import shoal.sim.simulate as simulate

    real, sent = simulate._finish, []

    def finish(sc, sim, out, status, *args, **kw):  # Ctrl-C as the first run writes its end
        if status == "complete" and not sent:
            sent.append(1)
            os.kill(os.getpid(), signal.SIGINT)
        return real(sc, sim, out, status, *args, **kw)

    s = spec(vary=[{"path": "escape.k", "values": [12, 16]}], chunk=1, ensemble=False)
    with monkeypatch.context() as patched, pytest.raises(KeyboardInterrupt):
        patched.setattr(simulate, "_finish", finish)
        sweep(s, tmp_path / "sw", jobs=1)
    text = write_report(tmp_path / "sw").read_text()
    assert "1 runs finished: 1 complete, 0 failed." in text
    assert "**Partial: 1 of 4 runs (the sweep: interrupted); the figures and tables" in text
    sweep(s, tmp_path / "sw", jobs=1)  # the same command runs the rest
    text = write_report(tmp_path / "sw").read_text()
    assert "4 runs finished: 4 complete" in text and "Partial" not in text


def test_a_grown_sweep_stopped_leaves_no_report_of_the_old_rows(tmp_path, monkeypatch):
    """The report of a complete sweep is removed once a grown spec starts running its new
    runs: after a stop the folder holds no report that looks current, and ``sweep-report``
    writes the partial one; the same spec again (nothing to run) keeps its report."""
    import shoal.sim.simulate as simulate

    fast = ["duration=0.5"]
    small = spec(seeds=2, set=fast, chunk=1, ensemble=False)
    sweep(small, tmp_path / "sw", jobs=1)
    report = write_report(tmp_path / "sw")
    assert "Partial" not in report.read_text()
    sweep(small, tmp_path / "sw", jobs=1)  # nothing to run: the report still holds
    assert report.read_text() == write_report(tmp_path / "sw").read_text()
    real, sent = simulate._finish, []

    def finish(sc, sim, out, status, *args, **kw):  # Ctrl-C as the first new run ends
        if status == "complete" and not sent:
            sent.append(1)
            os.kill(os.getpid(), signal.SIGINT)
        return real(sc, sim, out, status, *args, **kw)

    grown = spec(seeds=4, set=fast, chunk=1, ensemble=False)
    with monkeypatch.context() as patched, pytest.raises(KeyboardInterrupt):
        patched.setattr(simulate, "_finish", finish)
        sweep(grown, tmp_path / "sw", jobs=1)
    assert not (tmp_path / "sw" / "report").exists()
    assert read_runs(tmp_path / "sw").num_rows == 3
    text = write_report(tmp_path / "sw").read_text()
    assert "**Partial: 3 of 4 runs (the sweep: interrupted)" in text


def test_cli_dry_run_and_sweep_report(tmp_path):
    f = tmp_path / "s.yaml"
    f.write_text(yaml.safe_dump({"name": "c", "scenario": "evasion", "set": TINY, "seeds": 3}))
    env = {**os.environ}
    dry = subprocess.run(
        [sys.executable, "-m", "shoal.cli", "sweep", str(f), "--dry-run", "--out",
         str(tmp_path / "sw"), "--jobs", "2"], capture_output=True, text=True, env=env,
    )  # fmt: skip
    assert dry.returncode == 0 and "= 3 runs" in dry.stdout and "s per run" in dry.stdout
    # the estimate counts the pool's start: one worker started and timed (seconds, not 0)
    start = re.search(r"of it about ([0-9.e+-]+) s for the workers to start", dry.stdout)
    assert start is not None and float(start.group(1)) > 0, dry.stdout
    assert not (tmp_path / "sw").exists()
    # a point that a real sweep refuses is refused by the dry run too, naming it
    vary = [{"path": "escape.k", "values": [12, -1]}]
    f.write_text(yaml.safe_dump({"name": "c", "scenario": "evasion", "set": TINY, "vary": vary}))
    dry = subprocess.run(
        [sys.executable, "-m", "shoal.cli", "sweep", str(f), "--dry-run", "--out",
         str(tmp_path / "sw")], capture_output=True, text=True, env=env,
    )  # fmt: skip
    lines = dry.stderr.strip().splitlines()
    assert dry.returncode == 2 and len(lines) == 1, dry.stderr
    assert lines[0].startswith("error: sweep point 1") and "escape.k = -1" in lines[0]
    bad = subprocess.run(
        [sys.executable, "-m", "shoal.cli", "sweep-report", str(tmp_path)],
        capture_output=True, text=True, env=env,
    )  # fmt: skip
    assert bad.returncode == 2 and "not a sweep folder" in bad.stderr
    assert "Traceback" not in bad.stderr


def test_a_sweep_stopped_while_writing_its_report_says_its_runs_are_complete(
    tmp_path, monkeypatch
):
    from typer.testing import CliRunner

    import shoal.studies.sweeps.analysis as analysis
    from shoal.cli import app

    def stopped(folder):
        raise KeyboardInterrupt

    monkeypatch.setattr(analysis, "write_report", stopped)
    f = tmp_path / "s.yaml"
    f.write_text(yaml.safe_dump({"name": "c", "scenario": "evasion", "set": TINY, "seeds": 2}))
    folder = tmp_path / "sw"
    res = CliRunner().invoke(app, ["sweep", str(f), "--jobs", "1", "--out", str(folder)])
    assert res.exit_code == 130
    assert "sweep c: 2/2 runs, 0 failed" in res.stdout
    assert res.stderr.strip().splitlines()[-1] == (
        f"interrupted while writing the report: the runs are kept in {folder}; "
        f"shoal sweep-report {folder} writes it"
    )
    assert json.loads((folder / "status.json").read_text())["state"] == "complete"


def test_shipped_example_specs_expand(tmp_path):
    from shoal.studies.sweeps.spec import builtin_sweeps

    assert set(builtin_sweeps()) >= {"speed-ratio", "swarm-size"}
    for name in builtin_sweeps():
        s = load_sweep_spec(name)
        assert s.n_runs >= 1
        from shoal.studies.sweeps.execute import base_scenario, scenario_of

        base = base_scenario(s)
        seen = set()
        for r in s.runs():
            if r.point not in seen:
                seen.add(r.point)
                scenario_of(base, s.set, r)


def test_the_ensemble_path_gives_the_rows_of_single_runs(tmp_path):
    v = [{"path": "interferers.0.start", "direction": {"radius": 40, "center": [0, 0, 3]},
          "per": "run"}, {"path": "escape.k", "values": [12, 16]}]  # fmt: skip
    fast = sweep(spec(vary=v, seeds=3, set=["duration=6"]), tmp_path / "fast", jobs=1)
    slow = sweep(spec(vary=v, seeds=3, set=["duration=6"], ensemble=False), tmp_path / "slow",
                 jobs=1)  # fmt: skip
    a = read_runs(fast.folder).drop_columns(["wall_time_s"])
    b = read_runs(slow.folder).drop_columns(["wall_time_s"])
    assert a.num_rows == 6 and a.equals(b)


def test_parts_whose_metric_is_undefined_in_every_run_keep_one_schema(tmp_path):
    """A metric null in every run of one part and a number in another, an error null in one
    part and text in the next: every part has the same types, so a plain reader of the folder
    (pyarrow's, taking the first part's schema) reads the rows as read_runs does."""
    from shoal.studies.sweeps.store import write_part

    runs = tmp_path / "s" / "runs.parquet"
    runs.mkdir(parents=True)
    first = {"run": 0, "point": 0, "seed": 1, "status": "complete", "error": None, "t_s": None}
    second = {"run": 1, "point": 0, "seed": 2, "status": "failed", "error": "boom", "t_s": 3.5}
    write_part(runs / "part-000000.parquet", [first])
    write_part(runs / "part-000001.parquet", [second])
    schema = pq.read_schema(runs / "part-000000.parquet")
    assert str(schema.field("t_s").type) == "double"
    assert str(schema.field("error").type) == "string"
    plain = pq.read_table(runs).sort_by("run").to_pylist()
    assert plain == read_runs(tmp_path / "s").to_pylist() == [first, second]
