"""Run metrics: what the paper's experimental section measures, and plug-in metrics.

* :mod:`shoal.sim.metrics.core`: the built-in series and summary (:class:`MetricsAccumulator`,
  their definitions), always on;
* plug-in metrics (:class:`~shoal.sim.metrics.base.Metric`, a function over each step's record),
  turned on by name with a scenario's ``record.metrics``; the registry is :data:`METRICS`.

To add a metric: copy ``metric_template.py``, add its class to :data:`METRICS`, write its
test.
"""

from shoal.sim.metrics.base import Metric
from shoal.sim.metrics.core import SERIES, MetricsAccumulator, MetricsConfig
from shoal.sim.metrics.message_load import MessageLoad
from shoal.sim.metrics.scale import Scale

#: The plug-in metrics a scenario can turn on, by name (one line per metric).
METRICS: dict[str, type[Metric]] = {
    MessageLoad.name: MessageLoad,
    Scale.name: Scale,
}

__all__ = ["METRICS", "SERIES", "Metric", "MetricsAccumulator", "MetricsConfig"]
