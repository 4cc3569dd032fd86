"""One agent's view of the batch protocol kernel, with AlarmProtocol's interface.

:class:`KernelProtocol` drives :class:`shoal.onboard.batch.protocol.BatchProtocol` (the compiled
protocol of N agents) for one agent, so that the rule tests written against
:class:`shoal.onboard.protocol.AlarmProtocol` run unchanged against the kernel. The agent is row
``agent_id`` of a small swarm whose other rows receive nothing and sense nothing; only the
agent's own messages and events are returned.
"""

from __future__ import annotations

import numpy as np

from shoal.boundary import EVENT_KINDS, Inbox, Message, MessageBatch, Mode, ProtocolEvent
from shoal.onboard.batch.protocol import BatchProtocol
from shoal.onboard.params import ProtocolParams
from shoal.onboard.protocol import OriginRecord

#: Rows of the swarm behind the adapter: agent and origin ids must be below this.
ROWS = 64


class KernelProtocol:
    """``AlarmProtocol(agent_id, params)``, decided by the batch kernel."""

    def __init__(self, agent_id: int, params: ProtocolParams | None = None) -> None:
        if not 0 <= agent_id < ROWS:
            raise ValueError(f"agent_id = {agent_id}: must be in [0, {ROWS})")
        self.agent_id = agent_id
        self.params = params or ProtocolParams()
        self.batch = BatchProtocol(ROWS, self.params, events=True)

    @property
    def active(self) -> bool:
        return bool(self.batch.state.active[self.agent_id])

    @property
    def mode(self) -> Mode:
        return Mode(int(self.batch.modes[self.agent_id]))

    @property
    def records(self) -> dict[int, OriginRecord]:
        return {
            o: OriginRecord(t, p, r)
            for o, (t, p, r) in self.batch.tables.records(self.agent_id).items()
        }

    @property
    def tombstones(self) -> dict[int, float]:
        return self.batch.tombstones.timestamps(self.agent_id)

    @property
    def rejected(self) -> int:
        return int(self.batch.state.rejected[self.agent_id])

    @property
    def evicted(self) -> int:
        return int(self.batch.state.evicted[self.agent_id])

    @property
    def last_alarm(self) -> float:
        return float(self.batch.state.last_alarm[self.agent_id])

    @property
    def alarmed_origins(self) -> list[int]:
        return sorted(o for o, r in self.records.items() if r.present)

    def step(self, time, interferer_distances, inbox, d_e1, d_e2):
        a = self.agent_id
        inbox = list(inbox)
        start = np.zeros(ROWS + 1, dtype=np.int64)
        start[a + 1 :] = len(inbox)
        dist = np.asarray(list(interferer_distances), dtype=float)
        i_start = np.zeros(ROWS + 1, dtype=np.int64)
        i_start[a + 1 :] = len(dist)
        irel = np.zeros((len(dist), 3))
        irel[:, 0] = dist  # on an axis: the norm is the distance exactly
        modes, sent, events = self.batch.step(
            time, i_start, irel, Inbox(start, MessageBatch.from_messages(inbox)), d_e1, d_e2
        )
        own = sent.sender == a
        out = [m for m, mine in zip(sent.to_messages(), own, strict=True) if mine]
        ev = [
            ProtocolEvent(EVENT_KINDS[k], int(o), float(t))
            for g, k, o, t in zip(events.agent, events.kind, events.origin, events.timestamp,
                                  strict=True)
            if g == a
        ]  # fmt: skip
        return Mode(int(modes[a])), out, ev


__all__ = ["ROWS", "KernelProtocol", "Message"]
