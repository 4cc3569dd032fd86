"""Hostile transmitters: radios in the world that are not swarm members and lie.

A scenario's ``hostile`` list places transmitters that broadcast through the swarm's radio
channel (:meth:`shoal.world.radio.Radio.inject`): their messages reach the agents within the radio
range of the transmitter, are delayed and dropped as any, and are received by the onboard
software as if a neighbour had sent them. They attack the alarm protocol (the rules of
:mod:`shoal.onboard.protocol`), each kind a config tagged by ``attack``:

* ``forge``: every ``period`` s, a message claiming ``origin`` (and ``sender``) with the
  chosen ``present`` and a timestamp that is ``now`` (its clock), ``future`` (now +
  ``offset``: a far-future timestamp that would block the origin's genuine messages) or
  ``rising`` (now + ``offset`` times the burst number: ever newer forgeries);
* ``flood``: every step, ``origins`` alarms from as many distinct origin ids, drawn at random
  among the agents' ids (or beyond them: ``outside: true``), to swell every receiver's records;
* ``replay``: every step, the genuine frames it overheard ``delay`` s earlier (messages sent by
  agents within its range), re-broadcast verbatim, with their signatures when the links are
  signed (MAVLink-style replay).

``key``: the secret the transmitter signs with when the swarm signs its links
(``radio.signing_key``); None (the default) signs nothing, a wrong key signs wrongly, the
swarm's own key stands for a stolen one. Signed links reject forgeries and replays
(``messages_rejected`` in ``metrics.json``). Transmitters are part of the world: they may
read its ground truth; every random draw comes from the scenario's seeded streams.
"""

from __future__ import annotations

from collections import deque
from typing import Annotated, Literal

import numpy as np
from numpy.typing import NDArray
from pydantic import Field

from shoal.boundary import MessageBatch
from shoal.config import ConfigModel, Position

__all__ = ["FloodAttack", "ForgeAttack", "Hostile", "HostileConfig", "ReplayAttack"]


class _Attack(ConfigModel):
    position: Position = Field(description="where the transmitter is (frame: see `frame`) [m]")
    frame: Literal["world", "swarm", "follow"] = Field(
        "world",
        description="'swarm': `position` is an offset from the swarm centroid at t = 0; "
        "'follow': from the swarm centroid now (an insider that flies with the swarm)",
    )
    start_time: float = Field(0.0, ge=0, le=1e6, description="first transmission [s]")
    stop_time: float | None = Field(
        None, ge=0, le=1e6, description="no transmission from this time on; None: never [s]"
    )
    key: str | None = Field(
        None, min_length=1, max_length=256, description="secret it signs with; None: unsigned"
    )

    def active(self, time: float) -> bool:
        return time >= self.start_time and (self.stop_time is None or time < self.stop_time)


class ForgeAttack(_Attack):
    """Forged alarms (or clears) in the name of one agent."""

    attack: Literal["forge"] = Field(description="attack kind [-]")
    origin: int = Field(ge=0, le=10**7, description="the origin id it claims [-]")
    sender: int | None = Field(
        None, ge=0, le=10**7, description="the sender id it claims; None: the origin [-]"
    )
    present: bool = Field(True, description="alarm (true) or clear (false) [-]")
    timestamp: Literal["now", "future", "rising"] = Field(
        "now", description="its clock, now + offset, or now + offset x burst number [-]"
    )
    offset: float = Field(1e9, ge=0, le=1e12, description="how far ahead a future timestamp is [s]")
    period: float = Field(1.0, gt=0, le=1e6, description="time between two forgeries [s]")


class FloodAttack(_Attack):
    """A flood of alarms from many origins at every step."""

    attack: Literal["flood"] = Field(description="attack kind [-]")
    origins: int = Field(100, ge=1, le=100_000, description="distinct origins a step [-]")
    outside: bool = Field(
        False, description="origin ids beyond the swarm's (malformed) instead of among them"
    )


class ReplayAttack(_Attack):
    """Overheard genuine frames, re-broadcast later verbatim."""

    attack: Literal["replay"] = Field(description="attack kind [-]")
    delay: float = Field(5.0, gt=0, le=1e5, description="age of the replayed frames [s]")
    range: float | None = Field(
        None, gt=0, le=1e4, description="how far it overhears; None: the radio range [m]"
    )


#: One hostile transmitter's configuration; ``attack`` selects the class.
HostileConfig = Annotated[ForgeAttack | FloodAttack | ReplayAttack, Field(discriminator="attack")]


class Hostile:
    """The hostile transmitters of a run (see the module docstring).

    ``n_agents`` N; ``control_period`` s; ``centroid`` (3,) m, the swarm's at t = 0;
    ``radio_range`` m; ``rng`` the stream for the floods' draws.
    """

    def __init__(
        self,
        configs: list[ForgeAttack | FloodAttack | ReplayAttack],
        n_agents: int,
        control_period: float,
        centroid: NDArray[np.float64],
        radio_range: float,
        rng: np.random.Generator,
    ) -> None:
        self.configs = list(configs)
        self.n = n_agents
        self.dt = control_period
        self.rng = rng
        self.radio_range = radio_range
        self.positions = np.array(
            [np.asarray(c.position, float) + (centroid if c.frame == "swarm" else 0.0)
             for c in self.configs]
        ).reshape(-1, 3)  # fmt: skip
        self._bursts = [0] * len(self.configs)
        self._next = [c.start_time for c in self.configs]
        self._heard: list[deque] = [deque() for _ in self.configs]

    def transmit(self, step: int, time: float, agent_positions: NDArray, radio) -> None:
        """Broadcast what each transmitter sends at ``step`` (``time`` s), after the agents'
        messages of the step (``radio.last_frames``, which the replayers overhear)."""
        for k, c in enumerate(self.configs):
            if isinstance(c, ReplayAttack):
                self._overhear(k, c, step, agent_positions, radio)
            if not c.active(time):
                continue
            key = c.key.encode() if c.key else None
            where = self._where(k, agent_positions)
            if isinstance(c, ForgeAttack):
                if time + 1e-9 < self._next[k]:
                    continue
                self._next[k] = time + c.period
                self._bursts[k] += 1
                ts = {"now": time, "future": time + c.offset,
                      "rising": time + c.offset * self._bursts[k]}[c.timestamp]  # fmt: skip
                sender = c.origin if c.sender is None else c.sender
                msgs = MessageBatch(
                    np.array([sender]), np.array([c.origin]), np.array([ts]),
                    np.array([c.present]),
                )  # fmt: skip
                radio.inject(step, where, agent_positions, msgs, key=key)
            elif isinstance(c, FloodAttack):
                count = c.origins if c.outside else min(c.origins, self.n)
                if c.outside:
                    ids = self.n + np.arange(count, dtype=np.int64)
                else:
                    ids = np.sort(self.rng.choice(self.n, size=count, replace=False))
                msgs = MessageBatch(ids, ids, np.full(count, time), np.ones(count, dtype=bool))
                radio.inject(step, where, agent_positions, msgs, key=key)
            else:
                self._replay(k, c, step, where, agent_positions, radio, key)

    def _where(self, k: int, agent_positions: NDArray) -> NDArray[np.float64]:
        """Transmitter ``k``'s position now (3,) m."""
        if self.configs[k].frame == "follow":
            return agent_positions.mean(axis=0) + self.positions[k]
        return self.positions[k]

    def _overhear(self, k, c: ReplayAttack, step, agent_positions, radio) -> None:
        frames = radio.last_frames
        if frames is None or radio.last_frames_step != step:
            return
        msgs, links, sigs = frames
        reach = c.range or self.radio_range
        d = np.linalg.norm(agent_positions[msgs.sender] - self._where(k, agent_positions), axis=1)
        heard = d <= reach
        if heard.any():
            self._heard[k].append((step, MessageBatch(
                msgs.sender[heard], msgs.origin[heard], msgs.timestamp[heard],
                msgs.present[heard],
            ), links[heard], sigs[heard]))  # fmt: skip

    def _replay(self, k, c: ReplayAttack, step, where, agent_positions, radio, key) -> None:
        age = round(c.delay / self.dt)
        heard = self._heard[k]
        while heard and heard[0][0] < step - age:
            heard.popleft()
        if heard and heard[0][0] == step - age:
            _, msgs, links, sigs = heard.popleft()
            frames = (links, sigs) if radio.key is not None else None
            radio.inject(step, where, agent_positions, msgs, key=key, frames=frames)
