"""The unsafe line: a run (and a sweep) that had collisions, pairs inside l or captures says so
in one line at the end of its output, naming how many, the closest pair and when, and where
to read more; a safe run prints no such line."""

from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

from shoal.cli import app
from shoal.sim.metrics.safety import (
    health_warnings,
    run_warning,
    stuck_after,
    sweep_health,
    sweep_warning,
    unsafe,
)
from shoal.studies.sweeps.analysis import write_report
from shoal.studies.sweeps.execute import sweep
from shoal.studies.sweeps.spec import SweepSpec

runner = CliRunner()

#: Two of the three evasion agents start 0.7 m apart (inside l = 1 m, outside the body
#: diameter of 0.6 m), no interferer: separation pushes them apart.
CRUSHED = [
    "swarm.positions=[[0.0, 0.0, 3.0], [0.7, 0.0, 3.0], [1.5, 2.6, 3.0]]",
    "interferers=[]",
    "duration=3",
]


def test_safe_runs_have_no_line():
    safe = {"collisions": 0, "captures": 0, "min_agent_distance": 2.4}
    assert not unsafe(safe, 1.0) and run_warning(safe, 1.0) is None
    assert sweep_warning([safe, safe], 1.0) is None


def test_the_line_counts_and_names_the_closest_pair_and_when():
    series = {"time": [0.1, 0.2, 0.3], "step": [1, 2, 3], "min_agent_distance": [2.0, 0.7, 0.9]}
    m = {"collisions": 0, "captures": 0, "min_agent_distance": 0.7, "near_contacts": 3}
    line = run_warning(m, 1.0, None, series)
    assert line.startswith("UNSAFE: no collision, 3 pairs inside l = 1 m")
    assert "closest pair 0.70 m at 0.2 s, inside l = 1 m" in line
    assert "docs/metrics.md" in line and "\n" not in line
    crushed = {"collisions": 2208, "captures": 1, "min_agent_distance": 0.0}
    line = run_warning(crushed, 1.0, None, series)
    assert line.startswith("UNSAFE: 2,208 collisions, 1 capture by the interferer")


def test_a_crushed_run_ends_with_the_line(tmp_path):
    out = tmp_path / "r"
    res = runner.invoke(app, ["run", "evasion", "--out", str(out), *_sets(CRUSHED)])
    assert res.exit_code == 0, res.output
    last = res.output.strip().splitlines()[-1]
    assert last.startswith("UNSAFE: no collision; closest pair 0.70 m (agents 0 and 1) at 0.")
    assert last.count(" s, inside l = 1 m; ") == 1
    assert f"{out / 'timeseries.parquet'}" in last
    # the same line when the complete run is shown again, read back from the folder
    again = runner.invoke(app, ["run", "evasion", "--out", str(out), *_sets(CRUSHED)])
    assert again.output.strip().splitlines()[-1] == last


def test_a_safe_run_prints_no_line(tmp_path):
    res = runner.invoke(app, ["run", "evasion", "--duration", "3", "--out", str(tmp_path / "r")])
    assert res.exit_code == 0 and "UNSAFE" not in res.output


def test_the_sweep_report_says_which_runs_were_unsafe(tmp_path):
    apart = [[0.0, 0.0, 3.0], [3.0, 0.0, 3.0], [1.5, 2.6, 3.0]]
    crushed = [[0.0, 0.0, 3.0], [0.7, 0.0, 3.0], [1.5, 2.6, 3.0]]
    spec = SweepSpec.model_validate(
        {"name": "u", "scenario": "evasion", "set": CRUSHED[1:], "seeds": 2,
         "vary": [{"path": "swarm.positions", "values": [crushed, apart]}]}
    )  # fmt: skip
    store = sweep(spec, tmp_path / "sw", jobs=1)
    text = write_report(store.folder).read_text()
    lines = [x for x in text.splitlines() if "UNSAFE" in x]
    assert len(lines) == 1
    assert "UNSAFE: 2 of 4 runs; 0 collisions in all; closest pair 0.70 m in run" in lines[0]


def test_a_stuck_alarm_and_a_split_each_have_a_line():
    calm = {"passive_without_active_s": 6.0, "initial_groups": 1, "final_groups": 1}
    assert stuck_after(3.0) == 6.0 and health_warnings(calm, 6.0, 8.0) == []
    bad = {"passive_without_active_s": 21.3, "initial_groups": 1, "final_groups": 3}
    stuck, split = health_warnings(bad, 6.0, 8.0, "runs/x")
    assert stuck.startswith("ALARM STUCK: agents stayed Passive for 21.3 s with no agent Active")
    assert "(an alarm clears within 6 s)" in stuck and "runs/x/timeseries.parquet" in stuck
    assert split.startswith("SPLIT: the swarm ended in 3 connected groups (1 at the start;")
    # a summary written before these quantities existed has no line for them
    assert health_warnings({"collisions": 0}, 6.0, 8.0) == []


def test_a_lost_clear_under_the_papers_rules_ends_with_the_stuck_line(tmp_path):
    # the paper's rules send each clear once and have no expiry: on a lossy radio some agents
    # stay Passive after the last detector ended its alarm; the robust rules clear them
    lossy = ["radio.drop_probability=0.6", "protocol.rules=paper", "duration=40"]
    res = runner.invoke(app, ["run", "evasion", "--out", str(tmp_path / "p"), *_sets(lossy)])
    assert res.exit_code == 0, res.output
    stuck = [x for x in res.output.splitlines() if x.startswith("ALARM STUCK")]
    assert len(stuck) == 1 and "with no agent Active (an alarm clears within 6 s)" in stuck[0]
    assert "under the paper's protocol rules, which never expire an alarm" in stuck[0]
    robust = [*lossy[:1], "protocol.rules=robust", "duration=40"]
    res = runner.invoke(app, ["run", "evasion", "--out", str(tmp_path / "r"), *_sets(robust)])
    assert res.exit_code == 0 and "ALARM STUCK" not in res.output


def test_the_sweep_lines_count_the_runs_with_a_stuck_alarm_or_a_split():
    rows = [
        {"run": 0, "seed": 0, "passive_without_active_s": 1.0, "initial_groups": 1,
         "final_groups": 1},
        {"run": 1, "seed": 1, "passive_without_active_s": 21.3, "initial_groups": 1,
         "final_groups": 3},
        {"run": 2, "seed": 0, "passive_without_active_s": 8.0, "initial_groups": 1,
         "final_groups": 2},
    ]  # fmt: skip
    stuck, split = sweep_health(rows, 6.0)
    assert stuck.startswith("ALARM STUCK: 2 of 3 runs kept agents Passive with no agent Active")
    assert "longest 21.3 s in run 1 (seed 1)" in stuck
    assert split.startswith("SPLIT: 2 of 3 runs ended in more connected groups") and (
        "most 3 (from 1) in run 1 (seed 1)" in split
    )


@pytest.mark.slow  # a sweep of two 40 s runs and its report
def test_a_sweep_of_a_lost_clear_reports_the_stuck_alarm_of_its_paper_rule_run(tmp_path):
    from shoal.studies.sweeps.analysis import warning_lines

    spec = SweepSpec.model_validate(
        {"name": "s", "scenario": "evasion", "seeds": 1,
         "set": ["radio.drop_probability=0.6", "duration=40"],
         "vary": [{"path": "protocol.rules", "values": ["paper", "robust"]}]}
    )  # fmt: skip
    store = sweep(spec, tmp_path / "sw", jobs=1)
    text = write_report(store.folder).read_text()
    lines = [x for x in text.splitlines() if "ALARM STUCK" in x]
    assert len(lines) == 1 and "ALARM STUCK: 1 of 2 runs kept agents Passive" in lines[0]
    assert "ALARM STUCK: 1 of 2 runs" in warning_lines(store.folder)[0]


def _sets(over: list[str]) -> list[str]:
    return [a for o in over for a in ("--set", o)]


#: A chased flock a test can afford: 300 agents, the interferer 5 m outside, 40 s (the
#: README's 1,000-agent, 120 s tour lines show the same at their size).
CHASE = ["swarm.n=300", "interferers.0.outside=5", "duration=40"]


@pytest.mark.slow  # over 10 s on a quiet machine
def test_the_scale_preset_keeps_a_chased_flock_out_of_contact(tmp_path):
    res = {}
    for preset in ("scale", "paper"):
        res[preset] = runner.invoke(
            app, ["run", "open-flock", "--out", str(tmp_path / preset),
                  *_sets([*CHASE, f"controller.preset={preset}"])],
        )  # fmt: skip
        assert res[preset].exit_code == 0, res[preset].output
    assert "UNSAFE" not in res["scale"].output  # as shipped: no contact, nobody inside l
    last = res["paper"].output.strip().splitlines()[-1]
    assert last.startswith("UNSAFE: ") and "collision" in last and "inside l = 1 m" in last


def test_a_run_too_short_for_the_interferer_to_arrive_says_so(tmp_path):
    # evasion's interferer starts 40 m away at 1.8 m/s: in 10 s it comes nowhere near d_E1
    out = tmp_path / "r"
    res = runner.invoke(app, ["run", "evasion", "--seed", "7002", "--duration", "10",
                              "--out", str(out)])  # fmt: skip
    assert res.exit_code == 0, res.output
    doc = json.loads((out / "metrics.json").read_text())["metrics"]
    assert doc["t_s"] is None and doc["min_interferer_distance"] > 8.0
    line = res.output.strip().splitlines()[-1]
    assert line.startswith(
        f"NO ENCOUNTER: the interferer never came within d_E1 = 8 m of an agent (closest "
        f"{doc['min_interferer_distance']:.2f} m), so t_s is undefined"
    )
    assert f"{out / 'timeseries.parquet'}" in line and "--duration" in line
    # the whole flight: it arrives, and no such line
    full = runner.invoke(app, ["run", "evasion", "--seed", "7002", "--out", str(tmp_path / "f")])
    assert full.exit_code == 0 and "NO ENCOUNTER" not in full.output


def test_the_encounter_line_needs_an_interferer_and_counts_the_sweeps_runs():
    far = {"t_s": None, "min_interferer_distance": 22.4}
    assert health_warnings(far, 6.0, 8.0, None, 8.0)[0].startswith(
        "NO ENCOUNTER: the interferer never came within d_E1 = 8 m of an agent (closest 22.40 m)"
    )
    assert health_warnings({"t_s": None, "min_interferer_distance": None}, 6.0, 8.0) == []
    assert health_warnings({"t_s": 17.8, "min_interferer_distance": 6.4}, 6.0, 8.0) == []
    rows = [
        {"run": 0, "seed": 0, "t_s": 17.8, "min_interferer_distance": 6.4},
        {"run": 1, "seed": 1, "t_s": None, "min_interferer_distance": 22.4},
        {"run": 2, "seed": 0, "t_s": None, "min_interferer_distance": 30.1},
    ]
    (line,) = sweep_health(rows, 6.0)
    assert line.startswith("NO ENCOUNTER: in 2 of 3 runs the interferer never came within d_E1")
    assert "it stayed farthest, no closer than 30.10 m, in run 2 (seed 0); runs 1 and 2;" in line


def test_a_capture_names_when_it_began_and_how_close_the_interferer_came(tmp_path):
    # a capture radius of 7 m: evasion's interferer (closest about 5-6.5 m) catches an agent
    out = tmp_path / "c"
    res = runner.invoke(app, ["run", "evasion", "--seed", "7007", "--out", str(out),
                              "--set", "record.capture_radius=7"])  # fmt: skip
    assert res.exit_code == 0, res.output
    doc = json.loads((out / "metrics.json").read_text())["metrics"]
    assert doc["captures"] >= 1 and doc["min_interferer_distance"] < 7.0
    line = res.output.strip().splitlines()[-1]
    many = "" if doc["captures"] == 1 else "s"
    assert line.startswith(
        f"UNSAFE: no collision, {doc['captures']} capture{many} by the interferer (first at "
        f"{doc['t_capture']:.1f} s, closest approach {doc['min_interferer_distance']:.2f} m); "
    )


def test_the_sweep_lines_name_the_runs_they_are_about():
    rows = [{"run": k, "seed": 7001 + k % 2, "collisions": 0, "captures": int(k in (3, 8)),
             "min_agent_distance": 2.5, "passive_without_active_s": 27.5 if k == 8 else 0.2,
             "initial_groups": 1, "final_groups": 1, "t_s": 18.0,
             "min_interferer_distance": 4.2} for k in range(12)]  # fmt: skip
    line = sweep_warning(rows, 1.0)
    assert line.startswith("UNSAFE: 2 of 12 runs; 0 collisions in all, 2 captures;")
    assert "; l = 1 m; runs 3 and 8; each run's metrics: runs.parquet" in line
    (stuck,) = sweep_health(rows, 6.0)
    assert "longest 27.5 s in run 8 (seed 7001); run 8; each run's metrics" in stuck
    crushed = [{**r, "collisions": 1} for r in rows]
    assert "; runs 0, 1, 2, 3, 4, 5, 6, 7, 8, 9 and 2 more; " in sweep_warning(crushed, 1.0)


def test_the_stuck_line_names_the_papers_rules_as_having_no_expiry():
    bad = {"passive_without_active_s": 27.5}
    (paper,) = health_warnings(bad, 6.0, 8.0, None, 8.0, "paper")
    assert paper.startswith(
        "ALARM STUCK: agents stayed Passive for 27.5 s with no agent Active (an alarm clears "
        "within 6 s), under the paper's protocol rules, which never expire an alarm "
        "(--set protocol.rules=robust adds the expiry); the per-step series"
    )
    (robust,) = health_warnings(bad, 6.0, 8.0, None, 8.0, "robust")
    assert "never expire" not in robust and "(an alarm clears within 6 s); the" in robust
