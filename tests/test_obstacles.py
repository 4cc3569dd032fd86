"""Static obstacles (shoal.world.obstacles, shoal.world.sensors.obstacles): the closest points of
each kind and of the ground, the forest generator, the static-obstacle separation term on both
engines, the contact metric, the interferers' avoidance and the validation of the scenario
fields."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
import yaml

from shoal.boundary import Mode, Observations
from shoal.onboard import controller
from shoal.onboard.params import ParamsError, SwarmParams
from shoal.sim.scenario import Scenario, load_scenario
from shoal.sim.simulate import Simulation, run
from shoal.world.interferers import Interferers
from shoal.world.obstacles import ForestConfig, ObstacleWorld, forest_poles

# -- the closest points ------------------------------------------------------------------------


def _world(obstacles, ground=None, forest=None, seed=0):
    doc = {"obstacles": obstacles}
    if forest is not None:
        doc["forest"] = forest
    sc = Scenario.model_validate(
        {"swarm": {"positions": [[0.0, 0.0, 3.0]]}, "world": doc, "dimensions": 3}
    )
    w = sc.world
    return ObstacleWorld.build(list(w.obstacles), w.forest, ground, np.random.default_rng(seed))


def _closest(world, points, radius=50.0):
    owner, obstacle, rel = world.closest(np.asarray(points, dtype=float), radius)
    return owner, obstacle, rel


def test_cylinder_closest_points():
    w = _world([{"kind": "cylinder", "center": [0.0, 0.0], "radius": 1.0, "height": 2.0}])
    pts = [[3.0, 0.0, 1.0], [0.0, 0.0, 5.0], [2.0, 0.0, -1.0], [0.0, 4.0, 1.5], [0.5, 0, 1]]
    owner, obstacle, rel = _closest(w, pts)
    assert list(owner) == [0, 1, 2, 3, 4] and list(obstacle) == [0] * 5
    want = [[-2.0, 0, 0], [0, 0, -3.0], [-1.0, 0, 1.0], [0, -3.0, 0], [0, 0, 0]]  # last: inside
    np.testing.assert_allclose(rel, want, atol=1e-12)


def test_box_closest_points_follow_its_yaw():
    # 2 m along its own x, 4 m along its own y, turned a quarter: 4 m along world x
    box = {"kind": "box", "center": [0.0, 0.0, 1.0], "size": [2.0, 4.0, 2.0], "yaw": math.pi / 2}
    w = _world([box])
    pts = [[5.0, 0.0, 1.0], [0.0, 3.0, 1.0], [3.0, 2.0, 4.0], [1.0, 0.5, 1.0]]
    _, _, rel = _closest(w, pts)
    want = [[-3.0, 0, 0], [0, -2.0, 0], [-1.0, -1.0, -2.0], [0, 0, 0]]
    np.testing.assert_allclose(rel, want, atol=1e-12)


def test_wall_closest_points():
    wall = {"kind": "wall", "start": [0.0, 0.0], "end": [4.0, 0.0], "thickness": 0.2,
            "height": 3.0}  # fmt: skip
    w = _world([wall])
    pts = [[2.0, 2.0, 1.0], [6.0, 0.0, 1.0], [2.0, 0.0, 5.0], [-1.0, -1.0, 1.0]]
    _, _, rel = _closest(w, pts)
    want = [[0, -1.9, 0], [-2.0, 0, 0], [0, 0, -2.0], [1.0, 0.9, 0]]
    np.testing.assert_allclose(rel, want, atol=1e-12)


def test_ground_is_the_point_straight_below_within_range():
    w = ObstacleWorld(np.zeros((0, 5)), np.zeros((0, 7)), ground=0.5)
    owner, obstacle, rel = _closest(w, [[1.0, 2.0, 3.0], [0.0, 0.0, 10.0]], radius=4.0)
    assert list(owner) == [0] and list(obstacle) == [0]  # the ground's id: after the others
    np.testing.assert_array_equal(rel, [[0.0, 0.0, -2.5]])


def test_closest_points_match_a_brute_force_search():
    rng = np.random.default_rng(3)
    cyl = [{"kind": "cylinder", "center": list(rng.uniform(-20, 20, 2)),
            "radius": float(rng.uniform(0.1, 2.0))} for _ in range(60)]  # fmt: skip
    boxes = [{"kind": "box", "center": [*rng.uniform(-20, 20, 2), 2.0],
              "size": list(rng.uniform(0.5, 6.0, 3)), "yaw": float(rng.uniform(-3, 3))}
             for _ in range(20)]  # fmt: skip
    w = _world(cyl + boxes, ground=0.0)
    pts = np.column_stack([rng.uniform(-25, 25, (300, 2)), rng.uniform(0, 5, 300)])
    radius = 4.0
    owner, obstacle, rel = w.closest(pts, radius)
    want = []
    for a, p in enumerate(pts):
        for j in range(w.count):
            q = w._cylinder_points(p[None], np.array([j]))[0] if j < 60 else None
            if j >= 60 and j < 80:
                q = w._box_points(p[None], np.array([j - 60]))[0]
            if j == 80:
                q = np.array([p[0], p[1], 0.0])
            if np.linalg.norm(q - p) <= radius:
                want.append((a, j, *(q - p)))
    got = [(a, j, *r) for a, j, r in zip(owner, obstacle, rel, strict=True)]
    assert len(got) == len(want) > 100
    np.testing.assert_allclose(np.array(got), np.array(want), atol=1e-12)


# -- the forest --------------------------------------------------------------------------------

FOREST = {"region": [-10.0, -10.0, 10.0, 10.0], "count": 30, "radius": [0.2, 0.4],
          "min_gap": 1.5, "clear": [{"center": [0.0, 0.0], "radius": 3.0}]}  # fmt: skip


def test_forest_is_deterministic_per_seed_and_keeps_its_gaps():
    cfg = ForestConfig.model_validate(FOREST)
    a = forest_poles(cfg, np.random.default_rng(5))
    b = forest_poles(cfg, np.random.default_rng(5))
    c = forest_poles(cfg, np.random.default_rng(6))
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    for poles in (a, c):
        assert len(poles) == 30
        x, y, r = poles.T
        assert np.all((x >= -10) & (x <= 10) & (y >= -10) & (y <= 10))
        assert np.all((r >= 0.2) & (r <= 0.4))
        assert np.all(np.hypot(x, y) >= 3.0 + r)  # out of the clear disc
        gap = np.hypot(x[:, None] - x, y[:, None] - y) - r[:, None] - r
        np.fill_diagonal(gap, np.inf)
        assert gap.min() >= 1.5


def test_forest_that_does_not_fit_is_named():
    cfg = ForestConfig.model_validate({**FOREST, "count": 500})
    with pytest.raises(ValueError, match=r"world\.forest: only \d+ of 500 poles"):
        forest_poles(cfg, np.random.default_rng(0))


def _scenario(engine="batch", **world):
    sc = load_scenario("forest", [f"engine={engine}", "duration=6"])
    doc = sc.model_dump(mode="json")
    doc["world"] = {**doc["world"], **world}
    return Scenario.model_validate(doc)


def test_the_forest_draws_from_its_own_stream():
    """A forest out of every sensor's range changes no draw of the run: the same tables."""
    far = {"forest": {**FOREST, "region": [500.0, 500.0, 520.0, 520.0], "clear": []}}
    near = Simulation(_scenario(**far))
    none = Simulation(_scenario(forest=None))
    assert len(near.obstacle_world.cylinders) == 30 and none.obstacle_world.count == 0
    for _ in range(40):
        a, b = near.step(), none.step()
        assert np.array_equal(a.positions, b.positions) and np.array_equal(a.modes, b.modes)
        assert len(a.observations.obstacle_rel) == len(b.observations.obstacle_rel) == 0
    # the same seed draws the same forest; another seed another
    again = Simulation(_scenario(**far))
    np.testing.assert_array_equal(again.obstacle_world.cylinders, near.obstacle_world.cylinders)
    other = Simulation(Scenario.model_validate({**_scenario(**far).model_dump(), "seed": 1}))
    assert not np.array_equal(other.obstacle_world.cylinders, near.obstacle_world.cylinders)


# -- sensing -----------------------------------------------------------------------------------


def test_the_perception_carries_the_closest_points_in_range_with_their_errors():
    sc = load_scenario("forest", ["duration=1", "sensing.obstacles.noise.sigma=0.05"])
    sim = Simulation(sc)
    obs, _ = sim.sense()
    owner, _, true_rel = sim.obstacle_world.closest(sim.state.position, 6.0)
    np.testing.assert_array_equal(obs.obstacle_owner, owner)
    err = obs.obstacle_rel - true_rel
    assert len(err) > 5 and 0 < np.abs(err[:, :2]).max() < 0.5
    assert np.all(err[:, 2] == 0.0)  # a 2-D run: the errors stay horizontal
    per = obs.perceptions()
    for j, p in enumerate(per):
        np.testing.assert_array_equal(p.obstacle_positions, obs.obstacle_rel[owner == j])


def test_the_ground_is_sensed_in_3d():
    sc = Scenario.model_validate({
        "dimensions": 3, "duration": 1.0, "swarm": {"positions": [[0, 0, 1.0], [3, 0, 9.0]]},
        "world": {"ground": 0.0}, "sensing": {"obstacles": {"range": 5.0}},
    })  # fmt: skip
    obs, _ = Simulation(sc).sense()
    np.testing.assert_array_equal(obs.obstacle_owner, [0])
    np.testing.assert_array_equal(obs.obstacle_rel, [[0.0, 0.0, -1.0]])


def test_no_obstacles_no_obstacle_rows():
    sim = Simulation(load_scenario("evasion", ["duration=1"]))
    assert sim.obstacle_world is None and sim.obstacle_sensing is None
    obs, _ = sim.sense()
    assert obs.obstacle_rel is None and obs.obstacle_owner is None


# -- the force ---------------------------------------------------------------------------------


@pytest.mark.parametrize("mode", list(Mode))
def test_the_static_obstacle_term_pushes_away_in_every_mode(mode):
    params = SwarmParams()
    sep = controller.STATIC_OBSTACLE_SEPARATION
    empty = np.zeros((0, 3))
    point = np.array([[1.5, 0.5, 0.0]])
    terms = controller.mode_forces(mode, params, empty, empty, empty, None, None, point, sep)
    push = terms["static_obstacles"]
    assert push @ point[0] < 0 and np.allclose(np.cross(push, point[0]), 0)
    without = controller.mode_forces(mode, params, empty, empty, empty)
    assert "static_obstacles" not in without


@pytest.mark.parametrize(
    "term",
    ["repel", *(pytest.param(t, marks=pytest.mark.slow) for t in ("slide", "slide-unbraked"))],
)
def test_both_engines_decide_identically_with_obstacles(term):
    """A small swarm among poles, a box, a wall, and the ground in 3-D, chased so that every
    mode meets obstacles: the step records and the run's tables are bit-identical on both
    engines, with either mode of the term (and the sensor reporting the way out of an
    obstacle)."""
    obstacles = [
        {"kind": "cylinder", "center": [4.0, 1.0], "radius": 0.3},
        {"kind": "box", "center": [-3.0, 4.0, 3.0], "size": [1.0, 2.0, 2.0], "yaw": 0.4},
        {"kind": "wall", "start": [-6.0, -4.0], "end": [6.0, -4.0], "height": 10.0},
    ]
    recs = {}
    for engine in ("batch", "reference"):
        over = [
            "duration=14",
            "dimensions=3",
            "world.ground=0.0",
            "sensing.obstacles.noise.sigma=0.02",
            "interferers.0.outside=6.0",
            f"controller.static_obstacles_mode={term.split('-')[0]}",
            "sensing.obstacles.inside=out",
        ]
        if term == "slide-unbraked":
            over.append("controller.static_obstacles_braking=null")
        sc = load_scenario("forest", [f"engine={engine}", *over])
        doc = sc.model_dump(mode="json")
        doc["world"]["obstacles"] = obstacles
        sim = Simulation(Scenario.model_validate(doc))
        recs[engine] = (sim, [sim.step() for _ in range(140)])
    (bs, br), (rs, rr) = recs["batch"], recs["reference"]
    rows, modes = 0, set()
    for b, r in zip(br, rr, strict=True):
        o = b.observations
        rows += len(o.obstacle_rel)
        modes |= set(b.modes[o.obstacle_owner].tolist())
        assert np.array_equal(b.decision.forces, r.decision.forces), b.time
        assert np.array_equal(b.decision.desired_positions, r.decision.desired_positions)
        assert np.array_equal(b.positions, r.positions) and np.array_equal(b.modes, r.modes)
    assert rows > 100 and modes == {Mode.NORMAL, Mode.ACTIVE, Mode.PASSIVE}
    bt, rt = bs.recorder.timeseries(), rs.recorder.timeseries()
    assert bt.keys() == rt.keys()
    for name in bt:
        assert np.array_equal(bt[name], rt[name], equal_nan=True), name
    assert bs.obstacle_contacts.summary() == rs.obstacle_contacts.summary()
    # the term acts: without it the same run differs
    sc = load_scenario("forest", ["duration=8", "controller.static_obstacles=null"])
    off = Simulation(sc)
    on = Simulation(load_scenario("forest", ["duration=8"]))
    diff = False
    for _ in range(80):
        diff |= not np.array_equal(off.step().positions, on.step().positions)
    assert diff


# -- collisions --------------------------------------------------------------------------------


def _lone_agent(static=True, start=(0.0, 0.0, 3.0)):
    """One agent flying at 2 m/s towards a pole 6 m ahead (the ideal vehicle keeps its
    velocity while no force acts)."""
    doc = {
        "duration": 8.0,
        "swarm": {"positions": [list(start)], "velocities": [[2.0, 0.0, 0.0]],
                  "vehicle": {"model": "ideal"}},
        "world": {"obstacles": [{"kind": "cylinder", "center": [6.0, 0.1], "radius": 0.3}]},
    }  # fmt: skip
    if not static:
        doc["controller"] = {"static_obstacles": None}
    return run(Scenario.model_validate(doc)).metrics


def test_a_collision_is_counted_without_the_separation_set_and_avoided_with_it():
    off = _lone_agent(static=False)
    assert off["obstacle_collisions"] == 1 and off["obstacle_contact_agents"] == 1
    assert off["obstacle_clearance_min"] < -0.25  # right through the pole
    on = _lone_agent()
    assert on["obstacle_collisions"] == 0 and on["obstacle_clearance_min"] > 0.0
    assert len(on["obstacle_clearance_per_agent"]) == 1


def test_an_agent_starting_inside_a_pole_is_one_collision():
    m = _lone_agent(static=False, start=(6.0, 0.0, 3.0))
    assert m["obstacle_collisions"] == 1  # touching from the first step: one onset


# -- interferers -------------------------------------------------------------------------------


def _interferer_path(avoid):
    world = ObstacleWorld(np.array([[0.0, 0.0, 0.5, 0.0, np.inf]]), np.zeros((0, 7)))
    cfg = {"strategy": "pursue_nearest", "start": [-10.0, 0.05, 3.0], "speed_ratio": 1.0}
    intr = Interferers([cfg], 2.0, 2.0, np.zeros(3), avoid_obstacles=avoid)
    intr.obstacles = world
    target = np.array([[10.0, 0.0, 3.0]])
    closest = np.inf
    for _ in range(150):
        intr.command(0.0, target)
        intr.advance(0.01, 10)
        p = intr.state.position[0]
        closest = min(closest, float(np.hypot(p[0], p[1])))
    return closest, intr.state.position[0]


def test_an_avoiding_interferer_goes_around_a_pole_and_another_flies_through():
    through, end_through = _interferer_path(False)
    around, end_around = _interferer_path(True)
    assert through < 0.5  # inside the pole
    assert around > 0.5 + 0.3  # clear of it
    assert end_around[0] > 5.0 and end_through[0] > 5.0  # both got past


def test_the_forest_interferer_avoids_the_poles():
    assert Simulation(load_scenario("forest", ["duration=1"])).interferers.avoid_obstacles
    assert not Simulation(load_scenario("evasion", ["duration=1"])).interferers.avoid_obstacles


# -- validation --------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("world", "message"),
    [
        (
            {"obstacles": [{"kind": "cylinder", "center": [0, 0], "radius": -1}]},
            "bad.yaml: world.obstacles.0.radius = -1: Input should be greater than 0",
        ),
        (
            {"obstacles": [{"kind": "wall", "start": [1, 1], "end": [1, 1]}]},
            "the wall's end must differ from its start",
        ),
        (
            {"obstacles": [{"kind": "box", "center": [0, 0, 0], "size": [1, 0, 1]}]},
            "bad.yaml: world.obstacles.0.size.1 = 0: Input should be greater than 0",
        ),
        ({"obstacles": [{"kind": "tree", "center": [0, 0]}]}, "world.obstacles.0"),
        ({"forest": {**FOREST, "region": [5, 0, 1, 1]}}, "world.forest"),
        ({"forest": {**FOREST, "density": 0.1}}, "exactly one of count, density"),
        ({"forest": {**FOREST, "radius": [0.5, 0.2]}}, "min <= max"),
    ],
)
def test_bad_obstacles_are_named_in_one_line(world, message, tmp_path):
    doc = load_scenario("forest").model_dump(mode="json")
    doc["world"] = world
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(doc))
    with pytest.raises(ParamsError, match=re.escape(message)) as err:
        load_scenario(path)
    assert "\n" not in str(err.value)


def test_a_bad_obstacle_sensor_is_named():
    with pytest.raises(ParamsError, match=r"sensing\.obstacles\.range") as err:
        load_scenario("forest", ["sensing.obstacles.range=-1"])
    assert "\n" not in str(err.value)


def test_observations_without_obstacles_split_as_before():
    obs = Observations.empty(0.0, 2)
    assert all(p.obstacle_positions is None for p in obs.perceptions())


# -- the slide mode and the way out ------------------------------------------------------------


def _head_on(mode, velocity, braking=None, point=(1.5, 0.0, 0.0)):
    """An Active agent escaping along +x (an interferer 4 m behind it) towards a pole whose
    closest point is ``point`` ahead: the terms of mode_forces with the term's ``mode``."""
    params = SwarmParams()
    empty = np.zeros((0, 3))
    return controller.mode_forces(
        Mode.ACTIVE, params, empty, empty, np.array([[-4.0, 0.0, 0.0]]), None, None,
        np.array([point]), controller.STATIC_OBSTACLE_SEPARATION, static_mode=mode,
        own_velocity=np.asarray(velocity, dtype=float), static_braking=braking,
    )  # fmt: skip


def test_slide_turns_a_head_on_escape_around_the_pole_and_repel_does_not():
    repel = _head_on("repel", [1.0, 0.0, 0.0])
    slide = _head_on("slide", [1.0, 0.0, 0.0])
    escape = repel["escape"]
    assert escape[0] > 1.0 and escape[1] == 0.0  # the intended motion: straight at the pole
    assert repel["static_obstacles"][0] < 0 and repel["static_obstacles"][1] == 0.0  # no way
    np.testing.assert_array_equal(slide["escape"], escape)
    push = slide["static_obstacles"]
    kappa = -repel["static_obstacles"][0]  # flying straight at it: the full push
    # the escape's part into the pole is turned to the left, at its strength, plus the push
    np.testing.assert_allclose(push, [-escape[0] - kappa, escape[0], 0.0], rtol=1e-12)
    total = sum(slide.values())
    assert total[1] > 1.0 and total[0] < 0  # the agent goes round the pole, braking


def test_slide_pushes_only_against_the_approach_and_earlier_when_faster():
    passing = _head_on("slide", [0.0, 1.0, 0.0])["static_obstacles"]  # tangential: no push
    escape = _head_on("slide", [0.0, 1.0, 0.0])["escape"][0]
    np.testing.assert_allclose(passing, [-escape, escape, 0.0], rtol=1e-12)
    # 3 m from the closest point: the default set's outer branch; at 2 m/s with 1 m/s^2 of
    # braking the pole counts as 1 m nearer (the steep branch), at 0.5 m/s hardly
    far = (3.0, 0.0, 0.0)
    slow = _head_on("slide", [0.5, 0.0, 0.0], 1.0, far)["static_obstacles"][0]
    fast = _head_on("slide", [2.0, 0.0, 0.0], 1.0, far)["static_obstacles"][0]
    plain = _head_on("slide", [2.0, 0.0, 0.0], None, far)["static_obstacles"][0]
    assert fast < slow < plain < 0 and fast < 5 * plain


def test_the_sensor_reports_the_way_out_of_an_obstacle():
    w = _world([
        {"kind": "cylinder", "center": [0.0, 0.0], "radius": 1.0, "height": 2.0},
        {"kind": "box", "center": [10.0, 0.0, 1.0], "size": [2.0, 4.0, 2.0], "yaw": math.pi / 2},
    ], ground=0.0)  # fmt: skip
    pts = [[0.6, 0.0, 1.0], [0.0, 0.1, 1.9], [0.0, 0.0, 1.0], [10.0, 0.5, 1.0], [20, 0, -0.5]]
    owner, obstacle, zero = w.closest(np.array(pts), 3.0)
    _, _, out = w.closest(np.array(pts), 3.0, inside="out")
    inside = [(0, 0), (1, 0), (2, 0), (3, 1)]  # (point, obstacle) pairs inside a solid
    keys = list(zip(owner.tolist(), obstacle.tolist(), strict=True))
    for pair in inside:
        np.testing.assert_array_equal(zero[keys.index(pair)], 0.0)
    want = {
        (0, 0): [-0.4, 0, 0],  # 0.4 m in from the side: minus the way out (+x)
        (1, 0): [0, 0, -0.1],  # 0.1 m under the top
        (2, 0): [-1.0, 0, 0],  # on the axis: out along +x
        (3, 1): [0, -0.5, 0],  # the box turned a quarter: 0.5 m in from its +y face
        (4, 2): [0, 0, -0.5],  # under the ground: out is up
    }
    for pair, rel in want.items():
        np.testing.assert_allclose(out[keys.index(pair)], rel, atol=1e-12)
    outside = [k for k, pair in enumerate(keys) if pair not in want]
    np.testing.assert_array_equal(out[outside], zero[outside])  # the others as they were
    assert zero[keys.index((4, 2))][2] == 0.5  # (the ground, the "zero" way: the plane above)


@pytest.mark.parametrize("engine", ["batch", "reference"])
@pytest.mark.parametrize("term", ["repel", "slide"])
def test_an_agent_inside_a_pole_is_pushed_out_when_the_sensor_reports_the_way(term, engine):
    def final_gap(inside):
        doc = {
            "engine": engine,
            "duration": 3.0,
            "swarm": {"positions": [[6.0, 0.0, 3.0]], "vehicle": {"model": "ideal"}},
            "world": {"obstacles": [{"kind": "cylinder", "center": [6.0, 0.1], "radius": 0.3}]},
            "sensing": {"obstacles": {"inside": inside}},
            "controller": {"static_obstacles_mode": term},
        }  # fmt: skip
        sim = Simulation(Scenario.model_validate(doc))
        for _ in range(30):
            sim.step()
        p = sim.state.position[0]
        return float(np.hypot(p[0] - 6.0, p[1] - 0.1)) - 0.3

    assert final_gap("zero") < 0  # senses nothing it can use: stays inside
    assert final_gap("out") > 0.3  # pushed out, clear of the pole by more than its body


@pytest.mark.parametrize(
    ("override", "field"),
    [
        ("controller.static_obstacles_mode=push", "controller.static_obstacles_mode"),
        ("controller.static_obstacles_braking=-1", "controller.static_obstacles_braking"),
        ("sensing.obstacles.inside=maybe", "sensing.obstacles.inside"),
    ],
)
def test_bad_slide_and_inside_options_are_named(override, field):
    with pytest.raises(ParamsError, match=re.escape(field)) as err:
        load_scenario("forest", [override])
    assert "\n" not in str(err.value)
    with pytest.raises(ValueError, match="inside = 'deep'"):
        ObstacleWorld(np.zeros((0, 5)), np.zeros((0, 7))).closest(np.zeros((1, 3)), 1.0, "deep")


# -- the run folder's obstacles, drawn ----------------------------------------------------------


def test_the_run_folder_keeps_the_obstacles_and_the_figures_draw_them(tmp_path):
    """``obstacles.json`` holds the world's obstacles as the run had them (the forest's poles
    drawn from the seed, a box with yaw, a wall): read back, they equal the simulation's; the
    animation paints a pole's centre in the obstacle colour."""
    from shoal.view.animate import OBSTACLE_RGB, render_frames
    from shoal.view.plots import load_run

    sc = load_scenario("forest", ["duration=1", "seed=4"])
    doc = sc.model_dump(mode="json")
    doc["world"]["obstacles"] = [
        {"kind": "box", "center": [-3.0, 4.0, 3.0], "size": [1.0, 2.0, 2.0], "yaw": 0.4},
        {"kind": "wall", "start": [-6.0, -4.0], "end": [6.0, -4.0], "height": 10.0},
    ]
    sc = Scenario.model_validate(doc)
    run(sc, out_dir=tmp_path / "r")
    world = Simulation(sc).obstacle_world
    loaded = load_run(tmp_path / "r")["obstacles"]
    assert len(loaded.cylinders) == 80 and len(loaded.boxes) == 2
    np.testing.assert_array_equal(loaded.cylinders, world.cylinders)
    np.testing.assert_array_equal(loaded.boxes, world.boxes)
    corners = loaded.box_corners()[1]  # the wall: 12 m along x, 0.2 m thick
    assert np.allclose(sorted(corners[:, 0]), [-6, -6, 6, 6])
    assert np.allclose(sorted(corners[:, 1]), [-4.1, -4.1, -3.9, -3.9])
    renderer, _, _ = render_frames(
        load_run(tmp_path / "r"), fps=10, speed=1, t_from=None, t_to=None, width=800,
        style="points", trail=0.0, title="forest", body_radius=0.3, focus=20.0,
    )  # fmt: skip
    view = renderer.views[0]
    poles = loaded.cylinders[:, :2]
    col, row = view.pixels(np.column_stack([poles, np.zeros(len(poles))]))
    seen = view.inside(col, row)
    assert seen.sum() >= 1  # the view follows the swarm in its clearing
    assert np.all(renderer.background[row[seen], col[seen]] == OBSTACLE_RGB)
    (c,), (r,) = view.pixels(np.array([[0.0, -4.0, 0.0]]))  # the wall's middle
    assert view.inside(np.array([c]), np.array([r]))[0]
    assert np.all(renderer.background[r, c] == OBSTACLE_RGB)
    (c,), (r,) = view.pixels(np.array([[0.0, 0.0, 0.0]]))  # the clearing: no obstacle
    assert not np.all(renderer.background[r, c] == OBSTACLE_RGB)
    without = tmp_path / "plain"
    run(load_scenario("evasion", ["duration=1"]), out_dir=without)
    assert not (without / "obstacles.json").exists() and load_run(without)["obstacles"] is None


def test_validate_refuses_a_forest_whose_poles_do_not_fit():
    """``shoal validate`` draws the forest as a run would: too many poles for the region is
    one line naming world.forest and exit 2; the shipped forest is ok."""
    from typer.testing import CliRunner

    from shoal.cli import app

    runner = CliRunner()
    res = runner.invoke(app, ["validate", "forest", "--set", "world.forest.count=2000", "-q"])
    assert res.exit_code == 2
    assert "world.forest: only" in res.output and "of 2000 poles fit" in res.output
    assert "Traceback" not in res.output
    ok = runner.invoke(app, ["validate", "forest", "-q"])
    assert ok.exit_code == 0 and "ok" in ok.output


def test_replica_obstacles_answer_each_replica_with_its_own_world():
    """Three replicas' worlds (their own forests, a box and a wall, the ground): every
    replica's rows get, bit for bit, what their own world's closest points and clearance
    are, with the obstacle ids of that world, and no pair joins two replicas."""
    from shoal.world.obstacles import ReplicaObstacles

    fixed = [
        {"kind": "box", "center": [2.0, 1.0, 1.0], "size": [1.0, 2.0, 2.0], "yaw": 0.4},
        {"kind": "wall", "start": [-3.0, -2.0], "end": [-3.0, 2.0], "height": 3.0},
    ]
    forest = {"region": [-6.0, -6.0, 6.0, 6.0], "count": 12, "min_gap": 0.5}
    worlds = [_world(fixed, ground=0.0, forest=forest, seed=s) for s in (0, 1, 2)]
    n = 40
    points = np.random.default_rng(5).uniform([-7, -7, -1], [7, 7, 4], (3 * n, 3))
    joined = ReplicaObstacles(worlds, n)
    for inside in ("zero", "out"):
        owner, obstacle, rel = joined.closest(points, 2.5, inside)
        assert np.all(np.diff(owner) >= 0)
        for r, w in enumerate(worlds):
            o, ob, re_ = w.closest(points[r * n : (r + 1) * n], 2.5, inside)
            mine = (owner >= r * n) & (owner < (r + 1) * n)
            np.testing.assert_array_equal(owner[mine] - r * n, o)
            np.testing.assert_array_equal(obstacle[mine], ob)
            np.testing.assert_array_equal(rel[mine], re_)
            assert len(o) > 0
    near = joined.clearance(points, 2.5)[0]
    for r, w in enumerate(worlds):
        np.testing.assert_array_equal(
            near[r * n : (r + 1) * n], w.clearance(points[r * n : (r + 1) * n], 2.5)[0]
        )
