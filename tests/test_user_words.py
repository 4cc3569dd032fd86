"""Messages in the user's words (issue 26): resume, --set, "did you mean", --debug, missing
extras in one line, shipped examples named, help text that reads as written."""

from __future__ import annotations

import importlib.util
import re
from pathlib import Path

import pytest
from typer.testing import CliRunner

from shoal.cli import OPTIMIZE_EXAMPLES, REPRODUCE_KEYS, SWEEP_EXAMPLES, app
from shoal.sim.scenario import builtin_scenarios

runner = CliRunner()
SMALL = ["--duration", "1"]


def _hide(monkeypatch, *modules):
    real = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util,
        "find_spec",
        lambda name, *a, **k: None if name in modules else real(name, *a, **k),
    )


def _one_line(output: str) -> str:
    lines = [line for line in output.splitlines() if line.strip()]
    assert len(lines) == 1, output
    return lines[0]


# -- resume --------------------------------------------------------------------------------


def test_resume_says_what_the_folder_holds_and_a_complete_run_exits_0(tmp_path):
    res = runner.invoke(app, ["run", *SMALL, "--out", str(tmp_path / "none"), "--resume"])
    assert res.exit_code == 2
    assert "nothing to resume there (it holds no run)" in res.output
    assert "it is" not in res.output
    folder = tmp_path / "done"
    assert runner.invoke(app, ["run", *SMALL, "--out", str(folder)]).exit_code == 0
    plain = runner.invoke(app, ["run", *SMALL, "--out", str(folder)])
    resumed = runner.invoke(app, ["run", *SMALL, "--out", str(folder), "--resume"])
    assert plain.exit_code == resumed.exit_code == 0, resumed.output
    assert "already holds this complete run" in resumed.output
    other = runner.invoke(app, ["run", *SMALL, "--seed", "9", "--out", str(folder), "--resume"])
    assert other.exit_code == 2
    assert "(it holds the results of another scenario, seed or version of shoal)" in other.output


# -- --set and spelling ----------------------------------------------------------------------


def test_a_bad_set_names_the_flag_not_the_file():
    res = runner.invoke(app, ["validate", "evasion", "--set", "escape.k=-1"])
    assert res.exit_code == 2
    line = _one_line(res.output)
    assert line.startswith("error: --set 'escape.k=-1': params.escape.k = -1")
    assert "evasion.yaml" not in line


@pytest.mark.parametrize(
    ("scenario", "override", "expected"),
    [
        # inside a discriminated union: the interferer's strategies, the obstacles, the
        # hostile transmitters; the choice's tag is no key of the data
        ("evasion", "interferers.0.start=[nan,0,0]", "interferers.0.start.0 = 'nan'"),
        ("evasion", "interferers.0.waypoints.0.1=nan", "interferers.0.waypoints.0.1 = 'nan'"),
        ("evasion", "interferers.0.speed=-1", "interferers.0.speed = -1"),
        ("open-flock", "interferers.0.start.2=nan", "interferers.0.start.2 = 'nan'"),
        ("open-flock", "interferers.0.speed_ratio=-1", "interferers.0.speed_ratio = -1"),
        ("hostile-neighbour", "hostile.0.period=-1", "hostile.0.period = -1"),
        ("faults", "faults.0.start=nan", "faults.0.start = 'nan'"),
        (
            "evasion",
            "world.obstacles=[{kind: cylinder, center: [0, 30], radius: -1}]",
            "world.obstacles.0.radius = -1",
        ),
        ("evasion", "interferers.0.sped=1", "interferers.0.sped: unknown field (did you mean"),
        # a union of a boolean and a list: the choices' type names are no keys either
        ("evasion", "record.events=3", "record.events = 3: Input should be a valid boolean"),
    ],
)
def test_a_bad_set_inside_a_union_names_the_flag_and_the_path(scenario, override, expected):
    res = runner.invoke(app, ["validate", scenario, "--set", override])
    assert res.exit_code == 2
    line = _one_line(res.output)
    head = f"error: --set {override!r}: "
    assert line.startswith(head) and ".yaml" not in line, line
    problems = line.removeprefix(head)
    assert expected in problems, line
    for tag in ("waypoints.start", "pursue_nearest", "cylinder", ".bool", "list["):
        assert tag not in problems, line


@pytest.mark.parametrize(
    ("scenario", "override", "expected"),
    [
        # a field of the other strategy: the hint names a field of this one, not itself
        ("evasion", "interferers.0.speed_ratio=0.5",
         "interferers.0.speed_ratio: unknown field (did you mean 'speed'?)"),
        # an index into a list the scenario does not set, or an empty one
        ("evasion", "faults.0.kind=x",
         "'0' is no index of faults, which this scenario does not set: set the whole list, "
         "e.g. --set 'faults=[...]'"),
        ("no-evasion", "interferers.3.speed=1",
         "'3' is no index of interferers, a list of 1 entries (0 to 0)"),
    ],
)  # fmt: skip
def test_a_set_that_names_no_field_of_its_entry_says_what_would(scenario, override, expected):
    res = runner.invoke(app, ["validate", scenario, "--set", override])
    assert res.exit_code == 2
    line = _one_line(res.output)
    assert line == f"error: --set {override!r}: {expected}", line


def test_an_index_into_an_emptied_list_says_to_set_the_list():
    res = runner.invoke(app, ["validate", "evasion", "--set", "interferers=[]",
                              "--set", "interferers.0.speed=1"])  # fmt: skip
    assert res.exit_code == 2
    assert _one_line(res.output) == (
        "error: --set 'interferers.0.speed=1': '0' is no index of interferers, a list of 0 "
        "entries (set the whole list instead)"
    )


def test_a_bad_file_inside_a_union_names_the_path_of_the_file(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text(
        "swarm:\n  positions: [[0, 0, 0], [3, 0, 0]]\ninterferers:\n"
        "  - strategy: waypoints\n    start: [0, 9, 0]\n    speed: 1.0\n"
        "    waypoints: [[1, 2, .nan]]\n"
    )
    line = _one_line(runner.invoke(app, ["validate", str(bad)]).output)
    assert "bad.yaml: interferers.0.waypoints.0.2 = nan: Input should be a finite number" in line


@pytest.mark.parametrize(
    ("override", "expected"),
    [
        ("escpe.k=1", "escpe: unknown field (did you mean 'escape'?)"),
        ("controller.evasoin=false", "controller.evasoin: unknown field (did you mean 'evasion'?)"),
        ("swarm.zzz=1", "swarm.zzz: unknown field (check the spelling)"),
    ],
)
def test_a_mistyped_key_gets_a_did_you_mean(override, expected):
    res = runner.invoke(app, ["validate", "evasion", "--set", override])
    assert res.exit_code == 2 and expected in res.output


def test_a_mistyped_key_in_a_file_or_a_sweep_spec_gets_a_did_you_mean(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("swarm:\n  positions: [[0, 0, 0], [3, 0, 0]]\ncontroller:\n  evasoin: false\n")
    res = runner.invoke(app, ["validate", str(bad)])
    assert "controller.evasoin: unknown field (did you mean 'evasion'?)" in res.output
    spec = tmp_path / "sw.yaml"
    spec.write_text("scenario: evasion\nseds: 3\n")
    res = runner.invoke(app, ["sweep", str(spec), "--out", str(tmp_path / "sw")])
    assert res.exit_code == 2 and "seds: unknown field (did you mean 'seeds'?)" in res.output


def test_debug_shows_the_traceback_of_a_bad_file(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("swarm:\n  positions: [[0, 0, 0]]\nparams:\n  min_gap: -1\n")
    plain = runner.invoke(app, ["run", str(bad)])
    assert plain.exit_code == 2 and "Traceback" not in plain.output
    debug = runner.invoke(app, ["--debug", "run", str(bad)])
    assert debug.exit_code == 2
    assert "Traceback (most recent call last)" in debug.output
    assert "params.min_gap = -1" in debug.output
    assert runner.invoke(app, ["run", str(bad)]).output == plain.output  # not left on


# -- extras ---------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("argv", "hidden", "expected"),
    [
        (["plot", "{tmp}"], "matplotlib", "shoal plot needs the plot extra (matplotlib"),
        (["optimize", "evasion-gains", "--out", "{tmp}/o"], "cma", "the optimize extra (cma"),
        (["sweep-report", "{tmp}"], "matplotlib", "the sweep report needs the plot extra"),
        (
            ["sweep", "speed-ratio", "--executor", "dask", "--out", "{tmp}/sw"],
            "distributed",
            "needs the cluster extra (distributed not installed)",
        ),
    ],
)
def test_a_missing_extra_is_one_line_everywhere(monkeypatch, tmp_path, argv, hidden, expected):
    (tmp_path / "spec.yaml").write_text("{}\n")  # a sweep folder, for sweep-report
    _hide(monkeypatch, hidden)
    res = runner.invoke(app, [a.format(tmp=tmp_path) for a in argv])
    assert res.exit_code == 2
    line = _one_line(res.output)
    assert expected in line and "pip install 'shoal[" in line
    assert sorted(p.name for p in tmp_path.iterdir()) == ["spec.yaml"]  # nothing started


def test_dask_without_the_cluster_extra_fails_before_the_folder_is_made(monkeypatch, tmp_path):
    from shoal.onboard.params import ParamsError
    from shoal.studies.sweeps import SweepSpec, sweep

    _hide(monkeypatch, "distributed")
    spec = SweepSpec.model_validate({"scenario": "evasion", "set": ["duration=1"], "seeds": 2})
    with pytest.raises(ParamsError, match=r"cluster extra \(distributed not installed\)"):
        sweep(spec, tmp_path / "sw", executor="dask")
    assert not (tmp_path / "sw").exists()


# -- shipped examples and keys ----------------------------------------------------------------


def test_the_shipped_examples_are_named_in_help_and_errors():
    from shoal.studies.reproduce import EXPERIMENTS
    from shoal.studies.sweeps.spec import builtin_sweeps

    assert SWEEP_EXAMPLES.split(", ") == list(builtin_sweeps())
    assert OPTIMIZE_EXAMPLES.split(", ") == list(builtin_sweeps("optimize"))
    assert REPRODUCE_KEYS.split(", ") == [e.key for e in EXPERIMENTS]
    wide = {"terminal_width": 200}
    assert SWEEP_EXAMPLES in runner.invoke(app, ["sweep", "--help"], **wide).output
    assert REPRODUCE_KEYS in runner.invoke(app, ["reproduce", "--help"], **wide).output
    res = runner.invoke(app, ["optimize", "nosuch"])
    assert res.exit_code == 2
    shipped = f"no such file or shipped example (shipped: {OPTIMIZE_EXAMPLES})"
    assert shipped in _one_line(res.output)


def test_calibration_doc_names_the_option_reproduce_has():
    text = (Path(__file__).parents[1] / "docs" / "calibration.md").read_text()
    assert "--experiments" not in text and "shoal reproduce --only shock50" in text


# -- help text ------------------------------------------------------------------------------


def test_help_shows_flags_as_flags_units_in_brackets_and_whole_sentences():
    out = runner.invoke(app, ["run", "--help"], terminal_width=200).output
    assert "<bool>" not in out
    assert "--force " in out and "simulated time [s]" in out
    # a paragraph of the docstring is rewrapped to the terminal, not broken where the
    # source line ended
    assert "is not run again (its metrics are printed)" in out
    assert "KEY=VALUE" in out


def test_scenarios_is_one_line_each_and_long_gives_the_full_text():
    names = list(builtin_scenarios())
    res = runner.invoke(app, ["scenarios"])
    assert res.exit_code == 0
    lines = res.output.strip().splitlines()
    assert len(lines) == len(names) + 1
    assert [line.split()[0] for line in lines[:-1]] == names
    assert all(len(line) <= 100 for line in lines)
    assert "--long" in lines[-1]
    full = runner.invoke(app, ["scenarios", "--long"]).output
    assert "built-in scenarios" in full and len(full.splitlines()) > 3 * len(lines)
    assert "Gazebo" in full and "forest" in full


def test_validate_says_what_the_run_needs_apart_from_the_runtime():
    res = runner.invoke(app, ["validate", "evasion", "-q"])
    assert res.exit_code == 0
    pattern = r"memory: about ([\d.,]+) MB for the run, ([\d.,]+) MB with Python"
    found = re.search(pattern, res.output)
    assert found, res.output
    run_mb, total_mb = (float(x.replace(",", "")) for x in found.groups())
    assert run_mb < 100 < total_mb  # 3 agents: not "about 226 MB" for the run itself


def test_a_check_of_a_section_names_its_fields_without_echoing_the_whole_section():
    res = runner.invoke(
        app,
        ["validate", "open-flock", "--set", "swarm.generator.kind=disc",
         "--set", "swarm.generator.radius=1"],
    )  # fmt: skip
    assert res.exit_code == 2, res.output
    line = _one_line(res.output)
    assert "swarm: generator.radius = 1 m holds at most" in line
    assert "{" not in line and "'vehicle'" not in line  # not the section's mapping
