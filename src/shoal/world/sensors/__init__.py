"""Onboard sensing: what each agent perceives of its neighbours and of interferers.

See :mod:`shoal.world.sensors.localization` for the interface, :mod:`shoal.world.sensors.errors` for
the error-model interface (the models by name: :mod:`shoal.world.sensors.registry`), and
:mod:`shoal.world.sensors.uvdar` for the UVDAR sensor model.
"""

from shoal.world.sensors.errors import BaseErrorConfig, ErrorModel
from shoal.world.sensors.gaussian import GaussianConfig, GaussianError
from shoal.world.sensors.localization import (
    DetectionConfig,
    LocalizationConfig,
    NoiseConfig,
    Observations,
    Sensing,
    SensingConfig,
)
from shoal.world.sensors.registry import (
    ERROR_MODELS,
    ErrorConfig,
    make_error_model,
    register_error_model,
)
from shoal.world.sensors.uvdar import (
    CameraConfig,
    UvdarConfig,
    UvdarError,
    UvdarErrorConfig,
    UvdarFilterConfig,
    UvdarSensor,
    UvdarTracks,
    detection_probability,
)

__all__ = [
    "ERROR_MODELS",
    "BaseErrorConfig",
    "CameraConfig",
    "DetectionConfig",
    "ErrorConfig",
    "ErrorModel",
    "GaussianConfig",
    "GaussianError",
    "LocalizationConfig",
    "NoiseConfig",
    "Observations",
    "Sensing",
    "SensingConfig",
    "UvdarConfig",
    "UvdarError",
    "UvdarErrorConfig",
    "UvdarFilterConfig",
    "UvdarSensor",
    "UvdarTracks",
    "detection_probability",
    "make_error_model",
    "register_error_model",
]
