"""Run folders on disk: is there already a finished run of this scenario here?

Used by ``shoal run`` and ``shoal reproduce`` so that a re-run skips what already finished
(and resumes a reproduction where it stopped), and so that a finished run of a *different*
scenario is never overwritten silently.
"""

from __future__ import annotations

import json
import os
import shutil
import socket
from pathlib import Path
from typing import Any

from shoal.scenario import Scenario

__all__ = ["clear_folder", "completed_run", "folder_state", "run_status"]


def _scenario_body(run_dir: Path) -> str | None:
    path = run_dir / "scenario.yaml"
    if not path.exists():
        return None
    text = path.read_text()
    # the first line is the "# resolved by shoal <version>" header
    return text.split("\n", 1)[1] if text.startswith("#") and "\n" in text else text


def run_status(run_dir: str | Path) -> dict[str, Any]:
    """``metrics.json`` of a run folder, with ``status`` one of ``complete``, ``interrupted``,
    ``failed``, ``running`` (a live process on this machine writes it), ``killed`` (it says
    running, but its process is gone) or ``unknown`` (no readable ``metrics.json``)."""
    path = Path(run_dir) / "metrics.json"
    try:
        doc = json.loads(path.read_text())
        if not isinstance(doc, dict):
            raise ValueError("not a mapping")
    except (OSError, ValueError):
        return {"status": "unknown"}
    if doc.get("status") == "running" and not _alive(doc):
        doc = {**doc, "status": "killed"}
    return doc


def _alive(doc: dict[str, Any]) -> bool:
    pid = doc.get("pid")
    if doc.get("host") != socket.gethostname() or not isinstance(pid, int):
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def folder_state(run_dir: str | Path, scenario: Scenario) -> str:
    """``"empty"``, ``"same"`` (a complete run of exactly this scenario), ``"running"`` (a
    live process is writing it), ``"partial"`` (an interrupted, failed or killed run of it),
    or ``"other"`` (results of something else)."""
    run_dir = Path(run_dir)
    if not run_dir.exists() or not any(run_dir.iterdir()):
        return "empty"
    body = _scenario_body(run_dir)
    if body is None:
        return "other"
    if body != scenario.to_yaml():
        return "other"
    status = run_status(run_dir)["status"]
    if status == "complete":
        return "same"
    if status == "running":
        return "running"
    return "partial"


def clear_folder(run_dir: str | Path) -> None:
    """Empty a run folder (``--force``): nothing of a previous run stays beside a new one."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        return
    for entry in run_dir.iterdir():
        if entry.is_dir() and not entry.is_symlink():
            shutil.rmtree(entry)
        else:
            entry.unlink()


def completed_run(run_dir: str | Path, scenario: Scenario) -> dict[str, Any] | None:
    """The metrics of a complete run of exactly ``scenario`` in ``run_dir``, else None."""
    if folder_state(run_dir, scenario) != "same":
        return None
    meta = json.loads((Path(run_dir) / "metrics.json").read_text())
    return {**meta["metrics"], **{k: v for k, v in meta.items() if k != "metrics"}}
