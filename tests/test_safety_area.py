"""The safety area (``world.safety_area``): the geofence that keeps the agents' references in a
horizontal box, as the MRS UAV system's safety area does (the real flight's meadow)."""

import numpy as np
import pytest

from shoal.onboard.params import ParamsError
from shoal.sim.scenario import SafetyAreaConfig, load_scenario
from shoal.sim.simulate import run
from shoal.view.plots import load_run


def test_references_are_clipped_per_horizontal_axis_and_altitude_is_kept():
    area = SafetyAreaConfig(min=(-10.0, -5.0), max=(10.0, 5.0))
    refs = np.array([[12.0, 0.0, 3.0], [0.0, -7.0, 4.0], [1.0, 2.0, 5.0]])
    out = area.clip(refs)
    np.testing.assert_array_equal(out, [[10.0, 0.0, 3.0], [0.0, -5.0, 4.0], [1.0, 2.0, 5.0]])
    assert refs[0, 0] == 12.0  # a copy: the decision is not modified


def test_the_chased_swarm_stays_inside_the_area(tmp_path):
    # a 40 m x 30 m field: the chase of the real flight would leave it within a minute
    sets = ["duration=90", "world.safety_area={min: [-25, -15], max: [15, 15]}"]
    run(load_scenario("real-flight", sets), out_dir=tmp_path / "in")
    pos = load_run(tmp_path / "in")["positions"]
    # the references stay inside; a vehicle at full speed brakes past the border by about
    # v_max^2 / (2 a_max) + v_max a_max / j_max = 1.2 m (the reference is a point on the
    # border, the tracker starts braking there), then returns onto it
    assert pos[..., 0].min() > -26.5 and pos[..., 0].max() < 16.5
    assert pos[..., 1].min() > -16.5 and pos[..., 1].max() < 16.5
    run(load_scenario("real-flight", ["duration=90"]), out_dir=tmp_path / "open")
    free = load_run(tmp_path / "open")["positions"]
    assert np.abs(free[..., :2]).max() > 30.0  # without the area the swarm leaves it


def test_a_bad_area_is_refused_in_one_line_and_no_area_dumps_as_before():
    with pytest.raises(ParamsError, match=r"safety_area: min .* must be below max"):
        load_scenario("real-flight", ["world.safety_area={min: [5, 0], max: [5, 10]}"])
    with pytest.raises(ParamsError, match="safety_area"):
        load_scenario("real-flight", ["world.safety_area={min: [0, 0]}"])
    assert "safety_area" not in load_scenario("real-flight").to_yaml()
