"""Onboard sensing: what each agent perceives of its neighbours and of interferers.

See :mod:`shoal.sensors.localization` for the interface and the error models.
"""

from shoal.sensors.localization import (
    DetectionConfig,
    LocalizationConfig,
    NoiseConfig,
    Observations,
    Sensing,
    SensingConfig,
)

__all__ = [
    "DetectionConfig",
    "LocalizationConfig",
    "NoiseConfig",
    "Observations",
    "Sensing",
    "SensingConfig",
]
