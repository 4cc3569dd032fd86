"""Evasion at scale: the settled start, the model options beside the paper's, the scale metric.

The options (``controller.separation_aggregation``, ``controller.separation_priority``)
change the forces in their documented direction, decide identically on both engines, and
leave the paper's model (the default, pinned by the paper scenarios) as it was; the ``scale``
metric gives the known answer on constructed cases.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from shoal.boundary import Mode
from shoal.onboard import forces
from shoal.onboard.controller import ControllerConfig, SwarmController, mode_forces
from shoal.onboard.params import ParamsError, SwarmParams
from shoal.sim.metrics import METRICS, MetricsConfig
from shoal.sim.metrics.scale import Scale
from shoal.sim.scenario import load_scenario
from shoal.sim.simulate import Simulation, run

P = SwarmParams()

#: open-flock as these tests were written for: the paper's model (the preset) and ideal
#: sensing; open-flock ships the ``scale`` preset and UVDAR-like sensing.
PAPER_IDEAL = [
    "controller.preset=paper", "sensing.neighbors.uvdar=null", "sensing.interferers.uvdar=null",
]  # fmt: skip


def open_flock(overrides: list[str]):
    """``open-flock`` with :data:`PAPER_IDEAL` and then ``overrides``."""
    return load_scenario("open-flock", [*PAPER_IDEAL, *overrides])


CFG = MetricsConfig(d_e1=8.0, body_radius=0.25, group_radius=8.0, control_period=0.1)


def feed(frames: list[dict], n: int) -> tuple[Scale, dict]:
    """The scale metric fed ``frames`` (pos, intr, ivel) at t = 0, 0.1, ...; its summary."""
    metric = Scale(n, CFG)
    series: dict[str, list] = {k: [] for k in ("time", *Scale.series)}
    for k, f in enumerate(frames):
        intr = np.asarray(f.get("intr", np.zeros((0, 3))), dtype=float).reshape(-1, 3)
        rec = SimpleNamespace(
            time=0.1 * k, step=k, positions=np.asarray(f["pos"], dtype=float),
            interferer_positions=intr,
            interferer_velocities=np.asarray(f.get("ivel", np.zeros_like(intr))).reshape(-1, 3),
        )  # fmt: skip
        series["time"].append(0.1 * k)
        for name, value in zip(Scale.series, metric.update(rec), strict=True):
            series[name].append(value)
    arrays = {k: np.asarray(v) for k, v in series.items()}
    return metric, metric.summary(arrays)


def on_x(*xs: float) -> np.ndarray:
    pos = np.zeros((len(xs), 3))
    pos[:, 0] = xs
    return pos


# -- the scale metric on constructed cases -------------------------------------------------


def test_two_agents_half_a_metre_apart_are_one_contact_until_they_part():
    close, apart = on_x(0.0, 0.5, 5.0), on_x(0.0, 1.5, 5.0)
    metric, s = feed([{"pos": close}] * 3 + [{"pos": apart}] + [{"pos": close}], 3)
    assert s["near_contacts"] == 2  # in for three steps (one onset), out, in again
    assert s["max_near_pairs"] == 1
    # exactly l apart is not closer than l
    _, s = feed([{"pos": on_x(0.0, 1.0, 5.0)}], 3)
    assert s["near_contacts"] == 0
    np.testing.assert_allclose(metric.closest_agent, [0.5, 0.5, 3.5])


def test_a_detached_group_of_three_is_three_separated_agents():
    main = on_x(0.0, 3.0, 6.0, 9.0, 12.0)
    detached = on_x(100.0, 103.0, 106.0)
    _, s = feed([{"pos": np.vstack([main, detached])}], 8)
    assert s["separated_final"] == 3 and s["separated_max"] == 3
    # beyond the group radius (8 m) by a hair is apart, well inside is joined
    _, s = feed([{"pos": on_x(0.0, 3.0, 11.0 + 1e-9)}], 3)
    assert s["separated_final"] == 1


def test_regroup_time_counts_from_the_chase_end_to_one_group():
    joined, split = on_x(0.0, 3.0, 6.0), on_x(0.0, 3.0, 60.0)
    moving = {"intr": [[-50.0, 0.0, 0.0]], "ivel": [[1.8, 0.0, 0.0]]}
    rest = {"intr": [[-40.0, 0.0, 0.0]], "ivel": [[0.0, 0.0, 0.0]]}
    frames = [{"pos": split, **moving}] * 10 + [{"pos": split, **rest}] * 5
    frames += [{"pos": joined, **rest}] * 5
    _, s = feed(frames, 3)
    assert s["t_chase_end"] == pytest.approx(1.0)  # the first update at rest
    assert s["t_regrouped"] == pytest.approx(1.5)
    assert s["regroup_time"] == pytest.approx(0.5)
    # never one group again: no regroup time
    _, s = feed([{"pos": split, **moving}] * 3 + [{"pos": split, **rest}] * 3, 3)
    assert s["t_chase_end"] == pytest.approx(0.3) and s["regroup_time"] is None
    # no interferer: no chase end
    _, s = feed([{"pos": joined}] * 3, 3)
    assert s["t_chase_end"] is None and s["t_regrouped"] == 0.0


def test_captures_count_each_time_the_interferer_reaches_an_agent():
    pos = on_x(0.0, 10.0)
    near = {"pos": pos, "intr": [[0.5, 0.0, 0.0]]}
    far = {"pos": pos, "intr": [[5.0, 0.0, 0.0]]}
    metric, s = feed([near, near, far, near, far], 2)
    assert s["captures"] == 2
    assert s["interferer_min"] == pytest.approx(0.5)
    np.testing.assert_allclose(metric.closest_interferer, [0.5, 5.0])


def test_the_scale_metric_is_registered_and_runs():
    assert METRICS["scale"] is Scale
    sc = open_flock(["swarm.n=30", "duration=3", "record.metrics=[scale]"])
    m = run(sc).metrics
    assert m["separated_final"] == 0 and m["near_contacts"] == 0
    assert m["closest_min"] == pytest.approx(m["min_agent_distance"])


# -- the model options change the forces in their documented direction --------------------


def test_summed_separation_is_n_times_the_mean_and_pushes_away():
    # one neighbour too close on +x, three at the pair equilibrium around
    rel = np.array([[-1.5, 0.0, 0.0], [0.0, 3.5, 0.0], [0.0, -3.5, 0.0], [3.5, 0.0, 0.0]])
    mean = mode_forces(Mode.NORMAL, P, rel, np.zeros((4, 3)), np.zeros((0, 3)))["separation"]
    summed = mode_forces(
        Mode.NORMAL, P, rel, np.zeros((4, 3)), np.zeros((0, 3)), separation_aggregation="sum"
    )["separation"]
    # rel: the neighbour's position relative to the agent; the close one is on -x, the
    # push is to +x
    assert summed[0] > 0 and mean[0] > 0
    np.testing.assert_allclose(summed, 4 * mean, rtol=1e-12)
    np.testing.assert_array_equal(summed, forces.separation_sum_force(rel, P))


def test_separation_first_keeps_separation_then_escape_and_cuts_the_rest():
    z = (0.0, 0.0, 0.0)
    s = np.array([0.5, 0.0, 0.0])
    t = np.array([0.5, 3.0, 0.0])  # no escape; the rest r = t - s = (0, 3, 0)
    out = np.array(forces.separation_first(*t, *s, *z, 1.0))
    assert np.linalg.norm(out) == pytest.approx(1.0)
    assert out[0] == s[0] and 0 < out[1] < 3.0  # separation whole, the rest shortened
    # separation and escape within the budget, the rest beyond: escape whole too
    e = np.array([0.0, -0.5, 0.0])
    t = s + e + np.array([0.0, 0.0, 4.0])
    out = np.array(forces.separation_first(*t, *s, *e, 1.0))
    assert np.linalg.norm(out) == pytest.approx(1.0)
    np.testing.assert_allclose(out[:2], (s + e)[:2])
    assert 0 < out[2] < 4.0
    # separation + escape beyond the budget: escape shortened, the rest dropped
    e = np.array([0.0, -3.0, 0.0])
    out = np.array(forces.separation_first(*(s + e + [0, 0, 4.0]), *s, *e, 1.0))
    assert np.linalg.norm(out) == pytest.approx(1.0) and out[2] == 0.0 and out[0] == 0.5
    # separation alone beyond the budget: scaled to it, everything else dropped
    out = np.array(forces.separation_first(3.0, 4.0, 0.0, 0.0, 4.0, 0.0, *z, 2.0))
    np.testing.assert_allclose(out, [0.0, 2.0, 0.0])
    # within the budget: unchanged, bit for bit
    assert forces.separation_first(0.3, 0.4, 0.0, 0.1, 0.0, 0.0, *z, 1.0) == (0.3, 0.4, 0.0)


def test_braking_counts_only_approach_above_the_deadband():
    r = (2.0, 0.0, 0.0)  # the neighbour 2 m ahead on +x
    # it comes towards the agent at 2 m/s: closing speed 2, braking distance 2^2 / (2 * 2)
    assert forces.braking_distance(*r, 2.0, -2.0, 0.0, 0.0, 2.0, 0.0, 0.0) == 1.0
    assert forces.braking_distance(*r, 2.0, -2.0, 0.0, 0.0, 2.0, 1.0, 0.0) == 0.25  # (2-1)^2/4
    assert forces.braking_distance(*r, 2.0, 2.0, 0.0, 0.0, 2.0, 0.0, 0.0) == 0.0  # receding
    assert forces.braking_distance(*r, 2.0, 0.0, 3.0, 0.0, 2.0, 0.0, 0.0) == 0.0  # passing by
    # a reaction time adds the approach before the braking: 0.25 + (2 - 1) * 0.5
    assert forces.braking_distance(*r, 2.0, -2.0, 0.0, 0.0, 2.0, 1.0, 0.5) == 0.75
    assert forces.braking_distance(*r, 2.0, 2.0, 0.0, 0.0, 2.0, 0.0, 0.5) == 0.0  # receding
    assert forces.braking_distance(*r, 2.0, -0.5, 0.0, 0.0, 2.0, 1.0, 0.5) == 0.0  # in deadband
    # the soft (quadrature) deadband: (u^2 - u_0^2) / (2 b), 0 at and below u_0
    assert forces.braking_distance(*r, 2.0, -2.0, 0.0, 0.0, 3.0, 1.0, 0.0, True) == 0.5
    assert forces.braking_distance(*r, 2.0, -2.0, 0.0, 0.0, 3.0, 1.0, 0.0, False) == pytest.approx(
        1.0 / 6.0
    )  # the subtractive one: (2 - 1)^2 / 6
    assert forces.braking_distance(*r, 2.0, -0.9, 0.0, 0.0, 3.0, 1.0, 0.0, True) == 0.0
    assert forces.braking_distance(*r, 2.0, -1.0, 0.0, 0.0, 3.0, 1.0, 0.0, True) == 0.0
    assert forces.braking_distance(*r, 2.0, 2.0, 0.0, 0.0, 3.0, 1.0, 0.0, True) == 0.0  # receding
    # its reaction term keeps v_c = u - u_0: 0.5 + (2 - 1) * 0.5
    assert forces.braking_distance(*r, 2.0, -2.0, 0.0, 0.0, 3.0, 1.0, 0.5, True) == 1.0
    # in the forces: an approaching neighbour pushes harder, a receding one as at rest
    rel = np.array([[3.0, 0.0, 0.0], [0.0, 9.0, 0.0]])
    vel = {"rest": np.zeros((2, 3)), "in": np.array([[-2.0, 0, 0], [0, 0, 0]]),
           "out": np.array([[2.0, 0, 0], [0, 0, 0]])}  # fmt: skip
    sep = {
        k: mode_forces(Mode.NORMAL, P, rel, v, np.zeros((0, 3)), own_velocity=np.zeros(3),
                       separation_braking=2.0)["separation"]
        for k, v in vel.items()
    }  # fmt: skip
    plain = mode_forces(Mode.NORMAL, P, rel, vel["in"], np.zeros((0, 3)))["separation"]
    assert sep["in"][0] < sep["rest"][0] < 0  # pushed away (-x), harder when approached
    np.testing.assert_array_equal(sep["out"], sep["rest"])
    np.testing.assert_array_equal(sep["rest"], plain)


def test_escape_first_keeps_escape_whole_within_the_budget():
    s, e = np.array([1.2, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])
    t = s + e
    sep_first = np.array(forces.separation_first(*t, *s, *e, 1.5))
    esc_first = np.array(forces.separation_first(*t, *e, *s, 1.5))
    assert sep_first[0] == 1.2 and 0 < sep_first[1] < 1.0
    assert esc_first[1] == 1.0 and 0 < esc_first[0] < 1.2
    assert np.linalg.norm(esc_first) == pytest.approx(1.5)


def test_larger_first_keeps_the_longer_of_escape_and_separation_whole():
    s, e = np.array([1.2, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])
    assert not forces.escape_is_larger(*s, *e)  # separation longer: separation first
    assert forces.escape_is_larger(*e, *s)
    assert not forces.escape_is_larger(*s, *s)  # a tie: separation first
    # in the controller: one neighbour 1.3 m behind, an interferer ahead; the budget keeps
    # the longer force (separation here, escape with the interferer near) along its axis
    cases = (([-1.3, 0.0, 0.0], [0.0, 4.0, 0.0], "separation"),
             ([-3.0, 0.0, 0.0], [0.0, 1.6, 0.0], "escape"))  # fmt: skip
    for neighbour, interferer, longer in cases:
        rel = np.array([neighbour])
        terms = mode_forces(Mode.ACTIVE, P, rel, np.zeros((1, 3)), np.array([interferer]))
        sep, esc = terms["separation"], terms["escape"]
        assert np.linalg.norm(sep) > 0 and np.linalg.norm(esc) > 0
        assert (np.linalg.norm(esc) > np.linalg.norm(sep)) == (longer == "escape")
        total = sum(terms.values())
        first = sep if longer == "separation" else esc
        other = esc if longer == "separation" else sep
        cut = np.array(forces.separation_first(*total, *first, *other, 1.0))
        c = SwarmController(
            0, P, ControllerConfig(separation_priority=1.0, priority_first="larger")
        )
        assert np.array_equal(cut, _controller_total(c, rel, np.array([interferer])))


def _controller_total(c, rel, interferer):
    from shoal.boundary import Odometry, Perception

    perc = Perception(
        time=0.0, neighbor_ids=np.arange(1, len(rel) + 1), neighbor_positions=rel,
        neighbor_velocities=np.zeros((len(rel), 3)), interferer_positions=interferer,
    )  # fmt: skip
    return c.step(Odometry(np.zeros(3), np.zeros(3)), perc, []).force


def test_separation_priority_limits_the_controllers_total_force():
    budget = 1.5
    rel = np.array([[-1.3, 0.0, 0.0], [0.0, 9.0, 0.0]])
    from shoal.boundary import Odometry, Perception

    def total(cfg):
        c = SwarmController(0, P, cfg)
        perc = Perception(
            time=0.0, neighbor_ids=np.array([1, 2]), neighbor_positions=rel,
            neighbor_velocities=np.zeros((2, 3)), interferer_positions=np.zeros((0, 3)),
        )  # fmt: skip
        return c.step(Odometry(np.zeros(3), np.zeros(3)), perc, [])

    plain = total(ControllerConfig())
    limited = total(ControllerConfig(separation_priority=budget))
    assert np.linalg.norm(plain.force) > budget  # the case needs the budget
    assert np.linalg.norm(limited.force) == pytest.approx(budget)
    assert limited.force @ plain.terms["separation"] > 0


# -- both engines decide identically with every option; the defaults are the paper's -------

OPTIONS = [
    [],
    ["controller.separation_aggregation=sum"],
    ["controller.separation_priority=1.5"],
    ["controller.separation_braking=2.0", "controller.separation_braking_deadband=0.2"],
    ["controller.separation_aggregation=sum", "controller.separation_priority=2.0",
     "controller.separation_braking=1.0"],
    ["controller.separation_braking=3.0", "controller.separation_braking_deadband=1.0",
     "controller.separation_priority=2.0", "controller.priority_first=escape"],
    ["controller.separation_braking=3.0", "controller.separation_braking_deadband=0.2",
     "controller.separation_braking_reaction=0.4", "controller.separation_priority=2.0",
     "controller.priority_first=larger"],
    ["controller.separation_braking=3.0", "controller.separation_braking_deadband=1.0",
     "controller.separation_braking_deadband_kind=quadrature",
     "controller.separation_priority=2.0", "controller.priority_first=escape"],
]  # fmt: skip


# the combination of every option by default, each option on its own with the slow tests
@pytest.mark.parametrize(
    "options",
    [o if k == 4 else pytest.param(o, marks=pytest.mark.slow) for k, o in enumerate(OPTIONS)],
    ids=["paper", "sum", "priority", "braking", "all", "best3", "larger", "best3q"],
)
def test_every_option_is_bit_identical_between_engines(options):
    out = {}
    for engine in ("reference", "batch"):
        sc = open_flock(
            ["swarm.n=40", "duration=25", "interferers.0.outside=5", f"engine={engine}",
             *options],
        )  # fmt: skip
        out[engine] = run(sc)
    ref, bat = out["reference"], out["batch"]
    assert ref.metrics["t_e"] is not None  # the chase reached the swarm: every mode acted
    np.testing.assert_array_equal(bat.final_positions, ref.final_positions)
    for key, column in ref.timeseries.items():
        np.testing.assert_array_equal(bat.timeseries[key], column, err_msg=key)


def test_each_option_moves_the_run_and_the_defaults_are_the_paper_model():
    base = ["swarm.n=40", "duration=25", "interferers.0.outside=5"]
    paper = run(open_flock(base)).final_positions
    pinned = run(
        open_flock(
            [
                *base,
                "controller.separation_aggregation=mean",
                "controller.separation_priority=null",
            ],
        )
    ).final_positions
    np.testing.assert_array_equal(pinned, paper)
    for options in OPTIONS[1:]:
        moved = run(open_flock([*base, *options])).final_positions
        assert not np.array_equal(moved, paper), options


PAPER_SCENARIOS = ["evasion", "no-evasion", "enlarged-detection", "shock50", "shock50-planar",
                   "real-flight"]  # fmt: skip


@pytest.mark.parametrize("name", PAPER_SCENARIOS)
def test_paper_scenarios_pin_the_paper_model(name):
    sc = load_scenario(name)
    assert sc.controller.separation_aggregation == "mean"
    assert sc.controller.separation_priority is None
    assert _pinned_in_file(name)


def _pinned_in_file(name: str) -> bool:
    from shoal.sim.scenario import builtin_scenarios

    text = builtin_scenarios()[name].read_text()
    return "separation_aggregation: mean" in text and "separation_priority: null" in text


def test_paper_scenario_results_do_not_move_with_the_pins():
    # the evasion scenario as shipped (pinned) against the same with the pins dropped
    # (the defaults): the same run bit for bit
    from shoal.sim.scenario import Scenario

    sc = load_scenario("evasion", ["duration=20"])
    data = sc.model_dump(mode="json", exclude_unset=False)
    for key in ("separation_aggregation", "separation_priority"):
        data["controller"].pop(key)
    a, b = run(sc), run(Scenario.from_dict(data))
    np.testing.assert_array_equal(a.final_positions, b.final_positions)
    assert a.metrics["min_interferer_distance"] == b.metrics["min_interferer_distance"]


# -- the settled start; validation -----------------------------------------------------------


def test_the_settled_start_stays_one_group():
    sc = open_flock(["swarm.n=150", "duration=20", "interferers=[]", "record.metrics=[scale]"])
    m = run(sc).metrics
    assert m["max_groups"] == 1 and m["separated_max"] == 0
    assert m["min_agent_distance"] > 2.0  # hovering at the pair equilibrium, nobody squeezed


@pytest.mark.parametrize(
    ("override", "field"),
    [
        ("controller.separation_aggregation=max", "separation_aggregation"),
        ("controller.separation_priority=-1", "separation_priority"),
        ("controller.separation_priority=abc", "separation_priority"),
        ("controller.separation_braking=0", "separation_braking"),
        ("controller.separation_braking_deadband=-0.5", "separation_braking_deadband"),
        ("controller.priority_first=cohesion", "priority_first"),
        ("controller.separation_braking_reaction=-0.1", "separation_braking_reaction"),
        ("controller.separation_braking_deadband_kind=soft", "separation_braking_deadband_kind"),
    ],
)
def test_bad_option_values_are_one_line_naming_the_field(override, field):
    with pytest.raises(ParamsError) as err:
        open_flock([override])
    assert field in str(err.value)
    assert "\n" not in str(err.value).strip()


@pytest.mark.slow
def test_the_quadrature_deadband_moves_a_braked_run():
    base = ["swarm.n=40", "duration=25", "interferers.0.outside=5", "engine=reference",
            *OPTIONS[5]]  # fmt: skip
    subtract = run(open_flock(base)).final_positions
    quad = ["controller.separation_braking_deadband_kind=quadrature"]
    soft = run(open_flock([*base, *quad])).final_positions
    assert not np.array_equal(subtract, soft)  # the option reaches the controller


@pytest.mark.slow
def test_options_with_static_obstacles_decide_identically_on_both_engines():
    """The scale options (summed separation, braking, the acceleration budget) together with
    the static-obstacle term, which comes after the budget on both engines: the forest run's
    forces, references and positions are bit-identical."""
    over = [
        "duration=10",
        "interferers.0.outside=6.0",
        "controller.separation_aggregation=sum",
        "controller.separation_braking=3.0",
        "controller.separation_braking_deadband=1.0",
        "controller.separation_priority=2.0",
        "controller.priority_first=escape",
    ]
    for mode in ("repel", "slide"):
        _options_among_obstacles([*over, f"controller.static_obstacles_mode={mode}"])


def _options_among_obstacles(over):
    steps = {}
    for engine in ("batch", "reference"):
        sim = Simulation(load_scenario("forest", [f"engine={engine}", *over]))
        steps[engine] = [sim.step() for _ in range(100)]
    rows = 0
    for b, r in zip(steps["batch"], steps["reference"], strict=True):
        rows += len(b.observations.obstacle_rel)
        assert np.array_equal(b.decision.forces, r.decision.forces), b.time
        assert np.array_equal(b.decision.desired_positions, r.decision.desired_positions)
        assert np.array_equal(b.positions, r.positions) and np.array_equal(b.modes, r.modes)
    assert rows > 0


# -- the named presets ------------------------------------------------------------------------

SAFE_SCENARIOS = ["open-flock", "open-flock-3d", "forest", "faults", "hostile-neighbour"]


def test_the_paper_preset_is_the_default_model_and_scale_is_best3():
    from shoal.onboard.controller import PRESETS

    paper = ControllerConfig(preset="paper").model_dump()
    default = ControllerConfig().model_dump()
    assert paper == default  # the paper's model is the default, preset and all
    scale = ControllerConfig(preset="scale")
    assert (scale.separation_braking, scale.separation_braking_deadband) == (3.0, 1.0)
    assert (scale.separation_priority, scale.priority_first) == (2.0, "escape")
    assert set(PRESETS["paper"]) == set(PRESETS["scale"])  # each preset sets the same fields
    for key, value in PRESETS["scale"].items():
        assert getattr(scale, key) == value, key
    both = ControllerConfig(preset="scale-barrier")
    assert set(PRESETS["scale-barrier"]) == set(PRESETS["paper"])
    for key, value in PRESETS["scale"].items():  # scale, and the barrier filter on top
        if not key.startswith("barrier"):
            assert getattr(both, key) == value, key
    assert (both.barrier, both.barrier_deadband, both.barrier_gate) == (1.0, 1.0, 4.0)


def test_a_field_given_beside_a_preset_wins():
    cfg = ControllerConfig(preset="scale", separation_braking=2.0)
    assert cfg.separation_braking == 2.0 and cfg.separation_priority == 2.0
    sc = load_scenario("open-flock", ["controller.preset=paper"])
    assert sc.controller.separation_braking is None and sc.controller.separation_priority is None
    sc = load_scenario("evasion", ["controller.preset=scale"])
    assert sc.controller.separation_braking == 3.0


def test_a_bad_preset_is_one_line_naming_the_field_and_the_presets():
    with pytest.raises(ParamsError) as err:
        load_scenario("open-flock", ["controller.preset=fast"])
    text = str(err.value)
    assert "controller.preset" in text and "'paper', 'scale' or 'scale-barrier'" in text
    assert "\n" not in text.strip()


@pytest.mark.parametrize("name", PAPER_SCENARIOS)
def test_paper_scenarios_pin_the_paper_preset(name):
    from shoal.sim.scenario import builtin_scenarios

    assert load_scenario(name).controller.preset == "paper"
    assert "preset: paper" in builtin_scenarios()[name].read_text()


@pytest.mark.parametrize("name", SAFE_SCENARIOS)
def test_the_other_scenarios_ship_the_scale_preset_and_uvdar(name):
    sc = load_scenario(name)
    # open-flock: scale and the barrier filter (docs/evasion-at-scale.md, "A safety filter")
    assert sc.controller.preset == ("scale-barrier" if name == "open-flock" else "scale")
    assert (sc.controller.barrier is not None) == (name == "open-flock")
    assert sc.controller.separation_braking == 3.0
    assert sc.sensing.neighbors.uvdar is not None and sc.sensing.interferers.uvdar is not None


def test_the_paper_preset_on_open_flock_is_the_paper_model_bit_for_bit():
    base = [*PAPER_IDEAL[1:], "swarm.n=30", "duration=12", "interferers.0.outside=5"]
    preset = run(load_scenario("open-flock", ["controller.preset=paper", *base]))
    pinned = run(
        load_scenario(
            "open-flock",
            [*base, "controller.preset=scale", *(f"controller.{k}={'null' if v is None else v}"
                                                 for k, v in _paper_fields().items())],
        )
    )  # fmt: skip
    shipped = run(load_scenario("open-flock", base))  # the scale preset
    np.testing.assert_array_equal(preset.final_positions, pinned.final_positions)
    assert not np.array_equal(preset.final_positions, shipped.final_positions)


def _paper_fields():
    from shoal.onboard.controller import PRESETS

    return PRESETS["paper"]
