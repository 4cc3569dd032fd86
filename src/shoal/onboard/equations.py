"""The paper's equations, each written once, as compiled scalar functions.

Each magnitude function of the swarm model is a function of one raw distance ``||p_ji||`` (m)
or one speed (m/s) and its parameters; the ``p = ||p|| - l`` transformation and the ``l_min``
clamp are done inside, so callers never repeat them:

* ``p_C = ||p_ji|| - l``                                  (cohesion)
* ``p_S = ||p_ji|| - l`` if ``||p_ji|| > l + l_min`` else ``l_min``   (separation)
* ``p_E = ||p_jr|| - l`` if ``||p_jr|| > l + l_min`` else ``l_min``   (escape)

================================  ===========================================  ==============
function                          paper                                        returns
================================  ===========================================  ==============
:func:`cohesion_eps`              epsilon_i, the cohesion magnitude            dimensionless
:func:`separation_kappa`          kappa_i, the separation magnitude            dimensionless
:func:`escape_sigma`              sigma_r, the escape magnitude                dimensionless
:func:`following_zeta`            zeta_i, the following magnitude              dimensionless
:func:`radial_term`               one row ``mag * r / ||r||`` of a radial mean   (3 floats)
:func:`slide_row`                 one obstacle row of the ``slide`` obstacle term (3 floats)
:func:`ttc_row`                   one neighbour row of the anticipatory term     (3 floats)
:func:`rejoin_pull`               the pull of a lost agent to its remembered      (3 floats)
                                  neighbours
:func:`rejoin_aside`              that pull less its part towards an interferer   (3 floats)
:func:`escape_level`              the escape turned level above the ground        (3 floats)
:func:`tether_pull`               the pull of a sparse Passive agent back towards (3 floats)
                                  neighbours that recede from it
:func:`desired_axis`              eq. desiredPosition, one axis                m
================================  ===========================================  ==============

:func:`cohesion_eps` and :func:`separation_kappa` are composed of pieces (which branch, the
branches without a transcendental call, and the ``log`` / ``p^-1/2`` branch), which a batch
kernel can evaluate for many rows at once and call the libm function only on the rows that
take that branch; the pieces are public for that reason and nothing else.

Who uses them: :mod:`shoal.onboard.forces` maps them over arrays (the readable reference), the batch
engine (:mod:`shoal.onboard.batch`) calls them from its compiled loops, and the tests' plain
reference kernels call them row by row: one implementation of every equation, the same
arithmetic (bit for bit) on every path. This module knows nothing of modes, messages or
sensing.
"""

from __future__ import annotations

import numpy as np

from shoal.jit import jit

__all__ = [
    "HEAD_ON",
    "MASS",
    "REJOIN_TIME",
    "TETHER_TIME",
    "clamped_gap_scalar",
    "cohesion_eps",
    "cohesion_far",
    "cohesion_log",
    "cohesion_log_arg",
    "cohesion_near",
    "desired_axis",
    "escape_level",
    "escape_sigma",
    "following_zeta",
    "min_row_norm",
    "norm3",
    "radial_scaled",
    "radial_term",
    "rejoin_aside",
    "rejoin_pull",
    "rsqrt",
    "separation_inner",
    "separation_kappa",
    "separation_outer",
    "separation_pow",
    "slide_row",
    "tether_pull",
    "ttc_row",
]

#: The paper's unit virtual mass, kg-free: a = F / m.
MASS = 1.0

#: The time constant of the rejoin option's approach (:func:`rejoin_pull`), s.
REJOIN_TIME = 1.0

#: The time constant of the tether option's damping (:func:`tether_pull`), s.
TETHER_TIME = 1.0


@jit(inline="always")
def clamped_gap_scalar(d, safety, lmin):
    """p_S / p_E of one raw distance d (m)."""
    return d - safety if d > safety + lmin else lmin


# Cohesion and separation are each written as branch-free pieces (which branch, and every
# branch but the one with a transcendental call) and that branch, so that the batch kernel can
# evaluate the cheap pieces of many rows at once and the call only on the rows that need it:
# ``cohesion_eps`` and ``separation_kappa`` are nothing but these pieces put together.


@jit(inline="always")
def cohesion_far(p, d_min, d_c):
    """Whether epsilon of p = ||p_ji|| - l takes its log branch (p above d_min and >= d_C)."""
    return not p <= d_min and not p < d_c


@jit(inline="always")
def cohesion_near(p, d_min, k1):
    """epsilon below d_C: 0 up to d_min, then ``k_1C (p - d_min)^2``."""
    return 0.0 if p <= d_min else k1 * (p - d_min) ** 2


@jit(inline="always")
def cohesion_log_arg(p, d_c, k3):
    """The argument ``k_3C (p - d_C) + 1`` of epsilon's log branch."""
    return k3 * max(p - d_c, 0.0) + 1.0


@jit(inline="always")
def cohesion_log(x, k2, delta):
    """epsilon's log branch, ``k_2C log(x) + delta_C``, of its argument x."""
    return k2 * np.log(x) + delta


@jit
def cohesion_eps(d, safety, d_min, d_c, k1, k2, k3, delta):
    """epsilon of one raw distance d (m)."""
    p = d - safety
    if cohesion_far(p, d_min, d_c):
        return cohesion_log(cohesion_log_arg(p, d_c, k3), k2, delta)
    return cohesion_near(p, d_min, k1)


@jit(inline="always")
def separation_inner(p, d_max, d_s):
    """Whether kappa of the clamped gap p takes its ``p^-1/2`` branch (p below d_max, <= d_S)."""
    return not p >= d_max and not p > d_s


@jit(inline="always")
def separation_outer(p, d_max, k1):
    """kappa above d_S: ``k_1S (p - d_max)^2`` below d_max, then 0."""
    return 0.0 if p >= d_max else k1 * (p - d_max) ** 2


@jit(inline="always")
def rsqrt(x):
    """``x^-1/2``, as ``x**-0.5`` (one libm pow)."""
    return x**-0.5


@jit(inline="always")
def separation_pow(p, r_max, k2, delta):
    """kappa's inner branch, ``k_2S (p^-1/2 - d_max^-1/2) + delta_S``, given ``r_max``, the
    :func:`rsqrt` of d_max (a constant of the parameter set)."""
    return k2 * (rsqrt(p) - r_max) + delta


@jit
def separation_kappa(d, safety, lmin, d_max, d_s, k1, k2, delta):
    """kappa of one raw distance d (m)."""
    p = clamped_gap_scalar(d, safety, lmin)
    if separation_inner(p, d_max, d_s):
        return separation_pow(p, rsqrt(d_max), k2, delta)
    return separation_outer(p, d_max, k1)


@jit
def escape_sigma(d, safety, lmin, d_e2, k):
    """sigma_r of one raw agent-interferer distance d (m)."""
    p = clamped_gap_scalar(d, safety, lmin)
    if p < d_e2:
        return k * (p**-0.5 - d_e2**-0.5)
    return 0.0


@jit
def following_zeta(speed, k, k_v, d):
    """zeta of one neighbour speed (m/s)."""
    return k * np.log(k_v * speed + d)


@jit(inline="always")
def norm3(x, y, z):
    """Euclidean norm, summed in the order np.linalg.norm sums a row."""
    return np.sqrt(x * x + y * y + z * z)


@jit(inline="always")
def radial_scaled(x, y, z, n, mag):
    """``mag * r / n`` for a row r of norm ``n`` (from :func:`norm3`), zero if n is 0."""
    s = mag / n if n > 0 else 0.0
    return x * s, y * s, z * s


@jit
def radial_term(x, y, z, mag):
    """One row of a radial mean: ``mag * r / ||r||``, zero for a zero-length row."""
    return radial_scaled(x, y, z, norm3(x, y, z), mag)


@jit
def desired_axis(p, v, f, dt, c, dt2):
    """One axis of eq. desiredPosition, ``p + v dt + c (f / m) dt^2`` with ``c = k_pa / 2``."""
    return (p + v * dt) + (c * (f / MASS)) * dt2


@jit
def min_row_norm(rel):
    """Smallest row norm of ``rel`` (P, 3); inf when P is 0."""
    out = np.inf
    for k in range(rel.shape[0]):
        out = min(out, norm3(rel[k, 0], rel[k, 1], rel[k, 2]))
    return out


#: Below this squared length (m^2 s^-4) the intended motion's part across an obstacle's
#: direction counts as none: a head-on approach, turned to the left (about z).
HEAD_ON = 1e-18


@jit(inline="always")
def slide_row(
    ox, oy, oz, rx, ry, rz, fx, fy, fz, vx, vy, vz, speed,
    safety, lmin, d_max, d_s, k1, k2, delta, braking,
):  # fmt: skip
    """Add one obstacle row's ``slide`` term to the running sum ``(ox, oy, oz)`` and return it.

    The row: the perceived closest point ``r = (rx, ry, rz)`` m at ``d = ||r||``, unit
    direction ``u = r / d``; the agent's velocity ``v`` (m/s, of norm ``speed``) approaches it
    at ``w = max(v . u, 0)``; ``kappa = separation_kappa(d - w^2 / (2 braking))`` with the
    set's distances and gains (``braking`` m s^-2, 0: ``kappa(d)``). The push ``- kappa c u``
    with ``c = w / speed`` (1 at rest); when ``kappa > 0`` and the intended motion
    ``F = (fx, fy, fz)`` points into the obstacle (``t = F . u > 0``), its part ``t u`` is
    turned along the unit vector ``s`` of the rest of F across u (the left of u about z for a
    head-on approach): ``+ t (s - u)``. A zero row adds nothing."""
    d = np.sqrt(rx * rx + ry * ry + rz * rz)
    if d == 0.0:
        return ox, oy, oz
    ux, uy, uz = rx / d, ry / d, rz / d
    w = max(vx * ux + vy * uy + vz * uz, 0.0)
    gap = d if braking == 0.0 else d - w * w / (2.0 * braking)
    kappa = separation_kappa(gap, safety, lmin, d_max, d_s, k1, k2, delta)
    if kappa == 0.0:
        return ox, oy, oz
    c = w / speed if speed > 0.0 else 1.0
    push = kappa * c
    ox, oy, oz = ox - push * ux, oy - push * uy, oz - push * uz
    t = fx * ux + fy * uy + fz * uz
    if t > 0.0:
        sx, sy, sz = fx - t * ux, fy - t * uy, fz - t * uz
        if sx * sx + sy * sy + sz * sz < HEAD_ON:
            sx, sy, sz = -uy, ux, 0.0
        sn = np.sqrt(sx * sx + sy * sy + sz * sz)
        if sn > 0.0:
            ox = ox + t * (sx / sn - ux)
            oy = oy + t * (sy / sn - uy)
            oz = oz + t * (sz / sn - uz)
    return ox, oy, oz


@jit(inline="always")
def ttc_row(ax, ay, az, rx, ry, rz, wx, wy, wz, radius, gain, horizon, min_time, deadband):
    """Add one neighbour row's anticipatory (time-to-collision) term to the running sum
    ``(ax, ay, az)`` and return it: the option ``controller.anticipation``.

    The row: the neighbour's position relative to the agent ``r`` (m, p_ji) and its
    velocity relative to the agent ``w`` (m/s, from the onboard velocity filter), less the
    closing speed ``deadband`` (m/s) along r (the estimates' noise; ``w + deadband r / ||r||``).
    The predicted time to contact ``tau`` (s) is the first ``t >= 0`` with ``||r + w t|| =
    radius`` (m): ``tau = (-r.w - sqrt((r.w)^2 - ||w||^2 (||r||^2 - radius^2))) / ||w||^2``,
    0 when the pair is already inside ``radius``; there is none (the row adds nothing) when
    the pair does not approach (``r.w >= 0``) or passes wide. The magnitude is the power law
    of Karamouzas, Skinner and Guy (PRL 113, 238701, 2014), ``gain tau^-2 exp(-tau /
    horizon)`` with tau clamped below at ``min_time`` (s), so it grows without bound as the
    contact nears, bounded by ``gain / min_time^2``; its direction is that of the predicted
    contact, ``c = r + w tau`` (the contact normal, as in ORCA, van den Berg et al. 2011), so a
    head-on pair brakes and an oblique one also turns aside. The term is the push into the
    neighbour, ``mag c / ||c||`` (the separation force subtracts it). Scalar IEEE operations
    in a fixed order: the reference (:func:`shoal.onboard.forces.anticipation_sum`) and the batch
    kernel call this one function."""
    rr = rx * rx + ry * ry + rz * rz
    d = np.sqrt(rr)
    if d == 0.0:
        return ax, ay, az
    if deadband > 0.0:
        s = deadband / d
        wx, wy, wz = wx + s * rx, wy + s * ry, wz + s * rz
    b = rx * wx + ry * wy + rz * wz
    if b >= 0.0:
        return ax, ay, az
    a = wx * wx + wy * wy + wz * wz
    c = rr - radius * radius
    if c <= 0.0:
        tau = 0.0
    else:
        disc = b * b - a * c
        if disc <= 0.0:
            return ax, ay, az
        tau = (-b - np.sqrt(disc)) / a
    cx, cy, cz = rx + wx * tau, ry + wy * tau, rz + wz * tau
    cn = np.sqrt(cx * cx + cy * cy + cz * cz)
    if cn == 0.0:
        return ax, ay, az
    t = tau if tau > min_time else min_time
    g = (gain / (t * t)) * np.exp(-t / horizon) / cn
    return ax + g * cx, ay + g * cy, az + g * cz


@jit(inline="always")
def rejoin_pull(vx, vy, vz, hx, hy, hz, gain, speed):
    """The rejoining pull of an agent that has lost its neighbours (the option
    ``controller.rejoin``), 3 floats: it flies back the way its neighbours were. ``h`` is
    the unit direction to the centroid of the neighbours it last localised (the own frame of
    odometry; zero if they surrounded it evenly), ``v`` its own velocity (m/s, odometry).
    The agent aims at the velocity ``v* = speed h`` and the pull is ``(v* - v) / T``,
    ``T`` = :data:`REJOIN_TIME` s, cut to the norm ``gain`` (m/s^2). Scalar IEEE operations
    in a fixed order: the reference (:func:`shoal.onboard.forces.rejoin_step`) and the batch
    kernel call this one function."""
    fx = (speed * hx - vx) / REJOIN_TIME
    fy = (speed * hy - vy) / REJOIN_TIME
    fz = (speed * hz - vz) / REJOIN_TIME
    fn = np.sqrt(fx * fx + fy * fy + fz * fz)
    if fn > gain:
        c = gain / fn
        return c * fx, c * fy, c * fz
    return fx, fy, fz


@jit(inline="always")
def rejoin_aside(gx, gy, gz, qx, qy, qz):
    """The rejoining pull ``g`` (:func:`rejoin_pull`) less its part towards an interferer
    (the option ``controller.rejoin_escape``), 3 floats: ``q`` is the relative position
    (m) of the nearest interferer the agent detects (zero: none). Where ``g . q > 0`` the
    component ``(g . q / |q|^2) q`` is removed, so the pull turns the agent aside and never
    slows its flight from the interferer; otherwise ``g`` is returned as it is. Scalar IEEE
    operations in a fixed order, called by both engines."""
    qq = qx * qx + qy * qy + qz * qz
    if qq == 0.0:
        return gx, gy, gz
    t = gx * qx + gy * qy + gz * qz
    if t <= 0.0:
        return gx, gy, gz
    c = t / qq
    return gx - c * qx, gy - c * qy, gz - c * qz


@jit(inline="always")
def escape_level(ex, ey, ez):
    """The escape force ``E`` of an agent near the ground (the option
    ``controller.escape_floor``), 3 floats: where it points downwards (``ez < 0``), into a
    ground that would stop that part of it, it is turned level at the same norm, along its
    horizontal part; otherwise (or with no horizontal part: an interferer straight above)
    ``E`` is returned as it is. Scalar IEEE operations in a fixed order, called by both
    engines."""
    if not ez < 0.0:
        return ex, ey, ez
    h = np.sqrt(ex * ex + ey * ey)
    if h == 0.0:
        return ex, ey, ez
    g = norm3(ex, ey, ez) / h
    return ex * g, ey * g, 0.0


@jit(inline="always")
def tether_pull(n, sx, sy, sz, wx, wy, wz, gain):
    """The tether of a Passive agent with few neighbours (the option ``controller.tether``),
    3 floats. ``s`` (m) is the sum of its ``n`` neighbour rows inside r_B (relative
    positions), ``w`` (m/s) the sum of their estimated velocities relative to its own, both
    in row order. The centroid ``c = s / n`` recedes at ``u = c . (w / n) / |c|``; where
    ``u > 0`` the pull ``(u / T) c / |c|``, ``T`` = :data:`TETHER_TIME` s, cut to the norm
    ``gain`` (m/s^2), damps that stretch of its links; otherwise (or with ``c = 0``) zero.
    Scalar IEEE operations in a fixed order: the reference
    (:func:`shoal.onboard.forces.tether_step`) and the batch kernel call this one function."""
    cx, cy, cz = sx / n, sy / n, sz / n
    cn = np.sqrt(cx * cx + cy * cy + cz * cz)
    if cn == 0.0:
        return 0.0, 0.0, 0.0
    hx, hy, hz = cx / cn, cy / cn, cz / cn
    u = (hx * wx + hy * wy + hz * wz) / n
    if not u > 0.0:
        return 0.0, 0.0, 0.0
    f = u / TETHER_TIME
    if f > gain:
        f = gain
    return f * hx, f * hy, f * hz
