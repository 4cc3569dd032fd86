"""Run folders on disk: is there already a finished run of this scenario here?

Used by ``shoal run`` and ``shoal reproduce`` so that a re-run skips what already finished
(and resumes a reproduction where it stopped), and so that a finished run of a *different*
scenario is never overwritten silently.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from shoal.scenario import Scenario

__all__ = ["completed_run", "folder_state"]


def _scenario_body(run_dir: Path) -> str | None:
    path = run_dir / "scenario.yaml"
    if not path.exists():
        return None
    text = path.read_text()
    # the first line is the "# resolved by shoal <version>" header
    return text.split("\n", 1)[1] if text.startswith("#") and "\n" in text else text


def folder_state(run_dir: str | Path, scenario: Scenario) -> str:
    """``"empty"``, ``"same"`` (a complete run of exactly this scenario), ``"partial"`` (an
    interrupted or unfinished run of it), or ``"other"`` (results of something else)."""
    run_dir = Path(run_dir)
    if not run_dir.exists() or not any(run_dir.iterdir()):
        return "empty"
    body = _scenario_body(run_dir)
    if body is None:
        return "other"
    if body != scenario.to_yaml():
        return "other"
    meta = run_dir / "metrics.json"
    if meta.exists() and json.loads(meta.read_text()).get("status") == "complete":
        return "same"
    return "partial"


def completed_run(run_dir: str | Path, scenario: Scenario) -> dict[str, Any] | None:
    """The metrics of a complete run of exactly ``scenario`` in ``run_dir``, else None."""
    if folder_state(run_dir, scenario) != "same":
        return None
    meta = json.loads((Path(run_dir) / "metrics.json").read_text())
    return {**meta["metrics"], **{k: v for k, v in meta.items() if k != "metrics"}}
