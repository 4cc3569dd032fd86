"""The onboard input contract: what the controller accepts, drops or refuses each step.

The same rules hold in the reference controller
(:meth:`shoal.onboard.controller.SwarmController.step`), the batch engine's entry point
(:meth:`shoal.onboard.batch.BatchController.step`) and the ROS node (which steps the reference
controller); docs/onboard.md states them:

* **API misuse** (a wrong shape, length or type of an argument): one ``ValueError`` naming the
  argument (:func:`check_step_arguments`, :func:`check_observations`). Arrays hold real
  numbers (no booleans, complex numbers or objects); ids are integers (an array of float ids
  is misuse, not a reading); the arrays of one perception agree in length; the inbox holds
  :class:`~shoal.boundary.Message` s.
* **A bad reading** (a measurement or a neighbour's message that cannot be true): dropped and
  counted, never propagated (:func:`clean_perception`, :func:`clean_inbox`,
  :func:`clean_observations`). A reading's coordinate must be finite and at most
  :data:`READING_LIMIT` (10^6 m or m/s) in magnitude ("plausible"). A neighbour row goes
  when its relative position or velocity is not plausible, its id is negative, not inside
  the swarm (``n_agents``, when known), the agent's own, or given twice (every row of that
  id goes: which one is true is unknown), or its signal is not a
  :class:`~shoal.boundary.Signal`; an interferer or obstacle row when it is not plausible;
  a GNSS fix when it is not plausible; a message when its sender or origin is not an
  integer agent id, its timestamp not a finite number, ``present`` not a boolean, or its
  shared position not three plausible numbers.
* **A bad own state** (odometry not finite, an own velocity component beyond
  :data:`READING_LIMIT` m/s, the clock not finite, running backwards or jumping more than
  ``clock_jump`` s ahead): the reference controller skips the step, holds its last safe
  reference and reports the fault (:func:`own_state_fault`); a clock refused for
  ``clock_resync`` steps in a row, consistently, is taken as the new clock
  (:class:`ClockGuard`).

The checks are vectorised; on valid input they return their input objects unchanged, so a
valid run is bit for bit what it was without them. Onboard side: this module imports only
numpy and the boundary types.
"""

from __future__ import annotations

import math
from dataclasses import replace
from numbers import Integral, Real
from typing import Any

import numpy as np
from numpy.typing import NDArray

from shoal.boundary import ID_DTYPES, Message, Observations, Perception, Signal
from shoal.jit import jit

__all__ = [
    "CLOCK_FAULTS",
    "ID_LIMIT",
    "READING_LIMIT",
    "ClockGuard",
    "check_agent_id",
    "check_observations",
    "check_step_arguments",
    "clean_inbox",
    "clean_observations",
    "clean_perception",
    "clock_fault",
    "finite_number",
    "observations_valid",
    "own_state_fault",
    "seconds",
]

#: Agent ids are integers in ``[0, ID_LIMIT)`` (the protocol's origin bound).
ID_LIMIT = 2**31
#: The largest magnitude a reading's coordinate may have (m for positions, m/s for
#: velocities): a relative position beyond 1,000 km or a speed beyond 1,000 km/s is no
#: measurement, and its square would overflow the controller's sums.
READING_LIMIT = 1e6
_SIGNALS = np.array([int(s) for s in Signal])
_SIG_LO, _SIG_HI = float(_SIGNALS.min()), float(_SIGNALS.max())


def finite_number(value: Any) -> bool:
    """Whether ``value`` is a real number (not a boolean) that a float holds as a finite
    number: ``10**400`` is not (``math.isfinite`` would raise on it)."""
    if isinstance(value, bool | np.bool_) or not isinstance(value, Real):
        return False
    try:
        return math.isfinite(value)
    except OverflowError:
        return False


def seconds(value: Real) -> float:
    """The real number ``value`` as a float: beyond the float range, infinite (a clock
    that is not finite, a fault), never an ``OverflowError``."""
    try:
        return float(value)
    except OverflowError:
        return math.inf if value > 0 else -math.inf


def _real_array(value: Any, name: str) -> NDArray[Any]:
    try:
        arr = np.asarray(value)
    except Exception:  # a ragged list, an object numpy cannot hold
        raise ValueError(f"{name}: not an array of numbers") from None
    if arr.dtype.kind not in "fiu" and not (arr.size == 0 and arr.dtype.kind in "fiub"):
        raise ValueError(f"{name}: an array of {arr.dtype}, not of real numbers")
    return arr


def _rows(value: Any, name: str, n: int | None = None) -> NDArray[Any]:
    arr = _real_array(value, name)
    if arr.size == 0:
        if n:
            raise ValueError(f"{name}: empty, but {n} rows were expected")
        return arr
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"{name}: shape {arr.shape}, not (k, 3)")
    if n is not None and arr.shape[0] != n:
        raise ValueError(f"{name}: {arr.shape[0]} rows, but neighbor_ids has {n}")
    return arr


def _ids(value: Any, name: str) -> NDArray[Any]:
    arr = _real_array(value, name)
    if arr.size == 0:
        return arr
    if arr.dtype.kind not in "iu" or arr.ndim != 1:
        raise ValueError(f"{name}: {arr.dtype} of shape {arr.shape}, not a 1-D array of integers")
    return arr


def check_agent_id(agent_id: Any, n_agents: Any) -> None:
    """Raise one ``ValueError`` naming the argument unless ``n_agents`` is None or a count
    of at least 1 and ``agent_id`` an agent of that swarm (an integer in ``[0, n_agents)``,
    else in ``[0, ID_LIMIT)``): the controller's own id is no reading to drop."""
    if n_agents is not None and (
        isinstance(n_agents, bool | np.bool_) or not isinstance(n_agents, Integral)
        or not 1 <= n_agents <= ID_LIMIT
    ):  # fmt: skip
        raise ValueError(f"n_agents: {n_agents!r} is not a swarm size (an integer >= 1)")
    if not _agent_id(agent_id, n_agents):
        swarm = f"a swarm of {n_agents}" if n_agents is not None else "a swarm"
        limit = ID_LIMIT if n_agents is None else n_agents
        raise ValueError(
            f"agent_id: {agent_id!r} is not an agent of {swarm} (an integer in [0, {limit}))"
        )


def check_step_arguments(odometry: Any, perception: Any, inbox: Any) -> None:
    """Raise one ``ValueError`` naming the argument when the arguments of
    ``SwarmController.step`` have a wrong shape, length or type (the module docstring)."""
    for field in ("position", "velocity"):
        if not hasattr(odometry, field):
            raise ValueError(f"odometry: a {type(odometry).__name__}, not an Odometry")
        arr = _real_array(getattr(odometry, field), f"odometry.{field}")
        if arr.shape != (3,):
            raise ValueError(f"odometry.{field}: shape {arr.shape}, not (3,)")
    if not isinstance(perception, Perception):
        raise ValueError(f"perception: a {type(perception).__name__}, not a Perception")
    t = perception.time
    if isinstance(t, bool) or not isinstance(t, Real):
        raise ValueError(f"perception.time: {type(t).__name__}, not a number of seconds")
    ids = _ids(perception.neighbor_ids, "perception.neighbor_ids")
    n = len(ids)
    _rows(perception.neighbor_positions, "perception.neighbor_positions", n)
    if perception.neighbor_velocities is not None:
        _rows(perception.neighbor_velocities, "perception.neighbor_velocities", n)
    if perception.neighbor_signals is not None:
        sig = _ids(perception.neighbor_signals, "perception.neighbor_signals")
        if len(sig) != n:
            raise ValueError(f"perception.neighbor_signals: {len(sig)} values, not {n}")
    _rows(perception.interferer_positions, "perception.interferer_positions")
    if perception.obstacle_positions is not None:
        _rows(perception.obstacle_positions, "perception.obstacle_positions")
    if perception.gnss_position is not None:
        g = _real_array(perception.gnss_position, "perception.gnss_position")
        if g.shape != (3,):
            raise ValueError(f"perception.gnss_position: shape {g.shape}, not (3,)")
    if not isinstance(inbox, list | tuple):
        raise ValueError(f"inbox: a {type(inbox).__name__}, not a list of Message")
    for k, m in enumerate(inbox):
        if not isinstance(m, Message):
            raise ValueError(f"inbox[{k}]: a {type(m).__name__}, not a Message")


@jit
def _finite_rows_of(arr):  # pragma: no cover - compiled
    out = np.ones(arr.shape[0], np.bool_)
    for i in range(arr.shape[0]):
        for j in range(arr.shape[1]):
            if not np.isfinite(arr[i, j]):
                out[i] = False
                break
    return out


def _finite_rows(arr: NDArray[Any]) -> NDArray[np.bool_]:
    """Whether each row of the 2-D ``arr`` is finite throughout (``np.isfinite(arr).all(axis=1)``
    in one compiled pass: numpy's reduction along a short axis is slow on many rows)."""
    return _finite_rows_of(np.asarray(arr, dtype=np.float64))


@jit
def _plausible_rows_of(arr, limit):  # pragma: no cover - compiled
    out = np.ones(arr.shape[0], np.bool_)
    for i in range(arr.shape[0]):
        for j in range(arr.shape[1]):
            if not abs(arr[i, j]) <= limit:  # NaN and inf fail too
                out[i] = False
                break
    return out


def _plausible_rows(arr: NDArray[Any]) -> NDArray[np.bool_]:
    """Whether each row of the 2-D reading ``arr`` could be a measurement: every coordinate
    finite and at most :data:`READING_LIMIT` in magnitude."""
    return _plausible_rows_of(np.asarray(arr, dtype=np.float64), READING_LIMIT)


def clean_perception(
    agent_id: int, n_agents: int | None, perception: Perception
) -> tuple[Perception, int]:
    """``perception`` without its bad readings (the module docstring), and how many rows were
    dropped; the same object when none was."""
    p = perception
    ids = np.asarray(p.neighbor_ids)
    rel = np.asarray(p.neighbor_positions, dtype=float).reshape(-1, 3)
    keep = _plausible_rows(rel)
    vel = None
    if p.neighbor_velocities is not None:
        vel = np.asarray(p.neighbor_velocities, dtype=float).reshape(-1, 3)
        keep &= _plausible_rows(vel)
    if len(ids):
        limit = ID_LIMIT if n_agents is None else n_agents
        keep &= (ids >= 0) & (ids < limit) & (ids != agent_id)
        if len(ids) > 1:
            values, counts = np.unique(ids, return_counts=True)
            if (counts > 1).any():
                keep &= ~np.isin(ids, values[counts > 1])
    if p.neighbor_signals is not None and len(ids):
        keep &= np.isin(np.asarray(p.neighbor_signals), _SIGNALS)
    dropped = int(len(keep) - keep.sum())
    changes: dict[str, Any] = {}
    if dropped:
        changes.update(
            neighbor_ids=ids[keep],
            neighbor_positions=rel[keep],
            neighbor_velocities=None if vel is None else vel[keep],
            neighbor_signals=None
            if p.neighbor_signals is None
            else np.asarray(p.neighbor_signals)[keep],
        )
    for name in ("interferer_positions", "obstacle_positions"):
        value = getattr(p, name)
        if value is None:
            continue
        arr = np.asarray(value, dtype=float).reshape(-1, 3)
        ok = _plausible_rows(arr)
        if not ok.all():
            dropped += int(len(ok) - ok.sum())
            changes[name] = arr[ok]
    if p.gnss_position is not None and not _plausible_rows(
        np.asarray(p.gnss_position, dtype=float).reshape(1, 3)
    )[0]:
        dropped += 1
        changes["gnss_position"] = None
    return (replace(p, **changes) if changes else p), dropped


def _agent_id(value: Any, n_agents: int | None) -> bool:
    if isinstance(value, bool | np.bool_) or not isinstance(value, Integral):
        return False
    return 0 <= value < (ID_LIMIT if n_agents is None else n_agents)


def _message_ok(m: Message, n_agents: int | None) -> bool:
    t, present, info = m.timestamp, m.present, m.info
    if not finite_number(t):
        return False
    if not isinstance(present, bool | np.bool_):
        return False
    if info is not None:
        if not isinstance(info, tuple | list | np.ndarray) or len(info) != 3:
            return False
        for x in info:
            if isinstance(x, bool) or not isinstance(x, Real) or not abs(x) <= READING_LIMIT:
                return False
    return _agent_id(m.sender, n_agents) and _agent_id(m.origin, n_agents)


def clean_inbox(inbox: list[Message] | tuple[Message, ...], n_agents: int | None):
    """``inbox`` without its malformed messages (the module docstring), as a list, and how
    many were dropped; the same list when none was."""
    bad = [k for k, m in enumerate(inbox) if not _message_ok(m, n_agents)]
    if not bad:
        return inbox, 0
    drop = set(bad)
    return [m for k, m in enumerate(inbox) if k not in drop], len(bad)


def own_state_fault(
    odometry: Any, time: float, last_time: float | None, jump: float = math.inf
) -> str | None:
    """Why the agent's own state cannot be used this step, or None: a position or velocity
    that is not finite, a velocity component beyond :data:`READING_LIMIT` m/s, a clock that
    is not finite, runs backwards or jumps more than ``jump`` s ahead of ``last_time``
    (:func:`clock_fault`)."""
    if not np.isfinite(np.asarray(odometry.position, dtype=float)).all():
        return "own position not finite"
    velocity = np.asarray(odometry.velocity, dtype=float)
    if not np.isfinite(velocity).all():
        return "own velocity not finite"
    if (np.abs(velocity) > READING_LIMIT).any():  # its products would overflow the reference
        return f"own velocity not plausible (a component beyond {READING_LIMIT:g} m/s)"
    if not math.isfinite(time):
        return "clock not finite"
    return clock_fault(time, last_time, jump)


#: The start of :func:`clock_fault`'s answers: a clock refused as the clock guard counts it.
CLOCK_FAULTS = ("clock ran backwards", "clock jumped ahead")


def clock_fault(time: float, last_time: float | None, jump: float) -> str | None:
    """Why the finite ``time`` (s) cannot follow the last accepted ``last_time`` (s; None:
    none yet), or None: it is earlier (the clock ran backwards), or more than ``jump`` s
    later (the clock jumped ahead). The same time twice is no fault."""
    if last_time is None:
        return None
    if time < last_time:
        return f"clock ran backwards ({time!r} s after {last_time!r} s)"
    if time - last_time > jump:
        return f"clock jumped ahead ({time!r} s after {last_time!r} s; clock_jump {jump!r} s)"
    return None


class ClockGuard:
    """The controller's clock: the last accepted step's time, and the re-synchronisation of a
    clock that the controller keeps refusing.

    A step whose time :func:`clock_fault` refuses is skipped. When ``resync`` such steps in a
    row carry times consistent with one another (each at or after the one before, by at most
    ``jump`` s), the clock the controller had is the wrong one: :meth:`refused` answers True,
    and the caller restarts its clock-keyed state and accepts that step (:attr:`resyncs`
    counts them)."""

    def __init__(self, jump: float, resync: int) -> None:
        self.jump, self.resync = float(jump), int(resync)
        self.last: float | None = None  #: the last accepted step's time, s
        self.resyncs = 0  #: re-synchronisations so far
        self._streak = 0  # refused steps in a row, consistent with one another
        self._prev: float | None = None  # the last refused time of the streak

    def accept(self, time: float) -> None:
        """``time`` (s) is the last accepted step's; any streak of refusals ends."""
        self.last, self._streak, self._prev = time, 0, None

    def refused(self, time: float) -> bool:
        """Note a step refused for its clock at ``time`` s; True when it completes a streak
        of ``resync`` consistent ones: then the clock is re-synchronised to it."""
        prev = self._prev
        consistent = prev is not None and clock_fault(time, prev, self.jump) is None
        self._streak = self._streak + 1 if consistent else 1
        self._prev = time
        if self._streak < self.resync:
            return False
        self.resyncs += 1
        self.accept(time)
        return True


# -- the batch engine's entry -------------------------------------------------------------------


def check_observations(positions: Any, velocities: Any, obs: Any) -> None:
    """Raise one ``ValueError`` naming the argument when the batch engine's arguments have a
    wrong shape or type; also when an own state is not finite (the batch engine's own states
    are the simulator's: one that is not finite is a bug, not a reading)."""
    if not isinstance(obs, Observations):
        raise ValueError(f"obs: a {type(obs).__name__}, not an Observations")
    n = obs.n_agents
    for name, value in (("positions", positions), ("velocities", velocities)):
        arr = _real_array(value, name)
        if arr.shape != (n, 3):
            raise ValueError(f"{name}: shape {arr.shape}, not ({n}, 3)")
        if not np.isfinite(arr).all():
            bad = int(np.flatnonzero(~_finite_rows(arr))[0])
            raise ValueError(f"{name}: agent {bad}'s row is not finite")
    if not finite_number(obs.time):
        raise ValueError(f"obs.time: {obs.time!r} is not a finite time")
    p = len(_ids(obs.neighbor_owner, "obs.neighbor_owner"))
    if len(_ids(obs.neighbor_id, "obs.neighbor_id")) != p:
        raise ValueError("obs.neighbor_id: not as long as obs.neighbor_owner")
    _rows(obs.neighbor_rel, "obs.neighbor_rel", p or None)
    if obs.neighbor_vel is not None:
        _rows(obs.neighbor_vel, "obs.neighbor_vel", p or None)
    q = len(_ids(obs.interferer_owner, "obs.interferer_owner"))
    _rows(obs.interferer_rel, "obs.interferer_rel", q or None)


@jit
def _repeated(owner, ids, keep, n):  # pragma: no cover - compiled
    """Rows (sorted by owner) whose (owner, id) another kept row repeats: all of them."""
    seen = np.full(n, -1, np.int64)
    first = np.zeros(n, np.int64)
    out = np.zeros(owner.size, np.bool_)
    for r in range(owner.size):
        if not keep[r]:
            continue
        i = ids[r]
        if seen[i] == owner[r]:
            out[r] = True
            out[first[i]] = True
        else:
            seen[i] = owner[r]
            first[i] = r
    return out


@jit
def _neighbor_rows_ok(owner, ids, rel, vel, sig, n, sig_lo, sig_hi):  # pragma: no cover
    """Which neighbour rows to keep, in one pass: finite ``rel`` (and ``vel`` when it has
    rows), an id in ``[0, n)`` other than the owner, a signal in ``[sig_lo, sig_hi]`` (when
    ``sig`` has rows; NaN is not), no (owner, id) that another kept row repeats."""
    p = owner.size
    ok = np.empty(p, np.bool_)
    check_vel, check_sig = vel.shape[0] > 0, sig.size > 0
    for r in range(p):
        good = _plausible(rel, r) and ids[r] >= 0 and ids[r] < n and ids[r] != owner[r]
        if good and check_vel:
            good = _plausible(vel, r)
        if good and check_sig:
            good = sig[r] >= sig_lo and sig[r] <= sig_hi
        ok[r] = good
    repeated = _repeated(owner, ids, ok, n)
    for r in range(p):
        ok[r] = ok[r] and not repeated[r]
    return ok


@jit
def _plausible(arr, r):  # pragma: no cover - compiled
    """Row ``r`` of the reading ``arr`` (K, 3): finite, every coordinate at most
    :data:`READING_LIMIT` in magnitude."""
    lim = READING_LIMIT
    return abs(arr[r, 0]) <= lim and abs(arr[r, 1]) <= lim and abs(arr[r, 2]) <= lim


_NO_VEL = np.zeros((0, 3))
_NO_SIG = np.zeros(0)
_NO_SIG8 = np.zeros(0, dtype=np.int8)


@jit(simplify=True)  # _plausible's array argument: shoal.jit
def _all_good(pos, vel, owner, ids, rel, nvel, sig, irel, n, sig_lo, sig_hi):  # pragma: no cover
    """Whether a batch step's input passes every check of :func:`check_observations` and
    :func:`clean_observations` on its values (finite own states, every neighbour row kept,
    every interferer row finite), in one pass."""
    for a in range(pos.shape[0]):
        for c in range(3):
            if not (np.isfinite(pos[a, c]) and np.isfinite(vel[a, c])):
                return False
    check_vel, check_sig = nvel.shape[0] > 0, sig.size > 0
    seen = np.full(n, -1, np.int64)  # the last owner that saw each id (rows sorted by owner)
    for r in range(owner.size):
        i = ids[r]
        if not (_plausible(rel, r) and i >= 0 and i < n and i != owner[r] and seen[i] != owner[r]):
            return False
        if check_vel and not _plausible(nvel, r):
            return False
        if check_sig and not (sig[r] >= sig_lo and sig[r] <= sig_hi):
            return False
        seen[i] = owner[r]
    for k in range(irel.shape[0]):
        if not _plausible(irel, k):
            return False
    return True


_F64, _I8 = np.dtype(np.float64), np.dtype(np.int8)


def _plain(arr: Any, dtype: np.dtype, ndim: int, rows: int | None = None) -> bool:
    """``arr`` is an ndarray of ``dtype`` (a dtype instance: compared without conversion)
    with ``ndim`` dimensions (and ``rows`` rows, and 3 columns when 2-D), C-contiguous."""
    return (
        type(arr) is np.ndarray and arr.dtype == dtype and arr.ndim == ndim
        and (rows is None or arr.shape[0] == rows) and (ndim == 1 or arr.shape[1] == 3)
        and arr.flags.c_contiguous
    )  # fmt: skip


def _plain_ids(arr: Any, rows: int | None = None) -> bool:
    """``_plain(arr, dtype, 1, rows)`` for either of the ids' types (:data:`ID_DTYPES`)."""
    return type(arr) is np.ndarray and arr.dtype in ID_DTYPES and _plain(arr, arr.dtype, 1, rows)


def _plain_rows(arr: Any, rows: int) -> bool:
    """``_plain(arr, float64, 2, rows)``, the most frequent check, in one call."""
    return (
        type(arr) is np.ndarray and arr.dtype == _F64 and arr.ndim == 2
        and arr.shape[0] == rows and arr.shape[1] == 3 and arr.flags.c_contiguous
    )  # fmt: skip


def observations_valid(positions: Any, velocities: Any, obs: Any) -> bool:
    """True when the batch engine's arguments are of the simulator's own kinds (arrays of
    its dtypes and shapes) and :func:`check_observations` would pass and
    :func:`clean_observations` drop nothing: the batch engine then uses them as they are.
    False is no verdict: the two checks decide (and raise or drop)."""
    if type(obs) is not Observations or obs.obstacle_rel is not None or obs.gnss is not None:
        return False
    n, t = obs.n_agents, obs.time
    if not isinstance(t, float) or not math.isfinite(t) or type(n) is not int:
        return False
    owner, ids = obs.neighbor_owner, obs.neighbor_id
    if not (_plain_ids(owner) and _plain_ids(ids, len(owner))):
        return False
    p = len(owner)
    nvel, sig, i_owner = obs.neighbor_vel, obs.neighbor_signal, obs.interferer_owner
    if not (
        _plain_rows(positions, n) and _plain_rows(velocities, n)
        and _plain_rows(obs.neighbor_rel, p) and (nvel is None or _plain_rows(nvel, p))
        and (sig is None or _plain(sig, _I8, 1, p))
        and _plain_ids(i_owner) and _plain_ids(obs.interferer_id)
        and _plain_rows(obs.interferer_rel, len(i_owner))
    ):  # fmt: skip
        return False
    return bool(_all_good(
        positions, velocities, owner, ids, obs.neighbor_rel,
        _NO_VEL if nvel is None else nvel, _NO_SIG8 if sig is None else sig,
        obs.interferer_rel, n, _SIG_LO, _SIG_HI,
    ))  # fmt: skip


def clean_observations(obs: Observations) -> tuple[Observations, int]:
    """``obs`` without its bad readings (the rules of :func:`clean_perception`, row by row for
    every observer), and how many rows were dropped; the same object when none was."""
    n = obs.n_agents
    owner, ids = obs.neighbor_owner, obs.neighbor_id
    keep = None
    if len(ids):
        vel, sig = obs.neighbor_vel, obs.neighbor_signal
        if sig is not None and len(sig) != len(ids):
            raise ValueError("obs.neighbor_signal: not as long as obs.neighbor_owner")
        ok = _neighbor_rows_ok(
            np.asarray(owner, np.int64), np.asarray(ids, np.int64),
            np.ascontiguousarray(obs.neighbor_rel, np.float64).reshape(-1, 3),
            _NO_VEL if vel is None else np.ascontiguousarray(vel, np.float64).reshape(-1, 3),
            _NO_SIG if sig is None else np.asarray(sig, np.float64), n, _SIG_LO, _SIG_HI,
        )  # fmt: skip
        keep = None if ok.all() else ok
    changes: dict[str, Any] = {}
    dropped = 0
    if keep is not None:
        dropped += int(len(keep) - keep.sum())
        changes.update(
            neighbor_owner=owner[keep], neighbor_id=ids[keep],
            neighbor_rel=obs.neighbor_rel[keep],
            neighbor_vel=None if obs.neighbor_vel is None else obs.neighbor_vel[keep],
            neighbor_signal=None if obs.neighbor_signal is None else obs.neighbor_signal[keep],
        )  # fmt: skip
    if len(obs.interferer_rel):
        ok = _plausible_rows(obs.interferer_rel)
        if not ok.all():
            dropped += int(len(ok) - ok.sum())
            changes.update(
                interferer_owner=obs.interferer_owner[ok], interferer_id=obs.interferer_id[ok],
                interferer_rel=obs.interferer_rel[ok],
            )  # fmt: skip
    if obs.obstacle_rel is not None and len(obs.obstacle_rel):
        ok = _plausible_rows(obs.obstacle_rel)
        if not ok.all():
            dropped += int(len(ok) - ok.sum())
            changes.update(obstacle_owner=obs.obstacle_owner[ok], obstacle_rel=obs.obstacle_rel[ok])
    if obs.gnss is not None:
        ok = _plausible_rows(obs.gnss)
        if not ok.all():
            # an agent without a finite fix shares no position (as with no fix)
            dropped += int(len(ok) - ok.sum())
            gnss = obs.gnss.copy()
            gnss[~ok] = np.nan
            changes["gnss"] = gnss
    return (replace(obs, **changes) if changes else obs), dropped
