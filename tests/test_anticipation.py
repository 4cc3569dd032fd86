"""The anticipatory separation option (``controller.anticipation``): a time-to-collision term.

The scalar term (:func:`shoal.onboard.equations.ttc_row`) predicts the right time to contact and
pushes along the predicted contact normal, harder as that time shrinks; nothing for a pair
that parts or passes wide. Both engines compute it bit for bit alike: the tuned batch kernel
against its plain twin on random swarms, the twin against the reference, whole runs of both
engines. It reads the relative velocity the controller has: the velocity filter's estimate.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import naive
from shoal.onboard import controller, forces
from shoal.onboard.batch.forces import force_params, mode_forces, plain_sets
from shoal.onboard.controller import ControllerConfig, anticipation_args
from shoal.onboard.equations import ttc_row
from shoal.onboard.params import ParamsError, SwarmParams
from shoal.sim.scenario import load_scenario
from shoal.sim.simulate import run
from test_batch_kernels import _world

GAIN, HORIZON, RADIUS, TMIN = 1.5, 2.0, 1.5, 0.2


def term(r, w, deadband=0.0, radius=RADIUS):
    return np.array(ttc_row(0.0, 0.0, 0.0, *r, *w, radius, GAIN, HORIZON, TMIN, deadband))


def magnitude(tau):
    t = max(tau, TMIN)
    return GAIN / t**2 * math.exp(-t / HORIZON)


def test_a_head_on_pair_gets_the_power_law_at_its_time_to_contact():
    # neighbour 3.5 m ahead closing at 2 m/s: contact at 1.5 m after 1.0 s
    g = term((3.5, 0.0, 0.0), (-2.0, 0.0, 0.0))
    np.testing.assert_allclose(g, [magnitude(1.0), 0.0, 0.0], rtol=1e-12)
    # nearer, the same speed: sooner, harder
    nearer = term((2.5, 0.0, 0.0), (-2.0, 0.0, 0.0))
    assert nearer[0] > g[0] > 0.0
    np.testing.assert_allclose(nearer[0], magnitude(0.5), rtol=1e-12)


def test_parting_passing_wide_or_at_rest_add_nothing():
    assert not term((3.0, 0.0, 0.0), (1.0, 0.0, 0.0)).any()  # parting
    assert not term((3.0, 0.0, 0.0), (0.0, 0.0, 0.0)).any()  # at rest relative
    assert not term((3.0, 0.0, 0.0), (-1.0, 5.0, 0.0)).any()  # passes 2.8 m wide
    assert not term((0.0, 0.0, 0.0), (-1.0, 0.0, 0.0)).any()  # no direction


def test_an_oblique_approach_pushes_along_the_contact_normal():
    r, w = np.array([3.0, 1.0, 0.0]), np.array([-1.0, 0.0, 0.0])
    g = term(r, w)
    # contact: |r + w t| = 1.5 with y = 1 -> x = sqrt(1.25), t = 3 - sqrt(1.25)
    tau = 3.0 - math.sqrt(1.25)
    contact = r + w * tau
    np.testing.assert_allclose(g, magnitude(tau) * contact / 1.5, rtol=1e-12)
    assert g[1] > 0.0  # into the neighbour's side: the agent is pushed aside as well


def test_inside_the_radius_an_approach_takes_the_clamped_maximum():
    g = term((1.2, 0.0, 0.0), (-0.1, 0.0, 0.0))
    np.testing.assert_allclose(g, [magnitude(0.0), 0.0, 0.0], rtol=1e-12)


def test_the_deadband_ignores_slow_closing():
    assert not term((3.0, 0.0, 0.0), (-0.5, 0.0, 0.0), deadband=0.6).any()
    np.testing.assert_allclose(
        term((3.5, 0.0, 0.0), (-2.5, 0.0, 0.0), deadband=0.5), term((3.5, 0, 0), (-2.0, 0, 0))
    )


CONFIG = ControllerConfig(
    anticipation=GAIN, anticipation_horizon=HORIZON, anticipation_radius=RADIUS,
    anticipation_min_time=TMIN, anticipation_deadband=0.3,
)  # fmt: skip
CONFIGS = [CONFIG, CONFIG.model_copy(update={"interferer_as_obstacle": True})]


@pytest.mark.parametrize("case", range(len(CONFIGS)))
@pytest.mark.parametrize("relative", [True, False])
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_tuned_kernel_equals_its_plain_twin_with_anticipation(case, relative, seed):
    config, params = CONFIGS[case], SwarmParams()
    prm, sets = force_params(params, config)
    k = forces.desired_coefficients(0.1, params)
    pos, vel, modes, o_start, rel, nvel, i_start, irel = _world(seed, 300, spread=5.0)
    args = (pos, vel, modes, o_start, rel, nvel, relative, i_start, irel)
    ttc = anticipation_args(config)
    plain_total, _ = naive.mode_forces(*args, prm, sets, config.interferer_as_obstacle, *k)
    want_total, want_desired = naive.mode_forces(
        *args, prm, sets, config.interferer_as_obstacle, *k, ttc=ttc
    )
    assert not np.array_equal(plain_total, want_total)  # the term acts on these swarms
    for variant in (mode_forces.serial, mode_forces.parallel):
        for parts in (1, 2, 7):
            total, desired = variant(
                *args, *plain_sets(prm, sets), config.interferer_as_obstacle, *k, parts,
                False, 0.0, 0.0, 0.0, False, 0.0, False, False, *ttc, 0.0, False, 0.0, 0.0,
            )  # fmt: skip
            assert np.array_equal(total, want_total), (variant, parts)
            assert np.array_equal(desired, want_desired), (variant, parts)


def test_plain_twin_subtracts_the_reference_anticipation_sum():
    """Agent by agent: the twin's F_T with the option is its F_T without it less the
    reference's :func:`shoal.onboard.forces.anticipation_sum` of the agent's rows inside r_B."""
    config, params = CONFIG, SwarmParams()
    prm, sets = force_params(params, config)
    pos, vel, modes, o_start, rel, nvel, i_start, irel = _world(7, 120, spread=5.0)
    args = (pos, vel, modes, o_start, rel, nvel, False, i_start, irel, prm, sets, False,
            *forces.desired_coefficients(0.1, params))  # fmt: skip
    ttc = anticipation_args(config)
    plain, _ = naive.mode_forces(*args)
    total, _ = naive.mode_forces(*args, ttc=ttc)
    for a in range(len(modes)):
        r = rel[o_start[a] : o_start[a + 1]]
        v = nvel[o_start[a] : o_start[a + 1]]
        inside = np.linalg.norm(r, axis=1) <= params.neighbor_radius
        g = forces.anticipation_sum(r[inside], v[inside] - vel[a], *ttc)
        np.testing.assert_array_equal(total[a], plain[a] + -g)


def test_the_budget_never_cuts_the_anticipatory_term():
    """With separation_priority, the controller's F_T is the budgeted sum plus the term."""
    params = SwarmParams()
    rel = np.array([[2.0, 0.0, 0.0], [0.0, 3.0, 0.0]])
    budgeted = CONFIG.model_copy(update={"separation_priority": 0.5})
    out = {}
    for name, cfg in (("with", budgeted), ("without", budgeted.model_copy(
            update={"anticipation": None}))):  # fmt: skip
        ctrl = controller.SwarmController(0, params, cfg)
        perception = controller.Perception(
            time=0.0, neighbor_ids=np.array([1, 2]), neighbor_positions=rel,
            neighbor_velocities=np.array([[-2.0, 0.0, 0.0], [0.0, 0.0, 0.0]]),
            interferer_positions=np.zeros((0, 3)),
        )  # fmt: skip
        out[name] = ctrl.step(controller.Odometry(np.zeros(3), np.zeros(3)), perception, [])
    g = out["with"].terms["anticipation"]
    assert np.linalg.norm(out["without"].force) <= 0.5 + 1e-12  # the budget binds
    np.testing.assert_array_equal(out["with"].force, out["without"].force + g)
    assert g[0] < -1.0  # the head-on neighbour: a push back of more than the budget


ANTICIPATION = ["controller.anticipation=1.5", "controller.anticipation_deadband=0.3"]
#: the options are measured on `scale`, the preset they were built on (open-flock ships
#: `scale-barrier`: the barrier filter on top)
SMALL = ["swarm.n=40", "duration=25", "interferers.0.outside=5", "controller.preset=scale"]


def engines_agree_on(options: list[str]) -> None:
    """A short chase of ``open-flock`` with ``options``: both engines give the same bits,
    and the options change the run (the shared check of the onboard options' parity)."""
    out = {}
    for engine in ("reference", "batch"):
        out[engine] = run(load_scenario("open-flock", [*SMALL, f"engine={engine}", *options]))
    ref, bat = out["reference"], out["batch"]
    assert ref.metrics["t_e"] is not None  # the chase reached the swarm: every mode acted
    np.testing.assert_array_equal(bat.final_positions, ref.final_positions)
    for key, column in ref.timeseries.items():
        np.testing.assert_array_equal(bat.timeseries[key], column, err_msg=key)
    shipped = run(load_scenario("open-flock", SMALL))
    assert not np.array_equal(shipped.final_positions, bat.final_positions)  # it acts


def test_both_engines_run_anticipation_bit_for_bit():
    engines_agree_on(ANTICIPATION)


def one_line_error(override: str, field: str) -> None:
    """A bad option value: one line naming the field."""
    with pytest.raises(ParamsError) as err:
        load_scenario("open-flock", [override])
    assert field in str(err.value) and "\n" not in str(err.value).strip()


@pytest.mark.parametrize(
    ("override", "field"),
    [
        ("controller.anticipation=0", "anticipation"),
        ("controller.anticipation_horizon=-1", "anticipation_horizon"),
        ("controller.anticipation_radius=0", "anticipation_radius"),
        ("controller.anticipation_min_time=abc", "anticipation_min_time"),
        ("controller.anticipation_deadband=-0.1", "anticipation_deadband"),
    ],
)
def test_bad_anticipation_values_are_one_line_naming_the_field(override, field):
    one_line_error(override, field)
