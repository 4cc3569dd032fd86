"""shoal: fast collective evasion in self-localized UAV swarms.

An implementation of Novak et al., "Fast Collective Evasion in Self-Localized Swarms of
Unmanned Aerial Vehicles" (Bioinspiration & Biomimetics, 2021): the Boids-like swarm model,
the Normal/Active/Passive evasion modes with their alarm protocol, and a simulator around them.
"""

from importlib.metadata import PackageNotFoundError, version

from shoal.controller import (
    Controller,
    ControllerConfig,
    ControllerOutput,
    Odometry,
    Perception,
    SwarmController,
)
from shoal.params import ParamsError, SwarmParams
from shoal.protocol import AlarmProtocol, Message, Mode

try:
    __version__ = version("shoal")
except PackageNotFoundError:  # running from a source tree without installing
    __version__ = "0.0.0+unknown"

__all__ = [
    "AlarmProtocol",
    "Controller",
    "ControllerConfig",
    "ControllerOutput",
    "Message",
    "Mode",
    "Odometry",
    "ParamsError",
    "Perception",
    "SwarmController",
    "SwarmParams",
    "__version__",
]
