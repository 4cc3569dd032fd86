"""The paper's virtual forces: magnitude functions and the forces of one agent (or many).

Everything here is a pure function of numpy arrays. Distances are raw centre-to-centre
distances ``||p_ji||`` in metres; the ``p = ||p|| - l`` transformation and the ``l_min`` clamp
are done inside (:mod:`shoal.onboard.equations`), so callers never repeat them.

Forces are dimensionless; with the paper's unit virtual mass ``m = 1`` they are the virtual
acceleration that :func:`desired_position` turns into the next position reference.

The force functions take relative vectors ``rel`` of shape ``(P, 3)`` (``p_ji = p_i - p_j``,
metres, or neighbour velocities in m/s) and return the force of one agent, shape ``(3,)``. Given
``owner`` (shape ``(P,)``, the index of the agent each row belongs to) and ``n_agents`` they
return the forces of all agents at once, shape ``(n_agents, 3)``, averaging each agent's rows
over that agent's own count ``n``: the batch engine and the single-agent controller therefore
share one implementation of every equation. An agent with no rows gets a zero force.

Each magnitude function is written once, as a compiled scalar function in
:mod:`shoal.onboard.equations`; the public array functions below map them over their input, and the
batch engine (:mod:`shoal.onboard.batch`) calls the same scalar functions from its own compiled
loops: one implementation of every equation, the same arithmetic (bit for bit) on both paths.

What this module is not: it knows nothing of modes, messages or sensing; see
:mod:`shoal.onboard.controller` for which forces act in which mode.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from shoal.jit import jit
from shoal.onboard.equations import (
    MASS,
    clamped_gap_scalar,
    cohesion_eps,
    desired_axis,
    escape_sigma,
    following_zeta,
    norm3,
    radial_term,
    rejoin_aside,
    rejoin_pull,
    separation_kappa,
    tether_pull,
    ttc_row,
)
from shoal.onboard.params import CohesionParams, SeparationParams, SwarmParams

__all__ = [
    "MASS",
    "alignment_force",
    "anticipation_sum",
    "braked_separation_magnitude",
    "braking_distance",
    "clamped_gap",
    "closing",
    "cohesion_force",
    "cohesion_magnitude",
    "desired_coefficients",
    "desired_position",
    "escape_force",
    "escape_magnitude",
    "following_force",
    "following_magnitude",
    "nearest_distance",
    "nearest_index",
    "nearest_row",
    "radial_mean",
    "radial_sum",
    "rally_step",
    "rally_sums",
    "rejoin_away",
    "rejoin_memory",
    "rejoin_step",
    "rejoin_sums",
    "rejoin_within",
    "separation_first",
    "separation_force",
    "separation_magnitude",
    "separation_sum_force",
    "tether_step",
    "tether_sums",
]

Array = NDArray[np.float64]


def desired_coefficients(dt: float, params: SwarmParams) -> tuple[float, float, float]:
    """``(dt, k_pa / 2, dt^2)``: the constants of :func:`desired_axis` for a control period."""
    return float(dt), 0.5 * params.k_pa, float(dt) ** 2


# -- array kernels over those functions ---------------------------------------------------------


@jit
def _map_clamped_gap(d, safety, lmin):
    out = np.empty_like(d)
    for k in range(d.size):
        out[k] = clamped_gap_scalar(d[k], safety, lmin)
    return out


@jit
def _map_cohesion(d, safety, d_min, d_c, k1, k2, k3, delta):
    out = np.empty_like(d)
    for k in range(d.size):
        out[k] = cohesion_eps(d[k], safety, d_min, d_c, k1, k2, k3, delta)
    return out


@jit
def _map_separation(d, safety, lmin, d_max, d_s, k1, k2, delta):
    out = np.empty_like(d)
    for k in range(d.size):
        out[k] = separation_kappa(d[k], safety, lmin, d_max, d_s, k1, k2, delta)
    return out


@jit
def _map_escape(d, safety, lmin, d_e2, k):
    out = np.empty_like(d)
    for k_ in range(d.size):
        out[k_] = escape_sigma(d[k_], safety, lmin, d_e2, k)
    return out


@jit
def _map_following(v, k, k_v, d):
    out = np.empty_like(v)
    for k_ in range(v.size):
        out[k_] = following_zeta(v[k_], k, k_v, d)
    return out


@jit
def _map_desired(p, v, f, dt, c, dt2):
    out = np.empty_like(p)
    for k in range(p.size):
        out[k] = desired_axis(p[k], v[k], f[k], dt, c, dt2)
    return out


@jit
def _row_norms(rel):
    out = np.empty(rel.shape[0])
    for k in range(rel.shape[0]):
        out[k] = norm3(rel[k, 0], rel[k, 1], rel[k, 2])
    return out


@jit
def _radial_rows(rel, mags):
    out = np.empty_like(rel)
    for k in range(rel.shape[0]):
        out[k, 0], out[k, 1], out[k, 2] = radial_term(rel[k, 0], rel[k, 1], rel[k, 2], mags[k])
    return out


@jit
def _mean_rows(rows):
    acc = np.zeros(3)
    for k in range(rows.shape[0]):
        for a in range(3):
            acc[a] += rows[k, a]
    if rows.shape[0] > 0:
        for a in range(3):
            acc[a] /= rows.shape[0]
    return acc


@jit
def _sum_rows(rows):
    acc = np.zeros(3)
    for k in range(rows.shape[0]):
        for a in range(3):
            acc[a] += rows[k, a]
    return acc


@jit
def _segment_mean_rows(rows, owner, n_agents):
    total = np.zeros((n_agents, 3))
    count = np.zeros(n_agents)
    for k in range(rows.shape[0]):
        o = owner[k]
        count[o] += 1.0
        for a in range(3):
            total[o, a] += rows[k, a]
    for o in range(n_agents):
        c = max(count[o], 1.0)
        for a in range(3):
            total[o, a] /= c
    return total


def _flat(distance: ArrayLike) -> tuple[Array, tuple[int, ...]]:
    d = np.asarray(distance, dtype=float)
    return np.ascontiguousarray(d).reshape(-1), d.shape


# -- public functions -----------------------------------------------------------------------------


def clamped_gap(distance: ArrayLike, params: SwarmParams) -> Array:
    """``||p|| - l``, clamped to ``l_min`` when ``||p|| <= l + l_min`` (p_S, p_E), in m."""
    d, shape = _flat(distance)
    return _map_clamped_gap(d, params.safety_distance, params.min_gap).reshape(shape)


def cohesion_magnitude(
    distance: ArrayLike, params: SwarmParams, section: CohesionParams | None = None
) -> Array:
    """epsilon_i of the raw distance ``||p_ji||`` (m); dimensionless, >= 0.

    ``section`` overrides ``params.cohesion`` (Passive mode uses its own set). With
    ``p = ||p_ji|| - l``: 0 for ``p <= d_min``, ``k_1C (p - d_min)^2`` below ``d_C``, and
    ``k_2C log(k_3C (p - d_C) + 1) + delta_C`` from ``d_C`` on.
    """
    c = section or params.cohesion
    d, shape = _flat(distance)
    out = _map_cohesion(d, params.safety_distance, c.d_min, c.d_c, c.k1, c.k2, c.k3, c.delta)
    return out.reshape(shape)


def separation_magnitude(
    distance: ArrayLike, params: SwarmParams, section: SeparationParams | None = None
) -> Array:
    """kappa_i of the raw distance ``||p_ji||`` (m); dimensionless, >= 0, finite at 0.

    ``section`` overrides ``params.separation`` (Passive mode, or an obstacle set).
    """
    s = section or params.separation
    d, shape = _flat(distance)
    out = _map_separation(
        d, params.safety_distance, params.min_gap, s.d_max, s.d_s, s.k1, s.k2, s.delta
    )
    return out.reshape(shape)


def escape_magnitude(distance: ArrayLike, params: SwarmParams) -> Array:
    """sigma_r of the raw agent-interferer distance ``||p_jr||`` (m); >= 0, finite at 0.

    Zero where ``p_E >= d_E2``: the equation compares the clamped gap ``p_E`` (not the raw
    distance) with ``d_E2``, so sigma vanishes at a raw distance of ``d_E2 + l``.
    """
    e = params.escape
    d, shape = _flat(distance)
    return _map_escape(d, params.safety_distance, params.min_gap, e.d_e2, e.k).reshape(shape)


def following_magnitude(speed: ArrayLike, params: SwarmParams) -> Array:
    """zeta_i = k_F log(k_V ||v_i|| + d_F) of a neighbour's speed (m/s); >= 0 for d_F >= 1."""
    f = params.following
    v, shape = _flat(speed)
    return _map_following(v, f.k, f.k_v, f.d).reshape(shape)


def _norms(rel: Array) -> Array:
    return _row_norms(np.ascontiguousarray(rel, dtype=float))


def _segment_mean(rows: Array, owner: NDArray[np.intp] | None, n_agents: int | None) -> Array:
    """Mean of ``rows`` (P, 3), per owner if given; zero where there are no rows."""
    rows = np.ascontiguousarray(rows, dtype=float)
    if owner is None:
        return _mean_rows(rows)
    if n_agents is None:
        raise ValueError("n_agents is required together with owner")
    return _segment_mean_rows(rows, np.asarray(owner, dtype=np.intp), int(n_agents))


def _as_rows(rel: ArrayLike) -> Array:
    a = np.asarray(rel, dtype=float)
    if a.ndim == 1 and a.size == 0:
        return a.reshape(0, 3)
    if a.ndim != 2 or a.shape[1] != 3:
        raise ValueError(f"expected relative vectors of shape (P, 3), got {a.shape}")
    return a


def radial_mean(
    rel: ArrayLike,
    magnitude: ArrayLike,
    owner: NDArray[np.intp] | None = None,
    n_agents: int | None = None,
) -> Array:
    """``1/n sum_i magnitude_i p_i / ||p_i||``: the common shape of C, S, E and F.

    A row of zero length contributes a zero vector (its direction is undefined) but still
    counts in ``n``.
    """
    rel = np.ascontiguousarray(_as_rows(rel))
    mags = np.ascontiguousarray(np.broadcast_to(np.asarray(magnitude, dtype=float), len(rel)))
    return _segment_mean(_radial_rows(rel, mags), owner, n_agents)


def radial_sum(rel: ArrayLike, magnitude: ArrayLike) -> Array:
    """``sum_i magnitude_i p_i / ||p_i||`` over the rows of one agent, (3,): the sum that
    :func:`radial_mean` divides by ``n`` (the ``separation_aggregation: sum`` option)."""
    rel = np.ascontiguousarray(_as_rows(rel))
    mags = np.ascontiguousarray(np.broadcast_to(np.asarray(magnitude, dtype=float), len(rel)))
    return _sum_rows(_radial_rows(rel, mags))


def separation_sum_force(
    rel: ArrayLike, params: SwarmParams, section: SeparationParams | None = None
) -> Array:
    """F_S summed, not averaged: ``-sum kappa_i p_ji/||p_ji||`` of one agent, (3,).

    The model option ``controller.separation_aggregation: sum``: each close neighbour pushes
    with its full kappa however many neighbours the agent has (the paper's mean divides it by
    n, so a crowded neighbourhood dilutes the push of the one neighbour that is too close).
    kappa is zero beyond ``l + d_max``, so only the close neighbours add to the sum.
    """
    rel = _as_rows(rel)
    return -radial_sum(rel, separation_magnitude(_norms(rel), params, section))


@jit(inline="always")
def braking_distance(rx, ry, rz, d, wx, wy, wz, decel, deadband, reaction, quadrature=False):
    """How far a neighbour closes in before a braking at ``decel`` stops the approach, m.

    ``(rx, ry, rz)`` the neighbour's position relative to the agent (m) of norm ``d``,
    ``(wx, wy, wz)`` the neighbour's velocity relative to the agent (m/s), ``decel`` the
    braking deceleration (m/s^2, > 0), ``deadband`` (m/s, >= 0) the closing speed ignored
    (estimation noise). With the closing speed ``v_c = -r . w / d - deadband``:
    ``v_c^2 / (2 decel)`` when positive, else 0. ``reaction`` (s, >= 0) adds the distance
    closed before the braking starts, ``v_c * reaction`` (the option
    ``controller.separation_braking_reaction``; 0: none). ``quadrature`` (the option
    ``controller.separation_braking_deadband_kind: quadrature``) takes the soft deadband
    instead: ``(u^2 - deadband^2) / (2 decel)`` with the raw closing speed ``u = -r . w / d``
    when ``u > deadband``, else 0 (the reaction term keeps ``v_c``). The
    ``separation_braking`` option subtracts the result from the distance that separation
    sees (speed-dependent spacing).
    """
    # Written without branches on the row's values (selects), so that a loop of it
    # vectorizes: every expression is evaluated, and 0 taken where d or v_c is not positive
    # (their inf / nan are not used).
    vc = -((rx * wx + ry * wy) + rz * wz) / d - deadband
    if quadrature:
        u = vc + deadband
        b = (u * u - deadband * deadband) / (2.0 * decel)
        b = 0.0 if b < 0.0 else b
    else:
        b = vc * vc / (2.0 * decel)
    b = b + vc * reaction if reaction > 0.0 else b
    return 0.0 if (d <= 0.0) | (vc <= 0.0) else b


@jit
def _map_braked(rel, w, decel, deadband, reaction, quadrature):
    out = np.empty(rel.shape[0])
    for k in range(rel.shape[0]):
        r0, r1, r2 = rel[k, 0], rel[k, 1], rel[k, 2]
        d = norm3(r0, r1, r2)
        b = braking_distance(
            r0, r1, r2, d, w[k, 0], w[k, 1], w[k, 2], decel, deadband, reaction, quadrature
        )
        out[k] = d - b
    return out


def braked_separation_magnitude(
    rel: ArrayLike, relative_velocity: ArrayLike, decel: float, params: SwarmParams,
    section: SeparationParams | None = None, deadband: float = 0.0, reaction: float = 0.0,
    quadrature: bool = False,
) -> Array:  # fmt: skip
    """kappa of each row's distance shortened by its :func:`braking_distance`, (P,).

    ``rel`` (P, 3) m the relative positions p_ji, ``relative_velocity`` (P, 3) m/s the
    neighbours' velocities minus the agent's own, ``decel`` m/s^2, ``deadband`` m/s,
    ``reaction`` s, ``quadrature`` the soft deadband (:func:`braking_distance`). The option
    ``controller.separation_braking``: an approaching neighbour is repelled as if it were
    nearer by the distance the pair needs to stop, so the push starts in time at speed.
    """
    rel = np.ascontiguousarray(_as_rows(rel))
    w = np.ascontiguousarray(_as_rows(relative_velocity))
    d = _map_braked(rel, w, float(decel), float(deadband), float(reaction), bool(quadrature))
    return separation_magnitude(d, params, section)


@jit
def _ttc_rows(rel, w, radius, gain, horizon, min_time, deadband):
    ax = ay = az = 0.0
    for k in range(rel.shape[0]):
        ax, ay, az = ttc_row(
            ax, ay, az, rel[k, 0], rel[k, 1], rel[k, 2], w[k, 0], w[k, 1], w[k, 2], radius,
            gain, horizon, min_time, deadband,
        )  # fmt: skip
    return np.array([ax, ay, az])


def anticipation_sum(
    rel: ArrayLike, relative_velocity: ArrayLike, gain: float, horizon: float, radius: float,
    min_time: float, deadband: float = 0.0,
) -> Array:  # fmt: skip
    """The anticipatory (time-to-collision) term of one agent, (3,): the sum over its
    neighbour rows of :func:`shoal.onboard.equations.ttc_row`, in row order, pointing into the
    neighbours (the separation force subtracts it).

    ``rel`` (P, 3) m the relative positions p_ji, ``relative_velocity`` (P, 3) m/s the
    neighbours' estimated velocities minus the agent's own, ``gain`` (m/s^2 s^2), ``horizon``
    tau_0 (s), ``radius`` the contact distance (m), ``min_time`` the clamp of tau (s),
    ``deadband`` the closing speed ignored (m/s): the option ``controller.anticipation``. A
    sum, not a mean: each approaching neighbour counts whatever else is in view.
    """
    rel = np.ascontiguousarray(_as_rows(rel))
    w = np.ascontiguousarray(_as_rows(relative_velocity))
    return _ttc_rows(
        rel, w, float(radius), float(gain), float(horizon), float(min_time), float(deadband)
    )


@jit
def nearest_distance(rel):
    """The distance (m) of the nearest of the rows ``rel`` (P, 3), ``inf`` for none: the
    ``priority_guard`` option's test, each row's :func:`shoal.onboard.equations.norm3` as
    the batch kernel's."""
    d = np.inf
    for k in range(rel.shape[0]):
        dk = norm3(rel[k, 0], rel[k, 1], rel[k, 2])
        if dk < d:
            d = dk
    return d


@jit
def nearest_row(rel, k0, k1):
    """The row of ``rel`` (P, 3) among ``k0 .. k1 - 1`` with the smallest norm (the first of
    equal ones; :func:`shoal.onboard.equations.norm3`), as 3 floats; zeros when there is none.
    The ``rejoin_escape`` option's nearest detected interferer, on both engines."""
    best, qx, qy, qz = np.inf, 0.0, 0.0, 0.0
    for k in range(k0, k1):
        dk = norm3(rel[k, 0], rel[k, 1], rel[k, 2])
        if dk < best:
            best, qx, qy, qz = dk, rel[k, 0], rel[k, 1], rel[k, 2]
    return qx, qy, qz


@jit
def nearest_index(rel):
    """The index of the row of ``rel`` (P, 3) with the smallest norm (the first of equal
    ones; :func:`shoal.onboard.equations.norm3`, as the batch kernel's), -1 for none: the
    ``escape_aside`` option's nearest neighbour."""
    best, at = np.inf, -1
    for k in range(rel.shape[0]):
        dk = norm3(rel[k, 0], rel[k, 1], rel[k, 2])
        if dk < best:
            best, at = dk, k
    return at


@jit(inline="always")
def closing(qx, qy, qz, wx, wy, wz):
    """Whether a neighbour at ``q`` (m) with the velocity ``w`` relative to the agent (m/s)
    comes nearer (``q . w < 0``): the ``escape_aside`` option's test, on both engines."""
    return qx * wx + qy * wy + qz * wz < 0.0


@jit
def rejoin_away(pull, interferer_rel):
    """One agent's rejoining ``pull`` (3,) less its part towards the nearest of its detected
    interferers ``interferer_rel`` (M, 3) m (:func:`shoal.onboard.equations.rejoin_aside`;
    the option ``controller.rejoin_escape``), (3,)."""
    # a literal 0 would type as Literal[int](0): a second signature of nearest_row
    qx, qy, qz = nearest_row(interferer_rel, np.int64(0), interferer_rel.shape[0])
    gx, gy, gz = rejoin_aside(pull[0], pull[1], pull[2], qx, qy, qz)
    return np.array([gx, gy, gz])


def rejoin_memory() -> Array:
    """A fresh memory of the rejoin option (:func:`rejoin_step`), (4,): the unit direction
    to the neighbours last seen (3) and the time (s, NaN: none yet)."""
    return np.full(4, np.nan)


@jit(inline="always")
def rejoin_sums(n, sx, sy, sz, vx, vy, vz, lost_ok, n_min, memory, time, gain, speed):
    """The rejoin option from one agent's sum ``s`` (m) of its ``n`` neighbour rows inside
    r_B (relative positions, in row order): ``(acted, gx, gy, gz)``. With ``n >= n_min`` it
    remembers, in ``memory`` (:func:`rejoin_memory`, in place), the unit direction of ``s /
    n`` (to their centroid; zero when that is the agent itself) and ``time`` (s), and
    nothing acts. With fewer it is lost: if it remembers any and ``lost_ok`` (not Active:
    the chased agent keeps its escape), the pull :func:`shoal.onboard.equations.rejoin_pull`
    (at most ``gain`` m/s^2) to fly at ``speed`` m/s that way, ``v`` (m/s) its own velocity.
    Both engines call this one function."""
    if n >= n_min:
        cx, cy, cz = sx / n, sy / n, sz / n
        cn = np.sqrt(cx * cx + cy * cy + cz * cz)
        if cn > 0.0:
            cx, cy, cz = cx / cn, cy / cn, cz / cn
        memory[0], memory[1], memory[2], memory[3] = cx, cy, cz, time
        return False, 0.0, 0.0, 0.0
    if not lost_ok or not memory[3] == memory[3]:  # Active, or nothing remembered yet
        return False, 0.0, 0.0, 0.0
    gx, gy, gz = rejoin_pull(vx, vy, vz, memory[0], memory[1], memory[2], gain, speed)
    return True, gx, gy, gz


@jit
def rejoin_step(own_vel, rel, lost_ok, n_min, memory, time, gain, speed):
    """One agent's step of the rejoin option (``controller.rejoin``): ``(acted, force)``,
    :func:`rejoin_sums` of its rows. ``own_vel`` (3,) its odometry velocity (m/s), ``rel``
    (P, 3) m the neighbours it localises inside r_B, ``memory`` (:func:`rejoin_memory`)
    updated in place."""
    sx = sy = sz = 0.0
    for k in range(rel.shape[0]):
        sx, sy, sz = sx + rel[k, 0], sy + rel[k, 1], sz + rel[k, 2]
    acted, gx, gy, gz = rejoin_sums(
        rel.shape[0], sx, sy, sz, own_vel[0], own_vel[1], own_vel[2], lost_ok, n_min, memory,
        time, gain, speed,
    )  # fmt: skip
    return acted, np.array([gx, gy, gz])


@jit(inline="always")
def tether_sums(n, sx, sy, sz, wx, wy, wz, passive, n_max, gain):
    """The tether option from one Passive agent's sums of its ``n`` neighbour rows inside
    r_B (``s`` relative positions, m; ``w`` estimated velocities relative to its own, m/s; in
    row order): ``(acted, gx, gy, gz)``. It acts on a ``passive`` agent with at least one and
    fewer than ``n_max`` neighbours (an edge or a tongue of the fleeing swarm), with the pull
    :func:`shoal.onboard.equations.tether_pull` (at most ``gain`` m/s^2). Both engines call
    this one function."""
    if not passive or n < 1 or n >= n_max:
        return False, 0.0, 0.0, 0.0
    gx, gy, gz = tether_pull(n, sx, sy, sz, wx, wy, wz, gain)
    return True, gx, gy, gz


@jit(inline="always")
def rally_sums(px, py, pz, vx, vy, vz, ok, cx, cy, cz, radius, gain, speed):
    """The rally option (``controller.rally``) of one agent: ``(acted, gx, gy, gz)``. ``p``
    its own position and ``v`` its velocity (odometry, m and m/s), ``c`` the rally point (m,
    the same frame: a mission constant every agent is given), ``ok`` whether its mode may
    rally. An agent that may, farther than ``radius`` (m) from the point, flies back at
    ``speed`` (m/s) straight towards it: the pull :func:`shoal.onboard.equations.rejoin_pull`
    along the unit direction to the point, at most ``gain`` (m/s^2). Inside the radius, or
    where it may not, nothing acts. Both engines call this one function."""
    dx, dy, dz = cx - px, cy - py, cz - pz
    d = np.sqrt(dx * dx + dy * dy + dz * dz)
    if not ok or not d > radius:
        return False, 0.0, 0.0, 0.0
    gx, gy, gz = rejoin_pull(vx, vy, vz, dx / d, dy / d, dz / d, gain, speed)
    return True, gx, gy, gz


@jit
def rally_step(own_pos, own_vel, ok, point, radius, gain, speed):
    """One agent's step of the rally option (``controller.rally``): ``(acted, force)``,
    :func:`rally_sums` of its odometry ``own_pos``, ``own_vel`` (3,) and the rally ``point``
    (3,) m."""
    acted, gx, gy, gz = rally_sums(
        own_pos[0], own_pos[1], own_pos[2], own_vel[0], own_vel[1], own_vel[2], ok,
        point[0], point[1], point[2], radius, gain, speed,
    )  # fmt: skip
    return acted, np.array([gx, gy, gz])


@jit
def tether_step(own_vel, rel, vel, passive, n_max, gain):
    """One agent's step of the tether option (``controller.tether``): ``(acted, force)``,
    :func:`tether_sums` of its rows. ``own_vel`` (3,) its odometry velocity (m/s), ``rel``
    (P, 3) m the neighbours it localises inside r_B, ``vel`` (P, 3) m/s their estimated
    (absolute) velocities; each row's relative velocity is ``vel - own_vel``."""
    sx = sy = sz = 0.0
    wx = wy = wz = 0.0
    for k in range(rel.shape[0]):
        sx, sy, sz = sx + rel[k, 0], sy + rel[k, 1], sz + rel[k, 2]
        wx = wx + (vel[k, 0] - own_vel[0])
        wy = wy + (vel[k, 1] - own_vel[1])
        wz = wz + (vel[k, 2] - own_vel[2])
    acted, gx, gy, gz = tether_sums(
        rel.shape[0], sx, sy, sz, wx, wy, wz, passive, n_max, gain
    )  # fmt: skip
    return acted, np.array([gx, gy, gz])


@jit
def _reach(ax, ay, az, rx, ry, rz, budget):
    """lambda > 0 with ``|a + lambda r| = budget``, for ``|a| < budget < |a + r|``."""
    rr = rx * rx + ry * ry + rz * rz
    ar = ax * rx + ay * ry + az * rz
    aa = ax * ax + ay * ay + az * az
    return (-ar + np.sqrt(ar * ar - rr * (aa - budget * budget))) / rr


@jit
def rejoin_within(tx, ty, tz, gx, gy, gz, budget):
    """The rejoining pull ``g`` cut to what the acceleration budget leaves after the agent's
    F_T ``t`` (the option ``controller.rejoin_budget``; ``budget = a_B / k_pa`` as
    :func:`separation_first` takes it), 3 floats: ``g`` when ``|t + g| <= budget``, nothing
    when ``|t| >= budget``, else ``lambda g`` with ``|t + lambda g| = budget``. The pull never
    takes acceleration from separation or escape. Both engines call this one function."""
    if norm3(tx, ty, tz) >= budget:
        return 0.0, 0.0, 0.0
    if norm3(tx + gx, ty + gy, tz + gz) <= budget:
        return gx, gy, gz
    lam = _reach(tx, ty, tz, gx, gy, gz, budget)
    return lam * gx, lam * gy, lam * gz


@jit
def escape_is_larger(sx, sy, sz, ex, ey, ez):
    """Whether the escape force ``e`` is longer than the separation force ``s`` (strictly).

    The order of ``controller.priority_first: larger``: the budget of
    :func:`separation_first` keeps the larger of the two whole first (a tie: separation).
    """
    return (ex * ex + ey * ey) + ez * ez > (sx * sx + sy * sy) + sz * sz


@jit
def separation_first(tx, ty, tz, sx, sy, sz, ex, ey, ez, budget):
    """The total force ``t`` limited to ``budget``: separation ``s`` first, escape ``e`` next.

    The model option ``controller.separation_priority`` (an acceleration budget a_B in
    m/s^2; ``budget = a_B / k_pa`` in force units). With ``r = t - s - e`` the rest
    (cohesion, alignment, following):

    * ``|t| <= budget``: ``t`` unchanged;
    * ``|s| >= budget``: ``s`` scaled to the budget, the rest and escape dropped;
    * ``|s + e| >= budget``: ``s + lambda e``, lambda in [0, 1) such that the norm is
      ``budget`` (the rest dropped);
    * otherwise ``s + e + mu r`` with mu in (0, 1) such that the norm is ``budget``.

    Scalars in (``e`` zero where the agent is not Active), a tuple of three scalars out
    (dimensionless force); the reference and the batch kernel call this one function.
    """
    tn = norm3(tx, ty, tz)
    if tn <= budget:
        return tx, ty, tz
    sn = norm3(sx, sy, sz)
    if sn >= budget:
        g = budget / sn
        return sx * g, sy * g, sz * g
    ux, uy, uz = sx + ex, sy + ey, sz + ez
    if norm3(ux, uy, uz) >= budget:
        lam = _reach(sx, sy, sz, ex, ey, ez, budget)
        return sx + lam * ex, sy + lam * ey, sz + lam * ez
    rx, ry, rz = tx - ux, ty - uy, tz - uz
    mu = _reach(ux, uy, uz, rx, ry, rz, budget)
    return ux + mu * rx, uy + mu * ry, uz + mu * rz


def cohesion_force(
    rel: ArrayLike,
    params: SwarmParams,
    section: CohesionParams | None = None,
    owner: NDArray[np.intp] | None = None,
    n_agents: int | None = None,
) -> Array:
    """F_C = 1/n sum epsilon_i p_ji/||p_ji||, towards the neighbours."""
    rel = _as_rows(rel)
    return radial_mean(rel, cohesion_magnitude(_norms(rel), params, section), owner, n_agents)


def separation_force(
    rel: ArrayLike,
    params: SwarmParams,
    section: SeparationParams | None = None,
    owner: NDArray[np.intp] | None = None,
    n_agents: int | None = None,
) -> Array:
    """F_S = -1/n sum kappa_i p_ji/||p_ji||, away from the neighbours."""
    rel = _as_rows(rel)
    mags = separation_magnitude(_norms(rel), params, section)
    return -radial_mean(rel, mags, owner, n_agents)


def alignment_force(
    velocities: ArrayLike,
    params: SwarmParams,
    owner: NDArray[np.intp] | None = None,
    n_agents: int | None = None,
) -> Array:
    """F_A = 1/n sum k_A v_i with the neighbours' absolute velocities v_i (m/s)."""
    v = _as_rows(velocities)
    return params.alignment.k * _segment_mean(v, owner, n_agents)


def escape_force(
    rel: ArrayLike,
    params: SwarmParams,
    owner: NDArray[np.intp] | None = None,
    n_agents: int | None = None,
) -> Array:
    """F_E = -1/m sum sigma_r p_jr/||p_jr||, away from the m interferers given."""
    rel = _as_rows(rel)
    return -radial_mean(rel, escape_magnitude(_norms(rel), params), owner, n_agents)


def following_force(
    velocities: ArrayLike,
    params: SwarmParams,
    owner: NDArray[np.intp] | None = None,
    n_agents: int | None = None,
) -> Array:
    """F_F = 1/n sum zeta_i v_i/||v_i||; a neighbour at rest adds a zero vector."""
    v = _as_rows(velocities)
    return radial_mean(v, following_magnitude(_norms(v), params), owner, n_agents)


def desired_position(
    position: ArrayLike, velocity: ArrayLike, force: ArrayLike, dt: float, params: SwarmParams
) -> Array:
    """Paper eq. desiredPosition: ``p + v dt + 1/2 k_pa (F/m) dt^2``.

    ``position`` in m, ``velocity`` in m/s (own odometry), ``force`` dimensionless, ``dt`` the
    control period ``t_{c+1} - t_c`` in s. ``k_pa`` (m s^-2) gives the force its unit of
    acceleration. Works on ``(3,)`` or ``(N, 3)`` arrays alike (broadcast against each other).
    """
    p, v, f = np.broadcast_arrays(
        np.asarray(position, dtype=float),
        np.asarray(velocity, dtype=float),
        np.asarray(force, dtype=float),
    )
    out = _map_desired(
        np.ascontiguousarray(p).reshape(-1),
        np.ascontiguousarray(v).reshape(-1),
        np.ascontiguousarray(f).reshape(-1),
        *desired_coefficients(dt, params),
    )
    return out.reshape(p.shape)
