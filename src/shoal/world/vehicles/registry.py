"""The vehicle models by name: what ``swarm.vehicle.model`` picks, and how a model is added.

:data:`VEHICLES` holds one line per shipped model below. :data:`VehicleConfig`, the type of
``SwarmConfig.vehicle``, is the union of the registered models' configurations discriminated
by ``model`` (a mapping without ``model`` is a ``tracker``, the default), and
:func:`make_vehicle` builds the model a configuration names.

Adding a model (steps in :mod:`shoal.world.vehicles.vehicle_template`): its own file, its line in
the table below, its test. Code outside the package (a test, a script) registers a model at
run time with :func:`register_vehicle` before loading the scenario that names it.

This module holds no model and no physics; the interface is :mod:`shoal.world.vehicles.base`.
"""

from __future__ import annotations

from typing import Annotated, TypeAlias

from shoal.registry import Registry
from shoal.world.vehicles.base import Vehicle, VehicleLimits

__all__ = ["VEHICLES", "VehicleConfig", "make_vehicle", "register_vehicle"]

#: The registry of vehicle models: tag (the configuration's ``model``) to model class.
VEHICLES: Registry[Vehicle] = Registry("vehicle", Vehicle, VehicleLimits, default="tracker")

# The shipped models, one line each ("module:class"; the tag comes from its config_class).
VEHICLES.register("shoal.world.vehicles.ideal:IdealVehicle")
VEHICLES.register("shoal.world.vehicles.tracker:TrackerVehicle")

#: A vehicle model's configuration: the union over :data:`VEHICLES`, tagged by ``model``.
VehicleConfig: TypeAlias = Annotated[VehicleLimits, VEHICLES.field]


def register_vehicle(model: type[Vehicle] | str) -> type[Vehicle]:
    """Make a vehicle model available to scenarios as ``swarm.vehicle.model: <tag>``.

    Parameters
    ----------
    model : type[Vehicle] or str
        A :class:`~shoal.world.vehicles.base.Vehicle` subclass whose ``config_class`` has
        ``model: Literal["<tag>"] = "<tag>"``, or ``"package.module:ClassName"``.

    Returns
    -------
    type[Vehicle]
        The model class (so this also works as a class decorator).

    Raises
    ------
    TypeError
        If the class or its ``config_class`` does not follow the interface.
    ValueError
        If another class is registered under the same tag.
    """
    return VEHICLES.register(model)


def make_vehicle(config: VehicleLimits, n: int) -> Vehicle:
    """The vehicle model named by ``config.model``, for ``n`` agents.

    Parameters
    ----------
    config : VehicleLimits
        A validated configuration of a registered model (e.g. ``SwarmConfig.vehicle``).
    n : int
        Number of agents N, >= 0.

    Returns
    -------
    Vehicle
        ``Model(config, n)``, ``Model`` the class registered under ``config.model``.
    """
    return VEHICLES.build(config, n)
