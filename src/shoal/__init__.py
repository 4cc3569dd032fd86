"""shoal: fast collective evasion in self-localized UAV swarms.

An implementation of Novak et al., "Fast Collective Evasion in Self-Localized Swarms of
Unmanned Aerial Vehicles" (Bioinspiration & Biomimetics, 2021): the Boids-like swarm model,
the Normal/Active/Passive evasion modes with their alarm protocol, and a simulator around them.

The public names are importable from here and imported on first use (``from shoal import
SwarmController`` loads the onboard software only, ``from shoal import run`` the simulator
too), so that ``import shoal.<module>`` costs only that module and the ``shoal`` command takes
its signal handlers before anything heavy is imported (:mod:`shoal.sim.stopping`). Where each name
lives: docs/architecture.md.
"""

from typing import Any

#: Public name -> the module it comes from.
_EXPORTS = {
    # onboard
    "AlarmProtocol": "shoal.onboard.protocol",
    "Controller": "shoal.onboard.controller",
    "ControllerConfig": "shoal.onboard.controller",
    "ControllerOutput": "shoal.onboard.controller",
    "Message": "shoal.boundary",
    "Mode": "shoal.boundary",
    "Observations": "shoal.boundary",
    "Odometry": "shoal.boundary",
    "Perception": "shoal.boundary",
    "ParamsError": "shoal.onboard.params",
    "SwarmController": "shoal.onboard.controller",
    "SwarmParams": "shoal.onboard.params",
    # simulation
    "Scenario": "shoal.sim.scenario",
    "load_scenario": "shoal.sim.scenario",
    "builtin_scenarios": "shoal.sim.scenario",
    "Simulation": "shoal.sim.simulate",
    "RunResult": "shoal.sim.simulate",
    "run": "shoal.sim.simulate",
    "read_table": "shoal.sim.recording",
    "Metric": "shoal.sim.metrics",
    # world plug-in points
    "Strategy": "shoal.world.interferers",
    "StrategyConfig": "shoal.world.interferers",
    "ErrorModel": "shoal.world.sensors",
    "Vehicle": "shoal.world.vehicles",
    # studies and views
    "SweepSpec": "shoal.studies.sweeps",
    "load_sweep_spec": "shoal.studies.sweeps",
    "sweep": "shoal.studies.sweeps",
    "reproduce": "shoal.studies.reproduce",
    "plot_run": "shoal.view.plots",
}

__all__ = [*_EXPORTS, "__version__"]


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("shoal")
    except PackageNotFoundError:  # running from a source tree without installing
        return "0.0.0+unknown"


def __getattr__(name: str) -> Any:
    if name == "__version__":
        value: Any = _version()
    elif name in _EXPORTS:
        import importlib

        value = getattr(importlib.import_module(_EXPORTS[name]), name)
    else:
        raise AttributeError(f"module 'shoal' has no attribute {name!r}")
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted([*globals(), *__all__])
