"""The README's tour: every command shows the effect it names.

Each tour line has a check here (a line without one fails :func:`test_every_tour_line_has_a_check`).
A check runs the line through the CLI in a scratch folder, shortened where the effect allows
(the shortening is named), and asserts the effect. The lines whose runs take minutes (the
reproduction, a sweep, an optimisation, the 1,000-agent chases) name the test that runs their
effect at a size a test can afford; that test must exist.
"""

from __future__ import annotations

import ast
import json
import shlex
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from shoal.cli import app

ROOT = Path(__file__).resolve().parents[1]
runner = CliRunner()


def tour_lines() -> list[str]:
    """The tour's commands (continuations joined, comments dropped), in order."""
    text = (ROOT / "README.md").read_text()
    block = text.split("## A short tour", 1)[1].split("```bash", 1)[1].split("```", 1)[0]
    lines, cur = [], ""
    for raw in block.splitlines():
        cur += raw.rstrip()
        if cur.endswith("\\"):
            cur = cur[:-1] + " "
            continue
        command = cur.split("  #", 1)[0].split(" # ", 1)[0].strip()
        if command:
            lines.append(" ".join(command.split()))
        cur = ""
    return lines


def shoal(tmp: Path, line: str, *extra: str):
    """Run a tour line (``shoal`` dropped, ``> FILE`` written to tmp) plus ``extra`` in tmp."""
    args = shlex.split(line)[1:]
    target = None
    if ">" in args:
        target, args = tmp / args[args.index(">") + 1], args[: args.index(">")]
    args = [str(tmp / a) if a.startswith("runs/") or a.endswith(".yaml") else a for a in args]
    res = runner.invoke(app, [*args, *extra])
    if target is not None:
        target.write_text(res.output)
    return res


def metrics(folder: Path) -> dict:
    """A run folder's metrics.json: its counters and, merged in, its run metrics."""
    doc = json.loads((folder / "metrics.json").read_text())
    return {**doc, **doc.get("metrics", {})}


def last_line(res) -> str:
    return res.output.strip().splitlines()[-1]


# -- the checks, one per tour line -------------------------------------------------------------


def scenarios(tmp, line):
    res = shoal(tmp, line)
    assert res.exit_code == 0
    for name in ("evasion", "shock50", "open-flock", "forest", "faults"):
        assert name in res.output


def shock50(tmp, line):
    res = shoal(tmp, line, "--out", str(tmp / "s"))
    m = metrics(tmp / "s")
    assert res.exit_code == 0
    # the alarm reaches all 50 and the all-clear follows
    assert m["alarm_steps"] is not None and m["clear_steps"] is not None


def baseline(tmp, line):
    res = shoal(tmp, line, "--duration", "3")  # shortened: the folder, not the flight
    m = metrics(tmp / "runs" / "base")
    assert res.exit_code == 0 and m["status"] == "complete" and m["seed"] == 3


def escape_gain(tmp, line):
    """The exact line: the interferer arrives (about 33 s) and the gain moves its closest
    approach."""
    res = shoal(tmp, line, "--out", str(tmp / "k12"))
    plain = shoal(tmp, line.replace("--set escape.k=12 ", ""), "--out", str(tmp / "k16"))
    assert res.exit_code == 0 and plain.exit_code == 0
    k12, k16 = metrics(tmp / "k12"), metrics(tmp / "k16")
    assert k12["t_s"] is not None  # within d_E1 of a member before the end
    assert k12["min_interferer_distance"] != k16["min_interferer_distance"]


def one_core(tmp, line):
    import numba

    res = shoal(tmp, line, "--duration", "0.5", "--out", str(tmp / "r"))  # shortened
    assert res.exit_code == 0 and numba.get_num_threads() == 1
    numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)


def show_and_validate(tmp, line):
    shoal(tmp, "shoal scenarios --show evasion > my-scenario.yaml")
    res = shoal(tmp, line)
    assert res.exit_code == 0
    if line.endswith("--show evasion > my-scenario.yaml"):
        assert (tmp / "my-scenario.yaml").read_text().startswith("name: evasion")
    elif line.endswith("--quiet"):  # just ok, in one line
        assert res.output.strip().startswith("ok: ") and "is a valid scenario" in res.output
    else:  # the resolved scenario, every field
        assert "# ok" in res.output and "separation_braking_deadband_kind" in res.output


def debug(tmp, line):
    from shoal.sim import simulate

    def boom(self):
        raise RuntimeError("boom")  # a failure while simulating, to be shown

    shoal(tmp, "shoal scenarios --show evasion > my-scenario.yaml")
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(simulate.Simulation, "step", boom)
        res = shoal(tmp, line, "--duration", "0.5", "--out", str(tmp / "d"))
        assert isinstance(res.exception, RuntimeError)  # raised: its traceback is shown
        plain = shoal(tmp, line.replace("--debug ", ""), "--duration", "0.5", "--out",
                      str(tmp / "p"))  # fmt: skip
    assert plain.exit_code == 1 and "--debug" in plain.output  # one line and the hint


def implicit(tmp, line):
    res = shoal(tmp, line, "--duration", "30", "--out", str(tmp / "i"))  # shortened: the pass
    m = metrics(tmp / "i")
    assert res.exit_code == 0
    assert m["t_e"] is not None and m["messages_sent"] == 0  # modes spread, no radio message


def signed(tmp, line):
    res = shoal(tmp, line, "--out", str(tmp / "h"))
    m = metrics(tmp / "h")
    assert res.exit_code == 0
    assert m["messages_injected"] > 0 and m["messages_rejected"] > 0  # forgeries dropped


def faults(tmp, line):
    res = shoal(tmp, line, "--out", str(tmp / "f"))
    m = metrics(tmp / "f")
    assert res.exit_code == 0 and m["agents_lost"] == 1
    assert m["stuck_alarm_s"] <= 3.0  # the lost detector's alarm expires (origin_expiry)
    assert m["messages_blacked_out"] > 0  # the blackout kept copies from their receivers


def flock_3d(tmp, line):
    res = shoal(tmp, line, "--out", str(tmp / "d"))
    assert res.exit_code == 0
    z = pq.read_table(tmp / "d" / "agents.parquet", columns=["z"]).column("z").to_numpy()
    iz = pq.read_table(tmp / "d" / "interferers.parquet", columns=["z"]).column("z").to_numpy()
    assert z.min() >= 0.25 - 1e-9  # the ground holds them
    assert np.ptp(z) > 5.0 and np.ptp(iz) > 5.0  # agents and interferer change altitude


def forest(tmp, line):
    res = shoal(tmp, line, "--out", str(tmp / "w"))
    m = metrics(tmp / "w")
    assert res.exit_code == 0 and m["t_e"] is not None  # the swarm escaped ...
    assert m["obstacle_collisions"] == 0  # ... through the poles without touching one


def runs_base(tmp: Path) -> None:
    if not (tmp / "runs" / "base" / "metrics.json").exists():
        shoal(tmp, "shoal run no-evasion --seed 3 --out runs/base", "--duration", "5")


def plot(tmp, line):
    runs_base(tmp)
    res = shoal(tmp, line)
    assert res.exit_code == 0 and list((tmp / "runs" / "base").rglob("*.png"))


def paper_figures(tmp, line):
    import re

    runs_base(tmp)
    res = shoal(tmp, line)
    pdfs = sorted((tmp / "runs" / "base").rglob("*.pdf"))
    assert res.exit_code == 0 and pdfs
    for pdf in pdfs:  # a two-column paper's column (3.5 in) or its full width (7.16 in)
        box = re.search(rb"/MediaBox\s*\[\s*0 0 ([0-9.]+) ([0-9.]+)", pdf.read_bytes())
        width_in = float(box.group(1)) / 72
        assert min(abs(width_in - 3.5) / 3.5, abs(width_in - 7.16) / 7.16) < 0.1, (pdf, width_in)


def animate(tmp, line):
    runs_base(tmp)
    res = shoal(tmp, line)
    assert res.exit_code == 0 and (tmp / "runs" / "base.gif").stat().st_size > 0


def export(tmp, line):
    runs_base(tmp)
    res = shoal(tmp, line)
    name = "run.mcap" if line.endswith("mcap") else "run.bag"
    assert res.exit_code == 0 and (tmp / "runs" / "base" / name).stat().st_size > 0


def small_events(tmp, line):
    # shortened: 300 agents for 2 s (the kinds the log keeps do not depend on the flock's size;
    # 5,000 agents would compile the parallel kernels for this one check)
    res = shoal(tmp, line, "--set", "swarm.n=300", "--duration", "2", "--out", str(tmp / "e"))
    assert "(300 agents," in res.output  # the later --set is the one that counts
    assert res.exit_code == 0
    kinds = set(pq.read_table(tmp / "e" / "events.parquet", columns=["kind"]).column("kind")
                .to_pylist())  # fmt: skip
    assert kinds and kinds <= {"mode", "detect", "send"}


def dry_run(tmp, line):
    res = shoal(tmp, line)
    assert res.exit_code == 0 and " runs" in res.output and "s per run" in res.output


def covered_by(test: str) -> Callable:
    """A line whose run takes minutes: ``test`` (``file::name``) runs its effect."""

    def check(tmp, line):
        file, name = test.split("::")
        tree = ast.parse((ROOT / "tests" / file).read_text())
        assert name in {f.name for f in tree.body if isinstance(f, ast.FunctionDef)}, test

    check.test = test
    return check


CHECKS: dict[str, Callable] = {
    "shoal scenarios": scenarios,
    "shoal run shock50": shock50,
    "shoal run no-evasion --seed 3 --out runs/base": baseline,
    "shoal run open-flock --set swarm.n=300 --set escape.k=12 --duration 60": escape_gain,
    "shoal run open-flock --set swarm.n=1000 --threads 1": one_core,
    "shoal run evasion --out runs/e1": covered_by(
        "test_run_folders.py::test_an_interrupted_run_resumes_to_the_uninterrupted_result"
    ),
    "shoal run evasion --out runs/e1 --resume": covered_by(
        "test_run_folders.py::test_an_interrupted_run_resumes_to_the_uninterrupted_result"
    ),
    "shoal run hostile-neighbour --set radio.signing_key=0123456789abcdef": signed,
    "shoal scenarios --show evasion > my-scenario.yaml": show_and_validate,
    "shoal validate my-scenario.yaml": show_and_validate,
    "shoal validate my-scenario.yaml --quiet": show_and_validate,
    "shoal --debug run my-scenario.yaml": debug,
    "shoal run evasion --set controller.channel=implicit": implicit,
    "shoal run real-flight": covered_by(
        "test_paper_fidelity.py::test_the_real_flight_is_a_176_s_chase_that_the_swarm_survives"
    ),
    "shoal run faults": faults,
    "shoal run open-flock-3d": flock_3d,
    "shoal run forest": forest,
    "shoal run open-flock --set swarm.n=1000 --duration 120": covered_by(
        "test_safety.py::test_the_scale_preset_keeps_a_chased_flock_out_of_contact"
    ),
    "shoal run open-flock --set swarm.n=1000 --duration 120 --set controller.preset=paper":
        covered_by("test_safety.py::test_the_scale_preset_keeps_a_chased_flock_out_of_contact"),
    "shoal plot runs/base": plot,
    "shoal plot runs/base --format pdf --style paper": paper_figures,
    "shoal animate runs/base --out runs/base.gif": animate,
    "shoal export runs/base --to mcap": export,
    "shoal export runs/base --to rosbag1": export,
    "shoal run open-flock --set swarm.n=5000 --set 'record.events=[mode,detect,send]'":
        small_events,
    "shoal reproduce --out runs/reproduce --seeds 5": covered_by(
        "test_reproduce.py::test_reproduce_end_to_end_small"
    ),
    "shoal reproduce --out runs/raw --sensing uvdar": covered_by(
        "test_reproduce.py::test_reproduce_judges_the_calibrated_variant_unless_told_otherwise"
    ),
    "shoal sweep speed-ratio --dry-run": dry_run,
    "shoal sweep speed-ratio --jobs 2": covered_by(
        "test_sweeps.py::test_the_report_has_every_figure_and_is_self_contained"
    ),
    "shoal optimize evasion-gains --jobs 2": covered_by(
        "test_optimize.py::test_optimize_improves_resumes_and_writes_usable_params"
    ),
    "shoal optimize evasion-pareto --jobs 2": covered_by(
        "test_optimize.py::test_multi_objective_front_files_and_resume"
    ),
    "shoal adversary evasion-worst --jobs 2": covered_by(
        "test_adversary.py::test_study_writes_the_worst_case_and_resumes"
    ),
    "shoal run evasion --controller my_policy.py:factory": covered_by(
        "test_envs.py::test_shoal_run_takes_a_policy_controller"
    ),
}  # fmt: skip


def test_every_tour_line_has_a_check():
    lines = tour_lines()
    assert lines, "no tour found in README.md"
    assert [x for x in lines if x not in CHECKS] == []  # a new tour line needs a check here
    assert [x for x in CHECKS if x not in lines] == []  # a check of a line no longer there


@pytest.mark.parametrize("line", list(CHECKS))
def test_the_tour_line_shows_its_effect(line, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    CHECKS[line](tmp_path, line)
