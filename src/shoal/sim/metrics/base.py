"""The metric plug-in interface: a function over the step record, registered by name.

A plug-in metric sees every control step's :class:`StepRecord` (the world's
true state at the step's start, what the agents sensed, received and decided) and keeps its
own per-step series and summary, which join the built-in ones of
:class:`~shoal.sim.metrics.core.MetricsAccumulator` in ``timeseries.parquet`` and
``metrics.json``. Copy ``shoal/sim/metrics/metric_template.py`` to write one.

A metric reads the record only: nothing it computes feeds back into the simulation.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from shoal.boundary import Decision, Inbox, Observations, direct_init

if TYPE_CHECKING:
    from shoal.sim.metrics.core import MetricsConfig

__all__ = ["Metric", "StepRecord"]


@direct_init
@dataclass(frozen=True)
class StepRecord:
    """What happened at one control step: the world at the step's start, what the agents
    sensed, received and decided. Arrays are the step's own (copies where the world moves on).

    ``time`` s, ``step`` the control step; ``positions``, ``velocities`` (N, 3) m, m/s, true;
    ``modes`` (N,) int8 decided at this step, ``old_modes`` those of the step before;
    ``interferer_positions``, ``interferer_velocities`` (M, 3) m, m/s, true; ``reacting``
    whether some member's sensing reacts to an interferer (for t_d); ``observations``,
    ``inbox``, ``decision`` the onboard inputs and outputs of the step.
    """

    time: float
    step: int
    positions: NDArray[np.float64]
    velocities: NDArray[np.float64]
    modes: NDArray[np.int8]
    old_modes: NDArray[np.int8]
    interferer_positions: NDArray[np.float64]
    interferer_velocities: NDArray[np.float64]
    reacting: bool
    observations: Observations
    inbox: Inbox
    decision: Decision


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
