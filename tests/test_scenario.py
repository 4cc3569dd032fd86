import pytest

from shoal.onboard.params import ParamsError
from shoal.sim.scenario import apply_overrides, builtin_scenarios, load_scenario, parse_override


def test_builtin_scenarios_are_all_valid():
    names = set(builtin_scenarios())
    assert {"evasion", "no-evasion", "enlarged-detection", "shock50", "open-flock"} <= names
    for name in names:
        sc = load_scenario(name)
        assert sc.name == name
        assert sc.controller.control_period == sc.timing.control_dt


def test_default_is_evasion():
    sc = load_scenario()
    assert sc.name == "evasion"
    assert sc.swarm.count == 3 and len(sc.interferers) == 1 and sc.controller.evasion


def test_overrides_reach_params_by_shorthand_and_full_path():
    sc = load_scenario("open-flock", ["escape.k=12", "swarm.n=40", "params.cohesion.d_min=2.5"])
    assert sc.params.escape.k == 12
    assert sc.params.cohesion.d_min == 2.5
    assert sc.swarm.count == 40


def test_parse_override_yaml_values():
    assert parse_override("a.b=1.5") == (["a", "b"], 1.5)
    assert parse_override("x=[1, 2]") == (["x"], [1, 2])
    assert parse_override("flag=true") == (["flag"], True)
    with pytest.raises(ParamsError, match="KEY=VALUE"):
        parse_override("novalue")


def test_unknown_field_is_named():
    with pytest.raises(ParamsError, match=r"swarm\.nn: unknown field"):
        load_scenario("open-flock", ["swarm.nn=3"])


def test_invalid_value_names_field_value_and_range():
    with pytest.raises(ParamsError) as err:
        load_scenario("evasion", ["escape.d_e1=20"])
    assert "d_e1 = 20.0 must be smaller than d_e2 = 10.0" in str(err.value)
    with pytest.raises(ParamsError, match=r"radio\.drop_probability = 1\.5.*less than 1"):
        load_scenario("evasion", ["radio.drop_probability=1.5"])


def test_override_into_a_value_is_refused():
    with pytest.raises(ParamsError, match="not a section"):
        apply_overrides({"seed": 3}, ["seed.x=1"])


def test_missing_scenario_lists_builtins():
    with pytest.raises(ParamsError, match=r"no such built-in scenario or file.*evasion"):
        load_scenario("nonexistent-scenario")


def test_positions_and_n_must_agree(tmp_path):
    f = tmp_path / "s.yaml"
    f.write_text("swarm:\n  n: 3\n  positions: [[0, 0, 0], [3, 0, 0]]\n")
    with pytest.raises(ParamsError, match="n = 3 does not match the 2 positions"):
        load_scenario(f)


def test_control_dt_must_be_multiple_of_physics_dt(tmp_path):
    f = tmp_path / "s.yaml"
    f.write_text("timing: {physics_dt: 0.03, control_dt: 0.1}\nswarm:\n  positions: [[0, 0, 0]]\n")
    with pytest.raises(ParamsError, match="whole multiple"):
        load_scenario(f)


def test_controller_period_follows_control_dt(tmp_path):
    f = tmp_path / "s.yaml"
    f.write_text("timing: {control_dt: 0.2}\nswarm:\n  positions: [[0, 0, 0]]\n")
    assert load_scenario(f).controller.control_period == 0.2


def test_resolved_yaml_round_trips(tmp_path):
    sc = load_scenario("shock50", ["seed=5"])
    f = tmp_path / "r.yaml"
    f.write_text(sc.to_yaml())
    assert load_scenario(f) == sc
