"""Run folders on disk: is there already a finished run of this scenario here, and who writes it?

Used by ``shoal run`` and ``shoal reproduce`` so that a re-run skips what already finished
(and resumes a reproduction where it stopped), and so that a finished run of a *different*
scenario is never overwritten silently.

Every file of a folder is read through :mod:`shoal.inputs` (a regular file, with a size
limit, of the expected type), and a folder's status is evidence, not a claim: a folder counts
as holding a complete run only when ``metrics.json`` says so *and* every table's parts agree
with ``progress.json`` (:func:`shoal.sim.recording.verify_tables`).

One writer per folder: :func:`hold_folder` takes an OS lock (``fcntl.flock`` on the folder's
``.lock`` file, which holds the writer's process id) for the whole run or sweep; a second
process is refused in one line naming the holder's pid. The lock goes with the process: a
killed writer holds nothing.
"""

from __future__ import annotations

import errno
import os
import shutil
import socket
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from shoal.inputs import flat, load_json_file, read_text_file
from shoal.onboard.params import ParamsError
from shoal.sim.scenario import Scenario

__all__ = [
    "LOCK",
    "FolderBusy",
    "clear_folder",
    "completed_run",
    "controller_name",
    "controller_problem",
    "enclosing_results",
    "folder_kind",
    "folder_problem",
    "folder_state",
    "foreign_files",
    "hold_folder",
    "refuse_foreign",
    "refuse_inside",
    "run_status",
    "scenario_body",
    "stop_note",
]

#: The lock file of a run or sweep folder (its content: the writer's process id).
LOCK = ".lock"
#: Largest ``metrics.json`` read, bytes.
MAX_METRICS_BYTES = 64 * 1024 * 1024


class FolderBusy(ParamsError):
    """Another process holds the folder's lock."""


_held: dict[str, list[int]] = {}  # real path -> [fd, count] of the locks this process holds
_held_lock = threading.Lock()


@contextmanager
def hold_folder(folder: str | Path, what: str = "run") -> Iterator[Path]:
    """Hold ``folder``'s writer lock (creating the folder) while the block runs.

    Re-entrant within a process (the CLI holds it, then :func:`shoal.sim.simulate.run` again).
    Raises :class:`FolderBusy` (one line, the holder's pid) when another process holds it, and
    :class:`~shoal.onboard.params.ParamsError` when ``folder`` is not a folder or its lock file is
    not a regular file.
    """
    import fcntl

    folder = Path(folder)
    name = flat(str(folder), 160)
    if folder.exists() and not folder.is_dir():
        raise ParamsError(f"{name}: exists and is not a folder")
    folder.mkdir(parents=True, exist_ok=True)
    key = os.path.realpath(folder)
    with _held_lock:
        if key in _held:
            _held[key][1] += 1
            fd = None
        else:
            fd = _lock_fd(folder, name, what, fcntl)
            _held[key] = [fd, 1]
    try:
        yield folder
    finally:
        with _held_lock:
            entry = _held[key]
            entry[1] -= 1
            if entry[1] == 0:
                del _held[key]
                os.close(entry[0])  # releases the lock


def _lock_fd(folder: Path, name: str, what: str, fcntl: Any) -> int:
    path = folder / LOCK
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_NONBLOCK, 0o644)
    except OSError as err:
        if err.errno == errno.ELOOP:
            raise ParamsError(f"{name}/{LOCK}: a symbolic link, not shoal's lock file") from None
        raise ParamsError(f"{name}: cannot lock the folder: {err.strerror or err}") from None
    import stat

    if not stat.S_ISREG(os.fstat(fd).st_mode):
        os.close(fd)
        raise ParamsError(f"{name}/{LOCK}: not a regular file, not shoal's lock file")
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError as err:
        if err.errno not in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
            os.close(fd)
            raise ParamsError(f"{name}: cannot lock the folder: {err.strerror or err}") from None
        pid = os.pread(fd, 32, 0).decode("ascii", "replace").strip()
        os.close(fd)
        holder = f"pid {pid}" if pid.isdigit() else "a process starting now"
        raise FolderBusy(
            f"{name}: another shoal process ({holder}) is writing this {what} now; wait for "
            "it to finish or stop it"
        ) from None
    os.ftruncate(fd, 0)
    os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
    return fd


def scenario_body(run_dir: Path) -> str | None:
    """The resolved scenario a run folder holds (``scenario.yaml`` without its header line),
    read bounded; None when there is none."""
    path = run_dir / "scenario.yaml"
    if not path.exists() and not path.is_symlink():
        return None
    text = read_text_file(path, "run folder's scenario")
    # the first line is the "# resolved by shoal <version>" header
    return text.split("\n", 1)[1] if text.startswith("#") and "\n" in text else text


def run_status(run_dir: str | Path) -> dict[str, Any]:
    """``metrics.json`` of a run folder, with ``status`` one of ``complete``, ``interrupted``,
    ``failed``, ``running`` (a live process on this machine writes it), ``killed`` (it says
    running, but its process is gone) or ``unknown`` (no ``metrics.json``, or not a JSON
    mapping with a status). Raises :class:`~shoal.onboard.params.ParamsError` when ``metrics.json``
    is not a regular file or larger than :data:`MAX_METRICS_BYTES`."""
    path = Path(run_dir) / "metrics.json"
    if not path.exists() and not path.is_symlink():
        return {"status": "unknown"}
    try:
        doc = load_json_file(path, "run's metrics", limit=MAX_METRICS_BYTES)
    except ParamsError as err:
        if "not JSON" in str(err) or "not a mapping" in str(err):
            return {"status": "unknown"}
        raise
    if not isinstance(doc.get("status"), str):
        return {"status": "unknown"}
    if doc.get("status") == "running" and not _alive(doc):
        doc = {**doc, "status": "killed"}
    return doc


#: How :func:`stop_note` names a run by its status.
_STOPPED = {
    "interrupted": "interrupted", "failed": "failed", "killed": "killed",
    "running": "still running", "unknown": "no status",
}  # fmt: skip


def stop_note(run_dir: str | Path) -> str | None:
    """None when ``run_dir`` holds a complete run; else a short note of how far the run went,
    for what is drawn or exported of it (``interrupted, 76 of 600 steps``: the steps every
    table holds, of the run's)."""
    from shoal.sim.recording import PROGRESS, read_progress

    run_dir = Path(run_dir)
    doc = run_status(run_dir)
    if doc["status"] == "complete":
        return None
    note = _STOPPED.get(doc["status"], flat(str(doc["status"]), 40))
    progress = run_dir / PROGRESS
    total = doc.get("steps_total")
    if progress.exists() or progress.is_symlink():
        done = read_progress(progress)["steps_complete"]
        of = f" of {total:,}" if type(total) is int else ""
        note += f", {done:,}{of} steps"
    return note


def _alive(doc: dict[str, Any]) -> bool:
    pid = doc.get("pid")
    if doc.get("host") != socket.gethostname() or not isinstance(pid, int) or pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except (ProcessLookupError, OverflowError):
        return False
    except PermissionError:
        return True
    return True


def controller_name(controller: Any) -> str | None:
    """The name ``metrics.json`` gives a user's controller factory (None: the built-in
    controller)."""
    if controller is None:
        return None
    return getattr(controller, "__qualname__", type(controller).__name__)


def controller_problem(run_dir: str | Path, controller: Any) -> str | None:
    """Why the run in ``run_dir`` is not one of ``controller`` (``a run of ..., not of ...``),
    or None: its ``metrics.json`` names another controller factory, or none where one is
    given."""
    doc = run_status(run_dir)
    if doc["status"] == "unknown":
        return None
    held, want = doc.get("controller"), controller_name(controller)
    if held == want:
        return None
    named = [
        "the built-in controller" if name is None else f"the controller {flat(str(name), 80)}"
        for name in (held, want)
    ]
    return f"a run of {named[0]}, not of {named[1]}"


#: What :func:`folder_kind` names, as the refusals say it.
FOLDER_KINDS = {
    "run": "a run folder (scenario.yaml, metrics.json)",
    "sweep": "a sweep folder (spec.yaml, runs.parquet)",
    "study": "an optimisation or adversary study (spec.yaml, evaluations.parquet)",
    "reproduction": "a reproduction's report folder (report.md, EXPERIMENT/seed-N)",
}


def folder_kind(folder: str | Path) -> str | None:
    """Which command's results ``folder`` holds, by the files each writes: ``"run"``,
    ``"sweep"``, ``"study"`` (``shoal optimize`` or ``adversary``), ``"reproduction"``, or
    None (nothing of these: missing, empty or anything else). A command refuses a folder of
    another kind (:data:`FOLDER_KINDS` says it), so that its files never mix with another's."""
    folder = Path(folder)
    if not folder.is_dir():
        return None
    if (folder / "spec.yaml").exists() or (folder / "spec.yaml").is_symlink():
        if (folder / "evaluations.parquet").exists():
            return "study"
        if (folder / "runs.parquet").exists() or (folder / "status.json").exists():
            return "sweep"
        return None  # a study's spec before its first result: the fingerprint decides
    if any((folder / name).exists() for name in ("scenario.yaml", "metrics.json")):
        return "run"
    if (folder / "report.md").exists() or any(folder.glob("*/seed-*/scenario.yaml")):
        return "reproduction"
    return None


def _holds_results(folder: Path, depth: int) -> str | None:
    """The kind of results ``folder`` holds, ``depth`` levels above a folder, by the marks
    that only the commands leave: a sweep's or study's ``spec.yaml`` with its rows, a run's
    ``scenario.yaml`` with its ``metrics.json`` and ``progress.json``, a reproduction's
    ``EXPERIMENT/seed-N`` run folders beside its writer's lock or its ``report.md`` (at most
    two levels up: that layout's depth; a folder of run folders named ``seed-N`` is none)."""
    kind = folder_kind(folder)
    if kind in ("sweep", "study"):
        return kind
    if all((folder / name).exists() for name in ("scenario.yaml", "metrics.json", "progress.json")):
        return "run"
    if (
        depth <= 2
        and ((folder / LOCK).exists() or (folder / "report.md").exists())
        and any(folder.glob("*/seed-*/scenario.yaml"))
    ):
        return "reproduction"
    return None


def enclosing_results(folder: str | Path) -> str | None:
    """Where ``folder`` lies inside another command's results (``lies inside a sweep folder
    (spec.yaml, runs.parquet) sweeps/speed``: the nearest folder above it that holds a
    sweep, a study, a run or a reproduction), or None. A sweep, a study or a reproduction
    refuses such a folder (its files would mix with that folder's own: a sweep's ``runs/``,
    a reproduction's experiment folders)."""
    here = Path(os.path.realpath(folder))
    for depth, above in enumerate(here.parents, start=1):
        kind = _holds_results(above, depth) if above.is_dir() else None
        if kind is not None:
            return f"lies inside {FOLDER_KINDS[kind]}, {flat(str(above), 160)}"
    return None


def refuse_inside(folder: str | Path, label: str) -> None:
    """Raise :class:`~shoal.onboard.params.ParamsError` (``label``: how the refusal names the
    folder) when ``folder`` lies inside another command's results (:func:`enclosing_results`);
    called before the folder is made or locked, so that nothing is written there."""
    inside = enclosing_results(folder)
    if inside is not None:
        raise ParamsError(f"{label}: {inside}; choose another folder")


def _entries(run_dir: Path) -> list[Path]:
    return [e for e in run_dir.iterdir() if e.name != LOCK]


def folder_state(run_dir: str | Path, scenario: Scenario, controller: Any = None) -> str:
    """``"empty"``, ``"same"`` (a complete run of exactly this scenario, its tables checked),
    ``"running"`` (a live process is writing it), ``"partial"`` (an interrupted, failed or
    killed run of it), ``"damaged"`` (it claims to be complete, but its tables or metrics say
    otherwise: :func:`folder_problem` says what) or ``"other"`` (results of something
    else: another scenario, or another ``controller`` factory, :func:`controller_problem`)."""
    run_dir = Path(run_dir)
    if not run_dir.exists() or not _entries(run_dir):
        return "empty"
    body = scenario_body(run_dir)
    if body is None:
        return "other"
    if body != scenario.to_yaml() or controller_problem(run_dir, controller):
        return "other"
    status = run_status(run_dir)["status"]
    if status == "complete":
        return "damaged" if folder_problem(run_dir) else "same"
    if status == "running":
        return "running"
    return "partial"


def folder_problem(run_dir: str | Path) -> str | None:
    """Why the folder's claim of a complete run does not hold (one line), or None: its
    ``metrics.json`` has no summary, its tables do not hold every step, or a part is missing,
    unreadable or of another row count than ``progress.json`` says."""
    from shoal.sim.recording import verify_tables

    run_dir = Path(run_dir)
    doc = run_status(run_dir)
    name = flat(str(run_dir), 160)
    if not isinstance(doc.get("metrics"), dict):
        return f"{name}/metrics.json: says complete but holds no metrics mapping"
    total = doc.get("steps_total")
    problem = verify_tables(run_dir, steps=total if isinstance(total, int) else None)
    return problem


#: What a sweep or a study holds before it is recognisable as one (:func:`folder_kind`):
#: its spec, written first, and its rows' folder.
_STARTED = {"spec.yaml", "status.json", "runs.parquet", "evaluations.parquet"}


def foreign_files(folder: str | Path) -> str | None:
    """``files of no shoal command (notes.txt, src, ...)`` when ``folder`` holds files but
    none of a command's results (:func:`folder_kind`: None, and more than a sweep's or a
    study's first files), else None: a folder that ``--force`` must not empty (a working or
    home directory)."""
    folder = Path(folder)
    if not folder.is_dir():
        return None
    kind = folder_kind(folder)
    if kind is not None and (kind != "run" or _written_by_a_run(folder)):
        return None
    # a write cut short (:func:`shoal.sim.recording.write_atomic`'s hidden ``.NAME...tmp``) is
    # shoal's own
    names = sorted(e.name for e in _entries(folder) if not _cut_write(e.name))
    if set(names) <= _STARTED:
        return None
    shown = ", ".join(flat(n, 40) for n in names[:3]) + (", ..." if len(names) > 3 else "")
    return f"files of no shoal command ({shown})"


def _cut_write(name: str) -> bool:
    return name.startswith(".") and name.endswith(".tmp")


def _written_by_a_run(folder: Path) -> bool:
    """Whether a folder with a run's file names (:func:`folder_kind` ``"run"``) was written by
    ``shoal run``: a scenario file with the run's header, metrics naming shoal's version or
    its progress record (:data:`_RUN_MARKS`); a user's own ``scenario.yaml`` or another tool's
    ``metrics.json`` in a working directory has none."""
    for name, mark, at_start in _RUN_MARKS:
        try:
            with open(folder / name, "rb") as fh:
                head = fh.read(1 << 16)  # bounded: the marks are near the start
        except OSError:
            continue
        if head.startswith(mark) if at_start else mark in head:
            return True
    return False


#: What marks each file a run writes as shoal's: the ``scenario.yaml`` header ("# resolved
#: by shoal <version>"), the version key of ``metrics.json``, the count of ``progress.json``.
_RUN_MARKS = (
    ("scenario.yaml", b"# resolved by shoal", True),
    ("metrics.json", b'"shoal_version"', False),
    ("progress.json", b'"steps_complete"', False),
)


def refuse_foreign(folder: str | Path, label: str) -> None:
    """Raise :class:`~shoal.onboard.params.ParamsError` (``label``: how the refusal names the
    folder) when ``folder`` holds files of no shoal command (:func:`foreign_files`), which
    ``--force`` must not empty; called by a command given ``--force`` before the folder is
    locked, so that nothing is written there (not even the lock file)."""
    foreign = foreign_files(folder)
    if foreign is not None:
        raise ParamsError(
            f"{label}: holds {foreign}; --force empties only a folder of shoal's results: "
            "choose another folder"
        )


def clear_folder(run_dir: str | Path) -> None:
    """Empty a folder of a command's results (``--force``): nothing of a previous run stays
    beside a new one (the writer's lock file stays: the process emptying the folder holds
    it). A folder of anything else (:func:`foreign_files`) is refused
    (:class:`~shoal.onboard.params.ParamsError`) and left as it is."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        return
    refuse_foreign(run_dir, flat(str(run_dir), 160))
    for entry in _entries(run_dir):
        if entry.is_dir() and not entry.is_symlink():
            shutil.rmtree(entry)
        else:
            entry.unlink()


def completed_run(
    run_dir: str | Path, scenario: Scenario, controller: Any = None
) -> dict[str, Any] | None:
    """The metrics of a complete run of exactly ``scenario`` (and ``controller``) in
    ``run_dir``, else None."""
    if folder_state(run_dir, scenario, controller) != "same":
        return None
    meta = run_status(run_dir)
    return {**meta["metrics"], **{k: v for k, v in meta.items() if k != "metrics"}}
