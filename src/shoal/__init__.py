"""shoal: fast collective evasion in self-localized UAV swarms.

An implementation of Novak et al., "Fast Collective Evasion in Self-Localized Swarms of
Unmanned Aerial Vehicles" (Bioinspiration & Biomimetics, 2021): the Boids-like swarm model,
the Normal/Active/Passive evasion modes with their alarm protocol, and a simulator around them.

The names below are imported on first use (``from shoal import SwarmController`` works as
ever), so that ``import shoal.<module>`` costs only that module: the ``shoal`` command takes
its signal handlers before anything heavy is imported (:mod:`shoal.stopping`).
"""

from typing import Any

#: name -> the module it comes from
_EXPORTS = {
    "AlarmProtocol": "shoal.protocol",
    "Controller": "shoal.controller",
    "ControllerConfig": "shoal.controller",
    "ControllerOutput": "shoal.controller",
    "Message": "shoal.protocol",
    "Mode": "shoal.protocol",
    "Odometry": "shoal.controller",
    "ParamsError": "shoal.params",
    "Perception": "shoal.controller",
    "SwarmController": "shoal.controller",
    "SwarmParams": "shoal.params",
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
