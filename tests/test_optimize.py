"""shoal optimize: the objective, CMA-ES over an ensemble of seeds, resume, best.yaml."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest
import yaml

from shoal.onboard.params import ParamsError
from shoal.sim.scenario import load_scenario
from shoal.studies.sweeps.optimize import (
    Objective,
    OptimizeSpec,
    load_optimize_spec,
    objective,
    optimize,
)

PURSUIT = (
    'interferers.0={"strategy": "pursue_nearest", "frame": "swarm", "start": [-40.0, 1.0, 0.0],'
    ' "speed_ratio": 0.95, "stop_time": 45.0}'
)


def spec(**kw) -> OptimizeSpec:
    doc = {
        "name": "t",
        "scenario": "evasion",
        "set": ["duration=12", PURSUIT],
        "parameters": [{"path": "escape.k", "low": 4.0, "high": 40.0}],
        "objective": {"metric": "min_interferer_distance", "statistic": "p5"},
        "seeds": 3,
        "budget": 4,
        "popsize": 3,
    }
    doc.update(kw)
    return OptimizeSpec.model_validate(doc)


def test_objective_statistics_and_penalties():
    rows = [{"d": v, "c": c, "g": g} for v, c, g in [(1.0, 0, 1), (3.0, 2, 2), (None, 0, 1)]]
    base = {"metric": "d"}
    assert objective(Objective(**base), rows) == pytest.approx(np.mean([1, 3, 1]))  # worst
    assert objective(Objective(**base, missing="drop"), rows) == 2.0
    assert objective(Objective(**base, statistic="max"), rows) == 3.0
    assert objective(Objective(**base, statistic="p50", missing="drop"), rows) == 2.0
    pen = Objective(metric="d", penalties=[{"metric": "c", "weight": 1.5},
                                           {"metric": "g", "above": 1, "weight": 3.0}])  # fmt: skip
    assert objective(pen, rows) == pytest.approx(5 / 3 - 1.5 * 2 / 3 - 3.0 / 3)
    mini = Objective(metric="d", goal="minimize", penalties=[{"metric": "c", "weight": 1.0}])
    assert objective(mini, rows) == pytest.approx(-(7 / 3 + 2 / 3))  # a cost, negated
    assert np.isnan(objective(Objective(metric="zz"), rows))


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"parameters": [{"path": "escape.k", "low": 5, "high": 5}]}, "below high"),
        ({"parameters": []}, "parameters"),
        ({"seeds": 1}, "seeds"),
        ({"objective": {"metric": "d", "statistic": "p200"}}, "statistic"),
        ({"parameters": [{"path": "escape.k", "low": -1e308, "high": 1e308}]}, "overflows"),
    ],
)
def test_bad_specs(change, match):
    with pytest.raises(Exception, match=match):
        spec(**change)


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"parameters": [{"path": "escape.nope", "low": 4.0, "high": 40.0}]},
         "the parameters at escape.nope=4: sweep run: params.escape.nope: unknown field"),
        ({"parameters": [{"path": "escape.k", "low": 4.0, "high": 1e7}]},
         "the parameters at escape.k=1e+07: sweep run: params.escape.k = 10000000.0: Input "
         "should be less than or equal to 1000000"),
    ],
)  # fmt: skip
def test_a_parameter_that_cannot_be_set_is_refused_before_any_run(tmp_path, change, match):
    with pytest.raises(ParamsError, match=re.escape(match)):
        optimize(spec(**change), tmp_path / "o", log=lambda line: None)
    assert not (tmp_path / "o" / "evaluations.parquet").exists()


@pytest.mark.parametrize(
    "goal",
    [{"metric": "min_interferer_distanse"},
     {"metric": "collisions", "penalties": [{"metric": "colisions", "weight": 1.0}]}],
)  # fmt: skip
def test_a_metric_no_run_has_is_refused_after_the_baseline(tmp_path, goal):
    lines = []
    short = {"set": ["duration=1", PURSUIT], "seeds": 2, "objective": goal}
    with pytest.raises(ParamsError, match="no run has it; the runs' metrics: t_s, ") as err:
        optimize(spec(**short), tmp_path / "o", log=lines.append)
    name = goal.get("penalties", [goal])[0]["metric"]
    assert str(err.value).startswith(f"metric '{name}'")
    assert "min_interferer_distance" in str(err.value) and "escape.k" not in str(err.value)
    assert lines == []  # the baseline's runs only: no evaluation was scored


def test_optimize_improves_resumes_and_writes_usable_params(tmp_path):
    s = spec()
    out = tmp_path / "opt"
    logs: list[str] = []
    result = optimize(s, out, log=logs.append)
    assert result["evaluations"] == 4 and len(logs) == 4
    assert result["baseline"]["values"] == {"escape.k": 16.0}
    parts = sorted((out / "evaluations.parquet").glob("part-*.parquet"))
    assert len(parts) == 4
    best = yaml.safe_load((out / "best.yaml").read_text())
    k = best["params"]["escape"]["k"]
    assert 4.0 <= k <= 40.0
    if result["best"]["values"] is not None:
        assert k == result["best"]["values"]["escape.k"]
    # the best params are a scenario's params: section
    sc = load_scenario("evasion", [f"params={json.dumps(best['params'])}"])
    assert sc.params.escape.k == k
    # stop after three evaluations: the re-run computes the fourth only, same result
    parts[-1].unlink()
    again: list[str] = []
    assert optimize(s, out, log=again.append) == result
    assert len(again) == 1 and again[0].startswith("evaluation 3")
    with pytest.raises(ParamsError, match="holds another optimisation; changed: seeds"):
        optimize(spec(seeds=4), out, log=lambda s: None)


def test_shipped_example_loads():
    s = load_optimize_spec("evasion-gains")
    assert [p.path for p in s.parameters] == ["escape.k", "passive.gain"]
    assert s.objective.statistic == "p5"


def test_pareto_mask():
    from shoal.studies.sweeps.optimize import pareto

    s = np.array([[1, 5], [2, 4], [2, 2], [0, 6], [1, 5], [np.nan, 9], [3, 1]], dtype=float)
    assert pareto(s).tolist() == [True, True, False, True, True, False, True]


def test_several_objectives_need_an_optuna_searcher():
    two = [{"metric": "min_interferer_distance"}, {"metric": "max_groups", "goal": "minimize"}]
    with pytest.raises(Exception, match="multi-objective searcher"):
        spec(objective=None, objectives=two)
    with pytest.raises(Exception, match="are no parameters"):
        spec(objective=None, objectives=two, searcher="tpe",
             marks=[{"label": "x", "values": {"passive.gain": 1.0}}])  # fmt: skip
    with pytest.raises(Exception, match="exactly one of objective"):
        spec(objectives=two, searcher="tpe")
    # the fields of one objective and CMA-ES keep the folders of earlier versions valid
    assert "searcher" not in json.dumps(spec().model_dump(exclude={"searcher"}))
    assert spec().fingerprint() != spec(searcher="tpe").fingerprint()


@pytest.mark.parametrize("searcher", ["tpe", "nsga2"])
def test_multi_objective_front_files_and_resume(tmp_path, searcher):
    pytest.importorskip("optuna")
    two = [
        {"metric": "min_interferer_distance", "statistic": "mean"},
        {"metric": "max_groups", "statistic": "mean", "goal": "minimize"},
    ]
    s = spec(objective=None, objectives=two, searcher=searcher, seeds=2, budget=5, popsize=2,
             parameters=[{"path": "escape.k", "low": 4.0, "high": 40.0},
                         {"path": "passive.gain", "low": 1.0, "high": 5.0}],
             marks=[{"label": "k11", "values": {"escape.k": 11.0}}])  # fmt: skip
    out = tmp_path / "mo"
    result = optimize(s, out, log=lambda m: None)
    assert result["evaluations"] == 5
    assert result["baseline"]["values"] == {"escape.k": 16.0, "passive.gain": 2.0}
    labels = result["objectives"]
    pts = [[p["objectives"][lab] for lab in labels] for p in result["front"]]
    # no front point is dominated by another (closest approach up, groups down)
    for a in pts:
        assert not any(b[0] >= a[0] and b[1] <= a[1] and b != a for b in pts)
    files = sorted((out / "front").glob("point-*.yaml"))
    assert len(files) == len(result["front"]) >= 1
    for f, p in zip(files, result["front"], strict=True):
        from shoal.inputs import load_yaml_file
        from shoal.sim.scenario import Scenario

        sc = Scenario.from_dict(load_yaml_file(f, "scenario"), source=str(f))
        assert sc.params.escape.k == pytest.approx(p["values"]["escape.k"])
        assert sc.params.passive.gain == pytest.approx(p["values"]["passive.gain"])
    # the mark: evaluated on the same seeds, the other parameter at the scenario's value
    (mark,) = result["marks"]
    assert mark["values"] == {"escape.k": 11.0, "passive.gain": 2.0}
    import pyarrow.parquet as pq

    rows = pq.read_table(out / "marks.parquet" / "part-000000.parquet").to_pylist()
    assert sorted(r["seed"] for r in rows) == [0, 1]
    got = np.mean([r["min_interferer_distance"] for r in rows])
    assert mark["objectives"][labels[0]] == pytest.approx(got)
    assert "| k11 (mark) | 11 | 2 |" in (out / "pareto.md").read_text()
    table = (out / "pareto.csv").read_text().splitlines()
    assert table[0].split(",") == ["evaluation", "escape.k", "passive.gain", *labels, "front"]
    assert len(table) == 6 and sum(line.endswith(",yes") for line in table) == len(pts)
    # resumable: the TPE replay asks the same points, only the missing one is run
    sorted((out / "evaluations.parquet").glob("part-*.parquet"))[-1].unlink()
    logs: list[str] = []
    assert optimize(s, out, log=logs.append) == result
    assert len(logs) == 1 and logs[0].startswith("evaluation 4")


def test_shipped_pareto_example_loads():
    s = load_optimize_spec("evasion-pareto")
    assert s.searcher in ("tpe", "nsga2") and len(s.goals()) == 2
