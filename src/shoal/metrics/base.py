"""The metric plug-in interface: a function over the step record, registered by name.

A plug-in metric sees every control step's :class:`~shoal.recording.StepRecord` (the world's
true state at the step's start, what the agents sensed, received and decided) and keeps its
own per-step series and summary, which join the built-in ones of
:class:`~shoal.metrics.core.MetricsAccumulator` in ``timeseries.parquet`` and
``metrics.json``. Copy ``shoal/metrics/metric_template.py`` to write one.

A metric reads the record only: nothing it computes feeds back into the simulation.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    from shoal.metrics.core import MetricsConfig
    from shoal.recording import StepRecord

__all__ = ["Metric"]


class Metric(ABC):
    """One plug-in metric (see the module docstring).

    Class attributes
    ----------------
    name : str
        The name a scenario's ``record.metrics`` lists to turn it on.
    series : dict of str to numpy dtype
        Its per-step series, in column order (names must not clash with the built-in ones).

    Parameters
    ----------
    n_agents : int
        N, the swarm size.
    config : MetricsConfig
        The run's thresholds (``d_e1`` m, ``body_radius`` m, ``group_radius`` m,
        ``control_period`` s).
    """

    name: ClassVar[str]
    series: ClassVar[dict[str, Any]]

    def __init__(self, n_agents: int, config: MetricsConfig) -> None:
        self.n_agents = n_agents
        self.config = config

    @abstractmethod
    def update(self, record: StepRecord) -> tuple[Any, ...]:
        """The values of :attr:`series` at this step, in their order."""

    @abstractmethod
    def summary(self, series: dict[str, NDArray[Any]]) -> dict[str, float | int | None]:
        """Run summary values (JSON-safe: None where undefined) from every series of the run
        (the built-in ones and this metric's, one value per step)."""

    @staticmethod
    def _none_if_nan(x: float) -> float | None:
        return None if not np.isfinite(x) else float(x)
