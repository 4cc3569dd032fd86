"""The event log's parts: a step with more event rows than ``record.batch_rows`` (an alarm
flood's deliveries) is written in parts of at most that many rows, read back as the same rows
in the same order, and a run cut and resumed in such steps gets the same table."""

from __future__ import annotations

import json

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from shoal.sim import recording
from shoal.sim.recording import EVENT_SCHEMA, PartWriter, read_table
from shoal.sim.scenario import load_scenario
from shoal.sim.simulate import run

# 100 agents on the lattice, about 20 neighbours each: the heartbeat steps deliver some 1,700
# copies, more than the smallest batch_rows
FLOCK = ["swarm.n=100", "duration=3", "record.checkpoint_seconds=0.000001"]


def _columns(rng: np.random.Generator, k: int, start: int) -> dict[str, np.ndarray]:
    base = np.arange(start, start + k)
    return {
        "time": np.full(k, 0.1 * start), "step": np.full(k, start),
        "kind": np.where(base % 3 == 0, "deliver", "send").astype(object),
        "agent": base % 997, "other": rng.integers(-1, 50, k), "origin": base // 7,
        "timestamp": rng.normal(size=k), "present": base % 2 == 0,
    }  # fmt: skip


def test_a_capped_writer_writes_parts_of_at_most_its_rows_and_reads_back_the_same(tmp_path):
    rng = np.random.default_rng(3)
    sizes = [10, 990, 1, 4_321, 0, 999, 1_000, 2, 3_000, 17]
    capped = PartWriter(tmp_path / "capped", EVENT_SCHEMA, max_rows=1_000)
    whole = PartWriter(tmp_path / "whole", EVENT_SCHEMA)
    start = 0
    for k in sizes:
        cols = _columns(rng, k, start)
        start += k
        capped.append(**cols)
        whole.append(**cols)
        assert capped.rows_buffered < 1_000  # a full buffer is written at once
        for chunk in capped._chunks:  # nothing buffered keeps a larger array alive
            assert all(v.base is None for v in chunk.values() if isinstance(v, np.ndarray))
    capped.flush()
    whole.flush()
    assert whole.part_rows == [sum(sizes)]
    assert max(capped.part_rows) == 1_000 and sum(capped.part_rows) == sum(sizes)
    assert capped.part_rows == [1_000] * (sum(sizes) // 1_000) + [sum(sizes) % 1_000]
    assert capped.rows_pending == 0
    parts = sorted((tmp_path / "capped").glob("part-*.parquet"))
    assert [pq.read_metadata(p).num_rows for p in parts] == capped.part_rows
    a = pa.concat_tables([pq.read_table(p) for p in parts])
    b = pq.read_table(tmp_path / "whole" / "part-000000.parquet")
    assert a.equals(b)  # the same rows in the same order (no NaN among them)


def _spy_on_event_appends(monkeypatch) -> list[tuple[int, int]]:
    """(rows handed, rows left buffered) for every append to a capped writer."""
    seen: list[tuple[int, int]] = []
    append = PartWriter.append

    def spied(self, **columns):
        append(self, **columns)
        if self.max_rows is not None:
            seen.append((len(columns["step"]), self.rows_buffered))

    monkeypatch.setattr(PartWriter, "append", spied)
    return seen


def _same_events(a: pa.Table, b: pa.Table) -> None:
    assert a.num_rows == b.num_rows > 0
    for name in a.column_names:
        x, y = a.column(name).to_numpy(), b.column(name).to_numpy()
        assert np.array_equal(x, y, equal_nan=x.dtype.kind == "f"), name


def test_a_step_with_more_event_rows_than_batch_rows_is_written_in_parts_of_them(
    tmp_path, monkeypatch
):
    wide = run(load_scenario("open-flock", [*FLOCK, "record.batch_rows=10000000"]), tmp_path / "w")
    seen = _spy_on_event_appends(monkeypatch)
    cut = run(load_scenario("open-flock", [*FLOCK, "record.batch_rows=1000"]), tmp_path / "c")
    assert wide.status == cut.status == "complete"
    events = read_table(tmp_path / "c", "events")
    steps, rows = np.unique(events.column("step").to_numpy(), return_counts=True)
    assert rows.max() > 1_000  # some step has more rows than a part may hold
    assert max(k for k, _ in seen) <= 1_000  # handed in slices of batch_rows
    assert max(left for _, left in seen) < 1_000  # and never held as a full buffer
    progress = json.loads((tmp_path / "c" / recording.PROGRESS).read_text())
    part_rows = progress["rows"]["events"]
    assert max(part_rows) <= 1_000 and sum(part_rows) == events.num_rows
    assert progress["parts"]["events"] == len(part_rows) > steps.size // 10
    _same_events(events, read_table(tmp_path / "w", "events"))
    for name in ("agents", "timeseries"):
        _same_events(read_table(tmp_path / "c", name), read_table(tmp_path / "w", name))


def test_a_run_cut_in_steps_of_many_event_rows_resumes_to_the_same_event_log(tmp_path):
    sc = load_scenario("open-flock", [*FLOCK, "record.batch_rows=1000", "record.chunk_steps=4"])
    whole = run(sc, tmp_path / "whole")

    def stop_at(k, n):
        if k == 17:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run(sc, tmp_path / "cut", progress=stop_at)
    assert read_table(tmp_path / "cut", "timeseries").num_rows < 30
    resumed = run(sc, tmp_path / "cut", resume=True)
    assert resumed.status == whole.status == "complete"
    for name in ("events", "agents", "timeseries"):
        _same_events(read_table(tmp_path / "cut", name), read_table(tmp_path / "whole", name))


def test_a_step_hands_its_event_rows_in_one_append(tmp_path, monkeypatch):
    """Below ``record.batch_rows`` a step's rows of every kind go to the writer together
    (the capped run of the test above shows them the same rows as the kinds' own slices)."""
    seen = _spy_on_event_appends(monkeypatch)
    run(load_scenario("shock50", ["duration=3"]), tmp_path / "r")  # sends, deliveries, verdicts
    events = read_table(tmp_path / "r", "events")
    steps, rows = np.unique(events.column("step").to_numpy(), return_counts=True)
    kinds = {(s, k) for s, k in zip(events.column("step").to_numpy(),
                                    events.column("kind").to_pylist(), strict=True)}  # fmt: skip
    assert len(kinds) > len(steps)  # steps with rows of several kinds
    assert [k for k, _ in seen] == rows.tolist()


def _without_held_states(monkeypatch) -> None:
    """Recorders that append each recorded step's state rows as they come (as one restored
    from a checkpoint of a shoal that held no columns)."""
    init = recording.Recorder.__init__

    def plain(self, *args, **kwargs):
        init(self, *args, **kwargs)
        del self.states

    monkeypatch.setattr(recording.Recorder, "__init__", plain)


@pytest.mark.parametrize("sets", [["record.batch_rows=1000"], ["record.every=3"]])
def test_state_rows_held_in_columns_write_the_parts_of_per_step_rows(tmp_path, monkeypatch, sets):
    sc = load_scenario("open-flock", [*FLOCK, "record.chunk_steps=7", *sets])
    run(sc, tmp_path / "held")
    _without_held_states(monkeypatch)
    run(sc, tmp_path / "plain")
    a, b = (json.loads((tmp_path / d / recording.PROGRESS).read_text()) for d in ("held", "plain"))
    assert a == b and a["parts"]["agents"] > 3
    for name in recording.TABLES:
        parts = sorted((tmp_path / "held" / f"{name}.parquet").glob("part-*.parquet"))
        assert len(parts) == a["parts"][name]
        for part in parts:  # the same bytes
            assert part.read_bytes() == (tmp_path / "plain" / part.relative_to(tmp_path / "held")
                                         ).read_bytes()  # fmt: skip
    agents = read_table(tmp_path / "held", "agents")
    assert agents.num_rows == 100 * len(np.unique(agents.column("step").to_numpy()))


def test_held_state_rows_pickle_without_their_room_and_go_on_alike(tmp_path):
    import pickle

    rng = np.random.default_rng(4)
    held = recording._StateRows(5, True, 10_000)

    def step(k, rows):
        p, v = rng.normal(size=(5, 3)), rng.normal(size=(5, 3))
        for r in rows:
            r.add(0.1 * k, k, p, v, np.arange(5, dtype=np.int8) % 3)

    for k in range(3):
        step(k, [held])
    copy = pickle.loads(pickle.dumps(held))
    assert copy.rows == held.rows == 15 and copy._state.shape == (7, 15) < held._state.shape
    for k in range(3, 30):  # both grow past their room
        step(k, [held, copy])
    writers = [PartWriter(tmp_path / name, recording.AGENT_SCHEMA) for name in ("a", "b")]
    for rows, writer in zip((held, copy), writers, strict=True):
        rows.hand_to(writer, "agent")
        writer.flush()
        assert rows.rows == 0
    a, b = (pq.read_table(w.folder / "part-000000.parquet") for w in writers)
    assert a.equals(b) and a.num_rows == 150
    assert a.column("agent").to_pylist() == list(range(5)) * 30
    assert a.column("step").to_pylist() == [k for k in range(30) for _ in range(5)]
