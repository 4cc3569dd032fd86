"""Run metrics: what the paper's experimental section measures, computed from ground truth.

A :class:`MetricsAccumulator` is fed the world state once per control step (the "record ->
metrics" end of shoal's data flow) and keeps one scalar per step for each series below, plus
the small state needed to count contact onsets. Memory is flat in the number of steps apart
from those scalar series, and each update costs O(N + P) for N agents and P pairs closer
than ``group_radius``: one neighbour search (a :class:`~shoal.world.neighbors.NeighborSearch`; the
simulator passes its own, whose cache already holds the pairs of this step's sensing), then one
compiled pass over the pairs for nearest neighbours, contacts and groups (union-find), so it is
usable at N = 100,000 every step. Nothing here is seen by the onboard controller: the inputs are the
world's true positions, velocities and modes, and the simulator's ``reacting`` flag.

This module is not a logger (it keeps no per-agent history) and not a plotter.

Conventions
-----------
"Closer than r" means a centre-to-centre distance strictly less than ``r``: a pair counts when
its distance is at most ``r * (1 - 1e-12)``, so a pair whose distance is within a relative
1e-12 of ``r`` (floating-point rounding) may be classed either way; a pair exactly at ``r`` is
not closer than ``r``. An agent with no other agent within ``max(group_radius,
2 * body_radius)`` gets its nearest-neighbour distance from a wider search. "Nearest interferer"
of an agent is the interferer at the smallest distance
from it. Times are the ``time`` values passed to :meth:`MetricsAccumulator.update` (s), steps
the ``step`` values passed with them.

Per-step series (:meth:`MetricsAccumulator.timeseries`), one value per update
-----------------------------------------------------------------------------
time : float, s
    Simulation time of the step.
step : int
    Control step index.
min_agent_distance : float, m
    Smallest centre-to-centre distance over all agent pairs; NaN when N < 2.
mean_nn_distance, max_nn_distance : float, m
    Mean and maximum over agents of each agent's distance to its nearest other agent (the
    paper's "inter-agent distance" of the kinematic simulation); NaN when N < 2.
min_interferer_distance, mean_interferer_distance : float, m
    For each agent, the distance to its nearest interferer; the minimum and the mean of that
    over agents (the paper's "minimal and mean distance between swarm UAVs and the
    interferer"); NaN when there is no interferer (M = 0).
n_normal, n_active, n_passive : int
    Number of agents in each :class:`shoal.onboard.protocol.Mode`.
groups : int
    Number of connected components of the graph whose vertices are the agents and whose
    edges link every pair closer than ``group_radius``; an isolated agent is a group of its
    own (so N = 1 gives 1).
order : float, dimensionless in [0, 1]
    Polarisation ``|mean_i v_i / |v_i||`` over the agents with speed ``|v_i| > 1e-6`` m/s;
    1 when all move the same way, 0 for two opposite velocities; NaN when no agent moves.
contacts : int
    Number of agent pairs closer than ``2 * body_radius`` at this step.
captures, capture_onsets : int
    Number of (agent, interferer) pairs whose centres are closer than ``capture_radius`` at this
    step, and of those that were not at the previous update (a capture: the interferer reached
    the agent).
contact_onsets : int
    Number of those pairs that were not closer than ``2 * body_radius`` at the previous update
    (at the first update every contact is an onset: the run starts from "apart").
reacting : bool
    The simulator's flag, as passed: some member's sensing reacts to the interferer now.

Summary (:meth:`MetricsAccumulator.summary`), ``None`` where undefined
-----------------------------------------------------------------------
t_s : float or None, s
    Time of the first update at which some agent's nearest interferer is closer than ``d_e1``
    (ground truth; i.e. ``min_interferer_distance < d_e1``).
t_d : float or None, s
    Time of the first update with ``reacting`` true (first detection that makes a member react;
    see docs/open-points.md, "What the paper reports").
t_e : float or None, s
    Time of the first update at which every agent is Active or Passive (``n_normal == 0``).
t_ed, t_ds : float or None, s
    ``t_e - t_d`` and ``t_d - t_s``; None when either operand is None.
min_agent_distance : float or None, m
    Minimum of the ``min_agent_distance`` series (None when N < 2 or no update).
mean_nn_distance : float or None, m
    Mean over updates of the ``mean_nn_distance`` series.
collisions : int
    Number of contact onsets over the run (sum of ``contact_onsets``): a pair counts once each
    time it goes from not closer to closer than ``2 * body_radius``; a pair that stays in
    contact for many steps counts once.
captures : int
    Number of capture onsets over the run (sum of ``capture_onsets``): an (agent, interferer)
    pair counts once each time it comes closer than ``capture_radius``.
t_capture : float or None, s
    Time of the first update with a capture (None: never captured).
max_groups, final_groups : int or None
    Maximum of the ``groups`` series, and its value at the last update.
initial_groups : int or None
    The ``groups`` series at the first update (a run that ends in more groups than it
    started with split).
passive_without_active_s : float, s
    The longest stretch of updates in which some agent was Passive while no agent was Active
    (updates times ``control_period``; 0 when there was none). A Passive agent follows an
    alarm that some Active agent raised: without one, the alarm is stale (a lost clear, a
    detector that left, a forged alarm) and the protocol's expiry should end it.
min_interferer_distance : float or None, m
    Minimum over updates of ``min_interferer_distance`` (None when M = 0 throughout).
mean_interferer_distance : float or None, m
    Mean over the updates that have an interferer of ``mean_interferer_distance``.
mean_order : float or None
    Mean over the updates where it is defined of ``order``.
alarm_start_step : int or None
    Step of the first update with at least one Active agent.
alarm_steps : int or None
    ``step_full - alarm_start_step`` where ``step_full`` is the step of the first update at or
    after ``alarm_start_step`` with every agent Active or Passive (0 when the whole swarm is
    alarmed at once); None if that never happens.
alarm_steps_inclusive : int or None
    ``alarm_steps + 1``: the same span counted in control steps with the detection step
    included (the steps with at least one Active agent until the whole swarm is alarmed, the
    first and the last counted; 1 when the whole swarm is alarmed at once). ``alarm_steps``
    counts the hops after the detection step. None if the full alarm never happens.
alarm_seconds : float or None, s
    ``time(step_full) - time(alarm_start_step)``.
clear_start_step : int or None
    Step of the first update after ``alarm_start_step`` with no Active agent.
clear_steps : int or None
    ``step_normal - clear_start_step`` where ``step_normal`` is the step of the first update at
    or after ``clear_start_step`` with every agent Normal; None if that never happens.
clear_steps_inclusive : int or None
    ``clear_steps + 1``: counted with the step of the first all-clear included (as
    ``alarm_steps_inclusive``).
clear_seconds : float or None, s
    ``time(step_normal) - time(clear_start_step)``.
n_agents : int
    N.
n_steps : int
    Number of updates.
duration : float, s
    ``n_steps * control_period``, the simulated time the recorded control steps span.

Alarm and all-clear figures describe the first alarm episode only; they are searched forward
without an interruption rule (a re-alarm before everyone is Normal again still ends the
all-clear at the first all-Normal update).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from shoal.jit import jit, load_cached
from shoal.onboard.params import ParamsError
from shoal.onboard.protocol import Mode
from shoal.world.neighbors import CellListSearch, NeighborSearch

__all__ = ["SERIES", "MetricsAccumulator", "MetricsConfig", "ObstacleContacts", "replica_measure"]

#: Relative shrink of a search radius so that cKDTree's "distance <= r" reads "distance < r".
_STRICT = 1.0 - 1e-12
#: Speed below which an agent has no heading and is left out of the order parameter, m/s.
_MIN_SPEED = 1e-6

#: Name and dtype of each per-step series, in the order of :meth:`MetricsAccumulator.timeseries`.
SERIES: dict[str, type] = {
    "time": np.float64,
    "step": np.int64,
    "min_agent_distance": np.float64,
    "mean_nn_distance": np.float64,
    "max_nn_distance": np.float64,
    "min_interferer_distance": np.float64,
    "mean_interferer_distance": np.float64,
    "n_normal": np.int64,
    "n_active": np.int64,
    "n_passive": np.int64,
    "groups": np.int64,
    "order": np.float64,
    "contacts": np.int64,
    "contact_onsets": np.int64,
    "captures": np.int64,
    "capture_onsets": np.int64,
    "reacting": np.bool_,
}


@dataclass(frozen=True)
class MetricsConfig:
    """Thresholds of the run metrics.

    Parameters
    ----------
    d_e1 : float
        Escape threshold d_E1, m: ``t_s`` is the first time an interferer is closer than this
        to some agent.
    body_radius : float
        Radius of one vehicle, m: two agents are in contact when their centres are closer than
        ``2 * body_radius``.
    group_radius : float
        Link distance for fragmentation, m (use the neighbourhood range r_B): agents closer than
        this are in the same group.
    control_period : float
        Duration of one control step, s.
    capture_radius : float
        An interferer closer than this to an agent's centre has caught it, m (default 1, the
        safety distance l); 0: nothing counts as a capture.

    Raises
    ------
    ParamsError
        If a value is not finite and positive.
    """

    d_e1: float
    body_radius: float
    group_radius: float
    control_period: float
    capture_radius: float = 1.0

    def __post_init__(self) -> None:
        r = self.capture_radius
        if isinstance(r, bool) or not isinstance(r, int | float) or not math.isfinite(r) or r < 0:
            raise ParamsError(f"MetricsConfig.capture_radius = {r!r}: must be a finite number >= 0")
        for name in ("d_e1", "body_radius", "group_radius", "control_period"):
            value = getattr(self, name)
            ok = isinstance(value, int | float) and not isinstance(value, bool)
            if not ok or not math.isfinite(value) or value <= 0:
                raise ParamsError(
                    f"MetricsConfig.{name} = {value!r}: must be a finite number greater than 0"
                )


class _Rows:
    """The per-step series as one growable (steps, series) float64 block: one row assignment
    an update (amortised O(1)); integer counts and flags are exact in float64 (< 2^53)."""

    __slots__ = ("_data", "_n")

    def __init__(self) -> None:
        self._data = np.empty((64, len(SERIES)))
        self._n = 0

    def append(self, row: tuple[Any, ...]) -> None:
        self.next_row()[:] = row
        self._n += 1

    def next_row(self) -> NDArray[np.float64]:
        """The next row, to be written in place (:meth:`commit` appends it)."""
        if self._n == len(self._data):
            self._data = np.concatenate([self._data, np.empty_like(self._data)])
        return self._data[self._n]

    def commit(self) -> None:
        """Append the row :meth:`next_row` gave, written since."""
        self._n += 1

    def extend(self, rows: NDArray[np.float64]) -> None:
        """Append many rows (S, len(SERIES)) at once."""
        end = self._n + len(rows)
        if end > len(self._data):
            grown = np.empty((max(end, 2 * len(self._data)), len(SERIES)))
            grown[: self._n] = self._data[: self._n]
            self._data = grown
        self._data[self._n : end] = rows
        self._n = end

    def __len__(self) -> int:
        return self._n

    def columns(self, start: int = 0) -> dict[str, NDArray[Any]]:
        """Each series from row ``start`` on as its own array of its dtype (copies)."""
        view = self._data[start : self._n]
        return {name: view[:, k].astype(dtype) for k, (name, dtype) in enumerate(SERIES.items())}


@jit
def _find(parent, a):
    while parent[a] != a:
        parent[a] = parent[parent[a]]
        a = parent[a]
    return a


@jit
def _pair_pass(n, i, j, pos, group_r, contact_r, prev):
    """Nearest-neighbour distance per agent, groups, contacts and their onsets, from the
    ordered pairs (i, j) (symmetric, sorted; each unordered pair is used once).

    Squared distances throughout (the square root once per agent at the end: the root is
    monotone and correctly rounded, so the nearest distances are the same bits); the radii
    are compared squared, which moves their boundary by far less than the 1e-12 tolerance.
    """
    nn = np.full(n, np.inf)
    parent = np.arange(n)
    groups = n
    contacts = 0
    onsets = 0
    g2, c2 = group_r * group_r, contact_r * contact_r
    keys = np.empty(i.size // 2 + 1, dtype=np.int64)
    q = 0  # cursor into prev (sorted): keys come out sorted too
    for k in range(i.size):
        a, b = i[k], j[k]
        if a >= b:
            continue
        dx = pos[b, 0] - pos[a, 0]
        dy = pos[b, 1] - pos[a, 1]
        dz = pos[b, 2] - pos[a, 2]
        x = dx * dx + dy * dy + dz * dz
        nn[a] = min(nn[a], x)
        nn[b] = min(nn[b], x)
        if x <= g2:
            ra, rb = _find(parent, a), _find(parent, b)
            if ra != rb:
                parent[max(ra, rb)] = min(ra, rb)
                groups -= 1
        if x <= c2:
            key = a * n + b
            keys[contacts] = key
            contacts += 1
            while q < prev.size and prev[q] < key:
                q += 1
            if q >= prev.size or prev[q] != key:
                onsets += 1
    for a in range(n):
        nn[a] = np.sqrt(nn[a])
    return nn, groups, keys[:contacts].copy(), onsets


@jit
def _stats(x):
    """min, mean, max of x (sequential sum), and whether some entry is infinite."""
    lo, hi, total = np.inf, -np.inf, 0.0
    inf = False
    for v in x:
        lo, hi, total = min(lo, v), max(hi, v), total + v
        inf = inf or np.isinf(v)
    return lo, total / x.size, hi, inf


@jit
def _mode_counts(modes):
    """Agents per Mode value (0, 1, 2)."""
    out = np.zeros(3, dtype=np.int64)
    for m in modes:
        out[m] += 1
    return out


@jit
def _all_finite(a):
    for x in a.ravel():
        if not np.isfinite(x):
            return False
    return True


@jit
def _capture_pass(pos, intr, reach, prev):
    """The (agent, interferer) pairs closer than ``reach`` m as sorted keys ``a * M + r``, and
    how many of them are not in ``prev`` (the previous update's keys, sorted)."""
    n, m = pos.shape[0], intr.shape[0]
    keys = np.empty(n * m, dtype=np.int64)
    count, onsets, q = 0, 0, 0
    r2 = reach * reach
    for a in range(n):
        for r in range(m):
            dx = intr[r, 0] - pos[a, 0]
            dy = intr[r, 1] - pos[a, 1]
            dz = intr[r, 2] - pos[a, 2]
            if dx * dx + dy * dy + dz * dz <= r2:
                key = a * m + r
                keys[count] = key
                count += 1
                while q < prev.size and prev[q] < key:
                    q += 1
                if q >= prev.size or prev[q] != key:
                    onsets += 1
    return keys[:count].copy(), onsets


@jit
def _agent_pass(pos, vel, intr, min_speed):
    """Nearest-interferer distance min and mean over agents (NaN without interferers) and the
    order parameter, in one pass over the agents."""
    n, m = pos.shape[0], intr.shape[0]
    lo, total = np.inf, 0.0
    for a in range(n):
        best = np.inf
        for r in range(m):
            dx = intr[r, 0] - pos[a, 0]
            dy = intr[r, 1] - pos[a, 1]
            dz = intr[r, 2] - pos[a, 2]
            best = min(best, np.sqrt(dx * dx + dy * dy + dz * dz))
        lo, total = min(lo, best), total + best
    if m == 0 or n == 0:
        lo = total = np.nan
    return lo, total / max(n, 1), _order(vel, min_speed)


@jit
def _order(vel, min_speed):
    """|mean of v/|v| over agents faster than min_speed|, NaN when none is."""
    hx = hy = hz = 0.0
    m = 0
    for a in range(vel.shape[0]):
        vx, vy, vz = vel[a, 0], vel[a, 1], vel[a, 2]
        speed = np.sqrt(vx * vx + vy * vy + vz * vz)
        if speed > min_speed:
            hx += vx / speed
            hy += vy / speed
            hz += vz / speed
            m += 1
    if m == 0:
        return np.nan
    hx, hy, hz = hx / m, hy / m, hz / m
    return np.sqrt(hx * hx + hy * hy + hz * hz)


def _longest_run(mask: NDArray[np.bool_]) -> int:
    """Length of the longest stretch of consecutive true entries of ``mask``."""
    if not mask.any():
        return 0
    edges = np.flatnonzero(np.diff(np.concatenate(([0], mask.view(np.int8), [0]))))
    return int((edges[1::2] - edges[::2]).max())


def _first(mask: NDArray[np.bool_], start: int = 0) -> int | None:
    """Index of the first true entry of ``mask`` at or after ``start``, or None."""
    hits = np.flatnonzero(mask[start:])
    return None if hits.size == 0 else start + int(hits[0])


class MetricsAccumulator:
    """Streaming accumulator of the run metrics defined in the module docstring.

    Parameters
    ----------
    config : MetricsConfig
        Thresholds.
    n_agents : int
        Number of swarm members N (at least 1); every update must give N agents.
    search : NeighborSearch, optional
        Pair search (default: a :class:`~shoal.world.neighbors.CellListSearch` of its own).

    Examples
    --------
    >>> acc = MetricsAccumulator(MetricsConfig(8.0, 0.3, 8.0, 0.1), n_agents=2)
    >>> pos = np.array([[0.0, 0, 0], [3.0, 0, 0]])
    >>> acc.update(0, 0.0, pos, np.zeros((2, 3)), np.zeros(2, int), np.empty((0, 3)), False)
    >>> acc.summary()["min_agent_distance"]
    3.0
    """

    def __init__(
        self, config: MetricsConfig, n_agents: int, search: NeighborSearch | None = None
    ) -> None:
        if not isinstance(config, MetricsConfig):
            raise TypeError(f"config must be a MetricsConfig, got {type(config).__name__}")
        if isinstance(n_agents, bool) or not isinstance(n_agents, int | np.integer):
            raise ParamsError(f"n_agents = {n_agents!r}: must be an integer >= 1")
        if n_agents < 1:
            raise ParamsError(f"n_agents = {n_agents!r}: must be an integer >= 1")
        self.config = config
        self.n_agents = int(n_agents)
        self.search = search or CellListSearch()
        self._rows = _Rows()
        # Contacts of the previous update as sorted keys i * N + j (i < j): the only state,
        # besides the scalar series, that an update carries to the next.
        self._prev_contacts = np.empty(0, dtype=np.int64)
        self._prev_captures = np.empty(0, dtype=np.int64)
        self._last_step: int | None = None
        self._last_time: float | None = None
        load_cached(_stats, np.zeros(0))  # first needed mid-run (an agent alone: _fill_lonely)

    # ------------------------------------------------------------------ input checks

    def _agent_array(self, name: str, value: ArrayLike) -> NDArray[np.float64]:
        arr = np.asarray(value, dtype=np.float64)
        if arr.shape != (self.n_agents, 3):
            raise ValueError(f"{name} has shape {arr.shape}: expected ({self.n_agents}, 3)")
        if not _all_finite(arr):
            raise ValueError(f"{name} contains non-finite values: all entries must be finite")
        return arr

    def _check_order(self, step: int, time: float) -> None:
        if isinstance(step, bool) or not isinstance(step, int | np.integer):
            raise ValueError(f"step = {step!r}: must be an integer")
        if not math.isfinite(time):
            raise ValueError(f"time = {time!r}: must be finite")
        if self._last_step is not None and step <= self._last_step:
            raise ValueError(
                f"step = {step}: must be greater than the previous step {self._last_step}"
            )
        if self._last_time is not None and time < self._last_time:
            raise ValueError(
                f"time = {time}: must not be less than the previous time {self._last_time}"
            )

    # ------------------------------------------------------------------ update

    def update(
        self,
        step: int,
        time: float,
        positions: ArrayLike,
        velocities: ArrayLike,
        modes: ArrayLike,
        interferer_positions: ArrayLike,
        reacting: bool,
        check: bool = True,
    ) -> None:
        """Record one control step; call once per step, in increasing ``step`` order.

        Parameters
        ----------
        step : int
            Control step index; strictly increasing between calls.
        time : float
            Simulation time, s; non-decreasing between calls.
        positions : array_like, shape (N, 3)
            True agent positions, m.
        velocities : array_like, shape (N, 3)
            True agent velocities, m/s.
        modes : array_like of int, shape (N,)
            Each agent's :class:`shoal.onboard.protocol.Mode` (0 Normal, 1 Active, 2 Passive).
        interferer_positions : array_like, shape (M, 3)
            True interferer positions, m; M may be 0 (any empty array is accepted).
        reacting : bool
            Whether some member's sensing reacts to an interferer at this step (with evasion: a
            member perceives it inside d_E1; in the baselines: it is in a member's separation
            force). Defines ``t_d``.
        check : bool
            Validate the inputs (default). The simulator passes ``False`` for the arrays it
            built itself: float64 (N, 3) positions and velocities, int8 modes, finite values,
            steps in order.

        Raises
        ------
        ValueError
            If a shape, a mode value or the step/time order is wrong, or a value is not finite.
        """
        time = float(time)
        if check:
            pos, vel, mode_arr, intr = self._checked(
                step, time, positions, velocities, modes, interferer_positions
            )
        else:
            pos, vel, mode_arr = positions, velocities, modes
            intr = np.asarray(interferer_positions, dtype=np.float64).reshape(-1, 3)
        if intr.shape[0] <= 64:  # the common case: every measurement in one compiled pass
            self._measure_row(step, time, pos, vel, mode_arr, intr, reacting)
            return
        counts = _mode_counts(mode_arr)
        row = self._measure(pos, vel, intr)
        row["time"] = time
        row["step"] = int(step)
        row["n_normal"] = int(counts[Mode.NORMAL])
        row["n_active"] = int(counts[Mode.ACTIVE])
        row["n_passive"] = int(counts[Mode.PASSIVE])
        row["reacting"] = bool(reacting)
        self._rows.append(tuple(row[name] for name in SERIES))
        self._last_step = int(step)
        self._last_time = time

    def _checked(self, step, time, positions, velocities, modes, interferer_positions):
        """The inputs of :meth:`update`, converted and validated (errors: its docstring)."""
        self._check_order(step, time)
        pos = self._agent_array("positions", positions)
        vel = self._agent_array("velocities", velocities)
        mode_arr = np.asarray(modes)
        if mode_arr.shape != (self.n_agents,):
            raise ValueError(f"modes has shape {mode_arr.shape}: expected ({self.n_agents},)")
        if mode_arr.size and not np.issubdtype(mode_arr.dtype, np.integer):
            raise ValueError(f"modes has dtype {mode_arr.dtype}: expected integers (Mode)")
        bad = (mode_arr < Mode.NORMAL) | (mode_arr > Mode.PASSIVE)
        if np.any(bad):
            raise ValueError(
                f"modes contains {mode_arr[bad][0]}: allowed values are 0, 1, 2 (Mode)"
            )
        intr = np.asarray(interferer_positions, dtype=np.float64)
        if intr.size == 0:
            intr = intr.reshape(0, 3)
        if intr.ndim != 2 or intr.shape[1] != 3:
            raise ValueError(f"interferer_positions has shape {intr.shape}: expected (M, 3)")
        if not np.all(np.isfinite(intr)):
            raise ValueError("interferer_positions contains non-finite values")
        return pos, vel, mode_arr.astype(np.int8, copy=False), intr  # the simulator's dtype

    def _measure_row(self, step, time, pos, vel, modes, intr, reacting) -> None:  # type: ignore[no-untyped-def]
        """One update's row, measured by :func:`_measure_into` into the series' next row (at
        most 64 interferers)."""
        cfg = self.config
        i, j = self.search.pairs(pos, max(cfg.group_radius, 2.0 * cfg.body_radius))
        out = self._rows.next_row()
        nn, keys, caught, some_inf = _measure_into(
            self.n_agents, i, j, np.ascontiguousarray(pos), vel, np.ascontiguousarray(intr),
            modes, cfg.group_radius * _STRICT, 2.0 * cfg.body_radius * _STRICT,
            cfg.capture_radius * _STRICT, _MIN_SPEED, self._prev_contacts,
            self._prev_captures, out,
        )  # fmt: skip
        if some_inf:
            self._fill_lonely(pos, nn)
            out[_C_MIN], out[_C_MEAN], out[_C_MAX], _ = _stats(nn)
        out[_C_TIME], out[_C_STEP], out[_C_REACTING] = time, int(step), bool(reacting)
        self._rows.commit()
        self._prev_contacts, self._prev_captures = keys, caught
        self._last_step = int(step)
        self._last_time = time

    def _fill_lonely(self, pos: NDArray[np.float64], nn: NDArray[np.float64]) -> None:
        """The nearest-neighbour distances ``nn`` of the agents with no neighbour within the
        search radius (inf) searched farther, in place."""
        lonely = np.flatnonzero(np.isinf(nn))
        finder = getattr(self.search, "nearest_distance", None)
        if finder is not None:
            nn[lonely] = finder(pos, lonely)
        else:
            from scipy.spatial import cKDTree  # where it is used (a slow import)

            far, _ = cKDTree(pos).query(pos[lonely], k=2)
            nn[lonely] = far[:, 1]

    def _measure(
        self, pos: NDArray[np.float64], vel: NDArray[np.float64], intr: NDArray[np.float64]
    ) -> dict[str, Any]:
        """Geometric quantities of one step (everything but modes, time and flags)."""
        n = self.n_agents
        cfg = self.config
        row: dict[str, Any] = {}
        radius = max(cfg.group_radius, 2.0 * cfg.body_radius)
        i, j = self.search.pairs(pos, radius)
        nn, groups, keys, onsets = _pair_pass(
            n, i, j, np.ascontiguousarray(pos),
            cfg.group_radius * _STRICT, 2.0 * cfg.body_radius * _STRICT, self._prev_contacts,
        )  # fmt: skip
        if n >= 2:
            lo, mean, hi, some_inf = _stats(nn)
            if some_inf:  # no neighbour within the search radius: search farther for those
                self._fill_lonely(pos, nn)
                lo, mean, hi, _ = _stats(nn)
            row["min_agent_distance"] = float(lo)
            row["mean_nn_distance"] = float(mean)
            row["max_nn_distance"] = float(hi)
        else:
            row["min_agent_distance"] = row["mean_nn_distance"] = row["max_nn_distance"] = math.nan

        if intr.shape[0] > 64:
            from scipy.spatial import cKDTree

            d_int, _ = cKDTree(intr).query(pos, k=1)
            d_min, d_mean, _ = _stats(d_int)
            order = _order(vel, _MIN_SPEED)
        else:
            d_min, d_mean, order = _agent_pass(pos, vel, np.ascontiguousarray(intr), _MIN_SPEED)
        row["min_interferer_distance"] = float(d_min)
        row["mean_interferer_distance"] = float(d_mean)
        reach = cfg.capture_radius * _STRICT
        if reach > 0 and intr.shape[0] and d_min <= reach:  # only then is there a pair
            caught, onsets_c = _capture_pass(pos, np.ascontiguousarray(intr), reach,
                                             self._prev_captures)  # fmt: skip
        else:
            caught, onsets_c = np.empty(0, dtype=np.int64), 0
        self._prev_captures = caught
        row["captures"] = int(caught.size)
        row["capture_onsets"] = int(onsets_c)
        row["groups"] = int(groups)
        row["order"] = float(order)

        self._prev_contacts = keys
        row["contacts"] = int(keys.size)
        row["contact_onsets"] = int(onsets)
        return row

    def extend(self, rows: NDArray[np.float64]) -> None:
        """Append updates measured elsewhere (the ensemble engine's :func:`replica_measure`).

        Parameters
        ----------
        rows : ndarray, shape (S, len(SERIES))
            One row per update, the series in the order of :data:`SERIES` (float64; counts
            and flags as exact floats), steps increasing.
        """
        rows = np.asarray(rows, dtype=np.float64)
        if rows.ndim != 2 or rows.shape[1] != len(SERIES):
            raise ValueError(f"rows has shape {rows.shape}: expected (S, {len(SERIES)})")
        self._rows.extend(rows)
        if len(rows):
            self._last_step = int(rows[-1, 1])
            self._last_time = float(rows[-1, 0])

    # ------------------------------------------------------------------ results

    @property
    def n_steps(self) -> int:
        """Number of updates so far."""
        return len(self._rows)

    def timeseries(self, start: int = 0) -> dict[str, NDArray[Any]]:
        """Per-step series, one value per update (names, units: module docstring), from
        update ``start`` on.

        Returns
        -------
        dict of str to ndarray
            Copies, keyed as :data:`SERIES`, each of length :attr:`n_steps` - ``start``.
        """
        return self._rows.columns(start)

    def summary(self) -> dict[str, float | int | None]:
        """Run summary (definitions: module docstring); plain Python values, JSON-safe.

        Returns
        -------
        dict of str to float, int or None
            None where a quantity is undefined (an event that never happened, N < 2, M = 0,
            no updates). Contains no NaN or infinity.
        """
        s = self._rows.columns()
        n = self.n_agents
        time = s["time"]
        step = s["step"]

        def time_at(i: int | None) -> float | None:
            return None if i is None else float(time[i])

        def diff(a: float | None, b: float | None) -> float | None:
            return None if a is None or b is None else a - b

        def reduce(name: str, fn: Any) -> float | None:
            values = s[name]
            values = values[~np.isnan(values)]
            return None if values.size == 0 else float(fn(values))

        t_s = time_at(_first(s["min_interferer_distance"] < self.config.d_e1))
        t_d = time_at(_first(s["reacting"]))
        all_alarmed = s["n_normal"] == 0
        t_e = time_at(_first(all_alarmed))

        alarm_start = _first(s["n_active"] > 0)
        alarm_full = clear_start = clear_end = None
        if alarm_start is not None:
            alarm_full = _first(all_alarmed, alarm_start)
            clear_start = _first(s["n_active"] == 0, alarm_start + 1)
            if clear_start is not None:
                clear_end = _first(s["n_normal"] == n, clear_start)

        def steps_between(a: int | None, b: int | None) -> int | None:
            return None if a is None or b is None else int(step[b] - step[a])

        def plus_one(k: int | None) -> int | None:
            return None if k is None else k + 1

        def seconds_between(a: int | None, b: int | None) -> float | None:
            return None if a is None or b is None else float(time[b] - time[a])

        groups = s["groups"]
        return {
            "t_s": t_s,
            "t_d": t_d,
            "t_e": t_e,
            "t_ed": diff(t_e, t_d),
            "t_ds": diff(t_d, t_s),
            "min_agent_distance": reduce("min_agent_distance", np.min),
            "mean_nn_distance": reduce("mean_nn_distance", np.mean),
            "collisions": int(s["contact_onsets"].sum()),
            "captures": int(s["capture_onsets"].sum()),
            "t_capture": time_at(_first(s["captures"] > 0)),
            "max_groups": int(groups.max()) if groups.size else None,
            "final_groups": int(groups[-1]) if groups.size else None,
            "initial_groups": int(groups[0]) if groups.size else None,
            "passive_without_active_s": _longest_run((s["n_active"] == 0) & (s["n_passive"] > 0))
            * self.config.control_period,
            "min_interferer_distance": reduce("min_interferer_distance", np.min),
            "mean_interferer_distance": reduce("mean_interferer_distance", np.mean),
            "mean_order": reduce("order", np.mean),
            "alarm_start_step": None if alarm_start is None else int(step[alarm_start]),
            "alarm_steps": steps_between(alarm_start, alarm_full),
            "alarm_steps_inclusive": plus_one(steps_between(alarm_start, alarm_full)),
            "alarm_seconds": seconds_between(alarm_start, alarm_full),
            "clear_start_step": None if clear_start is None else int(step[clear_start]),
            "clear_steps": steps_between(clear_start, clear_end),
            "clear_steps_inclusive": plus_one(steps_between(clear_start, clear_end)),
            "clear_seconds": seconds_between(clear_start, clear_end),
            "n_agents": n,
            "n_steps": int(time.size),
            "duration": float(time.size * self.config.control_period),
        }


# -- the ensemble's twin: the same measurements for R replicas at once -------------------------

#: Column of each series in a row (the order of :data:`SERIES`).
_COL = {name: k for k, name in enumerate(SERIES)}
_C_MIN, _C_MEAN, _C_MAX = (
    _COL["min_agent_distance"],
    _COL["mean_nn_distance"],
    _COL["max_nn_distance"],
)
_C_IMIN, _C_IMEAN = _COL["min_interferer_distance"], _COL["mean_interferer_distance"]
_C_GROUPS, _C_ORDER = _COL["groups"], _COL["order"]
_C_CONTACTS, _C_ONSETS = _COL["contacts"], _COL["contact_onsets"]
_C_CAPTURES, _C_CAPTURE_ONSETS = _COL["captures"], _COL["capture_onsets"]
_C_MODES = (_COL["n_normal"], _COL["n_active"], _COL["n_passive"])
_C_TIME, _C_STEP, _C_REACTING = _COL["time"], _COL["step"], _COL["reacting"]


@jit
def _measure_into(
    n, i, j, pos, vel, intr, modes, group_r, contact_r, reach, min_speed, prev_c, prev_k, out
):  # fmt: skip
    """:meth:`MetricsAccumulator._measure` and the mode counts of one update in one pass,
    written into ``out`` (len(SERIES),) (all but time, step and reacting), with the same
    kernels and so the same bits. Returns the nearest-neighbour distances (N,), the contact
    and capture keys, and whether some agent has no neighbour within the pairs' radius (its
    distance and the three statistics of them are then the caller's to fill)."""
    nn, groups, keys, onsets = _pair_pass(n, i, j, pos, group_r, contact_r, prev_c)
    some_inf = False
    if n >= 2:
        lo, mean, hi, some_inf = _stats(nn)
        out[_C_MIN], out[_C_MEAN], out[_C_MAX] = lo, mean, hi
    else:
        out[_C_MIN] = out[_C_MEAN] = out[_C_MAX] = np.nan
    d_min, d_mean, order = _agent_pass(pos, vel, intr, min_speed)
    out[_C_IMIN], out[_C_IMEAN] = d_min, d_mean
    if reach > 0 and intr.shape[0] and d_min <= reach:
        caught, onsets_c = _capture_pass(pos, intr, reach, prev_k)
    else:
        caught, onsets_c = np.empty(0, dtype=np.int64), 0
    out[_C_CAPTURES], out[_C_CAPTURE_ONSETS] = caught.size, onsets_c
    out[_C_GROUPS], out[_C_ORDER] = groups, order
    out[_C_CONTACTS], out[_C_ONSETS] = keys.size, onsets
    counts = _mode_counts(modes)
    for k in range(3):
        out[_C_MODES[k]] = counts[k]
    return nn, keys, caught, some_inf


@jit
def _replica_rows(pos, radius):
    """The ordered pairs (i, j), i != j, of ``pos`` (N, 3) within ``radius`` m, sorted by
    (i, j): :class:`~shoal.world.neighbors.CellListSearch`'s pairs, same test bit for bit
    (``dx*dx + dy*dy + dz*dz <= radius*radius``, ``d = pos[j] - pos[i]``)."""
    n = pos.shape[0]
    r2 = radius * radius
    i = np.empty(n * (n - 1), dtype=np.intp)
    j = np.empty(n * (n - 1), dtype=np.intp)
    w = 0
    for a in range(n):
        for b in range(n):
            if b == a:
                continue
            dx = pos[b, 0] - pos[a, 0]
            dy = pos[b, 1] - pos[a, 1]
            dz = pos[b, 2] - pos[a, 2]
            if dx * dx + dy * dy + dz * dz <= r2:
                i[w] = a
                j[w] = b
                w += 1
    return i[:w], j[:w]


@jit
def replica_measure(
    n, pos, vel, intr, modes, radius, group_r, contact_r, reach, min_speed,
    prev_c, prev_c_count, prev_k, prev_k_count, out,
):  # fmt: skip
    """One update of :meth:`MetricsAccumulator._measure` (and the mode counts) for each of R
    replicas, bit for bit what R accumulators compute (N <= 64 agents, M <= 64 interferers
    per replica).

    Parameters
    ----------
    n : int
        N, agents per replica; replica r owns rows ``r * N`` to ``r * N + N - 1``.
    pos, vel : ndarray, shape (R * N, 3)
        True positions m and velocities m/s.
    intr : ndarray, shape (R * M, 3)
        True interferer positions m, replica r's at rows ``r * M`` to ``r * M + M - 1``.
    modes : ndarray of int8, shape (R * N,)
        Every agent's Mode.
    radius : float
        The pair search radius ``max(group_radius, 2 * body_radius)``, m.
    group_r, contact_r, reach : float
        Group, contact and capture radii already shrunk by the strictness factor, m.
    min_speed : float
        Speed below which an agent has no heading, m/s.
    prev_c : ndarray of int64, shape (R, N (N - 1) / 2 + 1)
        Each replica's contact keys of the previous update (sorted, the first
        ``prev_c_count[r]`` valid); updated in place.
    prev_c_count : ndarray of int64, shape (R,)
    prev_k : ndarray of int64, shape (R, N M + 1)
        The same for the captures (``prev_k_count`` (R,)).
    prev_k_count : ndarray of int64, shape (R,)
    out : ndarray, shape (R, len(SERIES))
        Written: every geometric series and the mode counts (not time, step, reacting).
    """
    reps = prev_c.shape[0]
    m = intr.shape[0] // reps if reps > 0 else 0
    for r in range(reps):
        p = pos[r * n : (r + 1) * n]
        v = vel[r * n : (r + 1) * n]
        q = intr[r * m : (r + 1) * m]
        i, j = _replica_rows(p, radius)
        nn, groups, keys, onsets = _pair_pass(
            n, i, j, p, group_r, contact_r, prev_c[r, : prev_c_count[r]]
        )
        if n >= 2:
            lo, mean, hi, some_inf = _stats(nn)
            if some_inf:  # the nearest other agent, however far (the search's nearest_distance)
                for a in range(n):
                    if np.isinf(nn[a]):
                        best = np.inf
                        for b in range(n):
                            if b != a:
                                dx = p[b, 0] - p[a, 0]
                                dy = p[b, 1] - p[a, 1]
                                dz = p[b, 2] - p[a, 2]
                                best = min(best, np.sqrt(dx * dx + dy * dy + dz * dz))
                        nn[a] = best
                lo, mean, hi, _ = _stats(nn)
            out[r, _C_MIN], out[r, _C_MEAN], out[r, _C_MAX] = lo, mean, hi
        else:
            out[r, _C_MIN] = out[r, _C_MEAN] = out[r, _C_MAX] = np.nan
        d_min, d_mean, order = _agent_pass(p, v, q, min_speed)
        out[r, _C_IMIN], out[r, _C_IMEAN] = d_min, d_mean
        if reach > 0 and m and d_min <= reach:
            caught, onsets_c = _capture_pass(p, q, reach, prev_k[r, : prev_k_count[r]])
        else:
            caught, onsets_c = np.empty(0, dtype=np.int64), 0
        prev_k[r, : caught.size] = caught
        prev_k_count[r] = caught.size
        out[r, _C_CAPTURES], out[r, _C_CAPTURE_ONSETS] = caught.size, onsets_c
        out[r, _C_GROUPS], out[r, _C_ORDER] = groups, order
        prev_c[r, : keys.size] = keys
        prev_c_count[r] = keys.size
        out[r, _C_CONTACTS], out[r, _C_ONSETS] = keys.size, onsets
        counts = _mode_counts(modes[r * n : (r + 1) * n])
        for k in range(3):
            out[r, _C_MODES[k]] = counts[k]


class ObstacleContacts:
    """Collisions with static obstacles and the clearance kept from them, from ground truth.

    An agent touches an obstacle when the distance from its centre to the obstacle's closest
    point is strictly less than ``body_radius`` (its body sphere reaches into the obstacle;
    the ground plane is not counted: the world holds bodies on it). Summary
    (:meth:`summary`):

    * ``obstacle_collisions``: contact onsets, one each time an (agent, obstacle) pair goes
      from not touching to touching (a pair touching at the first update counts once);
    * ``obstacle_contact_agents``: agents that touched some obstacle during the run;
    * ``obstacle_clearance_min``: the smallest clearance over the run and the agents, m:
      distance from the body's surface to the closest obstacle point (negative: inside);
      None when no agent came within ``reach`` of an obstacle;
    * ``obstacle_clearance_per_agent``: each agent's smallest clearance over the run, m
      (None for an agent never within ``reach``).

    Parameters
    ----------
    n_agents : int
    body_radius : float
        Radius of an agent's body sphere, m.
    world : shoal.world.obstacles.ObstacleWorld
        The obstacles (without the ground).
    reach : float
        Search range of the closest points, m: clearances beyond it are not tracked.
    """

    def __init__(self, n_agents: int, body_radius: float, world: Any, reach: float = 10.0):
        self.n = int(n_agents)
        self.body_radius = float(body_radius)
        self.world = world
        self.reach = float(reach)
        self.collisions = 0
        self._m = max(1, world.count)
        self._touching = np.zeros(0, dtype=np.int64)  # agent * M + obstacle, sorted
        self.touched = np.zeros(self.n, dtype=bool)
        self.clearance = np.full(self.n, np.inf)

    def update(self, positions: NDArray[np.float64]) -> None:
        """Count the contacts of the true ``positions`` (N, 3) m of one control step."""
        near, owner, obstacle, dist = self.world.clearance(positions, self.reach)
        np.minimum(self.clearance, near - self.body_radius, out=self.clearance)
        hit = dist < self.body_radius
        keys = np.unique(owner[hit].astype(np.int64) * self._m + obstacle[hit])
        self.collisions += int(np.count_nonzero(~np.isin(keys, self._touching)))
        self.touched[owner[hit]] = True
        self._touching = keys

    def summary(self) -> dict[str, Any]:
        finite = np.isfinite(self.clearance)
        return {
            "obstacle_collisions": self.collisions,
            "obstacle_contact_agents": int(self.touched.sum()),
            "obstacle_clearance_min": float(self.clearance[finite].min()) if finite.any() else None,
            "obstacle_clearance_per_agent": [
                float(c) if np.isfinite(c) else None for c in self.clearance
            ],
        }
