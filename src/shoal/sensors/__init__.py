"""Onboard sensing: what each agent perceives of its neighbours and of interferers.

See :mod:`shoal.sensors.localization` for the interface, :mod:`shoal.sensors.errors` for the
error-model interface (the models by name: :mod:`shoal.sensors.registry`).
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

__all__ = [
    "ERROR_MODELS",
    "BaseErrorConfig",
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
    "make_error_model",
    "register_error_model",
]
