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
:func:`barrier_row`               one neighbour's barrier constraint n . a <= c   (4 floats)
:func:`barrier_project`           the command projected onto the constraints      (3 floats)
:func:`barrier_filter`            the safety filter of one agent's command        (3 floats)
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
    "barrier_bound",
    "barrier_filter",
    "barrier_project",
    "barrier_row",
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
    "onto_ball",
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


@jit(inline="always")
def onto_ball(x, y, z, bound):
    """``(x, y, z)`` moved onto the ball of radius ``bound`` (unchanged inside it)."""
    n = np.sqrt(x * x + y * y + z * z)
    if n > bound:
        s = bound / n
        return x * s, y * s, z * s
    return x, y, z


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
    return onto_ball(fx, fy, fz, gain)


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


@jit(inline="always")
def barrier_row(
    rx, ry, rz, wx, wy, wz, distance, braking, gamma, bound, deadband=0.0, gate=np.inf
):  # fmt: skip
    """One neighbour's safety-barrier constraint on the agent's acceleration (the option
    ``controller.barrier``): ``(nx, ny, nz, c)``, the constraint ``n . a <= c`` with ``n`` the
    unit vector to the neighbour (m/s^2 for c).

    The row: the neighbour's position relative to the agent ``r`` (m, p_ji, at the distance
    ``d = ||r||``) and its velocity relative to the agent ``w`` (m/s, the onboard velocity
    filter's estimate). The pair's barrier is that of the double integrator with bounded
    acceleration of Wang, Ames and Egerstedt (IEEE T-RO 33(3), 2017),
    ``h = sqrt(4 braking (d - distance)) + r . w / d`` (m/s): h >= 0 while the two, each
    braking at ``braking`` m/s^2, can still stop before they are ``distance`` m apart. The
    condition ``dh/dt >= -gamma h^3`` is linear in the two accelerations; each agent takes
    half of it (their reciprocal split), which gives ``n . a <= c`` with::

        c = braking v / s + (|w|^2 - v^2) / (2 d) + gamma h^3 / 2,  v = r . w / d,
        s = sqrt(4 braking (d - distance))

    (``gamma`` in s m^-2). Two guards against the estimates' noise: with a ``deadband``
    u_0 (m/s) the closing rate v < 0 counts less u_0 in h and in ``braking v / s``, and
    as none up to it; a row whose estimated relative speed ``|w|`` exceeds ``gate`` (m/s,
    more than two vehicles can close at) gives no constraint (its estimate is an outlier).
    ``deadband = 0``, ``gate = inf``: the barrier as published. ``c`` is kept at or above
    ``-bound`` (m/s^2, the largest acceleration: at worst a full push away from the
    neighbour), and is ``-bound`` when the pair is at ``distance`` or nearer, whatever the
    velocity. A zero row (no direction) gives ``c = inf``, no constraint. Scalar IEEE
    operations in a fixed order (:func:`barrier_bound` for ``c``)."""
    d = norm3(rx, ry, rz)
    if d == 0.0:
        return 0.0, 0.0, 0.0, np.inf
    c = barrier_bound(rx, ry, rz, d, wx, wy, wz, distance, braking, gamma, bound, deadband, gate)
    return rx / d, ry / d, rz / d, c


@jit(inline="always")
def barrier_bound(rx, ry, rz, d, wx, wy, wz, distance, braking, gamma, bound, deadband, gate):
    """The ``c`` of :func:`barrier_row` for a row at the distance ``d = ||r|| > 0`` (m, from
    :func:`norm3`), without its unit vector: ``-bound`` at ``distance`` or nearer, ``inf``
    beyond the ``gate``, else the barrier's bound kept at or above ``-bound`` (m/s^2). The
    filter's scan (:func:`_barrier_scan`) divides out the unit vector only for the rows that
    can bind. Every piece is computed and the answer then chosen, without a branch on the
    row (whether it is closing, gated or too near is random from row to row)."""
    gap = d - distance
    ww = wx * wx + wy * wy + wz * wz
    v = (rx * wx + ry * wy + rz * wz) / d
    # the rate in the barrier: closing speeds up to the deadband count as none
    u = (v + deadband if v < -deadband else 0.0) if v < 0.0 else v
    s = np.sqrt(4.0 * braking * gap)
    h = s + u
    c = braking * u / s + (ww - v * v) / (2.0 * d)
    c = max(c + 0.5 * gamma * (h * h * h), -bound)
    c = np.inf if ww > gate * gate else c
    return c if gap > 0.0 else -bound


@jit(inline="always")
def _one_constraint(ax, ay, az, nx, ny, nz, c, bound):
    """The point of ``{x : n . x <= c, |x| <= bound}`` nearest ``a`` (n a unit vector,
    ``-bound <= c``), in closed form: onto the plane, or the ball, or their circle."""
    t = nx * ax + ny * ay + nz * az
    if t > c:
        yx, yy, yz = ax - (t - c) * nx, ay - (t - c) * ny, az - (t - c) * nz
    else:
        yx, yy, yz = ax, ay, az
    if yx * yx + yy * yy + yz * yz <= bound * bound:
        return yx, yy, yz
    if not t > c:  # inside the half-space, outside the ball: onto the ball if that is inside
        px, py, pz = onto_ball(ax, ay, az, bound)
        if nx * px + ny * py + nz * pz <= c:
            return px, py, pz
    # on the circle where the plane meets the sphere, nearest a
    rho = np.sqrt(max(bound * bound - c * c, 0.0))
    qx, qy, qz = ax - t * nx, ay - t * ny, az - t * nz
    qn = np.sqrt(qx * qx + qy * qy + qz * qz)
    if qn == 0.0:
        return c * nx, c * ny, c * nz
    g = rho / qn
    return c * nx + g * qx, c * ny + g * qy, c * nz + g * qz


@jit(inline="always")
def _dykstra(ax, ay, az, cons, k, bound, sweeps, shift):
    """``sweeps`` cyclic sweeps of Dykstra's alternating projections of ``a`` onto the
    first ``k`` half-spaces ``cons[i, :3] . x <= cons[i, 3] + shift`` (in row order), then
    the ball ``|x| <= bound``; 3 floats."""
    lam = np.zeros(k)  # Dykstra's increments: each half-space's along its normal
    ex = ey = ez = 0.0  # ... and the ball's
    xx, xy, xz = ax, ay, az
    for _ in range(sweeps):
        for i in range(k):
            nx, ny, nz = cons[i, 0], cons[i, 1], cons[i, 2]
            yx, yy, yz = xx + lam[i] * nx, xy + lam[i] * ny, xz + lam[i] * nz
            over = nx * yx + ny * yy + nz * yz - (cons[i, 3] + shift)
            lam[i] = over if over > 0.0 else 0.0
            xx, xy, xz = yx - lam[i] * nx, yy - lam[i] * ny, yz - lam[i] * nz
        yx, yy, yz = xx + ex, xy + ey, xz + ez
        xx, xy, xz = onto_ball(yx, yy, yz, bound)
        ex, ey, ez = yx - xx, yy - xy, yz - xz
    return xx, xy, xz


@jit(inline="always")
def _violation(xx, xy, xz, cons, k):
    """The largest ``cons[i, :3] . x - cons[i, 3]`` over the first ``k`` rows (m/s^2)."""
    worst = -np.inf
    for i in range(k):
        v = cons[i, 0] * xx + cons[i, 1] * xy + cons[i, 2] * xz - cons[i, 3]
        worst = max(worst, v)
    return worst


#: ``barrier_relax``: the halvings of the uniform slack's bisection, and the violation
#: (m/s^2) of the shifted rows that counts as keeping them.
RELAX_STEPS = 30
RELAX_TOLERANCE = 1e-4


@jit
def barrier_project(ax, ay, az, cons, k, bound, sweeps, relax):
    """The command ``a`` (m/s^2) projected onto the ball ``|x| <= bound`` and the first ``k``
    constraints ``cons[i, :3] . x <= cons[i, 3]`` (rows of :func:`barrier_row`): the QP
    ``min |x - a|^2`` under them, 3 floats.

    One constraint: in closed form (onto its plane, the ball, or the circle where they
    meet). More: the closed form of the first one that the command, or the command taken
    onto the ball, breaks, if that point keeps
    all of them (then it is the QP's answer); otherwise ``sweeps`` cyclic sweeps of
    Dykstra's alternating projections (the constraints in row order, then the ball), which
    converge to the QP's answer where the set is not empty and end at a fixed, deterministic
    point in any case.

    ``relax`` (the option ``controller.barrier_relax``): where that point still breaks a
    row by more than ``RELAX_TOLERANCE`` (the rows contradict each other within the ball, or
    the sweeps have not converged), the QP with every row loosened by the least uniform slack
    ``t`` that the sweeps can keep instead: ``t`` by ``RELAX_STEPS`` halvings of
    ``[0, the point's violation]``, the answer that of the smallest ``t`` kept (so no row is
    broken by more than ``t`` plus the tolerance, where the plain sweeps may point the command
    into a neighbour). Scalar IEEE operations in a fixed order."""
    first = -1
    bx, by, bz = onto_ball(ax, ay, az, bound)
    for i in range(k):
        nx, ny, nz, c = cons[i, 0], cons[i, 1], cons[i, 2], cons[i, 3]
        if nx * ax + ny * ay + nz * az > c or nx * bx + ny * by + nz * bz > c:
            first = i
            break
    if first < 0:
        first = 0
    xx, xy, xz = _one_constraint(
        ax, ay, az, cons[first, 0], cons[first, 1], cons[first, 2], cons[first, 3], bound
    )
    ok = True
    for i in range(k):
        if cons[i, 0] * xx + cons[i, 1] * xy + cons[i, 2] * xz > cons[i, 3]:
            ok = False
            break
    if ok or k == 1:
        return xx, xy, xz
    xx, xy, xz = _dykstra(ax, ay, az, cons, k, bound, sweeps, 0.0)
    if not relax:
        return xx, xy, xz
    hi = _violation(xx, xy, xz, cons, k)
    if not hi > RELAX_TOLERANCE:
        return xx, xy, xz
    lo = 0.0
    for _ in range(RELAX_STEPS):
        mid = 0.5 * (lo + hi)
        yx, yy, yz = _dykstra(ax, ay, az, cons, k, bound, sweeps, mid)
        if _violation(yx, yy, yz, cons, k) - mid <= RELAX_TOLERANCE:
            hi = mid
            xx, xy, xz = yx, yy, yz
        else:
            lo = mid
    return xx, xy, xz


@jit(inline="always")
def _barrier_scan(sx, sy, sz, rel, w, k0, k1, r_b, opts, cons):
    """The rows ``k0 .. k1 - 1`` within ``r_b`` whose :func:`barrier_row` (``opts``: its
    arguments after ``w``) can bind (``c < bound``): ``(k, broken)``, their count and
    whether ``s`` breaks one; each written to ``cons`` (k, 4) in row order where it has room
    (``cons`` None: only counted)."""
    distance, braking, gamma, bound, deadband, gate = opts
    k = 0
    broken = False
    for j in range(k0, k1):
        rx, ry, rz = rel[j, 0], rel[j, 1], rel[j, 2]
        d = norm3(rx, ry, rz)  # barrier_row's distance
        c = barrier_bound(
            rx, ry, rz, d, w[j, 0], w[j, 1], w[j, 2], distance, braking, gamma, bound,
            deadband, gate,
        )  # fmt: skip
        # within r_b, with a direction (a zero row's c is inf) and able to bind: one branch,
        # rarely taken; barrier_row's unit vector only then
        if (d <= r_b) & (d != 0.0) & (c < bound):
            nx, ny, nz = rx / d, ry / d, rz / d
            if cons is not None and k < cons.shape[0]:
                cons[k, 0], cons[k, 1], cons[k, 2], cons[k, 3] = nx, ny, nz, c
            k += 1
            if nx * sx + ny * sy + nz * sz > c:
                broken = True
    return k, broken


@jit
def barrier_filter(
    fx, fy, fz, rel, w, k0, k1, r_b, k_pa, distance, braking, gamma, bound, sweeps, deadband,
    gate, relax,
):  # fmt: skip
    """The control-barrier safety filter of one agent (the option ``controller.barrier``):
    its final force ``F`` (3 floats, dimensionless; the commanded acceleration is
    ``a = k_pa F`` m/s^2) changed as little as possible so that every neighbour's
    :func:`barrier_row` constraint holds, 3 floats.

    ``rel`` (P, 3) m the neighbour rows p_ji and ``w`` (P, 3) m/s their velocities relative
    to the agent (the filter's estimates), rows ``k0 .. k1 - 1`` of them, those within
    ``r_b`` m (:func:`norm3`) counted; ``distance`` m, ``braking`` m/s^2, ``gamma`` s m^-2,
    ``bound`` m/s^2, ``deadband`` and ``gate`` m/s as :func:`barrier_row` takes them;
    ``sweeps`` and ``relax`` for :func:`barrier_project`. A constraint that the whole ball
    ``|a| <= bound`` keeps (``c >= bound``) cannot bind and is left out. When the command,
    taken onto that ball (what the vehicle's acceleration bound makes of it), breaks none of
    the rest, ``F`` is returned as it is (the same floats): the filter acts only where a
    pair would otherwise break its barrier. Otherwise the answer of :func:`barrier_project`
    for ``a``, divided by ``k_pa``. The reference engine calls this function; the batch
    engine's pass (:func:`shoal.onboard.batch.forces.barrier_forces`) makes the same
    operations on a block of agents at once, with the same pieces (``barrier_bound``,
    :func:`onto_ball`, :func:`barrier_project`)."""
    ax, ay, az = k_pa * fx, k_pa * fy, k_pa * fz
    sx, sy, sz = onto_ball(ax, ay, az, bound)
    opts = (distance, braking, gamma, bound, deadband, gate)
    k, broken = _barrier_scan(sx, sy, sz, rel, w, k0, k1, r_b, opts, None)
    if not broken:
        return fx, fy, fz
    cons = np.empty((k, 4))
    _barrier_scan(sx, sy, sz, rel, w, k0, k1, r_b, opts, cons)
    # k as int64: typed from its first value it is also Literal[int](0), a second signature
    xx, xy, xz = barrier_project(ax, ay, az, cons, np.int64(k), bound, sweeps, relax)
    return xx / k_pa, xy / k_pa, xz / k_pa
