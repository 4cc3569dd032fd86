"""Lists of runs as replica simulations: :class:`Ensemble` runs R scenarios of one shape as
one :class:`~shoal.sim.simulate.Simulation` (:func:`shoal.sim.simulate.run_replicas`), and
:func:`run_ensemble` runs any list of scenarios, grouped by shape
(:func:`shoal.sim.replicas.group_shapes`), in one or more processes. Each run's metrics are bit
for bit those of its single run; the replica-aware parts of the world live in
:mod:`shoal.sim.replicas`.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from typing import Any

from shoal.onboard.params import ParamsError
from shoal.sim.replicas import check_shapes, group_shapes, shape_key
from shoal.sim.scenario import RUNTIME_BYTES, Scenario, machine_memory

__all__ = ["Ensemble", "check_jobs", "group_shapes", "run_ensemble", "shape_key"]


class Ensemble:
    """R runs of one scenario shape as one simulation (:func:`shoal.sim.simulate.run_replicas`).

    Parameters
    ----------
    scenarios : sequence of Scenario
        The replicas, in order; all of one shape (:func:`shape_key`; :func:`group_shapes`
        splits a mixed list).
    controller : callable, optional
        A user's onboard controller factory (:class:`shoal.sim.simulate.Simulation`), run per
        agent in every replica.

    Raises
    ------
    ParamsError
        If ``scenarios`` is empty or two of them differ in shape (:func:`check_shapes`).
    """

    def __init__(self, scenarios: Sequence[Scenario], controller: Any = None) -> None:
        self.scenarios = list(scenarios)
        self.controller = controller
        check_shapes(self.scenarios)
        #: wall time of each phase summed over the steps, s
        self.phase_seconds: dict[str, float] = {}

    def run(self) -> list[dict[str, Any]]:
        """Run every replica for the scenario's duration.

        Returns
        -------
        list of dict
            One metrics dict per replica, in order: the keys and values of
            ``shoal.sim.simulate.run(scenario).metrics`` (``wall_time_s`` is this ensemble's
            wall time per replica).
        """
        from shoal.sim.simulate import run_replicas

        results = run_replicas(
            self.scenarios, controller=self.controller, phase_seconds=self.phase_seconds
        )
        return [r.metrics for r in results]


def _run_chunk(scenarios: list[Scenario]) -> list[dict[str, Any]]:
    from shoal.jit import set_threads

    set_threads(1)  # one core per process: the processes share the machine
    return Ensemble(scenarios).run()


def check_jobs(jobs: Any, cluster: bool = True) -> int:
    """``jobs``, the worker processes started here, checked: a whole number of at least 1
    and, where they are started on this machine (``cluster``: False where a scheduler's own
    workers run the tasks), no more than its memory holds, each holding the interpreter and
    the compiled kernels (:data:`shoal.sim.scenario.RUNTIME_BYTES`).

    Raises
    ------
    ParamsError
        One line naming ``--jobs`` and what is allowed.
    """
    if isinstance(jobs, bool) or not isinstance(jobs, numbers.Integral):  # np.bool_ is none
        raise ParamsError(f"--jobs {jobs!r}: expected a whole number of worker processes")
    jobs = int(jobs)
    if jobs < 1:
        raise ParamsError(f"--jobs {jobs}: must be at least 1")
    if cluster:
        most = max(1, int(machine_memory() // RUNTIME_BYTES))
        if jobs > most:
            raise ParamsError(
                f"--jobs {jobs:,}: {jobs:,} worker processes need about "
                f"{jobs * RUNTIME_BYTES / 1e9:,.0f} GB ({RUNTIME_BYTES / 1e6:.0f} MB each, the "
                f"interpreter and the compiled kernels), more than this machine's "
                f"{machine_memory() / 1e9:,.1f} GB: at most {most:,}"
            )
    return jobs


def run_ensemble(scenarios: Sequence[Scenario], jobs: int = 1) -> list[dict[str, Any]]:
    """Metrics of every scenario (any mix of shapes), in order: each shape group as an
    :class:`Ensemble`, split into ``jobs`` equal chunks run in that many processes.

    Parameters
    ----------
    scenarios : sequence of Scenario
        The runs.
    jobs : int
        Worker processes (1: in this process).

    Returns
    -------
    list of dict
        One metrics dict per scenario, as :meth:`Ensemble.run`.
    """
    scenarios = list(scenarios)
    check_jobs(jobs)
    chunks: list[list[int]] = []
    for group in group_shapes(scenarios):
        parts = min(jobs, len(group))
        size = math.ceil(len(group) / parts)
        chunks.extend(group[k : k + size] for k in range(0, len(group), size))
    results: list[dict[str, Any] | None] = [None] * len(scenarios)
    if jobs == 1:
        done = [Ensemble([scenarios[k] for k in c]).run() for c in chunks]
    else:
        with ProcessPoolExecutor(max_workers=max(1, min(jobs, len(chunks)))) as pool:
            done = list(pool.map(_run_chunk, [[scenarios[k] for k in c] for c in chunks]))
    for chunk, metrics in zip(chunks, done, strict=True):
        for k, m in zip(chunk, metrics, strict=True):
            results[k] = m
    return results  # type: ignore[return-value]
