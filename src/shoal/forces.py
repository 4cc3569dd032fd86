"""The paper's virtual forces: magnitude functions and the forces of one agent (or many).

Everything here is a pure function of numpy arrays. Distances are raw centre-to-centre
distances ``||p_ji||`` in metres; the ``p = ||p|| - l`` transformation and the ``l_min`` clamp
are done inside, so callers never repeat them (NOTES point 1):

* ``p_C = ||p_ji|| - l``                                  (cohesion)
* ``p_S = ||p_ji|| - l`` if ``||p_ji|| > l + l_min`` else ``l_min``   (separation)
* ``p_E = ||p_jr|| - l`` if ``||p_jr|| > l + l_min`` else ``l_min``   (escape)

Forces are dimensionless; with the paper's unit virtual mass ``m = 1`` they are the virtual
acceleration that :func:`desired_position` turns into the next position reference.

The force functions take relative vectors ``rel`` of shape ``(P, 3)`` (``p_ji = p_i - p_j``,
metres, or neighbour velocities in m/s) and return the force of one agent, shape ``(3,)``. Given
``owner`` (shape ``(P,)``, the index of the agent each row belongs to) and ``n_agents`` they
return the forces of all agents at once, shape ``(n_agents, 3)``, averaging each agent's rows
over that agent's own count ``n``: the batch engine and the single-agent controller therefore
share one implementation of every equation. An agent with no rows gets a zero force.

What this module is not: it knows nothing of modes, messages or sensing; see
:mod:`shoal.controller` for which forces act in which mode.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from shoal.params import CohesionParams, SeparationParams, SwarmParams

__all__ = [
    "MASS",
    "alignment_force",
    "clamped_gap",
    "cohesion_force",
    "cohesion_magnitude",
    "desired_position",
    "escape_force",
    "escape_magnitude",
    "following_force",
    "following_magnitude",
    "radial_mean",
    "separation_force",
    "separation_magnitude",
]

Array = NDArray[np.float64]

#: The paper's unit virtual mass, kg-free: a = F / m.
MASS = 1.0


def clamped_gap(distance: ArrayLike, params: SwarmParams) -> Array:
    """``||p|| - l``, clamped to ``l_min`` when ``||p|| <= l + l_min`` (p_S, p_E), in m."""
    d = np.asarray(distance, dtype=float)
    safety, lmin = params.safety_distance, params.min_gap
    return np.where(d > safety + lmin, d - safety, lmin)


def cohesion_magnitude(
    distance: ArrayLike, params: SwarmParams, section: CohesionParams | None = None
) -> Array:
    """epsilon_i of the raw distance ``||p_ji||`` (m); dimensionless, >= 0.

    ``section`` overrides ``params.cohesion`` (Passive mode uses its own set).
    """
    c = section or params.cohesion
    p = np.asarray(distance, dtype=float) - params.safety_distance
    quad = c.k1 * (p - c.d_min) ** 2
    # log branch only evaluated where valid; np.maximum keeps the argument >= 1 elsewhere.
    log = c.k2 * np.log(c.k3 * np.maximum(p - c.d_c, 0.0) + 1.0) + c.delta
    return np.where(p <= c.d_min, 0.0, np.where(p < c.d_c, quad, log))


def separation_magnitude(
    distance: ArrayLike, params: SwarmParams, section: SeparationParams | None = None
) -> Array:
    """kappa_i of the raw distance ``||p_ji||`` (m); dimensionless, >= 0, finite at 0.

    ``section`` overrides ``params.separation`` (Passive mode, or an obstacle set).
    """
    s = section or params.separation
    p = clamped_gap(distance, params)
    quad = s.k1 * (p - s.d_max) ** 2
    steep = s.k2 * (p**-0.5 - s.d_max**-0.5) + s.delta
    return np.where(p >= s.d_max, 0.0, np.where(p > s.d_s, quad, steep))


def escape_magnitude(distance: ArrayLike, params: SwarmParams) -> Array:
    """sigma_r of the raw agent-interferer distance ``||p_jr||`` (m); >= 0, finite at 0.

    Zero where ``p_E >= d_E2``: the equation compares the clamped gap ``p_E`` (not the raw
    distance) with ``d_E2``, so sigma vanishes at a raw distance of ``d_E2 + l``.
    """
    e = params.escape
    p = clamped_gap(distance, params)
    return np.where(p < e.d_e2, e.k * (p**-0.5 - e.d_e2**-0.5), 0.0)


def following_magnitude(speed: ArrayLike, params: SwarmParams) -> Array:
    """zeta_i = k_F log(k_V ||v_i|| + d_F) of a neighbour's speed (m/s); >= 0 for d_F >= 1."""
    f = params.following
    return f.k * np.log(f.k_v * np.asarray(speed, dtype=float) + f.d)


def _norms(rel: Array) -> Array:
    return np.sqrt(np.einsum("ij,ij->i", rel, rel))


def _segment_mean(rows: Array, owner: NDArray[np.intp] | None, n_agents: int | None) -> Array:
    """Mean of ``rows`` (P, 3), per owner if given; zero where there are no rows."""
    if owner is None:
        if rows.shape[0] == 0:
            return np.zeros(3)
        return rows.mean(axis=0)
    if n_agents is None:
        raise ValueError("n_agents is required together with owner")
    count = np.bincount(owner, minlength=n_agents).astype(float)
    total = np.zeros((n_agents, 3))
    for axis in range(3):
        total[:, axis] = np.bincount(owner, weights=rows[:, axis], minlength=n_agents)
    return total / np.maximum(count, 1.0)[:, None]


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
    rel = _as_rows(rel)
    norms = _norms(rel)
    mags = np.asarray(magnitude, dtype=float)
    scale = np.divide(mags, norms, out=np.zeros_like(norms), where=norms > 0)
    return _segment_mean(rel * scale[:, None], owner, n_agents)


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
    acceleration. Works on ``(3,)`` or ``(N, 3)`` arrays alike.
    """
    p = np.asarray(position, dtype=float)
    v = np.asarray(velocity, dtype=float)
    a = np.asarray(force, dtype=float) / MASS
    return p + v * dt + 0.5 * params.k_pa * a * dt**2
