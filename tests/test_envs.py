"""shoal.studies.envs: the Gymnasium and PettingZoo APIs, seeding, the seam, policies as
controllers."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("gymnasium")
pytest.importorskip("pettingzoo")

from gymnasium.utils.env_checker import check_env
from pettingzoo.test import parallel_api_test

from shoal.onboard.params import ParamsError
from shoal.sim.scenario import load_scenario
from shoal.studies.envs import (
    InterfererEnv,
    InterfererVectorEnv,
    LinearPolicy,
    SwarmParallelEnv,
    nearest_view,
    policy_controller,
)

SHORT = ["duration=4", "radio.drop_probability=0.2"]
NEAR = ('interferers.0={"strategy": "pursue_nearest", "frame": "swarm", "start": [-6.0, 1.0, '
        '0.0], "speed_ratio": 0.9}')  # fmt: skip


@pytest.mark.filterwarnings("ignore:.*infinity")
def test_interferer_env_passes_the_gymnasium_checker():
    check_env(InterfererEnv("evasion", SHORT), skip_render_check=True)


def _episode(env, seed, actions):
    obs, info = env.reset(seed=seed)
    out = [obs]
    for a in actions:
        obs, _, term, trunc, info = env.step(a)
        out.append(obs)
        if term or trunc:
            break
    return np.array(out), info


def test_seeding_and_the_return_is_the_closest_approach_drop():
    env = InterfererEnv("evasion", SHORT)
    acts = [np.array([1.0, 0.2], np.float32)] * 50
    a, _ = _episode(env, 7, acts)
    b, _ = _episode(env, 7, acts)
    assert np.array_equal(a, b)  # same seed, same episode
    c, _ = _episode(env, 8, acts)
    assert not np.array_equal(a, c)  # another seed, other sensor draws
    obs, info = env.reset(seed=3)
    start = info["closest"]
    total, speeds = 0.0, []
    while True:  # fly at the nearest agent
        rel = obs[0:2]
        obs, r, term, trunc, info = env.step((rel / np.linalg.norm(rel)).astype(np.float32))
        total += r
        speeds.append(np.linalg.norm(obs[-3:]))
        if term or trunc:
            break
    assert trunc and not term and info["time"] == pytest.approx(4.0)
    assert total == pytest.approx(start - info["min_closest"])
    assert max(speeds) <= 0.9 * 2.0 + 1e-6  # the learner's speed bound (0.9 x the swarm's)
    assert info["min_closest"] < start - 5.0  # it did close in
    with pytest.raises(RuntimeError, match="call reset"):
        env.step(np.zeros(2, np.float32))


def test_a_capture_ends_the_episode():
    env = InterfererEnv("evasion", ["duration=20", "controller.evasion=false", NEAR])
    obs, _ = env.reset(seed=0)
    for _ in range(200):
        rel = obs[0:2]
        obs, _, term, trunc, info = env.step((rel / np.linalg.norm(rel)).astype(np.float32))
        if term or trunc:
            break
    assert term and not trunc and info["closest"] < 1.0


def test_nearest_view_sorts_pads_and_truncates():
    pos = np.array([[[5.0, 0, 0], [1.0, 0, 0], [3.0, 0, 0]]])
    vel = np.array([[[0.0, 1, 0], [0.0, 2, 0], [0.0, 3, 0]]])
    own_p, own_v = np.zeros((1, 3)), np.array([[0.0, 1.0, 0.0]])
    v = nearest_view(pos, vel, own_p, own_v, 4).reshape(-1)
    rows = v[:28].reshape(4, 7)
    assert rows[:, 0].tolist() == [1.0, 3.0, 5.0, 0.0] and rows[:, 6].tolist() == [1, 1, 1, 0]
    assert rows[:3, 4].tolist() == [1.0, 2.0, 0.0]  # velocities relative to the learner's
    assert v[28:].tolist() == [0.0, 1.0, 0.0]
    assert nearest_view(pos, vel, own_p, own_v, 2).shape == (1, 17)


def test_vector_env_replicas_equal_single_simulations():
    acts = np.tile(np.array([[1.0, 0.0], [0.0, -1.0], [-0.5, 0.5]], np.float32), (1, 1))
    fast = InterfererVectorEnv(3, "evasion", SHORT, backend="ensemble")
    loop = InterfererVectorEnv(3, "evasion", SHORT, backend="loop")
    of, inf_f = fast.reset(seed=11)
    ol, inf_l = loop.reset(seed=11)
    assert np.array_equal(inf_f["seed"], inf_l["seed"]) and np.array_equal(of, ol)
    for _ in range(25):
        of, rf, tf, _, _ = fast.step(acts)
        ol, rl, tl, _, _ = loop.step(acts)
        assert np.array_equal(of, ol) and np.array_equal(rf, rl) and np.array_equal(tf, tl)
    # and each replica is the single environment with its episode's seed
    single = InterfererEnv("evasion", SHORT)
    obs, info = single.reset(options={"scenario_seed": int(inf_f["seed"][1])})
    assert info["seed"] == inf_f["seed"][1]
    for _ in range(25):
        obs, *_ = single.step(acts[1])
    assert np.array_equal(obs, of[1])
    with pytest.raises(ParamsError, match="reset together"):
        fast.reset(options={"reset_mask": np.array([True, False, False])})
    ol2, _ = loop.reset(options={"reset_mask": np.array([False, True, False])})
    assert np.array_equal(ol2[0], ol[0]) and not np.array_equal(ol2[1], ol[1])


TWO = ('interferers=[{"strategy": "pursue_nearest", "frame": "swarm", "start": [-9.0, 1.0, '
       '0.0], "speed_ratio": 0.9}, {"strategy": "intercept", "frame": "swarm", "start": [8.0, '
       '-6.0, 0.0], "speed_ratio": 0.8}]')  # fmt: skip


@pytest.mark.parametrize("engine", ["batch", "reference"])
def test_vector_env_steps_any_scenario_as_replicas(engine):
    """The per-agent engine too, and a second interferer flown by its strategy beside the
    learner (the replicas' interferers in one pooled container): the loop's observations."""
    over = [*SHORT, "duration=2", f"engine={engine}", TWO]
    fast = InterfererVectorEnv(3, "evasion", over, backend="ensemble")
    loop = InterfererVectorEnv(3, "evasion", over, backend="loop")
    of, _ = fast.reset(seed=5)
    ol, _ = loop.reset(seed=5)
    assert fast._episodes.rep.sim.interferers.pool is not None  # the pooled container
    assert np.array_equal(of, ol)
    acts = np.array([[1.0, 0.0], [0.0, -1.0], [-0.5, 0.5]], np.float32)
    for _ in range(10):
        of, rf, *_ = fast.step(acts)
        ol, rl, *_ = loop.step(acts)
        assert np.array_equal(of, ol) and np.array_equal(rf, rl)
    ipos = fast._episodes.rep.interferer_positions
    assert ipos.shape == (3, 2, 3) and np.array_equal(ipos, loop._episodes.rep.interferer_positions)


@pytest.mark.parametrize(
    ("action", "match"),
    [
        (np.array([np.nan, 0.0], np.float32), r"action: \[nan, 0\.0\] is not finite"),
        (np.array([np.inf, 0.0]), "is not finite"),
        (np.zeros(3, np.float32), r"action: shape \(3,\), not \(2,\)"),
        ("ab", "action: str, not an array of numbers"),
    ],
)
def test_interferer_env_refuses_a_bad_action_and_its_episode_goes_on(action, match):
    env = InterfererEnv("evasion", SHORT)
    env.reset(seed=5)
    good = np.array([1.0, 0.0], np.float32)
    env.step(good)
    with pytest.raises(ValueError, match=match):
        env.step(action)
    # nothing moved: the next good step is the one an undisturbed episode takes
    obs, reward, *_, info = env.step(good)
    ref = InterfererEnv("evasion", SHORT)
    ref.reset(seed=5)
    ref.step(good)
    obs2, reward2, *_, info2 = ref.step(good)
    assert np.isfinite(obs).all() and np.array_equal(obs, obs2) and reward == reward2
    assert info == info2


def test_vector_env_refuses_a_bad_action_of_any_replica():
    env = InterfererVectorEnv(2, "evasion", SHORT, backend="loop")
    env.reset(seed=1)
    acts = np.zeros((2, 2), np.float32)
    acts[1, 0] = np.nan
    with pytest.raises(ValueError, match="is not finite"):
        env.step(acts)
    with pytest.raises(ValueError, match=r"action: shape \(2,\), not \(2, 2\)"):
        env.step(np.zeros(2, np.float32))
    obs, reward, *_ = env.step(np.zeros((2, 2), np.float32))
    assert np.isfinite(obs).all() and np.isfinite(reward).all()


@pytest.mark.parametrize(
    ("actions", "match"),
    [
        ({"uav_0": np.array([np.nan, 0.0])}, r"actions\['uav_0'\]: \[nan, 0\.0\] is not finite"),
        ({"uav_0": np.array([0.5])}, r"actions\['uav_0'\]: shape \(1,\), not \(2,\)"),
        ({"uav_1": np.zeros(3)}, r"actions\['uav_1'\]: shape \(3,\), not \(2,\)"),
        ({"uav_7": np.zeros(2)}, "actions: 'uav_7' is not one of the agents"),
        ([np.zeros(2)], "actions: a list, not a dict"),
    ],
)
def test_swarm_env_refuses_a_bad_action_naming_the_agent(actions, match):
    env = SwarmParallelEnv("evasion", SHORT)
    env.reset(seed=2)
    t0 = env.sim.time
    with pytest.raises(ValueError, match=match):
        env.step(actions)
    assert env.sim.time == t0  # refused before the step: the episode is where it was
    obs, rewards, *_ = env.step({a: np.zeros(2) for a in env.agents})
    assert set(rewards) == {"uav_0", "uav_1", "uav_2"}
    assert all(np.isfinite(o["odometry"]).all() for o in obs.values())


@pytest.mark.parametrize(
    ("seed", "match"),
    [
        (-5, r"scenario_seed'\] = -5: a scenario seed is in \[0, 2\*\*63 - 1\]"),
        (2**70, "a scenario seed is in"),
        (1.5, r"scenario_seed'\] = 1\.5: not an integer seed"),
        (True, "not an integer seed"),
        ("abc", "not an integer seed"),
    ],
)
def test_a_replayed_episode_needs_a_scenario_seed(seed, match):
    env = InterfererEnv("evasion", SHORT)
    with pytest.raises(ParamsError, match=match):
        env.reset(options={"scenario_seed": seed})
    _, info = env.reset(options={"scenario_seed": np.int64(7)})
    assert info["seed"] == 7


@pytest.mark.parametrize("mask", [[True], [True, False, True], [1, 0], "ab"])
def test_vector_env_reset_mask_is_one_boolean_per_replica(mask):
    env = InterfererVectorEnv(2, "evasion", SHORT, backend="loop")
    env.reset(seed=0)
    with pytest.raises(ParamsError, match=r"reset_mask'\]: .* not \(2,\) booleans"):
        env.reset(options={"reset_mask": mask})


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"limit": float("inf")}, "limit = inf: must be a finite number > 0 m"),
        ({"limit": float("nan")}, "limit = nan: must be a finite number > 0 m"),
        ({"inbox_size": 0}, "inbox_size = 0: must be an integer from 1 to 65,536"),
        ({"inbox_size": 1.5}, "inbox_size = 1.5: must be an integer"),
        ({"inbox_size": 10**9}, "inbox_size = 1000000000: must be an integer"),
    ],
)
def test_swarm_env_arguments_are_checked_with_one_clear_error(kwargs, match):
    with pytest.raises(ParamsError, match=match):
        SwarmParallelEnv("evasion", SHORT, **kwargs)


@pytest.mark.parametrize("value", [0, 1.5, True, 10**9])
@pytest.mark.parametrize("name", ["k_nearest", "num_envs"])
def test_interferer_env_counts_are_integers_in_range(name, value):
    match = rf"{name} = {value!r}: must be an integer from 1 to 65,536"
    with pytest.raises(ParamsError, match=match):
        if name == "num_envs":
            InterfererVectorEnv(value, "evasion", SHORT, backend="loop")
        else:
            InterfererEnv("evasion", SHORT, k_nearest=value)


def test_interferer_env_needs_an_interferer():
    with pytest.raises(ParamsError, match="interferer"):
        InterfererEnv("evasion", [*SHORT, "interferers=[]"])


def test_swarm_env_passes_the_pettingzoo_api_test():
    parallel_api_test(SwarmParallelEnv("evasion", ["duration=3"]), num_cycles=40)


def test_swarm_env_of_a_lone_agent_passes_the_pettingzoo_api_test():
    env = SwarmParallelEnv("evasion", ["swarm.positions=[[0.0, 0.0, 3.0]]", "duration=2"])
    parallel_api_test(env, num_cycles=5)
    obs, _ = env.reset(seed=0)
    assert obs["uav_0"]["neighbor_mask"].tolist() == [0]  # one padded row, no neighbour
    assert obs["uav_0"]["neighbor_ids"].tolist() == [-1]


def test_swarm_env_observes_the_controller_inputs_and_zero_actions_are_the_paper():
    env = SwarmParallelEnv("evasion", SHORT)
    obs, info = env.reset(seed=4)
    seed = info["uav_0"]["seed"]
    from shoal.sim.simulate import Simulation

    ref = Simulation(load_scenario("evasion", [*SHORT, "engine=reference", f"seed={seed}"]))
    for _ in range(30):
        pending = ref.begin_step()
        sensed, _, inbox = pending
        mine = sensed.perceptions()[1]
        k = len(mine.neighbor_ids)
        assert obs["uav_1"]["neighbor_mask"].sum() == k
        assert np.allclose(obs["uav_1"]["neighbor_positions"][:k], mine.neighbor_positions,
                           atol=1e-6)  # fmt: skip
        assert obs["uav_1"]["inbox_mask"].sum() == len(inbox.as_dict().get(1, []))
        ref.finish_step(*pending)
        obs, *_ = env.step({a: np.zeros(2) for a in env.agents})
        assert np.array_equal(env.sim.state.position, ref.state.position)
    # a correction moves the swarm
    env.step({a: np.array([1.5, 0.0]) for a in env.agents})
    ref.step()
    assert not np.allclose(env.sim.state.position, ref.state.position)


def test_a_policy_runs_as_an_onboard_controller(tmp_path):
    from shoal.sim.simulate import run

    sc = load_scenario("evasion", [*SHORT, "duration=3"])
    ref = run(load_scenario("evasion", [*SHORT, "duration=3", "engine=reference"])).metrics
    keys = ("interferer_positions", "odometry")
    zero = LinearPolicy(np.zeros((2, 9)), np.zeros(2), keys, 2.0)
    same = run(sc, controller=policy_controller(zero)).metrics
    assert same["min_agent_distance"] == ref["min_agent_distance"]
    push = LinearPolicy(np.zeros((2, 9)), [1.0, 0.0], keys, 2.0)
    push.save(tmp_path / "p.npz")
    loaded = LinearPolicy.load(tmp_path / "p.npz")
    assert loaded.keys == keys and np.array_equal(loaded.bias, [1.0, 0.0])
    moved = run(sc, controller=policy_controller(loaded)).metrics
    assert moved["min_agent_distance"] != ref["min_agent_distance"]
    with pytest.raises(ParamsError, match="features"):
        LinearPolicy(np.zeros((2, 4)), np.zeros(2), keys, 1.0)({"interferer_positions":
                     np.zeros((1, 3)), "odometry": np.zeros(6)})  # fmt: skip


def test_shoal_run_takes_a_policy_controller(tmp_path):
    import json

    from typer.testing import CliRunner

    from shoal.cli import app

    (tmp_path / "pol.py").write_text(
        "import numpy as np\n"
        "from shoal.studies.envs import LinearPolicy, policy_controller\n"
        "factory = policy_controller(LinearPolicy(np.zeros((2, 4)), [0.3, 0.0],\n"
        "    ['interferer_positions', 'interferer_mask'], 0.5))\n"
    )
    out = tmp_path / "run"
    res = CliRunner().invoke(app, ["run", "--duration", "1", "--out", str(out), "--controller",
                                   f"{tmp_path / 'pol.py'}:factory"])  # fmt: skip
    assert res.exit_code == 0, res.output
    doc = json.loads((out / "metrics.json").read_text())
    assert doc["controller"] == "policy_controller(LinearPolicy)" and doc["status"] == "complete"
    for bad, match in [("nope.py:factory", "no such file"), ("pol", "MODULE:NAME"),
                       (f"{tmp_path / 'pol.py'}:missing", "not a controller factory")]:  # fmt: skip
        res = CliRunner().invoke(app, ["run", "--duration", "1", "--controller", bad])
        assert res.exit_code == 2 and match in res.output


@pytest.mark.parametrize(
    ("action", "correction", "refused"),
    [
        ([1e6, -1e6], [2.0, -2.0, 0.0], 0),  # bounded by limit, as in training
        ([0.5, 0.25, -0.5], [0.5, 0.25, -0.5], 0),
        ([np.nan, 0.0], [0.0, 0.0, 0.0], 1),  # refused: the paper's reference
        ([np.inf, 0.0, 0.0], [0.0, 0.0, 0.0], 1),
        ([1.0], [0.0, 0.0, 0.0], 1),
        ([1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0], 1),
        ("ab", [0.0, 0.0, 0.0], 1),
    ],
)
def test_a_deployed_policy_is_bounded_and_a_bad_action_keeps_the_papers_reference(
    action, correction, refused
):
    from shoal.boundary import Odometry, Perception
    from shoal.onboard.controller import ControllerConfig, SwarmController
    from shoal.onboard.params import SwarmParams

    ctrl = policy_controller(lambda _obs: action)(0, SwarmParams(), ControllerConfig())
    paper = SwarmController(0, SwarmParams(), ControllerConfig())
    odo = Odometry(np.array([1.0, 2.0, 3.0]), np.array([0.5, 0.0, 0.0]))
    seen = Perception(time=0.0, neighbor_ids=np.array([1]),
                      neighbor_positions=np.array([[3.0, 0.0, 0.0]]),
                      interferer_positions=np.array([[7.0, 0.0, 0.0]]))  # fmt: skip
    out, ref = ctrl.step(odo, seen, []), paper.step(odo, seen, [])
    np.testing.assert_array_equal(out.desired_position, ref.desired_position + correction)
    assert ctrl.refused == refused and out.mode == ref.mode
