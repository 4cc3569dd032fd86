"""The implicit rules of every agent in one compiled step.

Mirrors :class:`shoal.onboard.implicit.ImplicitRules` (one per agent on the reference path), rule by
rule; the same ``rule I<n>`` comment stands at the matching branch on both sides:

=====================================  =================================================
reference (:mod:`shoal.onboard.implicit`)      here
=====================================  =================================================
``ImplicitRules.step``                 :meth:`BatchImplicit.step`, :func:`implicit_step`
``ImplicitRules.parents`` (a dict in   ``parent_id``, ``parent_seen`` (N, max_parents),
adoption order)                        the first ``n_parents`` slots in adoption order
``ImplicitRules.active``, ``mode``,    :class:`ImplicitState`
``refractory_until``, ``overflow``
=====================================  =================================================

Parents live in ``max_parents`` fixed slots per agent, kept packed in adoption order (an
erased parent's successors move down one slot), so the erasures and their events come in the
order of the reference's dict. An alarmed neighbour beyond the slots is not adopted and
counted in ``overflow``, as on the reference path (see :mod:`shoal.onboard.implicit`).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from shoal.boundary import EVENT_KINDS, Mode, ProtocolEvents, id_array
from shoal.jit import jit, prange
from shoal.onboard.equations import norm3
from shoal.onboard.implicit import TIME_EPS, ImplicitConfig

__all__ = ["BatchImplicit", "ImplicitState", "implicit_step"]

_NORMAL, _ACTIVE, _PASSIVE = int(Mode.NORMAL), int(Mode.ACTIVE), int(Mode.PASSIVE)
_STORED = EVENT_KINDS.index("stored")
_CLEARED = EVENT_KINDS.index("cleared")
_EXPIRED = EVENT_KINDS.index("expired")


class ImplicitState(NamedTuple):
    """The implicit rules' state of N agents with ``K`` parent slots each."""

    active: NDArray[np.bool_]  #: (N,) in Active mode
    mode: NDArray[np.int8]  #: (N,) the mode decided at the last step
    refractory_until: NDArray[np.float64]  #: (N,) alarms are ignored before this time, s
    overflow: NDArray[np.int64]  #: (N,) alarmed neighbours not adopted for want of a slot
    n_parents: NDArray[np.int64]  #: (N,) parents stored
    parent_id: NDArray[np.int32]  #: (N, K) parent ids, the first n_parents in adoption order
    parent_seen: NDArray[np.float64]  #: (N, K) time each parent was last localised, s

    @classmethod
    def zeros(cls, n: int, slots: int) -> ImplicitState:
        return cls(
            np.zeros(n, dtype=bool), np.zeros(n, dtype=np.int8), np.full(n, -np.inf),
            np.zeros(n, dtype=np.int64), np.zeros(n, dtype=np.int64),
            np.full((n, slots), -1, dtype=np.int32), np.zeros((n, slots)),
        )  # fmt: skip


@jit(inline="always")
def _find(parent_id, a, count, j):
    """Slot of parent ``j`` among agent ``a``'s first ``count`` slots, or -1."""
    for s in range(count):
        if parent_id[a, s] == j:
            return s
    return -1


@jit(inline="always")
def _erase(parent_id, parent_seen, a, count, s):
    """Erase slot ``s`` of agent ``a`` (its successors move down); returns the new count."""
    for q in range(s, count - 1):
        parent_id[a, q] = parent_id[a, q + 1]
        parent_seen[a, q] = parent_seen[a, q + 1]
    parent_id[a, count - 1] = -1
    return count - 1


@jit(inline="always")
def _log(ek, eo, e, want, kind, origin):
    """Event into slot ``e`` when events are wanted; returns the next slot."""
    if want:
        ek[e], eo[e] = kind, origin
        return e + 1
    return e


@jit(parallel=True, size_arg=7)
def implicit_step(
    time, d_e1, d_e2, timeout, refractory, most, eps,
    o_start, nb_id, nb_signal, i_start, irel, passive_elsewhere,
    active, mode, refractory_until, overflow, n_parents, parent_id, parent_seen,
    want_events,
):  # fmt: skip
    """Every agent's ImplicitRules.step (see :mod:`shoal.onboard.implicit` for the rules).

    Parameters
    ----------
    time : float
        Now, s.
    d_e1, d_e2 : float
        Escape thresholds d_E1 < d_E2, m.
    timeout : float
        ``track_timeout``, s.
    refractory : float
        The refractory period, s.
    most : int
        Parent slots per agent (``max_parents``, the width of ``parent_id``).
    eps : float
        Tolerance of the time comparisons, s (:data:`shoal.onboard.implicit.TIME_EPS`).
    o_start : int64 (N + 1,)
        Offsets of each observer's neighbour rows (:func:`~shoal.boundary.row_starts`).
    nb_id : int (P,)
        The observed neighbour of each row.
    nb_signal : int8 (P,)
        Its recognised :class:`~shoal.boundary.Signal` (1 alarm).
    i_start : int64 (N + 1,)
        Offsets of each agent's interferer rows.
    irel : float64 (Q, 3)
        Perceived interferers, relative, m.
    passive_elsewhere : bool (N,)
        The message protocol says Passive (``channel: both``).
    active, mode, refractory_until, overflow, n_parents, parent_id, parent_seen
        The :class:`ImplicitState` fields, updated in place.
    want_events : bool
        Whether to report events (the decisions are the same without).

    Returns
    -------
    modes : int8 (N,)
    events : (agent, kind, origin, timestamp), (E,) each
        Agent by agent, each agent's in the order it decided them.
    """
    n = i_start.size - 1
    ev_start = np.empty(n + 1, dtype=np.int64)
    ev_start[0] = 0
    for a in range(n):  # each parent is erased at most once and adopted at most once a step
        ev_start[a + 1] = ev_start[a] + (2 * most if want_events else 0)
    ek = np.empty(ev_start[n], dtype=np.int8)
    eo = np.empty(ev_start[n], dtype=np.int64)
    ev_count = np.zeros(n, dtype=np.int64)
    modes = np.empty(n, dtype=np.int8)
    for a in prange(n):
        e0 = e = ev_start[a]
        was_normal = mode[a] == _NORMAL
        count = n_parents[a]
        # rule I3: parents observed now (a parent signalling normal is erased)
        for k in range(o_start[a], o_start[a + 1]):
            s = _find(parent_id, a, count, nb_id[k])
            if s >= 0:
                if nb_signal[k] == 1:
                    parent_seen[a, s] = time
                else:
                    count = _erase(parent_id, parent_seen, a, count, s)
                    e = _log(ek, eo, e, want_events, _CLEARED, nb_id[k])
        # rule I3: parents not localised for the track timeout
        s = 0
        while s < count:
            if time - parent_seen[a, s] >= timeout - eps:
                j = parent_id[a, s]
                count = _erase(parent_id, parent_seen, a, count, s)
                e = _log(ek, eo, e, want_events, _EXPIRED, j)
            else:
                s += 1

        closest = np.inf  # the closest perceived interferer, m
        for k in range(i_start[a], i_start[a + 1]):
            closest = min(closest, norm3(irel[k, 0], irel[k, 1], irel[k, 2]))
        if not active[a] and closest < d_e1:
            active[a] = True  # rule I1: Active, as rule 1
        elif active[a] and closest > d_e2:
            active[a] = False  # rule I1: Active ends, as rule 3

        if was_normal and not time < refractory_until[a] - eps:
            # rule I2: a Normal agent adopts the alarmed neighbours as parents (I4: not while
            # refractory)
            for k in range(o_start[a], o_start[a + 1]):
                j = nb_id[k]
                if nb_signal[k] == 1 and _find(parent_id, a, count, j) < 0:
                    if count >= most:
                        overflow[a] += 1
                        continue
                    parent_id[a, count] = j
                    parent_seen[a, count] = time
                    count += 1
                    e = _log(ek, eo, e, want_events, _STORED, j)

        n_parents[a] = count
        if active[a]:
            m = _ACTIVE
        elif count > 0 or passive_elsewhere[a]:
            m = _PASSIVE
        else:
            m = _NORMAL
        if m == _NORMAL and not was_normal:
            refractory_until[a] = time + refractory  # rule I4
        mode[a] = m
        modes[a] = m
        ev_count[a] = e - e0
    total = 0
    for a in range(n):
        total += ev_count[a]
    agent = np.empty(total, dtype=np.int64)
    kind = np.empty(total, dtype=np.int8)
    origin = np.empty(total, dtype=np.int64)
    w = 0
    for a in range(n):
        for k in range(ev_start[a], ev_start[a] + ev_count[a]):
            agent[w], kind[w], origin[w] = a, ek[k], eo[k]
            w += 1
    return modes, (agent, kind, origin, np.full(total, time))


class BatchImplicit:
    """The implicit rules of N agents (the batch form of N ImplicitRules).

    ``control_period`` s sets the refractory period's default; ``events``: whether
    :meth:`step` reports events (without them it decides the same).
    """

    def __init__(
        self, n_agents: int, config: ImplicitConfig, control_period: float, events: bool = True
    ) -> None:
        self.n = n_agents
        self.config = config
        self.refractory = config.refractory_time(control_period)
        self.events = events
        self.state = ImplicitState.zeros(n_agents, config.max_parents)

    def step(
        self,
        time: float,
        o_start: NDArray[np.int64],
        neighbor_id: NDArray[np.intp],
        neighbor_signal: NDArray[np.int8] | None,
        i_start: NDArray[np.int64],
        irel: NDArray[np.float64],
        d_e1: float,
        d_e2: float,
        passive_elsewhere: NDArray[np.bool_],
    ) -> tuple[NDArray[np.int8], ProtocolEvents]:
        """Every agent's ImplicitRules.step: the neighbour rows by observer (``o_start``
        (N + 1,), ``neighbor_id`` (P,), ``neighbor_signal`` (P,) or None: all normal), the
        perceived interferers (``i_start`` (N + 1,), ``irel`` (Q, 3) m), whether the message
        protocol says Passive (``passive_elsewhere`` (N,)). Returns the modes (N,) and the
        events."""
        ids = id_array(neighbor_id)  # int32 or int64, not copied
        sig = (
            np.zeros(len(ids), dtype=np.int8)
            if neighbor_signal is None
            else np.ascontiguousarray(neighbor_signal, dtype=np.int8)
        )
        modes, ev = implicit_step(
            float(time), d_e1, d_e2, self.config.track_timeout, self.refractory,
            self.config.max_parents, TIME_EPS, o_start, ids, sig, i_start, irel,
            np.ascontiguousarray(passive_elsewhere, dtype=np.bool_), *self.state, self.events,
        )  # fmt: skip
        return modes, ProtocolEvents(*ev)
