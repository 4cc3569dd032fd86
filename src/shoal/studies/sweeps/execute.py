"""Running a sweep: chunks of runs as tasks, on a local process pool or a Dask cluster.

:func:`run_chunk` is the task: it runs a list of :class:`~shoal.studies.sweeps.spec.RunSpec` s of
one base scenario in one process with one compute thread (the runs of one shape as the replicas of
one simulation, :func:`shoal.sim.simulate.run_replicas`) and returns their rows
(:mod:`shoal.studies.sweeps.store`). A run that fails gives a row with ``status: failed`` and the
error; the others go on. :func:`sweep` expands the spec, skips the runs the folder already
holds, sends the remaining chunks to the executor and writes each chunk's rows as they come
back, so a stop at any moment loses at most the chunks in flight, and a stop by signal
(Ctrl-C, SIGTERM) none of the runs that finished:

* ``local`` (default): a pool of ``jobs`` worker processes (spawned, one compute thread each;
  ``jobs = 1`` runs in this process);
* ``dask``: a ``dask.distributed`` cluster, at ``scheduler`` (``tcp://host:8786``) or, with
  no address, a ``LocalCluster`` of ``jobs`` worker processes started here. Each chunk is one
  task; a worker that dies mid-task has its chunk run again elsewhere (the scheduler's
  retries), and since every run is deterministic the redone rows equal the lost ones.

Both executors give the same rows (every column but ``wall_time_s``).

A stop of the local pool (the sweep's process interrupted, or a worker sent SIGTERM): the
sweep's process asks each worker to stop (SIGTERM); a worker ends the run under way at the end
of its step, as a single run ends on a signal (its run folder ``interrupted``, with a
checkpoint to resume from), and hands back the rows of the runs of its chunk that finished
(:class:`ChunkStopped`); those are written, then the sweep ends ``interrupted``.
"""

from __future__ import annotations

import contextlib
import math
import os
import sys
import time
from collections.abc import Callable, Iterator
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from multiprocessing import get_context
from pathlib import Path
from typing import Any

from shoal.onboard.params import ParamsError
from shoal.sim.ensemble import check_jobs
from shoal.studies.sweeps.spec import RunSpec, SweepSpec
from shoal.studies.sweeps.store import SweepStore

__all__ = ["EXECUTORS", "ChunkStopped", "base_scenario", "chunks", "run_chunk", "sweep"]

EXECUTORS = ("local", "dask")

#: Metric values that are not numbers and stay out of the rows (they name, not measure).
_NOT_METRICS = {"scenario", "shoal_version", "status", "seed", "error", "controller"}


class ChunkStopped(KeyboardInterrupt):
    """A chunk stopped by a signal before its last run: ``rows``, the rows of the runs that
    finished (the run under way and those after it are not among them)."""

    def __init__(self, rows: list[dict[str, Any]], reason: str = "stopped") -> None:
        super().__init__(rows, reason)
        self.rows, self.reason = rows, reason

    def __str__(self) -> str:
        return f"{self.reason}: {len(self.rows)} runs of the chunk finished"


def base_scenario(spec: SweepSpec) -> dict[str, Any]:
    """The base scenario of ``spec`` as a raw mapping (the --set overrides apply to it)."""
    from shoal.inputs import load_yaml_file
    from shoal.sim.scenario import builtin_scenarios

    path = builtin_scenarios().get(spec.scenario, Path(spec.scenario))
    if not path.exists():
        raise ParamsError(
            f"sweep scenario {spec.scenario!r}: no such built-in scenario or file (built-in: "
            f"{', '.join(builtin_scenarios())})"
        )
    data = load_yaml_file(path, "scenario") or {}
    if not isinstance(data, dict):
        raise ParamsError(f"sweep scenario {spec.scenario!r}: not a mapping of scenario fields")
    return data


def scenario_of(base: dict[str, Any], fixed: list[str], run: RunSpec):
    """The validated scenario of one run."""
    from shoal.sim.scenario import Scenario, apply_overrides

    return Scenario.from_dict(apply_overrides(base, run.overrides(fixed)), source="sweep run")


def _row(r: RunSpec, status: str, error: str | None, wall: float, metrics: dict) -> dict:
    row: dict[str, Any] = {"run": r.index, "point": r.point, "seed": r.seed, **r.values}
    row.update(status=status, error=error, wall_time_s=wall)
    for key, value in metrics.items():
        if key in _NOT_METRICS or key in row:
            continue
        if value is None or isinstance(value, bool | int | float):
            row[key] = value
    return row


def check_points(base: dict[str, Any], fixed: list[str], runs: list[RunSpec]) -> None:
    """Raise a ParamsError naming the point when the first run of a point (of the first
    10,000 points) does not validate."""
    checked: set[int] = set()
    for r in runs:
        if r.point not in checked and len(checked) < 10_000:
            checked.add(r.point)
            try:
                scenario_of(base, fixed, r)
            except ParamsError as err:
                raise ParamsError(f"sweep point {r.point} ({r.values}): {err}") from None


def run_chunk(
    base: dict[str, Any],
    fixed: list[str],
    runs: list[RunSpec],
    record: str | None = None,
    ensemble: bool = True,
) -> list[dict[str, Any]]:
    """Run ``runs`` of the ``base`` scenario with the ``fixed`` overrides; their rows.

    ``record``: a folder under which each run writes its run folder ``<index>`` (None: in
    memory only). ``ensemble``: step the runs that share a shape as one simulation
    (:func:`shoal.sim.simulate.run_replicas`: each run's metrics and run folder are those of its
    single run, bit for bit; its ``wall_time_s`` is its share of the simulation's). One
    compute thread: the parallelism of a sweep is across runs. A run folder left by a
    stopped sweep resumes from its checkpoint (an ensemble's when this chunk is that
    ensemble again) or starts over.

    Raises :class:`ChunkStopped` (with the rows of the runs that finished) when a signal
    (SIGINT, SIGTERM) stops it; a chunk given after such a signal stops before its first run.
    """
    from shoal.jit import set_threads

    global _in_chunk, _worker_stop
    rows: dict[int, dict[str, Any]] = {}
    _in_chunk = True
    try:
        if _stopped() is not None:
            raise KeyboardInterrupt(_stopped())
        set_threads(1)
        if ensemble and len(runs) > 1:
            _run_ensembles(base, fixed, runs, record, rows)
        else:
            _run_singly(base, fixed, runs, record, rows)
        return [rows[r.index] for r in runs]
    except ChunkStopped:
        raise
    except KeyboardInterrupt as stop:
        if _in_worker and _worker_stop is None:  # a worker's later chunks stop at once too
            _worker_stop = str(stop) or "interrupted"
        done = [rows[r.index] for r in runs if r.index in rows]
        raise ChunkStopped(done, str(stop) or "interrupted") from None
    finally:
        _in_chunk = False  # a signal from here on waits for the next chunk (its rows go back)


def _folder(record: str | None, r: RunSpec) -> Path | None:
    return None if record is None else Path(record) / f"{r.index:07d}"


def _run_ensembles(base, fixed, runs: list[RunSpec], record: str | None, rows: dict) -> None:
    """Into ``rows`` (by run index), as each shape's simulation ends."""
    from shoal.sim.ensemble import group_shapes
    from shoal.sim.simulate import run_replicas

    scenarios, ok = [], []
    for r in runs:
        try:
            scenarios.append(scenario_of(base, fixed, r))
            ok.append(r)
        except Exception as err:  # an invalid run is a failed row
            _raise_if_stopped(err)
            rows[r.index] = _row(r, "failed", f"{type(err).__name__}: {err}"[:2000], 0.0, {})
    for group in group_shapes(scenarios):
        members = [ok[k] for k in group]
        try:
            results = run_replicas(
                [scenarios[k] for k in group], [_folder(record, r) for r in members],
                resume=True,
            )  # fmt: skip
        except Exception:  # find which run fails, one by one
            _run_singly(base, fixed, members, record, rows)
            continue
        for r, res in zip(members, results, strict=True):
            rows[r.index] = _row(r, "complete", None, res.wall_time, res.metrics)
        _stop_if_late()


def _run_singly(base, fixed, runs: list[RunSpec], record: str | None, rows: dict) -> None:
    """Into ``rows`` (by run index), as each run ends."""
    for r in runs:
        if _stopped() is not None:  # a signal between two runs
            raise KeyboardInterrupt(_stopped())
        start = time.perf_counter()
        try:
            metrics = _run_one(scenario_of(base, fixed, r), _folder(record, r))
            status, error = "complete", None
        except Exception as err:  # a run that fails is a row, not the end of the sweep
            _raise_if_stopped(err)
            metrics, status, error = {}, "failed", f"{type(err).__name__}: {err}"[:2000]
        rows[r.index] = _row(r, status, error, time.perf_counter() - start, metrics)
        _stop_if_late()


def _run_one(sc: Any, folder: Path | None) -> dict[str, Any]:
    """The metrics of one run, resumed from what a stopped sweep left in ``folder``: its
    checkpoint, or from step 0 where it has none or one that cannot be resumed (cut short or
    damaged, written by another version of shoal, a part before it damaged), as a stopped
    ensemble's replicas start over; the run is the same either way. A folder of another
    scenario is refused (a failed run)."""
    from shoal.sim.simulate import run

    began: list[int | None] = []
    try:
        return run(sc, folder, resume=True, started=began.append).metrics
    except ParamsError:
        if folder is None or began:  # not a refused resume: the run itself failed
            raise
    return run(sc, folder).metrics


def _raise_if_stopped(err: Exception) -> None:
    """Raise ``KeyboardInterrupt`` instead of recording ``err`` as a failed run when this
    process was asked to stop (:func:`_stopped`): the error is then the interrupt's, made
    into its own error by a library (pydantic-core building a schema catches the
    ``KeyboardInterrupt`` and raises a ``SchemaError``). A failed row is kept by the rerun
    and never run again; a run without a row is run again (a run that really failed fails
    the same way then)."""
    stopped = _stopped()
    if stopped is not None:
        raise KeyboardInterrupt(stopped) from err


def _stop_if_late() -> None:
    """Stop the chunk (its rows so far kept) when a signal came while the last run wrote its
    end (:func:`shoal.sim.stopping.take_late_stop`)."""
    from shoal.sim.stopping import take_late_stop

    late = take_late_stop()
    if late is not None:
        raise KeyboardInterrupt(late)


def chunks(runs: list[RunSpec], size: int) -> list[list[RunSpec]]:
    return [runs[k : k + size] for k in range(0, len(runs), size)]


def _chunk_size(spec: SweepSpec, todo: int, workers: int) -> int:
    if spec.chunk is not None:
        return spec.chunk
    if spec.ensemble:
        # about 4 tasks per worker, up to 500 runs each: one simulation per shape and task
        return max(1, min(500, math.ceil(todo / max(1, 4 * workers))))
    # about 8 tasks per worker: the load balances, and a lost task costs little
    return max(1, min(200, math.ceil(todo / max(1, 8 * workers))))


#: In a pool worker: whether this process is one, whether it is running a chunk, and the
#: signal that stopped it (its later chunks stop before their first run).
_in_worker = False
_in_chunk = False
_worker_stop: str | None = None


def _stopped() -> str | None:
    """The stop asked of this process: a pool worker's signal, or the command's (a signal whose
    interrupt a library swallowed, :data:`shoal.sim.stopping.requested`)."""
    from shoal.sim import stopping

    return _worker_stop if _worker_stop is not None else stopping.requested


def _local(base, fixed, tasks, jobs, record, ensemble) -> Iterator[list[dict[str, Any]]]:
    if jobs == 1:
        for task in tasks:
            try:
                rows = run_chunk(base, fixed, task, record, ensemble)
            except ChunkStopped as stop:
                yield stop.rows
                raise KeyboardInterrupt(stop.reason) from None
            yield rows
        return

    with _pool(jobs) as pool:
        with _signals_blocked():  # the workers start here
            pending = {
                pool.submit(run_chunk, base, fixed, task, record, ensemble) for task in tasks
            }
        handing = None  # a finished chunk out of pending whose rows are not yet handed on
        try:
            while pending:
                finished, _ = wait(pending, return_when=FIRST_COMPLETED)
                for fut in finished:  # each out of pending once handed on: a stop hands on
                    handing = fut  # the rest
                    pending.discard(fut)
                    rows = fut.result()  # a worker's ChunkStopped: the stop below
                    handing = None
                    yield rows
        except KeyboardInterrupt as stop:  # this process or a worker stopped: stop them all
            from shoal.sim import stopping

            if stopping.requested is not None:  # the command's: a second signal ends the
                stopping.install(stopping.interrupt_again)  # wait (the workers killed)
            # the chunk being handed on when the stop came (its worker's ChunkStopped, or a
            # signal inside the hand-over): its rows go with the others
            rows = [] if handing is None else _chunk_rows(handing)
            pending.discard(handing)
            for more in stop_workers(pool, pending):
                rows.extend(more)
            yield rows
            raise KeyboardInterrupt(str(stop) or "interrupted") from None
        except GeneratorExit:  # the rows can no longer be written (an error in the writer)
            for _ in stop_workers(pool, pending):
                pass
            raise
        finally:
            for fut in pending:
                fut.cancel()


def stop_workers(pool: ProcessPoolExecutor, pending=()) -> Iterator[list[dict[str, Any]]]:
    """Stop the workers of ``pool`` (started with :func:`start_worker`): each worker is sent
    SIGTERM and the finished rows of each chunk of ``pending`` are yielded as it ends (a chunk
    a worker takes after the signal stops before its first run; a second interrupt of this
    process kills the workers at once and drops them). The pool itself is left to its own
    shutdown."""
    import signal

    workers = list(getattr(pool, "_processes", None) or {})
    running = set(pending)  # not cancelled: a worker stops a chunk at once, and a cancelled
    _signal_all(workers, signal.SIGTERM)  # one breaks the pool's own bookkeeping if a worker dies
    try:
        while running:
            finished, running = wait(running, return_when=FIRST_COMPLETED)
            for fut in finished:  # a chunk's rows, or its finished ones (a broken pool: none)
                yield _chunk_rows(fut)
    except KeyboardInterrupt:
        _signal_all(workers, signal.SIGKILL)
        raise


def _chunk_rows(fut: Any) -> list[dict[str, Any]]:
    """The rows of a chunk's finished future: all of them, those of the runs that finished
    before it stopped (:class:`ChunkStopped`), or none (cancelled, or its worker lost)."""
    if fut.cancelled():
        return []
    err = fut.exception()
    if err is None:
        return fut.result()
    return list(err.rows) if isinstance(err, ChunkStopped) else []


def _signal_all(pids: list[int], sig: int) -> None:
    for pid in pids:
        try:
            os.kill(pid, sig)
        except (ProcessLookupError, PermissionError):
            pass


def _pool(jobs: int) -> ProcessPoolExecutor:
    """A sweep's pool of ``jobs`` worker processes (spawned: :func:`start_worker`)."""
    return ProcessPoolExecutor(
        max_workers=jobs, mp_context=get_context("spawn"), initializer=start_worker,
        initargs=(os.getpid(),),
    )  # fmt: skip


@contextlib.contextmanager
def _signals_blocked() -> Iterator[None]:
    """Ctrl-C and SIGTERM blocked while the pool's workers start (a worker leaves Ctrl-C to
    this process and takes SIGTERM once it can stop in order, :func:`start_worker`; an
    interpreter that gets a signal while it starts dies, with a page of errors and a broken
    pool); one that comes meanwhile reaches this process when they are unblocked."""
    import signal

    mask = getattr(signal, "pthread_sigmask", None)  # POSIX
    old = mask(signal.SIG_BLOCK, {signal.SIGINT, signal.SIGTERM}) if mask else None
    try:
        yield
    finally:
        if mask:
            mask(signal.SIG_SETMASK, old)


def worker_start_seconds(probe: Any) -> float:
    """Wall seconds for one pool worker to start and run ``probe`` (a scenario of one control
    step): the interpreter, the imports and the kernels' loading that each worker of a sweep
    pays before its first run."""
    start = time.perf_counter()
    with _pool(1) as pool:
        with _signals_blocked():
            future = pool.submit(_run_probe, probe)
        future.result()
    return time.perf_counter() - start


def _run_probe(probe: Any) -> None:
    from shoal.sim.ensemble import Ensemble

    Ensemble([probe]).run()


def start_worker(parent: int) -> None:
    """A pool worker: it dies with the sweep's process (also a ``kill -9`` of it, so no
    orphan keeps computing or holds its output open), leaves Ctrl-C to it and takes SIGTERM
    as the request to stop (:func:`_worker_signal`)."""
    import atexit
    import gc
    import signal

    from shoal.sim.stopping import die_with_parent

    global _in_worker
    _in_worker = True
    # at its end the collector is frozen, as the command freezes its own: the interpreter's
    # teardown would otherwise collect over every object numba and pydantic hold
    atexit.register(gc.freeze)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, _worker_signal)
    if hasattr(signal, "pthread_sigmask"):  # started with it blocked (:func:`_local`): a stop
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGTERM})  # sent meanwhile lands now
    die_with_parent(parent)


def _worker_signal(signum: int, frame: Any) -> None:
    """SIGTERM in a pool worker outside a run (a run takes it itself, at the end of its step):
    every chunk from then on stops before its first run; the first, inside a chunk, raises
    ``KeyboardInterrupt`` where the chunk is (between chunks, while a chunk's rows are sent
    back or the next one is awaited, it only marks the stop)."""
    global _worker_stop
    if _worker_stop is None:
        _worker_stop = "SIGTERM"
        if _in_chunk:
            from shoal.sim.stopping import quiet_destructors

            quiet_destructors()
            raise KeyboardInterrupt("SIGTERM")


def _need_distributed() -> None:
    import importlib.util

    if importlib.util.find_spec("distributed") is None:
        raise ParamsError(
            "--executor dask needs the cluster extra (distributed not installed): "
            "pip install 'shoal[cluster]'"
        )


def _dask(base, fixed, tasks, jobs, record, ensemble, scheduler) -> Iterator[list[dict[str, Any]]]:
    _need_distributed()
    from distributed import Client, LocalCluster, as_completed

    cluster = None
    if scheduler is None:
        cluster = LocalCluster(
            n_workers=jobs, threads_per_worker=1, processes=True, dashboard_address=None
        )
        client = Client(cluster)
    else:
        client = Client(scheduler, timeout="30s")
    try:
        futures = [
            client.submit(run_chunk, base, fixed, task, record, ensemble, pure=False, retries=3)
            for task in tasks
        ]
        for fut in as_completed(futures):
            yield fut.result()
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def sweep(
    spec: SweepSpec,
    folder: str | Path,
    executor: str = "local",
    jobs: int | None = None,
    scheduler: str | None = None,
    force: bool = False,
    progress: Callable[[int, int, int], None] | None = None,
) -> SweepStore:
    """Run every run of ``spec`` not yet in ``folder``; return the store.

    ``jobs``: worker processes (default: the CPU count; with a ``scheduler`` the cluster's
    own workers are used). ``progress(done, total, failed)`` is called after each chunk.

    Raises
    ------
    ParamsError
        Bad arguments, a folder holding another spec, or a base scenario / varied path that
        does not validate (checked on the first run of each point before anything runs).
    """
    if executor not in EXECUTORS:
        raise ParamsError(f"--executor {executor!r}: one of {', '.join(EXECUTORS)}")
    if scheduler is not None and executor != "dask":
        raise ParamsError("--scheduler needs --executor dask")
    jobs = check_jobs((os.cpu_count() or 1) if jobs is None else jobs, scheduler is None)
    if executor == "dask":
        _need_distributed()  # before anything runs or the folder is marked
    store = SweepStore(folder, spec)
    base = base_scenario(spec)
    runs = spec.runs()
    check_points(base, spec.set, runs)  # fail before running anything
    from shoal.inputs import short_repr
    from shoal.sim.runs import hold_folder, refuse_foreign, refuse_inside

    refuse_inside(folder, f"sweep folder {short_repr(str(folder), 160)}")
    if force:  # checked before the lock: a refused folder keeps no lock file
        refuse_foreign(folder, f"sweep folder {short_repr(str(folder), 160)}")
    with hold_folder(folder, "sweep"):  # one writer per sweep folder, for the whole sweep
        return _execute(store, spec, base, runs, executor, jobs, scheduler, force, progress)


def _execute(store, spec, base, runs, executor, jobs, scheduler, force, progress) -> SweepStore:
    """The part of :func:`sweep` that writes the folder (its lock held)."""
    store.open(force=force)
    done = store.done()
    todo = [r for r in runs if r.index not in done]
    if todo:  # the rows change: a report of the old ones would look current
        store.drop_report()
    record = str(store.folder / "runs") if spec.record else None
    tasks = chunks(todo, _chunk_size(spec, len(todo), jobs))
    total, finished = len(runs), len(done)
    failed = store.status("running", total)["runs_failed"]
    if progress is not None:
        progress(finished, total, failed)
    state = "interrupted"
    source = (
        _local(base, spec.set, tasks, jobs, record, spec.ensemble)
        if executor == "local"
        else _dask(base, spec.set, tasks, jobs, record, spec.ensemble, scheduler)
    )  # a generator: nothing starts before its first row is asked for
    try:
        from shoal.sim.stopping import DeferSignals

        stop: KeyboardInterrupt | None = None
        rows: list[dict[str, Any]] | None = None
        while True:
            if rows is None:  # a stop is handed to the executor, which stops its workers and
                try:  # hands back their rows (then ends by raising it)
                    rows = next(source) if stop is None else source.throw(stop)
                except StopIteration:
                    break
                stop = None
            try:  # a signal in this loop: the rows in hand are written, then the stop handed on
                held = DeferSignals()
                with held:  # a signal during the write waits for its end: the part is whole
                    store.write(rows)
                    finished += len(rows)
                    failed += sum(r["status"] == "failed" for r in rows)
                    if progress is not None:
                        progress(finished, total, failed)
                rows = None
                held.check()  # that signal, or one whose interrupt a library swallowed
            except KeyboardInterrupt as signalled:
                stop = stop or signalled
        state = "complete"
    finally:
        source.close()  # an error while writing: its workers stop, nothing runs on
        try:
            store.status(state, total)
        except OSError:  # pragma: no cover - the runs are written; the status is a summary
            print("shoal: could not write status.json", file=sys.stderr)
    return store
