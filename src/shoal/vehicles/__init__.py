"""Vehicle models: what follows the swarm controller's position reference.

* :class:`IdealVehicle` (``model: ideal``): the paper's kinematic simulation, reaching each
  desired position by the next control step unless the limits bind.
* :class:`TrackerVehicle` (``model: tracker``, the default): a constrained jerk-limited
  position tracker standing for the MRS MPC tracker of the paper's Gazebo runs.

Build one with :func:`make_vehicle`; the interface is documented in :mod:`shoal.vehicles.base`.
"""

from shoal.vehicles.base import Vehicle, VehicleConfig, VehicleState, clamp_norm, make_vehicle
from shoal.vehicles.ideal import IdealVehicle
from shoal.vehicles.tracker import TrackerVehicle

__all__ = [
    "IdealVehicle",
    "TrackerVehicle",
    "Vehicle",
    "VehicleConfig",
    "VehicleState",
    "clamp_norm",
    "make_vehicle",
]
