"""Onboard sensing: what each agent perceives of its neighbours and of interferers.

See :mod:`shoal.sensors.localization` for the interface, :mod:`shoal.sensors.errors` for the
error-model interface (the models by name: :mod:`shoal.sensors.registry`), and
:mod:`shoal.sensors.uvdar` for the UVDAR sensor model.
"""

from shoal.sensors.errors import BaseErrorConfig, ErrorModel
from shoal.sensors.gaussian import GaussianConfig, GaussianError
from shoal.sensors.localization import (
    DetectionConfig,
    LocalizationConfig,
    NoiseConfig,
    Observations,
    Sensing,
    SensingConfig,
)
from shoal.sensors.registry import (
    ERROR_MODELS,
    ErrorConfig,
    make_error_model,
    register_error_model,
)
from shoal.sensors.uvdar import (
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
