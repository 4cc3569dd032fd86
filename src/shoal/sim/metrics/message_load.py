"""``message_load``: how much the alarm protocol talks, per step and per agent.

Per-step series: ``messages_sent`` (broadcasts decided this step), ``messages_delivered``
(copies received this step). Summary: ``messages_per_agent_s`` (broadcasts per agent and
simulated second, the figure a low-bandwidth channel must carry; the heartbeat alone gives
``1 / heartbeat_period``), ``peak_messages_sent`` (the busiest step) and
``peak_messages_step`` (its step index).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from shoal.sim.metrics.base import Metric

if TYPE_CHECKING:
    from shoal.sim.metrics.base import StepRecord

__all__ = ["MessageLoad"]


class MessageLoad(Metric):
    name: ClassVar[str] = "message_load"
    series: ClassVar[dict[str, Any]] = {"messages_sent": np.int64, "messages_delivered": np.int64}

    def update(self, record: StepRecord) -> tuple[int, int]:
        return len(record.decision.messages), len(record.inbox)

    def summary(self, series: dict[str, NDArray[Any]]) -> dict[str, float | int | None]:
        sent = series["messages_sent"]
        if sent.size == 0:
            return {"messages_per_agent_s": None, "peak_messages_sent": None,
                    "peak_messages_step": None}  # fmt: skip
        seconds = sent.size * self.config.control_period
        peak = int(np.argmax(sent))
        return {
            "messages_per_agent_s": float(sent.sum() / (self.n_agents * seconds)),
            "peak_messages_sent": int(sent[peak]),
            "peak_messages_step": int(series["step"][peak]),
        }
