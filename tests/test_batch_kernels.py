"""The batch force kernel against its plain twin (tests/naive.py) and the reference.

The tuned kernel (blocks, scratch, index lists, threads) must give the plain twin's bits on
every input; the twin must give the reference's ``mode_forces`` (one agent at a time).
"""

from __future__ import annotations

import numpy as np
import pytest

import naive
from shoal.boundary import Mode
from shoal.onboard import controller, forces
from shoal.onboard.batch.forces import force_options, force_params, mode_forces, plain_sets
from shoal.onboard.controller import ControllerConfig
from shoal.onboard.params import SeparationParams, SwarmParams


def _world(seed: int, n: int, spread: float = 9.0):
    """Random perceptions of n agents: neighbours within and beyond r_B (some at distance 0
    and on the break points' scale), interferers near and far, random modes."""
    rng = np.random.default_rng(seed)
    counts = rng.integers(0, 12, size=n)
    counts[rng.random(n) < 0.1] = 0
    o_start = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    p = int(o_start[-1])
    rel = rng.normal(size=(p, 3))
    rel *= (rng.uniform(0.0, spread, size=p) / np.linalg.norm(rel, axis=1))[:, None]
    rel[rng.random(p) < 0.03] = 0.0
    rel[rng.random(p) < 0.2, 2] = 0.0
    nvel = rng.normal(scale=1.5, size=(p, 3))
    icounts = rng.integers(0, 3, size=n)
    i_start = np.concatenate([[0], np.cumsum(icounts)]).astype(np.int64)
    irel = rng.normal(scale=5.0, size=(int(i_start[-1]), 3))
    modes = rng.integers(0, 3, size=n).astype(np.int8)
    pos = rng.normal(scale=20.0, size=(n, 3))
    vel = rng.normal(size=(n, 3))
    return pos, vel, modes, o_start, np.ascontiguousarray(rel), nvel, i_start, irel


PARAMS = [
    (SwarmParams(), ControllerConfig()),
    (SwarmParams(), ControllerConfig(interferer_as_obstacle=True)),
    (
        SwarmParams(),
        ControllerConfig(
            interferer_as_obstacle=True,
            obstacle_separation=SeparationParams(d_max=6.0, d_s=2.0, k1=30.0, k2=200.0),
        ),
    ),
]


@pytest.mark.parametrize("case", range(len(PARAMS)))
@pytest.mark.parametrize("relative", [True, False])
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_tuned_kernel_equals_its_plain_twin(case, relative, seed):
    params, config = PARAMS[case]
    prm, sets = force_params(params, config)
    k = forces.desired_coefficients(0.1, params)
    pos, vel, modes, o_start, rel, nvel, i_start, irel = _world(seed, 300)
    args = (pos, vel, modes, o_start, rel, nvel, relative, i_start, irel)
    want_total, want_desired = naive.mode_forces(
        *args, prm, sets, config.interferer_as_obstacle, *k
    )
    options = force_options(config, params.k_pa)
    for variant in (mode_forces.serial, mode_forces.parallel):
        for parts in (1, 2, 3, 7):
            total, desired = variant(
                *args, *plain_sets(prm, sets), config.interferer_as_obstacle, *k, parts, *options
            )
            assert np.array_equal(total, want_total), (variant, parts)
            assert np.array_equal(desired, want_desired), (variant, parts)


@pytest.mark.parametrize("case", range(len(PARAMS)))
def test_plain_twin_equals_the_reference_mode_forces(case):
    """Agent by agent: the twin's F_T is the sum of the reference's mode_forces terms."""
    params, config = PARAMS[case]
    prm, sets = force_params(params, config)
    pos, vel, modes, o_start, rel, nvel, i_start, irel = _world(7, 120)
    total, _ = naive.mode_forces(
        pos, vel, modes, o_start, rel, nvel, False, i_start, irel, prm, sets,
        config.interferer_as_obstacle, *forces.desired_coefficients(0.1, params),
    )  # fmt: skip
    for a in range(len(modes)):
        r = rel[o_start[a] : o_start[a + 1]]
        v = nvel[o_start[a] : o_start[a + 1]]
        inside = np.linalg.norm(r, axis=1) <= params.neighbor_radius
        intr = irel[i_start[a] : i_start[a + 1]]
        terms = controller.mode_forces(
            Mode(int(modes[a])), params, r[inside], v[inside], intr,
            intr if config.interferer_as_obstacle else None, config.obstacle_separation,
        )  # fmt: skip
        np.testing.assert_allclose(total[a], np.sum(list(terms.values()), axis=0), atol=1e-12)


def test_a_passive_agent_repels_the_interferer_with_its_passive_set():
    """The interferer as an obstacle, sensed by a Passive agent: without an explicit obstacle
    set it acts with the agent's own (Passive) separation set on both engines."""
    params = SwarmParams()
    config = ControllerConfig(interferer_as_obstacle=True)
    prm, sets = force_params(params, config)
    assert sets.passive_obstacle == sets.passive_separation != sets.separation
    one = np.zeros((1, 3))
    irel = np.array([[2.2, 0.4, 0.0]])  # inside l + d_max of both sets
    starts = np.array([0, 0], dtype=np.int64), np.array([0, 1], dtype=np.int64)
    for mode in (Mode.NORMAL, Mode.PASSIVE):
        total, _ = mode_forces(
            one, one, np.array([int(mode)], dtype=np.int8), starts[0], np.zeros((0, 3)),
            np.zeros((0, 3)), False, starts[1], irel, *plain_sets(prm, sets), True,
            *forces.desired_coefficients(0.1, params), 1, *force_options(config, params.k_pa),
        )  # fmt: skip
        terms = controller.mode_forces(
            mode, params, np.zeros((0, 3)), np.zeros((0, 3)), irel, irel, None
        )
        np.testing.assert_array_equal(total[0], np.sum(list(terms.values()), axis=0))
        if mode == Mode.PASSIVE:
            sep = params.passive_separation
            kappa = forces.separation_magnitude(np.linalg.norm(irel[0]), params, sep)
            assert np.allclose(total[0], -kappa * irel[0] / np.linalg.norm(irel[0]))


@pytest.mark.parametrize("sort", [True, False])
def test_row_starts_count_each_owners_rows(sort):
    # counted run by run: the offsets of a count row by row, sorted owners or not, into a
    # buffer whatever it held before
    from shoal.boundary import row_starts, row_starts_into

    rng = np.random.default_rng(3)
    for n, p in ((1, 0), (1, 5), (7, 0), (50, 300), (400, 6_000)):
        owner = rng.integers(0, n, p)
        owner[: p // 3] = owner[0] if p else 0  # a long run
        owner = np.sort(owner) if sort else owner
        want = np.concatenate([[0], np.cumsum(np.bincount(owner, minlength=n))])
        np.testing.assert_array_equal(row_starts(owner, n), want)
        out = np.full(n + 1, -9, dtype=np.int64)
        row_starts_into(owner, out)
        np.testing.assert_array_equal(out, want)


def test_every_caller_gives_the_force_kernel_one_signature():
    """The force kernel takes no default: numba types an omitted argument as a constant of
    its own, and a caller leaving one out compiles the largest kernel again. The options
    after ``parts`` come from ``force_options``, a bool or a float each, whatever the
    configuration (so a run with every option and one with none share the machine code),
    and the parameter sets from ``plain_sets``."""
    import inspect

    names = list(inspect.signature(mode_forces.serial.py_func).parameters.values())
    assert all(p.default is inspect.Parameter.empty for p in names)
    after = [p.name for p in names][[p.name for p in names].index("parts") + 1 :]
    every = ControllerConfig(
        separation_aggregation="sum", separation_priority=2, separation_braking=1,
        separation_braking_deadband=1, priority_first="larger", separation_braking_reaction=1,
        anticipation=1, priority_guard=2, escape_floor=1, escape_aside=1,
    )  # fmt: skip
    for config in (ControllerConfig(), every):
        options = force_options(config, SwarmParams().k_pa)
        assert len(options) == len(after)
        kinds = [type(o) for o in options]
        assert kinds == [type(o) for o in force_options(ControllerConfig(), 1.0)]
        assert set(kinds) <= {bool, float}
        # the parameter sets as plain tuples of floats (a NamedTuple types as another signature)
        for part in plain_sets(*force_params(SwarmParams(), config)):
            assert type(part) is tuple and {type(x) for x in part} == {float}
