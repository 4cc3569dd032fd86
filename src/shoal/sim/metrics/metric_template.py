"""Template of a plug-in metric: copy this file to ``shoal/sim/metrics/<name>.py``.

Three steps add a metric:

1. copy this file, rename the class, set ``name`` and ``series``, write ``update`` and
   ``summary``;
2. add its class to :data:`shoal.sim.metrics.METRICS` (one line);
3. write its test (a scenario with ``record.metrics: [<name>]`` run by
   :func:`shoal.sim.simulate.run`, and the values it must give).

A scenario turns it on with ``record.metrics: [<name>]``; its series then appear in
``timeseries.parquet`` after the built-in ones and its summary in ``metrics.json``.

Inputs (``update(record)``, once per control step; :class:`~shoal.sim.recording.StepRecord`)
----------------------------------------------------------------------------------------
record.time : float, s
record.step : int, the control step index
record.positions, record.velocities : (N, 3) m, m/s, true state at the step's start
record.modes : (N,) int8, each agent's Mode decided at this step (0 Normal, 1 Active,
    2 Passive); record.old_modes, those of the step before
record.interferer_positions, record.interferer_velocities : (M, 3) m, m/s, true
record.reacting : bool, some member's sensing reacts to an interferer (defines t_d)
record.observations : Observations, what every agent perceived (relative positions, m)
record.inbox : Inbox, the messages delivered at this step
record.decision : Decision, desired positions (N, 3) m, messages sent, protocol events,
    total forces (N, 3)

Outputs
-------
update -> tuple, one value per entry of ``series`` (in order), of that series' dtype
summary(series) -> dict of summary values, JSON-safe (None where undefined); ``series``
    holds every per-step series of the run, built-in (``time`` s, ``step``, ...) and this
    metric's, one value per step

Not registered: this file is the starting point, not a metric the scenarios offer.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from shoal.sim.metrics.base import Metric

if TYPE_CHECKING:
    from shoal.sim.metrics.base import StepRecord

__all__ = ["TemplateMetric"]


class TemplateMetric(Metric):
    """Mean speed of the swarm per step (m/s), and its maximum over the run."""

    name: ClassVar[str] = "template"
    series: ClassVar[dict[str, Any]] = {"mean_speed": np.float64}

    def update(self, record: StepRecord) -> tuple[float]:
        return (float(np.linalg.norm(record.velocities, axis=1).mean()),)

    def summary(self, series: dict[str, NDArray[Any]]) -> dict[str, float | int | None]:
        speed = series["mean_speed"]
        return {"max_mean_speed": float(speed.max()) if speed.size else None}
