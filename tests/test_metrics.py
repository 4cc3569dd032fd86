"""Tests of shoal.sim.metrics on small constructed runs with known answers."""

from __future__ import annotations

import itertools
import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from shoal.onboard.params import ParamsError
from shoal.onboard.protocol import Mode
from shoal.sim.metrics import SERIES, MetricsAccumulator, MetricsConfig

N, A, P = Mode.NORMAL, Mode.ACTIVE, Mode.PASSIVE
DT = 0.1
CFG = MetricsConfig(d_e1=8.0, body_radius=0.25, group_radius=8.0, control_period=DT)
NO_INTERFERER = np.empty((0, 3))


def line(xs: list[float]) -> np.ndarray:
    """Agents on the x axis at the given coordinates, m."""
    pos = np.zeros((len(xs), 3))
    pos[:, 0] = xs
    return pos


def run(
    frames: list[dict],
    n_agents: int,
    config: MetricsConfig = CFG,
) -> MetricsAccumulator:
    """Feed frames (dicts with optional pos, vel, modes, intr, reacting) at steps 0, 1, ..."""
    acc = MetricsAccumulator(config, n_agents)
    for k, frame in enumerate(frames):
        acc.update(
            step=k,
            time=k * DT,
            positions=frame.get("pos", line([10.0 * i for i in range(n_agents)])),
            velocities=frame.get("vel", np.zeros((n_agents, 3))),
            modes=np.asarray(frame.get("modes", [N] * n_agents)),
            interferer_positions=frame.get("intr", NO_INTERFERER),
            reacting=frame.get("reacting", False),
        )
    return acc


def brute_pair_distances(pos: np.ndarray) -> np.ndarray:
    diff = pos[:, None, :] - pos[None, :, :]
    dist = np.sqrt((diff**2).sum(axis=-1))
    iu = np.triu_indices(len(pos), k=1)
    return dist[iu]


# ---------------------------------------------------------------- distances


def test_three_agents_on_a_line():
    acc = run([{"pos": line([0.0, 2.0, 5.0])}], 3)
    ts = acc.timeseries()
    assert ts["min_agent_distance"][0] == pytest.approx(2.0)
    # nearest-neighbour distances 2, 2, 3
    assert ts["mean_nn_distance"][0] == pytest.approx(7.0 / 3.0)
    assert ts["max_nn_distance"][0] == pytest.approx(3.0)
    summary = acc.summary()
    assert summary["min_agent_distance"] == pytest.approx(2.0)
    assert summary["mean_nn_distance"] == pytest.approx(7.0 / 3.0)


def test_run_minimum_and_mean_over_steps():
    acc = run([{"pos": line([0.0, 4.0])}, {"pos": line([0.0, 1.5])}, {"pos": line([0.0, 3.0])}], 2)
    summary = acc.summary()
    assert summary["min_agent_distance"] == pytest.approx(1.5)
    assert summary["mean_nn_distance"] == pytest.approx((4.0 + 1.5 + 3.0) / 3.0)


def test_coincident_agents_have_distance_zero():
    acc = run([{"pos": line([1.0, 1.0, 7.0])}], 3)
    ts = acc.timeseries()
    assert ts["min_agent_distance"][0] == 0.0
    assert ts["max_nn_distance"][0] == pytest.approx(6.0)


def test_interferer_distances_per_agent_nearest():
    # agents at x = 0, 2; interferers at x = 10 and x = -1: nearest distances 1 and 3
    intr = line([10.0, -1.0])
    acc = run([{"pos": line([0.0, 2.0]), "intr": intr}], 2)
    ts = acc.timeseries()
    assert ts["min_interferer_distance"][0] == pytest.approx(1.0)
    assert ts["mean_interferer_distance"][0] == pytest.approx(2.0)


def test_t_s_from_interferer_schedule():
    # interferer moves in along x at 2 m per step from x = 20 towards an agent at x = 0:
    # distance 20 - 2k; exactly d_E1 = 8 at k = 6 (not closer), 6 m at k = 7.
    frames = [{"pos": line([0.0, -3.0]), "intr": line([20.0 - 2.0 * k])} for k in range(10)]
    acc = run(frames, 2)
    summary = acc.summary()
    assert summary["t_s"] == pytest.approx(7 * DT)
    ts = acc.timeseries()
    np.testing.assert_allclose(ts["min_interferer_distance"], [20.0 - 2.0 * k for k in range(10)])
    assert summary["min_interferer_distance"] == pytest.approx(2.0)
    assert summary["mean_interferer_distance"] == pytest.approx(
        np.mean([20.0 - 2.0 * k + 1.5 for k in range(10)])
    )


def test_t_d_t_e_and_differences():
    modes = [[N, N, N]] * 4 + [[A, N, N], [A, P, N], [A, P, P], [A, P, P]]
    reacting = [False, False, False, True, True, True, True, True]
    intr = [line([20.0 - 2.0 * k]) for k in range(8)]  # closer than 8 m from k = 7 on
    frames = [
        {"pos": line([0.0, -3.0, -6.0]), "modes": m, "reacting": r, "intr": i}
        for m, r, i in zip(modes, reacting, intr, strict=True)
    ]
    summary = run(frames, 3).summary()
    assert summary["t_d"] == pytest.approx(3 * DT)
    assert summary["t_e"] == pytest.approx(6 * DT)
    assert summary["t_s"] == pytest.approx(7 * DT)
    assert summary["t_ed"] == pytest.approx(3 * DT)
    assert summary["t_ds"] == pytest.approx(-4 * DT)


def test_times_undefined_without_events():
    summary = run([{"modes": [N, N]}] * 5, 2).summary()
    for key in ("t_s", "t_d", "t_e", "t_ed", "t_ds"):
        assert summary[key] is None
    # baseline run: detection but no escape
    frames = [{"reacting": k >= 2, "intr": line([5.0])} for k in range(4)]
    summary = run(frames, 2).summary()
    assert summary["t_s"] == 0.0
    assert summary["t_d"] == pytest.approx(2 * DT)
    assert summary["t_e"] is None
    assert summary["t_ed"] is None
    assert summary["t_ds"] == pytest.approx(2 * DT)


# ---------------------------------------------------------------- modes, alarm, clear


def test_mode_counts():
    acc = run([{"modes": [N, A, P, P]}], 4)
    ts = acc.timeseries()
    assert (ts["n_normal"][0], ts["n_active"][0], ts["n_passive"][0]) == (1, 1, 2)


def test_alarm_and_clear_propagation():
    modes = (
        [[N, N, N, N]] * 3  # steps 0-2
        + [[A, N, N, N], [A, P, N, N], [A, P, P, P]]  # alarm starts at 3, everyone at 5
        + [[A, P, P, P]] * 2  # 6-7
        + [[P, P, P, P], [N, P, P, N], [N, N, P, N], [N, N, N, N]]  # clear at 8, all Normal 11
        + [[N, N, N, N]]
    )
    summary = run([{"modes": m} for m in modes], 4).summary()
    assert summary["alarm_start_step"] == 3
    assert summary["alarm_steps"] == 2
    assert summary["alarm_seconds"] == pytest.approx(2 * DT)
    assert summary["clear_start_step"] == 8
    assert summary["clear_steps"] == 3
    assert summary["clear_seconds"] == pytest.approx(3 * DT)
    assert summary["t_e"] == pytest.approx(5 * DT)


def test_alarm_uses_caller_step_numbers():
    acc = MetricsAccumulator(CFG, 2)
    for step, modes in [(10, [N, N]), (12, [A, N]), (15, [A, P]), (16, [N, P]), (20, [N, N])]:
        acc.update(step, step * DT, line([0.0, 3.0]), np.zeros((2, 3)), modes, NO_INTERFERER, False)
    summary = acc.summary()
    assert summary["alarm_start_step"] == 12
    assert summary["alarm_steps"] == 3
    assert summary["clear_start_step"] == 16
    assert summary["clear_steps"] == 4
    assert summary["clear_seconds"] == pytest.approx(0.4)


def test_single_agent_alarm_and_clear_are_immediate():
    summary = run([{"modes": [m]} for m in (N, A, A, N, N)], 1).summary()
    assert summary["alarm_start_step"] == 1
    assert summary["alarm_steps"] == 0
    assert summary["clear_start_step"] == 3
    assert summary["clear_steps"] == 0


def test_alarm_never_complete_and_never_cleared():
    modes = [[N, N, N], [A, N, N], [A, P, N], [A, P, N]]
    summary = run([{"modes": m} for m in modes], 3).summary()
    assert summary["alarm_start_step"] == 1
    assert summary["alarm_steps"] is None
    assert summary["alarm_seconds"] is None
    assert summary["clear_start_step"] is None
    assert summary["clear_steps"] is None
    assert summary["t_e"] is None


def test_clear_started_but_not_finished():
    modes = [[A, P], [P, P], [P, N]]
    summary = run([{"modes": m} for m in modes], 2).summary()
    assert summary["alarm_start_step"] == 0
    assert summary["alarm_steps"] == 0
    assert summary["clear_start_step"] == 1
    assert summary["clear_steps"] is None
    assert summary["clear_seconds"] is None


def test_passive_without_active_is_the_longest_stretch_of_an_alarm_without_a_detector():
    modes = [
        [N, N, N],
        *([A, P, N], [N, P, P], [N, P, P]),  # 2 steps Passive without Active
        *([A, P, P], [N, N, P], [N, N, P], [N, N, P], [N, N, N]),  # 3 steps
        [N, N, N],
    ]
    summary = run([{"modes": m} for m in modes], 3).summary()
    assert summary["passive_without_active_s"] == pytest.approx(3 * DT)
    assert run([{"modes": [N, A]}, {"modes": [P, A]}], 2).summary()[
        "passive_without_active_s"
    ] == 0.0  # Passive beside an Active agent is the alarm working
    assert run([{"modes": [P, P]}] * 4, 2).summary()["passive_without_active_s"] == (
        pytest.approx(4 * DT)
    )  # to the end of the run


def test_no_alarm_gives_none():
    summary = run([{"modes": [P, N]}, {"modes": [N, N]}], 2).summary()
    for key in ("alarm_start_step", "alarm_steps", "alarm_seconds", "clear_start_step"):
        assert summary[key] is None


# ---------------------------------------------------------------- groups


def test_two_far_clusters_are_two_groups_then_one():
    left = [0.0, 3.0, 6.0]
    far = line([*left, 100.0, 103.0])
    joined = line([*left, 13.0, 16.0])  # 7 m gap < 8 m
    acc = run([{"pos": far}, {"pos": joined}], 5)
    assert acc.timeseries()["groups"].tolist() == [2, 1]
    summary = acc.summary()
    assert summary["max_groups"] == 2
    assert summary["final_groups"] == 1
    assert summary["initial_groups"] == 2


def test_group_link_is_strict():
    # spacing exactly group_radius: not linked; a chain below it links end to end
    assert run([{"pos": line([0.0, 8.0, 16.0])}], 3).timeseries()["groups"][0] == 3
    assert run([{"pos": line([0.0, 7.5, 15.0])}], 3).timeseries()["groups"][0] == 1


def test_isolated_agents_are_their_own_groups():
    assert run([{"pos": line([0.0])}], 1).timeseries()["groups"][0] == 1
    pos = line([0.0, 50.0, 100.0, 150.0])
    assert run([{"pos": pos}], 4).timeseries()["groups"][0] == 4


# ---------------------------------------------------------------- order


def test_order_aligned_opposite_and_still():
    aligned = np.tile([1.0, 2.0, 0.5], (3, 1)) * np.array([[1.0], [2.0], [0.1]])
    opposite = np.array([[1.0, 0.0, 0.0], [-3.0, 0.0, 0.0]])
    perpendicular = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    still = np.zeros((2, 3))
    assert run([{"vel": aligned}], 3).timeseries()["order"][0] == pytest.approx(1.0)
    assert run([{"vel": opposite}], 2).timeseries()["order"][0] == pytest.approx(0.0)
    assert run([{"vel": perpendicular}], 2).timeseries()["order"][0] == pytest.approx(
        math.sqrt(0.5)
    )
    assert math.isnan(run([{"vel": still}], 2).timeseries()["order"][0])


def test_order_ignores_agents_without_heading():
    vel = np.array([[0.0, 2.0, 0.0], [0.0, 0.0, 1e-9], [0.0, 1.0, 0.0]])
    assert run([{"vel": vel}], 3).timeseries()["order"][0] == pytest.approx(1.0)


def test_mean_order_skips_undefined_steps():
    frames = [{"vel": np.array([[1.0, 0, 0], [1.0, 0, 0]])}, {"vel": np.zeros((2, 3))}]
    frames.append({"vel": np.array([[1.0, 0, 0], [-1.0, 0, 0]])})
    assert run(frames, 2).summary()["mean_order"] == pytest.approx(0.5)
    assert run([{"vel": np.zeros((2, 3))}], 2).summary()["mean_order"] is None


# ---------------------------------------------------------------- contacts and collisions


def test_pair_touching_twice_is_two_collisions():
    # contact when centre distance < 2 * 0.25 = 0.5 m
    gaps = [2.0, 0.4, 0.3, 0.4, 1.0, 0.2, 0.2, 3.0]
    acc = run([{"pos": line([0.0, g, 20.0])} for g in gaps], 3)
    ts = acc.timeseries()
    assert ts["contacts"].tolist() == [0, 1, 1, 1, 0, 1, 1, 0]
    assert ts["contact_onsets"].tolist() == [0, 1, 0, 0, 0, 1, 0, 0]
    assert acc.summary()["collisions"] == 2


def test_contact_is_strict_at_two_body_radii():
    acc = run([{"pos": line([0.0, 0.5])}, {"pos": line([0.0, 0.49])}], 2)
    assert acc.timeseries()["contacts"].tolist() == [0, 1]
    assert acc.summary()["collisions"] == 1


def test_contact_at_first_update_is_an_onset_and_pairs_are_distinct():
    # three agents mutually touching: 3 pairs; then one leaves and a new pair forms
    acc = run([{"pos": line([0.0, 0.1, 0.2])}, {"pos": line([0.0, 0.1, 5.0])}], 3)
    ts = acc.timeseries()
    assert ts["contacts"].tolist() == [3, 1]
    assert ts["contact_onsets"].tolist() == [3, 0]
    assert acc.summary()["collisions"] == 3


def test_contact_partner_swap_counts_new_pair():
    # agent 1 touches agent 0, then agent 2 while leaving 0: the new pair is a new onset
    frames = [{"pos": line([0.0, 0.3, 0.9])}, {"pos": line([0.0, 0.6, 0.9])}]
    acc = run(frames, 3)
    assert acc.timeseries()["contact_onsets"].tolist() == [1, 1]
    assert acc.summary()["collisions"] == 2


# ---------------------------------------------------------------- edge cases


def test_single_agent_without_interferer():
    acc = run([{"pos": line([1.0]), "vel": np.array([[1.0, 0, 0]])}] * 3, 1)
    ts = acc.timeseries()
    for key in ("min_agent_distance", "mean_nn_distance", "max_nn_distance"):
        assert np.all(np.isnan(ts[key]))
    for key in ("min_interferer_distance", "mean_interferer_distance"):
        assert np.all(np.isnan(ts[key]))
    assert ts["contacts"].tolist() == [0, 0, 0]
    assert ts["order"].tolist() == [1.0, 1.0, 1.0]
    summary = acc.summary()
    assert summary["min_agent_distance"] is None
    assert summary["mean_nn_distance"] is None
    assert summary["min_interferer_distance"] is None
    assert summary["mean_interferer_distance"] is None
    assert summary["t_s"] is None
    assert summary["collisions"] == 0
    assert summary["final_groups"] == 1
    json.dumps(summary, allow_nan=False)


def test_interferer_present_only_part_of_the_run():
    frames = [{"intr": NO_INTERFERER}, {"intr": line([13.0])}, {"intr": np.empty(0)}]
    acc = run(frames, 2)  # agents at x = 0 and 10
    ts = acc.timeseries()
    assert math.isnan(ts["min_interferer_distance"][0])
    assert ts["min_interferer_distance"][1] == pytest.approx(3.0)
    summary = acc.summary()
    assert summary["min_interferer_distance"] == pytest.approx(3.0)
    assert summary["mean_interferer_distance"] == pytest.approx(8.0)
    assert summary["t_s"] == pytest.approx(DT)


def test_empty_accumulator_summary():
    acc = MetricsAccumulator(CFG, 5)
    summary = acc.summary()
    assert summary["n_steps"] == 0
    assert summary["n_agents"] == 5
    assert summary["duration"] == 0.0
    assert summary["collisions"] == 0
    assert summary["max_groups"] is None
    assert summary["min_agent_distance"] is None
    json.dumps(summary, allow_nan=False)
    assert all(v.size == 0 for v in acc.timeseries().values())


def test_summary_is_json_and_plain_python():
    modes = [[N, N, N], [A, P, N], [A, P, P], [P, P, N], [N, N, N]]
    frames = [
        {
            "pos": line([0.0, 0.4 + k, 6.0]),
            "vel": np.array([[1.0, 0, 0]] * 3),
            "modes": m,
            "intr": line([30.0 - 5.0 * k]),
            "reacting": k >= 1,
        }
        for k, m in enumerate(modes)
    ]
    acc = run(frames, 3)
    summary = acc.summary()
    text = json.dumps(summary, allow_nan=False)
    assert json.loads(text) == summary
    for value in summary.values():
        assert value is None or type(value) in (int, float)
    assert summary["n_steps"] == 5
    assert summary["duration"] == pytest.approx(5 * DT)


def test_timeseries_shapes_dtypes_and_copies():
    acc = run([{}] * 70, 3)  # more than the initial buffer capacity
    ts = acc.timeseries()
    assert list(ts) == list(SERIES)
    for name, values in ts.items():
        assert values.shape == (70,)
        assert values.dtype == SERIES[name]
    assert ts["step"].tolist() == list(range(70))
    ts["time"][:] = -1.0
    assert acc.timeseries()["time"][0] == 0.0
    assert acc.n_steps == 70


# ---------------------------------------------------------------- validation


@pytest.mark.parametrize(
    "field, value",
    [
        ("d_e1", 0.0),
        ("body_radius", -1.0),
        ("group_radius", math.inf),
        ("control_period", math.nan),
    ],
)
def test_config_rejects_bad_values(field, value):
    kwargs = {"d_e1": 8.0, "body_radius": 0.3, "group_radius": 8.0, "control_period": 0.1}
    kwargs[field] = value
    with pytest.raises(ParamsError, match=field):
        MetricsConfig(**kwargs)


def test_constructor_rejects_empty_swarm():
    with pytest.raises(ParamsError, match="n_agents"):
        MetricsAccumulator(CFG, 0)


def test_update_rejects_bad_input():
    acc = MetricsAccumulator(CFG, 2)
    pos, vel, modes = line([0.0, 3.0]), np.zeros((2, 3)), np.array([N, N])
    with pytest.raises(ValueError, match="positions"):
        acc.update(0, 0.0, pos[:1], vel, modes, NO_INTERFERER, False)
    with pytest.raises(ValueError, match="velocities"):
        acc.update(0, 0.0, pos, np.full((2, 3), np.nan), modes, NO_INTERFERER, False)
    with pytest.raises(ValueError, match="modes"):
        acc.update(0, 0.0, pos, vel, np.array([0, 3]), NO_INTERFERER, False)
    with pytest.raises(ValueError, match="modes"):
        acc.update(0, 0.0, pos, vel, np.array([0.0, 1.0]), NO_INTERFERER, False)
    with pytest.raises(ValueError, match="interferer_positions"):
        acc.update(0, 0.0, pos, vel, modes, np.zeros((1, 2)), False)
    assert acc.n_steps == 0  # nothing recorded by a rejected update
    acc.update(5, 0.5, pos, vel, modes, NO_INTERFERER, False)
    with pytest.raises(ValueError, match="step"):
        acc.update(5, 0.6, pos, vel, modes, NO_INTERFERER, False)
    with pytest.raises(ValueError, match="time"):
        acc.update(6, 0.4, pos, vel, modes, NO_INTERFERER, False)
    assert acc.n_steps == 1


# ---------------------------------------------------------------- properties

coords = st.floats(-20.0, 20.0, allow_nan=False, allow_infinity=False)
point_clouds = st.integers(2, 40).flatmap(lambda n: arrays(np.float64, (n, 3), elements=coords))


@settings(max_examples=60, deadline=None)
@given(point_clouds)
def test_min_agent_distance_matches_brute_force(pos):
    acc = MetricsAccumulator(CFG, len(pos))
    acc.update(0, 0.0, pos, np.zeros_like(pos), np.zeros(len(pos), int), NO_INTERFERER, False)
    brute = brute_pair_distances(pos)
    ts = acc.timeseries()
    assert ts["min_agent_distance"][0] == pytest.approx(brute.min(), rel=1e-12, abs=1e-12)
    dist = np.sqrt(((pos[:, None] - pos[None]) ** 2).sum(-1))
    np.fill_diagonal(dist, np.inf)
    nn = dist.min(axis=1)
    assert ts["mean_nn_distance"][0] == pytest.approx(nn.mean(), rel=1e-12, abs=1e-12)
    assert ts["max_nn_distance"][0] == pytest.approx(nn.max(), rel=1e-12, abs=1e-12)


def _brute_groups(pos: np.ndarray, radius: float) -> int:
    n = len(pos)
    parent = list(range(n))

    def find(i: int) -> int:
        while parent[i] != i:
            i = parent[i]
        return i

    for i, j in itertools.combinations(range(n), 2):
        if np.linalg.norm(pos[i] - pos[j]) < radius:
            parent[find(i)] = find(j)
    return len({find(i) for i in range(n)})


@settings(max_examples=40, deadline=None)
@given(point_clouds, st.floats(0.5, 15.0), st.floats(0.05, 3.0))
def test_groups_and_contacts_match_brute_force(pos, group_radius, body_radius):
    cfg = MetricsConfig(8.0, body_radius, group_radius, DT)
    acc = MetricsAccumulator(cfg, len(pos))
    acc.update(0, 0.0, pos, np.zeros_like(pos), np.zeros(len(pos), int), NO_INTERFERER, False)
    ts = acc.timeseries()
    brute = brute_pair_distances(pos)
    # pairs within rounding of a threshold may go either way; skip those draws' exact checks
    if not np.any(np.isclose(brute, group_radius, rtol=1e-9)):
        assert ts["groups"][0] == _brute_groups(pos, group_radius)
    if not np.any(np.isclose(brute, 2 * body_radius, rtol=1e-9)):
        assert ts["contacts"][0] == int(np.sum(brute < 2 * body_radius))


@settings(max_examples=40, deadline=None)
@given(
    point_clouds, st.integers(1, 4).flatmap(lambda m: arrays(np.float64, (m, 3), elements=coords))
)
def test_interferer_distances_match_brute_force(pos, intr):
    acc = MetricsAccumulator(CFG, len(pos))
    acc.update(0, 0.0, pos, np.zeros_like(pos), np.zeros(len(pos), int), intr, False)
    per_agent = np.sqrt(((pos[:, None] - intr[None]) ** 2).sum(-1)).min(axis=1)
    ts = acc.timeseries()
    assert ts["min_interferer_distance"][0] == pytest.approx(per_agent.min(), rel=1e-12, abs=1e-12)
    assert ts["mean_interferer_distance"][0] == pytest.approx(
        per_agent.mean(), rel=1e-12, abs=1e-12
    )


@settings(max_examples=40, deadline=None)
@given(point_clouds)
def test_order_is_in_unit_interval_and_rotation_invariant(vel):
    n = len(vel)
    pos = line([10.0 * i for i in range(n)])
    acc = MetricsAccumulator(CFG, n)
    acc.update(0, 0.0, pos, vel, np.zeros(n, int), NO_INTERFERER, False)
    rot = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    acc.update(1, DT, pos, vel @ rot.T, np.zeros(n, int), NO_INTERFERER, False)
    order = acc.timeseries()["order"]
    if np.isnan(order[0]):
        assert np.isnan(order[1])
    else:
        assert -1e-12 <= order[0] <= 1.0 + 1e-12
        assert order[1] == pytest.approx(order[0], abs=1e-9)


def test_captures_count_each_entry_into_the_capture_radius_once():
    from shoal.sim.metrics.core import MetricsAccumulator, MetricsConfig

    acc = MetricsAccumulator(MetricsConfig(8.0, 0.3, 8.0, 0.1, capture_radius=1.0), n_agents=2)
    pos = np.array([[0.0, 0.0, 0.0], [5.0, 0.0, 0.0]])
    # the interferer comes to agent 0, stays two steps, leaves, comes back; then sits exactly
    # at the radius of agent 1 (not closer than it: no capture)
    path = [3.0, 0.5, 0.2, 0.9, 2.0, 0.1, 4.0]
    for k, x in enumerate(path):
        ipos = np.array([[x, 0.0, 0.0]]) if x != 4.0 else np.array([[6.0, 0.0, 0.0]])
        acc.update(k, 0.1 * k, pos, np.zeros((2, 3)), np.zeros(2, int), ipos, False)
    ts = acc.timeseries()
    assert ts["captures"].tolist() == [0, 1, 1, 1, 0, 1, 0]
    assert ts["capture_onsets"].tolist() == [0, 1, 0, 0, 0, 1, 0]
    s = acc.summary()
    assert s["captures"] == 2 and s["t_capture"] == pytest.approx(0.1)
    none = MetricsAccumulator(MetricsConfig(8.0, 0.3, 8.0, 0.1, capture_radius=0.0), n_agents=2)
    none.update(0, 0.0, pos, np.zeros((2, 3)), np.zeros(2, int), np.zeros((1, 3)), False)
    assert none.summary()["captures"] == 0 and none.summary()["t_capture"] is None
    with pytest.raises(ParamsError, match="capture_radius"):
        MetricsConfig(8.0, 0.3, 8.0, 0.1, capture_radius=-1.0)


def test_the_capture_radius_defaults_to_the_safety_distance():
    from shoal.sim.scenario import load_scenario
    from shoal.sim.simulate import run

    close = ['interferers.0={"strategy": "pursue_nearest", "frame": "swarm", '
             '"start": [-20.0, 0.0, 0.0], "speed_ratio": 1.0}', "duration=30",
             "controller.evasion=false"]  # fmt: skip
    caught = run(load_scenario("evasion", close)).metrics
    assert caught["captures"] >= 1 and caught["t_capture"] is not None
    wide = run(load_scenario("evasion", [*close, "record.capture_radius=0.01"])).metrics
    assert wide["captures"] <= caught["captures"]


def test_the_one_pass_row_is_the_row_of_the_separate_measurements():
    """Up to 64 interferers an update is measured in one compiled pass; its rows are those of
    the separate measurements (``_measure`` and the mode counts, the path of more than 64
    interferers) bit for bit: contacts and their onsets, captures, groups, lonely agents."""
    from shoal.sim.metrics.core import _mode_counts

    rng = np.random.default_rng(3)
    cfg = MetricsConfig(
        d_e1=8.0, body_radius=0.25, group_radius=8.0, control_period=DT, capture_radius=1.0
    )
    acc, twin = MetricsAccumulator(cfg, 12), MetricsAccumulator(cfg, 12)
    base = rng.uniform(-1.5, 1.5, (12, 3))
    base[11] = (100.0, 0.0, 0.0)  # no neighbour within the pairs' radius
    for step in range(40):
        pos = base + rng.normal(0.0, 0.3, base.shape)
        vel = rng.normal(0.0, 1.0, pos.shape)
        modes = rng.integers(0, 3, 12).astype(np.int8)
        intr = pos[[2, 5]] + rng.normal(0.0, 0.5, (2, 3))  # captures come and go
        acc.update(step, step * DT, pos, vel, modes, intr, step % 3 == 0, check=False)
        row = twin._measure(pos, vel, intr)
        counts = _mode_counts(modes)
        row.update(time=step * DT, step=step, reacting=step % 3 == 0, n_normal=int(counts[0]),
                   n_active=int(counts[1]), n_passive=int(counts[2]))  # fmt: skip
        twin._rows.append(tuple(row[name] for name in SERIES))
    got, want = acc.timeseries(), twin.timeseries()
    for name in SERIES:
        np.testing.assert_array_equal(got[name], want[name], err_msg=name)
    assert got["contact_onsets"].sum() > 0 and got["capture_onsets"].sum() > 0
    assert np.isfinite(got["max_nn_distance"]).all() and got["max_nn_distance"].min() > 50


def test_checked_and_simulator_modes_share_one_compiled_pass():
    # The simulator hands its int8 modes unchecked; checked input of any integer dtype is
    # converted to the same int8: one signature of the measuring kernel, not one per caller.
    from shoal.sim.metrics import core

    pos = line([0.0, 2.0, 5.0])
    for modes, check in ((np.array([N, A, P], dtype=np.int64), True), ([N, N, A], True),
                         (np.array([N, P, N], dtype=np.int8), False)):  # fmt: skip
        acc = MetricsAccumulator(CFG, 3)
        acc.update(0, 0.0, pos, np.zeros((3, 3)), modes, NO_INTERFERER, False, check=check)
        counts = [acc.timeseries()[k][0] for k in ("n_normal", "n_active", "n_passive")]
        assert counts == [int(np.sum(np.asarray(modes) == m)) for m in (N, A, P)]
    (signature,) = core._measure_into.signatures
    assert signature[6].dtype.name == "int8"  # the modes
