"""The paper's experiments as the paper describes them: what the shipped scenarios pin."""

from __future__ import annotations

import pytest

from shoal.sim.scenario import builtin_scenarios, load_scenario
from shoal.sim.simulate import run
from shoal.studies.reproduce import EXPERIMENTS, derived_quantities

PAPER = ["shock50", "shock50-planar", "no-evasion", "enlarged-detection", "evasion",
         "real-flight"]  # fmt: skip
UVDAR = ["no-evasion", "enlarged-detection", "evasion", "real-flight"]


@pytest.mark.parametrize("name", UVDAR)
def test_the_gazebo_cases_and_the_real_flight_localise_with_uvdar(name):
    sc = load_scenario(name)
    assert sc.sensing.neighbors.uvdar is not None
    assert sc.sensing.interferers.uvdar is not None


@pytest.mark.parametrize("name", PAPER)
def test_the_paper_scenarios_pin_the_paper_rules(name):
    assert load_scenario(name).params.protocol.rules == "paper"


@pytest.mark.parametrize("name", ["open-flock", "hostile-neighbour"])
def test_everything_else_runs_the_robust_rules(name):
    assert load_scenario(name).params.protocol.rules == "robust"


def test_every_paper_experiment_is_in_the_reproduction():
    keys = {e.key for e in EXPERIMENTS}
    assert {"shock50", "shock50-planar", "no-evasion", "enlarged-detection", "evasion",
            "real-flight"} <= keys  # fmt: skip
    flight = next(e for e in EXPERIMENTS if e.key == "real-flight")
    judged = {c.key for c in flight.claims if c.check is not None}
    assert {"chase_min_agent_distance", "chase_drop", "chase_late_spread",
            "final_min_interferer_distance"} <= judged  # fmt: skip


@pytest.mark.slow
def test_the_real_flight_is_a_176_s_chase_that_the_swarm_survives(tmp_path):
    sc = load_scenario("real-flight", ["seed=1"])
    result = run(sc, tmp_path / "r")
    q = derived_quantities(tmp_path / "r", result.metrics, sc.params.escape.d_e1)
    assert abs(q["chase_seconds"] - 176.0) < 2.0
    assert q["chase_min_agent_distance"] > 2.0 and q["collisions"] == 0
    assert q["chase_drop"] > 0.5  # the distance first decreases,
    assert q["chase_late_spread"] < 1.0  # then stabilises,
    assert q["final_min_interferer_distance"] > sc.params.escape.d_e1  # then grows past d_E1
    assert q["chase_evading_share"] > 0.8
    assert 0 < q["shared_error"] < 10.0  # the alarms shared where the interferer was


@pytest.mark.parametrize("name", sorted(builtin_scenarios()))
def test_every_resolved_scenario_reads_back_as_itself(name):
    """The scenario.yaml of a run folder loads again (a UVDAR sensor dumps without noise)."""
    import yaml

    from shoal.sim.scenario import Scenario

    sc = load_scenario(name)
    assert Scenario.from_dict(yaml.safe_load(sc.to_yaml())) == sc
