"""Sweeps: many runs of one scenario over varied fields and seeds, as one resumable study.

* :mod:`shoal.studies.sweeps.spec`: the sweep spec and its expansion into runs;
* :mod:`shoal.studies.sweeps.store`: the sweep folder (``runs.parquet``, resume, a changed spec
refused);
* :mod:`shoal.studies.sweeps.execute`: the executors (local process pool, Dask) and :func:`sweep`;
* :mod:`shoal.studies.sweeps.analysis`: figures and the summary report of a sweep folder.
"""

from shoal.studies.sweeps.execute import EXECUTORS, run_chunk, sweep
from shoal.studies.sweeps.spec import RunSpec, SweepSpec, Varied, load_sweep_spec
from shoal.studies.sweeps.store import SweepStore, read_runs

__all__ = [
    "EXECUTORS",
    "RunSpec",
    "SweepSpec",
    "SweepStore",
    "Varied",
    "load_sweep_spec",
    "read_runs",
    "run_chunk",
    "sweep",
]
