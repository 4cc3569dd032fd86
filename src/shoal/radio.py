"""Message passing between agents: range-limited, delayed, lossy, optionally bandwidth-limited.

A message broadcast by agent ``s`` at control step ``k`` reaches every agent within ``range``
of ``s`` (true positions at sending time) at step ``k + L``, where ``L = ceil(latency /
control_period)`` and at least 1: each hop costs at least one delivery, as in the paper's "one
message per simulation step". Each copy is dropped independently with ``drop_probability``.

``bandwidth_bps`` models the paper's implicit optical channel (NOTES point 8: changing the
UVDAR blink frequency, 0.5 bps): each sender transmits one message at a time, a message of
``B`` bits occupies its channel for ``B / bandwidth`` seconds, later messages queue behind it,
and a message is delivered at the first control step at which its transmission has ended,
and never before the latency. ``B`` is :meth:`RadioConfig.bits_per_message`: the origin id
and, unless the channel identifies senders itself (``sender_implicit``, true of UVDAR,
whose blink code is the id), the sender id, each ``ceil(log2 N)`` bits; the timestamp,
``timestamp_bits`` (default 16: a counter of control steps modulo 2^16); and one bit for
*present*.

Delivery order within a step is deterministic: by sending step, sender, then send order.
"""

from __future__ import annotations

import heapq
import math
from collections import defaultdict

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from shoal.neighbors import KDTreeSearch, NeighborSearch
from shoal.protocol import Message

__all__ = ["Radio", "RadioConfig"]


class RadioConfig(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    range: float | None = Field(
        None, gt=0, description="communication range [m]; None: the neighbour radius r_B"
    )
    latency: float = Field(
        0.1, ge=0, description="delivery delay [s], rounded up to >= 1 control step"
    )
    drop_probability: float = Field(0.0, ge=0, lt=1, description="loss per delivered copy")
    bandwidth_bps: float | None = Field(
        None, gt=0, description="per-sender channel bandwidth [bit/s]; None: unlimited"
    )
    timestamp_bits: int = Field(16, ge=1, le=64, description="bits of the timestamp field")
    sender_implicit: bool = Field(
        True, description="the channel identifies the sender (UVDAR blink code): no sender id"
    )

    def bits_per_message(self, n_agents: int) -> int:
        """Encoded size of one message in bits (see the module docstring)."""
        id_bits = max(1, math.ceil(math.log2(max(n_agents, 2))))
        return id_bits * (1 if self.sender_implicit else 2) + self.timestamp_bits + 1


class Radio:
    """All agents' transceivers. ``send`` at a step, ``deliver`` at each later step."""

    def __init__(
        self,
        config: RadioConfig,
        n_agents: int,
        neighbor_radius: float,
        control_period: float,
        rng: np.random.Generator,
        search: NeighborSearch | None = None,
    ) -> None:
        self.config = config
        self.n_agents = n_agents
        self.range = config.range or neighbor_radius
        self.control_period = control_period
        self.delay = max(1, math.ceil(config.latency / control_period - 1e-9))
        self.rng = rng
        self.search = search or KDTreeSearch()
        self.bits = config.bits_per_message(n_agents)
        self._busy_until = np.zeros(n_agents)
        # heap of (delivery_step, seq, receiver, message)
        self._queue: list[tuple[int, int, int, Message]] = []
        self._seq = 0
        self.sent = 0
        self.delivered = 0
        self.dropped = 0

    def send(self, step: int, positions: np.ndarray, messages: list[Message]) -> None:
        """Broadcast ``messages`` (each from its ``sender``) at control step ``step``."""
        if not messages:
            return
        i, j = self.search.pairs(positions, self.range)
        starts = np.searchsorted(i, np.arange(self.n_agents + 1))
        now = step * self.control_period
        for msg in messages:
            self.sent += 1
            arrive = step + self.delay
            if self.config.bandwidth_bps is not None:
                s = msg.sender
                begin = max(now, self._busy_until[s])
                end = begin + self.bits / self.config.bandwidth_bps
                self._busy_until[s] = end
                arrive = max(arrive, math.ceil(end / self.control_period - 1e-9))
            receivers = j[starts[msg.sender] : starts[msg.sender + 1]]
            if self.config.drop_probability > 0 and len(receivers):
                lost = self.rng.random(len(receivers)) < self.config.drop_probability
                self.dropped += int(lost.sum())
                receivers = receivers[~lost]
            for r in receivers:
                heapq.heappush(self._queue, (arrive, self._seq, int(r), msg))
                self._seq += 1

    def deliver(self, step: int) -> dict[int, list[Message]]:
        """Messages arriving at ``step``, per receiver, in deterministic order."""
        inbox: dict[int, list[Message]] = defaultdict(list)
        while self._queue and self._queue[0][0] <= step:
            _, _, r, msg = heapq.heappop(self._queue)
            inbox[r].append(msg)
            self.delivered += 1
        return inbox

    @property
    def in_flight(self) -> int:
        return len(self._queue)
