"""shoal adversary: the search space, the robustness, the study folder, resume."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from shoal.inputs import load_yaml_file
from shoal.onboard.params import ParamsError
from shoal.sim.scenario import Scenario
from shoal.studies.sweeps.adversary import (
    AdversarySpec,
    adversary,
    interferers_of,
    load_adversary_spec,
    robustness,
)


def spec(**kw) -> AdversarySpec:
    doc = {
        "name": "t",
        "scenario": "evasion",
        "set": ["duration=10", "radio.drop_probability=0.2"],
        "space": {"strategies": ["pursue_nearest", "intercept"], "distance": 15.0,
                  "speed_ratio": {"low": 0.5, "high": 0.9}},
        "seeds": 2,
        "held_out": {"first": 50, "count": 2},
        "budget": 3,
        "popsize": 2,
        "animate": False,
    }  # fmt: skip
    doc.update(kw)
    return AdversarySpec.model_validate(doc)


def test_points_become_interferers():
    s = spec(space={"strategies": ["pursue_nearest", "waypoints"], "distance": 30.0,
                    "waypoints": 1, "stop_time": 20.0})  # fmt: skip
    ifs = interferers_of(s, {"strategy": 0.5, "i0.bearing": 90.0, "i0.speed_ratio": 0.8}, 2.0)
    assert len(ifs) == 1 and ifs[0]["strategy"] == "pursue_nearest"
    assert np.allclose(ifs[0]["start"], [0.0, 30.0, 0.0], atol=1e-12)
    assert ifs[0]["speed_ratio"] == 0.8 and ifs[0]["stop_time"] == 20.0
    way = interferers_of(s, {"strategy": 1.7, "i0.bearing": 180.0, "i0.speed_ratio": 0.5,
                             "i0.wp0.bearing": 0.0, "i0.wp0.radius": 4.0}, 2.0)[0]  # fmt: skip
    assert way["strategy"] == "waypoints" and way["speed"] == 1.0 and way["max_speed"] == 1.0
    assert np.allclose(way["waypoints"], [[4.0, 0.0, 0.0]])
    # the strategy index at the upper bound stays the last strategy
    assert interferers_of(s, {"strategy": 2.0}, 2.0)[0]["strategy"] == "waypoints"
    team = spec(interferers=2, space={"strategies": ["pincer"], "bearing": 45.0})
    both = interferers_of(team, {"pincer.standoff": 7.0, "pincer.close_time": 3.0}, 2.0)
    assert [(e["count"], e["index"]) for e in both] == [(2, 0), (2, 1)]
    assert both[0]["bearing"] == pytest.approx(math.pi / 4) and both[1]["standoff"] == 7.0
    for entry in both:  # every entry is a valid scenario interferer
        Scenario.from_dict({**_evasion(), "interferers": both}, source="t")
        assert entry["strategy"] == "pincer"


def _evasion() -> dict:
    from shoal.sim.scenario import builtin_scenarios

    return load_yaml_file(builtin_scenarios()["evasion"], "scenario")


def test_robustness_of_each_requirement():
    row = {"min_interferer_distance": 0.4, "min_agent_distance": 2.0, "max_groups": 2}
    assert robustness("approach", row, 1.0, 0.25) == pytest.approx(-0.6)
    assert robustness("collision", row, 1.0, 0.25) == pytest.approx(1.5)
    assert robustness("split", row, 1.0, 0.25) == pytest.approx(-0.5)
    assert robustness("split", {"max_groups": 1}, 1.0, 0.25) == pytest.approx(0.5)
    assert math.isnan(robustness("approach", {}, 1.0, 0.25))


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"space": {"speed_ratio": {"low": 0.5, "high": 1.2}}}, "never faster"),
        ({"held_out": {"first": 1, "count": 5}}, "must not overlap"),
        ({"space": {"strategies": ["pincer"]}}, "pincer needs"),
        ({"space": {"strategies": ["approach"]}}, "strategies"),
        ({"requirement": "speed"}, "requirement"),
        # points that no scenario could hold: refused with the spec, not at an evaluation
        ({"space": {"distance": {"low": 1e300, "high": 1e301}}}, r"distance .*beyond 1e\+06 m"),
        ({"space": {"waypoint_radius": {"low": 0.0, "high": 2e6}}}, "waypoint_radius 0..2e"),
        ({"space": {"height": -2e6}}, r"height .*beyond 1e\+06 m"),
        ({"space": {"start_time": {"low": 0.0, "high": 1e9}}}, "start_time .*beyond 86400 s"),
        ({"space": {"stop_time": 1e12}}, "stop_time"),
    ],
)
def test_bad_specs(change, match):
    with pytest.raises(Exception, match=match):
        spec(**change)


def test_study_writes_the_worst_case_and_resumes(tmp_path):
    s = spec()
    out = tmp_path / "adv"
    logs: list[str] = []
    result = adversary(s, out, log=logs.append)
    assert result["search"]["evaluations"] == 3
    entries = result["held_out"]["entries"]
    assert set(entries) == {
        "worst found", "scenario's own", "pursue_nearest (compare start)",
        "pursue_nearest (worst's start)", "intercept (compare start)", "intercept (worst's start)",
    }  # fmt: skip
    # the worst is the evaluation with the lowest statistic of the search
    evals = result["search"]
    import pyarrow.parquet as pq

    def rows_of(folder):
        return [r for f in sorted(folder.glob("part-*")) for r in pq.read_table(f).to_pylist()]

    rows = rows_of(out / "evaluations.parquet")
    means = {}
    for e in range(3):
        d = [r["min_interferer_distance"] - 1.0 for r in rows if r["evaluation"] == e]
        means[e] = float(np.mean(d))
    assert evals["worst_evaluation"] == min((1, 2), key=means.get)
    assert evals["worst_statistic"] == pytest.approx(means[evals["worst_evaluation"]])
    # held-out rows: the seeds 50, 51, robustness = closest approach - l
    held = rows_of(out / "heldout.parquet")
    worst_rows = [r for r in held if r["entry"] == "worst found"]
    assert sorted(r["seed"] for r in worst_rows) == [50, 51]
    got = [r["min_interferer_distance"] - 1.0 for r in worst_rows]
    assert entries["worst found"]["mean"] == pytest.approx(np.mean(got))
    assert entries["worst found"]["min"] == pytest.approx(min(got))
    # worst.yaml is a scenario with the worst interferer, at its worst held-out seed
    sc = Scenario.from_dict(load_yaml_file(out / "worst.yaml", "scenario"), source="worst")
    assert sc.seed == result["held_out"]["worst_seed"] in (50, 51)
    assert sc.interferers[0].strategy == result["worst_interferers"][0]["strategy"]
    assert np.allclose(sc.interferers[0].start, result["worst_interferers"][0]["start"])
    assert (out / "report" / "report.md").read_text().count("| worst found |") == 1
    # a re-run replays everything: nothing is run again, the same result
    again: list[str] = []
    assert adversary(s, out, log=again.append) == result
    assert not [m for m in again if m.startswith(("evaluation", "held out"))]
    # the worst run stopped while the report was written: the re-run finishes it
    from shoal.sim.runs import clear_folder, run_status
    from shoal.sim.simulate import run

    worst_run = out / "report" / "worst-run"
    whole = {p.relative_to(worst_run): p.read_bytes() for p in worst_run.rglob("part-*.parquet")}
    clear_folder(worst_run)

    def stop_at_step_30(k: int, n: int) -> None:
        if k == 30:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run(sc, worst_run, progress=stop_at_step_30)
    assert run_status(worst_run)["status"] == "interrupted"
    again = []
    assert adversary(s, out, log=again.append) == result
    assert run_status(worst_run)["status"] == "complete"  # not the stopped run's figures
    assert "resuming the worst run ..." in again
    done = {p.relative_to(worst_run): p.read_bytes() for p in worst_run.rglob("part-*.parquet")}
    import pyarrow as pa

    def rows(parts: dict) -> dict:
        tables = {}
        for path, data in sorted(parts.items()):
            tables.setdefault(path.parent, []).append(pq.read_table(pa.BufferReader(data)))
        return {k: pa.concat_tables(v).to_pylist() for k, v in tables.items()}

    assert repr(rows(done)) == repr(rows(whole))  # repr: NaN equal to NaN
    with pytest.raises(ParamsError, match="changed: seeds"):
        adversary(spec(seeds=3), out, log=lambda m: None)


def test_shipped_examples_load():
    ev = load_adversary_spec("evasion-worst")
    assert ev.space.speed_ratio.high <= 0.9 and ev.held_out.count == 50
    assert "radio.drop_probability=0.2" in ev.set
    big = load_adversary_spec("open-flock-300")
    assert "swarm.n=300" in big.set and big.interferers == 2
    with pytest.raises(ParamsError, match="no such file or shipped example"):
        load_adversary_spec("nope")
    assert json.loads(json.dumps(ev.model_dump(mode="json")))["requirement"] == "approach"


def test_cli_refuses_a_bad_spec_in_one_line(tmp_path):
    from typer.testing import CliRunner

    from shoal.cli import app

    bad = tmp_path / "bad.yaml"
    bad.write_text("scenario: evasion\nspace: {speed_ratio: {low: 0.5, high: 1.5}}\n")
    res = CliRunner().invoke(app, ["adversary", str(bad), "--out", str(tmp_path / "o")])
    assert res.exit_code == 2 and "never faster" in res.output
    assert "Traceback" not in res.output and not (tmp_path / "o").exists()
