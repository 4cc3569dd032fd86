"""shoal: fast collective evasion in self-localized UAV swarms.

An implementation of Novak et al., "Fast Collective Evasion in Self-Localized Swarms of
Unmanned Aerial Vehicles" (Bioinspiration & Biomimetics, 2021): the Boids-like swarm model,
the Normal/Active/Passive evasion modes with their alarm protocol, and a simulator around them.

The public names are importable from here. The onboard ones (what flies on a UAV) are
imported at once; the simulator's, the studies' and the viewers' are imported on first use,
so that ``import shoal`` on a vehicle loads the onboard software only. Where each name lives:
docs/architecture.md.
"""

from importlib import import_module
from importlib.metadata import PackageNotFoundError, version
from typing import Any

from shoal.boundary import Message, Mode, Observations, Odometry, Perception
from shoal.controller import Controller, ControllerConfig, ControllerOutput, SwarmController
from shoal.params import ParamsError, SwarmParams
from shoal.protocol import AlarmProtocol

try:
    __version__ = version("shoal")
except PackageNotFoundError:  # running from a source tree without installing
    __version__ = "0.0.0+unknown"

#: Public names of the simulator, the studies and the viewers, and the module of each.
_LAZY = {
    "Scenario": "shoal.scenario",
    "load_scenario": "shoal.scenario",
    "builtin_scenarios": "shoal.scenario",
    "Simulation": "shoal.simulate",
    "RunResult": "shoal.simulate",
    "run": "shoal.simulate",
    "read_table": "shoal.recording",
    "Metric": "shoal.metrics",
    "Strategy": "shoal.interferers",
    "StrategyConfig": "shoal.interferers",
    "ErrorModel": "shoal.sensors",
    "Vehicle": "shoal.vehicles",
    "SweepSpec": "shoal.sweeps",
    "load_sweep_spec": "shoal.sweeps",
    "sweep": "shoal.sweeps",
    "reproduce": "shoal.reproduce",
    "plot_run": "shoal.plots",
}


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'shoal' has no attribute {name!r}")
    value = getattr(import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))


__all__ = [
    "AlarmProtocol",
    "Controller",
    "ControllerConfig",
    "ControllerOutput",
    "Message",
    "Mode",
    "Observations",
    "Odometry",
    "ParamsError",
    "Perception",
    "SwarmController",
    "SwarmParams",
    "__version__",
    *_LAZY,
]
