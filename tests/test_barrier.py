"""The control-barrier safety filter (``controller.barrier``), the last stage of the command.

Each neighbour inside r_B gives one linear constraint on the agent's acceleration, its half
of the pair's double-integrator barrier (:func:`shoal.onboard.equations.barrier_row`); the
filter moves the command as little as possible onto those constraints and the acceleration
ball (:func:`shoal.onboard.equations.barrier_project`), and only where the command would
break one (:func:`shoal.onboard.equations.barrier_filter`, the reference engine's call).
The batch engine's pass over blocks of agents gives its bits: against the reference's call
on random swarms, and whole runs of both engines.
"""

from __future__ import annotations

import math

import numba
import numpy as np
import pytest
from scipy.optimize import minimize

import naive
from shoal.onboard import controller
from shoal.onboard.batch.forces import barrier_forces
from shoal.onboard.controller import PRESETS, ControllerConfig, barrier_args
from shoal.onboard.equations import (
    RELAX_TOLERANCE,
    barrier_filter,
    barrier_project,
    barrier_row,
)
from shoal.onboard.params import SwarmParams
from shoal.sim.scenario import load_scenario
from shoal.sim.simulate import run
from test_anticipation import SMALL, engines_agree_on, one_line_error
from test_batch_kernels import _world

DIST, BRAKE, GAMMA, BOUND = 1.0, 2.0, 1.0, 2.0


def row(r, w, distance=DIST, braking=BRAKE, gamma=GAMMA, bound=BOUND):
    return barrier_row(*r, *w, distance, braking, gamma, bound)


def filtered(f, rel, w, sweeps=50, r_b=8.0, k_pa=1.0, deadband=0.0):
    rel = np.ascontiguousarray(rel, dtype=float).reshape(-1, 3)
    w = np.ascontiguousarray(w, dtype=float).reshape(-1, 3)
    return np.array(barrier_filter(
        *f, rel, w, 0, len(rel), r_b, k_pa, DIST, BRAKE, GAMMA, BOUND, sweeps, deadband, math.inf,
        False,
    ))  # fmt: skip


def test_a_head_on_row_is_the_half_of_the_double_integrator_barrier():
    d, v = 1.8, -2.0  # the neighbour 1.8 m ahead, closing at 2 m/s
    nx, ny, nz, c = row((d, 0.0, 0.0), (v, 0.0, 0.0))
    s = math.sqrt(4 * BRAKE * (d - DIST))
    h = s + v  # > 0: the pair can still stop before D_s braking at a_b each
    assert h > 0.0
    assert (nx, ny, nz) == (1.0, 0.0, 0.0)
    assert c == pytest.approx(BRAKE * v / s + 0.5 * GAMMA * h**3, rel=1e-12)
    assert c < 0.0  # the agent must brake (accelerate away from it)
    # a sideways relative velocity loosens it by (|w|^2 - v^2) / (2 d)
    c_side = row((d, 0.0, 0.0), (v, 1.0, 0.0))[3]
    assert c_side == pytest.approx(c + 1.0 / (2 * d), rel=1e-12)


def test_far_parting_inside_and_zero_rows():
    assert row((3.4, 0.0, 0.0), (-0.5, 0.0, 0.0))[3] > BOUND  # far and slow: cannot bind
    assert row((1.5, 0.0, 0.0), (1.0, 0.0, 0.0))[3] > BOUND  # parting
    assert row((0.9, 0.0, 0.0), (1.0, 0.0, 0.0))[3] == -BOUND  # inside D_s: full push away
    assert row((0.0, 0.0, 0.0), (-1.0, 0.0, 0.0))[3] == math.inf  # no direction


def test_nothing_changes_when_no_constraint_is_broken():
    # a neighbour at the lattice spacing: the command, even beyond the bound, is kept
    for f in ((0.3, -0.2, 0.1), (14.0, 3.0, 0.0), (0.0, 0.0, 0.0)):
        out = barrier_filter(
            *f, np.array([[3.4, 0.0, 0.0]]), np.array([[-0.5, 0.0, 0.0]]), 0, 1, 8.0, 1.0,
            DIST, BRAKE, GAMMA, BOUND, 50, 0.0, math.inf, False,
        )  # fmt: skip
        assert out == f
    # a close, fast neighbour that the command keeps clear of (pushing away from it)
    f = (-1.9, 0.0, 0.0)
    assert tuple(filtered(f, [[1.8, 0.0, 0.0]], [[-2.0, 0.0, 0.0]])) == f
    # no neighbour
    assert tuple(filtered((1.0, 2.0, 3.0), np.zeros((0, 3)), np.zeros((0, 3)))) == (1, 2, 3)


def test_a_head_on_pairs_closing_acceleration_is_cut_along_the_pair_only():
    r, w = [[1.8, 0.0, 0.0]], [[-2.0, 0.0, 0.0]]
    c = row(r[0], w[0])[3]
    out = filtered((1.0, 0.5, 0.0), r, w)  # towards it at 1 m/s^2, a little aside
    np.testing.assert_allclose(out, [c, 0.5, 0.0], rtol=0, atol=1e-15)  # along the pair
    assert out[1] == 0.5 and out[2] == 0.0
    # a command along the side: the ball bound takes the rest (the circle of plane and ball)
    out = filtered((0.0, 2.0, 0.0), r, w)
    np.testing.assert_allclose(out, [c, math.sqrt(BOUND**2 - c**2), 0.0], rtol=1e-12)
    # k_pa: the constraint is on k_pa F, the answer in force units
    out = filtered((1.0, 0.5, 0.0), r, w, k_pa=2.0)
    np.testing.assert_allclose(out, [c / 2.0, 0.5, 0.0], rtol=1e-15)


def qp(a, cons, bound):
    """The QP min |x - a|^2 s.t. cons[:, :3] x <= cons[:, 3], |x| <= bound, by SLSQP."""
    constraints = [{"type": "ineq", "fun": lambda x, c=c: c[3] - c[:3] @ x} for c in cons]
    constraints.append({"type": "ineq", "fun": lambda x: bound**2 - x @ x})
    res = minimize(lambda x: (x - a) @ (x - a), np.zeros(3), constraints=constraints,
                   method="SLSQP", options={"ftol": 1e-14, "maxiter": 500})  # fmt: skip
    return res.x


def feasible_rows(rng, k, planar=0.0):
    """``k`` random unit normals (a share ``planar`` of them in the plane) and rows that keep
    a point drawn first inside the ball: ``(normals, rows)``."""
    inner = rng.normal(size=3)
    inner *= rng.uniform(0.0, 0.9 * BOUND) / np.linalg.norm(inner)
    n = rng.normal(size=(k, 3))
    n /= np.linalg.norm(n, axis=1)[:, None]
    if planar:
        n[rng.random(k) < planar, 2] = 0.0
        n /= np.linalg.norm(n, axis=1)[:, None]
    return n, np.column_stack([n, n @ inner + rng.uniform(0.0, 0.5, size=k)])


@pytest.mark.parametrize("seed", range(6))
def test_the_projection_is_the_qp_answer_and_keeps_every_constraint(seed):
    """Random feasible sets of 1-4 constraints (each keeps a point inside the ball that
    is drawn first): the answer keeps them all and the ball, and is the QP's optimum."""
    rng = np.random.default_rng(seed)
    for _ in range(20):
        k = int(rng.integers(1, 5))
        _, cons = feasible_rows(rng, k, planar=0.3)
        a = rng.normal(scale=2.0, size=3)
        x = np.array(barrier_project(*a, cons, k, BOUND, 2000, False))
        assert np.all(cons[:, :3] @ x <= cons[:, 3] + 1e-9)
        assert x @ x <= BOUND**2 + 1e-9
        np.testing.assert_allclose(x, qp(a, cons, BOUND), atol=1e-5)


def most_kept(cons, bound):
    """The least t with some |x| <= bound keeping cons[:, :3] x <= cons[:, 3] + t (SLSQP)."""
    constraints = [{"type": "ineq", "fun": lambda z, c=c: c[3] + z[3] - c[:3] @ z[:3]}
                   for c in cons]  # fmt: skip
    constraints.append({"type": "ineq", "fun": lambda z: bound**2 - z[:3] @ z[:3]})
    res = minimize(lambda z: z[3], np.array([0.0, 0.0, 0.0, 10.0]), constraints=constraints,
                   method="SLSQP", options={"ftol": 1e-14, "maxiter": 500})  # fmt: skip
    return res.x[3]


def test_relax_loosens_contradicting_rows_by_the_least_uniform_slack():
    """A neighbour inside D_s straight ahead (c = -bound: only a full push away keeps it)
    and a second binding row: no command keeps both. The plain sweeps end on the last
    row's side; ``relax`` breaks neither by more than the least slack that some command in
    the ball needs, and both by that slack (the rows are not kept one at the other's cost)."""
    cons = np.array([[1.0, 0.0, 0.0, -BOUND], [-0.6, 0.8, 0.0, -0.5]])
    plain = np.array(barrier_project(1.0, 0.5, 0.0, cons, 2, BOUND, 50, False))
    relaxed = np.array(barrier_project(1.0, 0.5, 0.0, cons, 2, BOUND, 50, True))
    t = most_kept(cons, BOUND)
    assert t > 0.3  # the rows contradict each other inside the ball
    broken = cons[:, :3] @ relaxed - cons[:, 3]
    np.testing.assert_allclose(broken, [t, t], atol=2e-4)
    assert np.max(cons[:, :3] @ plain - cons[:, 3]) > t + 0.1
    assert relaxed @ relaxed <= BOUND**2 + 1e-12


@pytest.mark.parametrize("seed", range(3))
def test_relax_leaves_every_answer_that_keeps_its_rows_as_it_is(seed):
    """On feasible sets (those of the QP test above) ``relax`` changes nothing, bit for
    bit; on random sets, feasible or not, its answer stays in the ball and breaks no row by
    more than the plain one's (the sweeps approach the least slack slowly, where the loosened
    set is a single point: 50 sweeps leave it larger, the two-row case above aside)."""
    rng = np.random.default_rng(seed)
    improved = 0
    for _ in range(20):
        k = int(rng.integers(2, 6))
        n, feasible = feasible_rows(rng, k)
        a = rng.normal(scale=2.0, size=3)
        plain = barrier_project(*a, feasible, k, BOUND, 2000, False)
        assert barrier_project(*a, feasible, k, BOUND, 2000, True) == plain
        cons = np.column_stack([n, rng.uniform(-BOUND, 0.5, size=k)])
        plain = np.array(barrier_project(*a, cons, k, BOUND, 50, False))
        relaxed = np.array(barrier_project(*a, cons, k, BOUND, 50, True))
        assert relaxed @ relaxed <= BOUND**2 + 1e-9
        worst = np.max(cons[:, :3] @ relaxed - cons[:, 3])
        # by construction: the plain answer, or one that keeps the rows loosened by less
        assert worst <= np.max(cons[:, :3] @ plain - cons[:, 3]) + RELAX_TOLERANCE
        if worst < np.max(cons[:, :3] @ plain - cons[:, 3]) - 1e-3:
            improved += 1
    assert improved >= 5  # it loosens the contradicting sets


def test_the_controller_applies_the_filter_last():
    """A chased agent (the ``scale`` preset: escape kept whole first) flying at 1 m/s along
    +x, the interferer 3 m behind it, towards a neighbour ahead that closes at 2 m/s: the
    filter's output is the force, its change the ``barrier`` term; a neighbour at the lattice
    spacing gives none."""

    def step(rel, nvel, barrier):
        cfg = ControllerConfig(preset="scale", barrier=barrier)
        ctrl = controller.SwarmController(0, SwarmParams(), cfg)
        rel = np.asarray(rel, dtype=float).reshape(-1, 3)
        odo = controller.Odometry(np.zeros(3), np.array([1.0, 0.0, 0.0]))
        return ctrl.step(odo, controller.Perception(
            time=0.0, neighbor_ids=np.arange(1, len(rel) + 1), neighbor_positions=rel,
            neighbor_velocities=np.asarray(nvel, dtype=float).reshape(-1, 3),
            interferer_positions=np.array([[-3.0, 0.0, 0.0]]),
        ), [])  # fmt: skip

    rel, nvel = [[2.6, 0.0, 0.0], [0.0, 5.0, 0.0]], [[-1.0, 0.0, 0.0], [1.0, 0.0, 0.0]]
    off, on = step(rel, nvel, None), step(rel, nvel, GAMMA)
    w = np.array(nvel) - [1.0, 0.0, 0.0]
    cons = [row(r, v) for r, v in zip(rel, w, strict=True)]
    assert cons[0][3] < BOUND <= cons[1][3]  # the first can bind, the second cannot
    assert off.force[0] > cons[0][3]  # the plain command (the escape) breaks the barrier
    want = filtered(off.force, rel, w)
    np.testing.assert_allclose(want[0], cons[0][3], rtol=1e-12)  # cut to the constraint
    np.testing.assert_array_equal(on.force, want)
    np.testing.assert_array_equal(on.terms["barrier"], want - off.force)
    far = [[3.4, 0.0, 0.0]], [[1.0, 0.0, 0.0]]
    plain, kept = step(*far, None), step(*far, GAMMA)
    np.testing.assert_array_equal(kept.force, plain.force)
    assert "barrier" not in kept.terms


def _every_kind_of_row(rng, m):
    """``m`` rows (r, w) of every kind the barrier tells apart: zero rows, rows at or inside
    ``DIST``, rows beyond r_B = 8 m or exactly at it, rows whose |w| exceeds a gate of 3 m/s,
    rows closing faster than a deadband of 0.5 m/s, slower, and parting."""
    unit = rng.normal(size=(m, 3))
    unit /= np.linalg.norm(unit, axis=1, keepdims=True)
    d = rng.choice([0.0, 0.5, DIST, 1.5, 3.0, 6.0, 8.0, 9.0], size=m)
    d = np.where(rng.random(m) < 0.5, d, rng.uniform(0.0, 9.0, size=m))
    rel = unit * d[:, None]
    rel[d == 8.0] = (8.0, 0.0, 0.0)  # exactly at r_B
    closing = rng.choice([-4.0, -2.0, -0.6, -0.5, -0.2, 0.0, 0.3, 2.0], size=m)
    w = -unit * closing[:, None] + rng.normal(scale=0.4, size=(m, 3))
    return rel, w


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_the_rows_and_the_filter_equal_their_plain_twins(seed):
    rng = np.random.default_rng(seed)
    rel, w = _every_kind_of_row(rng, 400)
    deadband, gate, r_b, k_pa, sweeps = 0.5, 3.0, 8.0, 1.5, 50
    opts = (DIST, BRAKE, GAMMA, BOUND, deadband, gate)
    for j in range(len(rel)):
        got = barrier_row(*rel[j], *w[j], *opts)
        assert np.array_equal(got, naive.barrier_row(*rel[j], *w[j], *opts)), j
    kinds = [naive.barrier_row(*rel[j], *w[j], *opts)[3] for j in range(len(rel))]
    assert {-BOUND, math.inf} <= set(kinds) and any(abs(c) < BOUND for c in kinds)
    acted = 0
    for a in range(40):  # agents of 10 rows each, each with its own command
        r, v = rel[10 * a : 10 * a + 10], w[10 * a : 10 * a + 10]
        f = rng.normal(scale=2.0, size=3)
        got = barrier_filter(*f, r, v, 0, 10, r_b, k_pa, *opts[:4], sweeps, deadband, gate, False)
        cons, broken = naive.barrier_constraints(*(k_pa * f), r, v, r_b, *opts)
        want = tuple(f)
        if broken:
            acted += 1
            x = barrier_project(*(k_pa * f), cons, len(cons), BOUND, sweeps, False)
            want = (x[0] / k_pa, x[1] / k_pa, x[2] / k_pa)
        assert np.array_equal(got, want), a
    assert 5 < acted < 40


@pytest.mark.parametrize("relax", [False, True])
@pytest.mark.parametrize("relative", [True, False])
@pytest.mark.parametrize("seed", [1, 2])
def test_the_batch_pass_equals_the_reference_call_agent_by_agent(relative, seed, relax):
    params = SwarmParams()
    cfg = ControllerConfig(
        barrier=GAMMA, barrier_distance=1.2, barrier_braking=1.5, barrier_relax=relax
    )
    args = barrier_args(cfg, params.safety_distance, params.k_pa)
    pos, vel, _, o_start, rel, nvel, _, _ = _world(seed, 300, spread=4.0)
    rng = np.random.default_rng(seed)
    total = rng.normal(scale=1.5, size=(len(pos), 3))
    desired = rng.normal(size=(len(pos), 3))
    k = (0.1, 0.5, 0.01)
    want_total, want_desired = total.copy(), desired.copy()
    acted = 0
    for a in range(len(pos)):
        r = rel[o_start[a] : o_start[a + 1]]
        v = nvel[o_start[a] : o_start[a + 1]]
        inside = np.linalg.norm(r, axis=1) <= params.neighbor_radius
        absolute = vel[a] + v[inside] if relative else v[inside]  # as the reference forms it
        f = np.array(barrier_filter(
            *total[a], np.ascontiguousarray(r[inside]), np.ascontiguousarray(absolute - vel[a]),
            0, int(inside.sum()), params.neighbor_radius, *args,
        ))  # fmt: skip
        if not np.array_equal(f, total[a]):
            acted += 1
            want_total[a] = f
            want_desired[a] = pos[a] + vel[a] * k[0] + k[1] * f * k[2]
    assert acted > 10  # the filter acts on these swarms
    runs = ((barrier_forces.serial, 1), (barrier_forces.parallel, 1), (barrier_forces.parallel, 3))
    for variant, parts in runs:
        t, d = total.copy(), desired.copy()
        variant(
            pos, vel, o_start, rel, nvel, relative, t, d, params.neighbor_radius, *args, *k, parts
        )
        np.testing.assert_array_equal(t, want_total)
        np.testing.assert_array_equal(d, want_desired)


def test_the_filter_hands_the_projection_one_signature():
    # barrier_filter passes its row count as int64: typed from its first value it would also
    # be a Literal[int](0), and the projection would compile twice. The filter is compiled
    # anew, without the cache (a kernel loaded from the cache does not type its calls).
    fresh = numba.njit(nogil=True, error_model="numpy", cache=False)(barrier_filter.py_func)
    args = barrier_args(
        ControllerConfig(barrier=GAMMA, barrier_distance=1.2, barrier_braking=1.5),
        SwarmParams().safety_distance, SwarmParams().k_pa,
    )  # fmt: skip
    rel = np.array([[1.0, 0.0, 0.0], [0.0, 1.2, 0.0]])
    w = np.array([[-2.0, 0.0, 0.0], [0.0, -2.0, 0.0]])  # both closing fast
    f = fresh(1.0, 1.0, 0.0, rel, w, 0, 2, 10.0, *args)
    assert f == barrier_filter(1.0, 1.0, 0.0, rel, w, 0, 2, 10.0, *args) != (1.0, 1.0, 0.0)
    assert {sig[4] for sig in barrier_project.signatures} == {numba.types.int64}


def test_both_engines_run_the_barrier_bit_for_bit():
    engines_agree_on(["controller.barrier=1.0", "controller.barrier_distance=1.5"])


def test_both_engines_run_the_relaxed_barrier_bit_for_bit():
    options = ["controller.barrier=1.0", "controller.barrier_distance=1.5"]
    engines_agree_on([*options, "controller.barrier_relax=true"])
    plain = run(load_scenario("open-flock", [*SMALL, *options]))
    relaxed = run(load_scenario("open-flock", [*SMALL, *options, "controller.barrier_relax=true"]))
    assert not np.array_equal(plain.final_positions, relaxed.final_positions)  # it acts


def test_both_presets_leave_it_off():
    assert PRESETS["paper"]["barrier"] is None and PRESETS["scale"]["barrier"] is None
    assert ControllerConfig(preset="scale").barrier is None


@pytest.mark.parametrize(
    ("override", "field"),
    [
        ("controller.barrier=0", "barrier"),
        ("controller.barrier=-1", "barrier"),
        ("controller.barrier_distance=0", "barrier_distance"),
        ("controller.barrier_acceleration=abc", "barrier_acceleration"),
        ("controller.barrier_braking=-2", "barrier_braking"),
        ("controller.barrier_sweeps=0", "barrier_sweeps"),
        ("controller.barrier_sweeps=1.5", "barrier_sweeps"),
    ],
)
def test_bad_barrier_values_are_one_line_naming_the_field(override, field):
    one_line_error(override, field)


@pytest.mark.slow
def test_the_parallel_pass_hands_its_body_the_serial_loops_signature(monkeypatch):
    # The batch pass's parallel loop calls the body that the serial loop calls, its run's
    # index as int64 from both (a prange index is unsigned: the body would compile again).
    # The parallel variant is compiled anew, without the cache (a variant loaded from the
    # cache does not type its calls).
    from shoal.onboard.batch import forces

    fresh = numba.njit(parallel=True, nogil=True, error_model="numpy", cache=False)
    monkeypatch.setattr(barrier_forces, "parallel", fresh(barrier_forces.parallel.py_func))
    params = SwarmParams()
    args = barrier_args(ControllerConfig(barrier=GAMMA), params.safety_distance, params.k_pa)
    pos, vel, _, o_start, rel, nvel, _, _ = _world(3, 300, spread=4.0)
    total, desired = np.ones((len(pos), 3)), np.zeros((len(pos), 3))
    for variant in (barrier_forces.serial, barrier_forces.parallel):
        variant(
            pos, vel, o_start, rel, nvel, True, total, desired, params.neighbor_radius, *args,
            0.1, 0.5, 0.01, 2,
        )  # fmt: skip
    assert {sig[0] for sig in forces._barrier_part.signatures} == {numba.types.int64}
