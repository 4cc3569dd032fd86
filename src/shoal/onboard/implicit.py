"""The implicit rules: mode signalling through the UVDAR markers (paper section 4).

The paper informs the agents in local proximity of a transition "by means of UVDAR with
changes in the frequency of the UV LEDs": each agent *displays* one of two signals, ``alarm``
while its mode is Active or Passive and ``normal`` otherwise, and its neighbours *recognise*
a change of that signal once the new state has held for one symbol time (``1 /
bandwidth_bps``: 2 s at the paper's 0.5 bps). The recognition is the world's
(:class:`shoal.sim.simulate.SignalRecognition`); an agent only ever sees, in the rows where it
localises a neighbour, that neighbour's recognised signal (``Perception.neighbor_signals``).

One :class:`ImplicitRules` per agent decides the mode from that and the agent's own
interferer detections:

I1. An agent whose own sensing reports an interferer closer than ``d_E1`` becomes Active
    (as rule 1 of the message protocol); Active ends when none is detected or all are
    farther than ``d_E2`` (rule 3).
I2. An agent that displayed ``normal`` at its previous step and is not in its refractory
    period stores the neighbours it observes signalling ``alarm`` as its *parents* and is
    Passive (it signals alarm in turn: that is how the alarm spreads). Parents are adopted
    only while the agent signals ``normal``, so a neighbour whose alarm rose after the
    agent's own (a child, or a parallel branch) is never a parent: a parent's alarm was
    recognised before the child's signal rose, and the parent graph stays acyclic.
I3. A parent observed signalling ``normal``, or not localised for ``track_timeout``, is
    erased. With no parent left and not Active, the agent is Normal again (its signal falls,
    so the all-clear spreads outward).
I4. For ``refractory`` seconds after returning to Normal an agent ignores alarm signals (its
    own detections still make it Active), so that it does not adopt as parents its own
    children, which still show alarm until they recognise its return.

An Active agent that stops detecting is Passive if it holds parents, else Normal (and I4
starts). With the message protocol alongside (``controller.channel: both``) the agent is
Passive also when the protocol says so, and I2 and I4 follow the signal the agent displays
(its mode from both channels); see :meth:`ImplicitRules.step`.

Why the default refractory period is ``max(2 S, track_timeout) + dt`` (``S`` the symbol
time rounded up to whole control periods ``dt``): a child recognises its parent's return
one symbol time after it and falls to ``normal`` at that step; the parent recognises that
one symbol time later, so after ``2 S`` no direct child shows alarm any longer. A child that
did not localise its parent at the moment holds it until it localises it again or until the
track timeout; a parent that re-adopted that child before then would be held by it in turn
(a two-agent cycle that never clears), hence the refractory period also outlasts the track
timeout. One control period more keeps the comparison off the step where both happen.

Parents are kept in at most ``max_parents`` slots per agent (the batch engine's fixed
width); alarmed neighbours beyond that are not adopted (counted in
:attr:`ImplicitRules.overflow`): the agent is Passive all the same and may return to Normal
while such a neighbour still alarms, then adopts it anew once the refractory period is over.

This module is pure logic over small Python objects; the batch engine's mirror is
:mod:`shoal.onboard.batch.implicit`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from pydantic import Field

from shoal.boundary import Mode, ProtocolEvent, Signal
from shoal.config import ConfigModel

__all__ = ["TIME_EPS", "ImplicitConfig", "ImplicitRules", "displayed_signal"]

#: Tolerance of the time comparisons of I3 and I4, s (the batch engine uses the same).
TIME_EPS = 1e-9


class ImplicitConfig(ConfigModel):
    """The implicit channel: the signalling rate (the world recognises signals at it) and the
    onboard settings of the implicit rules."""

    bandwidth_bps: float = Field(
        0.5,
        ge=1e-3,
        le=1000.0,
        description="rate of the implicit channel [bit/s] (paper: 0.5): a change of a "
        "displayed signal is recognised once it has held one symbol time 1 / bandwidth_bps "
        "[s], rounded up to whole control periods; 1e-3 (one bit per 17 min) to 1000",
    )
    track_timeout: float = Field(
        3.0,
        gt=0,
        le=600.0,
        description="a parent not localised for this long is erased [s] (the UVDAR track "
        "timeout); at most 600 s",
    )
    refractory: float | None = Field(
        None,
        ge=0,
        le=3600.0,
        description="after returning to Normal, alarm signals are ignored for this long [s]; "
        "None: max(2 symbol times, track_timeout) + one control period; at most 3600 s",
    )
    max_parents: int = Field(
        16,
        ge=1,
        le=1024,
        description="parents an agent stores at most (its slots); further alarmed "
        "neighbours are not adopted; from 1 to 1024",
    )

    def symbol_steps(self, control_period: float) -> int:
        """Control steps a displayed signal must hold to be recognised: ``1 / bandwidth_bps``
        s rounded up to whole ``control_period`` s (at least 1)."""
        return max(1, math.ceil(1.0 / self.bandwidth_bps / control_period - 1e-9))

    def refractory_time(self, control_period: float) -> float:
        """The refractory period in s (``refractory``, or its default, see the module)."""
        if self.refractory is not None:
            return float(self.refractory)
        symbol = self.symbol_steps(control_period) * control_period
        return max(2.0 * symbol, self.track_timeout) + control_period


def displayed_signal(mode: Mode | int) -> int:
    """The signal an agent in ``mode`` displays: alarm when Active or Passive."""
    return int(Signal.NORMAL if int(mode) == Mode.NORMAL else Signal.ALARM)


@dataclass
class ImplicitRules:
    """The implicit rules of one agent; call :meth:`step` once per control step.

    ``control_period``: the agent's control period in s (it rounds the symbol time and sets
    the default refractory period, :meth:`ImplicitConfig.refractory_time`).
    """

    agent_id: int
    config: ImplicitConfig = field(default_factory=ImplicitConfig)
    control_period: float = 0.1
    active: bool = False
    #: parent id -> the time it was last localised (s), in adoption order
    parents: dict[int, float] = field(default_factory=dict)
    #: the mode decided at the last step (the signal the agent displays follows it)
    mode: Mode = Mode.NORMAL
    #: alarm signals are ignored before this time (rule I4), s
    refractory_until: float = -math.inf
    #: alarmed neighbours not adopted for want of a slot (``max_parents``)
    overflow: int = 0
    #: the refractory period, s
    refractory: float = field(init=False)

    def __post_init__(self) -> None:
        self.refractory = self.config.refractory_time(self.control_period)

    def step(
        self,
        time: float,
        interferer_distances: list[float] | tuple[float, ...],
        neighbor_ids: NDArray[np.int64],
        neighbor_signals: NDArray[np.int8] | None,
        d_e1: float,
        d_e2: float,
        passive_elsewhere: bool = False,
    ) -> tuple[Mode, list[ProtocolEvent]]:
        """Advance one control step.

        Parameters
        ----------
        time : float
            Now, s (this agent's clock).
        interferer_distances : sequence of float
            Raw distances (m) of the interferers this agent's sensing reports now.
        neighbor_ids : (n,) int
            Ids of the neighbours localised now, in the perception's row order.
        neighbor_signals : (n,) int8 or None
            Their recognised signals (:class:`~shoal.boundary.Signal`); None: all normal.
        d_e1, d_e2 : float
            Escape thresholds d_E1 < d_E2, m.
        passive_elsewhere : bool
            The message protocol says Passive (``channel: both``): the agent is Passive even
            without parents.

        Returns
        -------
        mode : Mode
            The new mode.
        events : list of ProtocolEvent
            ``stored`` (a parent adopted), ``cleared`` (a parent observed normal),
            ``expired`` (a parent not localised for the track timeout); origin = the
            parent, timestamp = now.
        """
        events: list[ProtocolEvent] = []
        ids = np.asarray(neighbor_ids, dtype=np.int64)
        alarm = (
            np.zeros(len(ids), dtype=bool)
            if neighbor_signals is None
            else np.asarray(neighbor_signals) == Signal.ALARM
        )
        was_normal = self.mode == Mode.NORMAL
        parents = self.parents
        # rule I3: parents observed now (a parent signalling normal is erased)
        for k in range(len(ids)):
            j = int(ids[k])
            if j in parents:
                if alarm[k]:
                    parents[j] = time
                else:
                    del parents[j]
                    events.append(ProtocolEvent("cleared", j, time))
        # rule I3: parents not localised for the track timeout
        for j, seen in list(parents.items()):
            if time - seen >= self.config.track_timeout - TIME_EPS:
                del parents[j]
                events.append(ProtocolEvent("expired", j, time))

        closest = min(interferer_distances, default=float("inf"))
        if not self.active and closest < d_e1:
            self.active = True  # rule I1: Active, as rule 1
        elif self.active and closest > d_e2:
            self.active = False  # rule I1: Active ends, as rule 3

        if was_normal and not time < self.refractory_until - TIME_EPS:
            # rule I2: a Normal agent adopts the alarmed neighbours as parents (I4: not while
            # refractory)
            for k in range(len(ids)):
                j = int(ids[k])
                if alarm[k] and j not in parents:
                    if len(parents) >= self.config.max_parents:
                        self.overflow += 1
                        continue
                    parents[j] = time
                    events.append(ProtocolEvent("stored", j, time))

        if self.active:
            mode = Mode.ACTIVE
        elif parents or passive_elsewhere:
            mode = Mode.PASSIVE
        else:
            mode = Mode.NORMAL
        if mode == Mode.NORMAL and not was_normal:
            self.refractory_until = time + self.refractory  # rule I4
        self.mode = mode
        return mode, events
