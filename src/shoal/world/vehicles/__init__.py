"""Vehicle models: what follows the swarm controller's position reference.

* :class:`IdealVehicle` (``model: ideal``, :class:`IdealConfig`): the paper's kinematic
  simulation, reaching each desired position by the next control step unless the limits bind.
* :class:`TrackerVehicle` (``model: tracker``, the default, :class:`TrackerConfig`): a
  constrained jerk-limited position tracker standing for the MRS MPC tracker of the paper's
  Gazebo runs.

Build one with :func:`make_vehicle`; the interface is documented in
:mod:`shoal.world.vehicles.base`, the registry of models (:data:`VehicleConfig`,
:func:`register_vehicle`) in
:mod:`shoal.world.vehicles.registry`, and a new model starts from
:mod:`shoal.world.vehicles.vehicle_template`.
"""

from shoal.world.vehicles.base import Vehicle, VehicleLimits, VehicleState, clamp_norm
from shoal.world.vehicles.ideal import IdealConfig, IdealVehicle
from shoal.world.vehicles.registry import VEHICLES, VehicleConfig, make_vehicle, register_vehicle
from shoal.world.vehicles.tracker import TrackerConfig, TrackerVehicle

__all__ = [
    "VEHICLES",
    "IdealConfig",
    "IdealVehicle",
    "TrackerConfig",
    "TrackerVehicle",
    "Vehicle",
    "VehicleConfig",
    "VehicleLimits",
    "VehicleState",
    "clamp_norm",
    "make_vehicle",
    "register_vehicle",
]
