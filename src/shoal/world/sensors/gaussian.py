"""The ``gaussian`` error model: isotropic noise plus range and lateral errors (the default).

For each observation ``p_ji`` (distance ``d = ||p_ji||``, line of sight ``u = p_ji / d``;
``u = 0`` when ``d = 0``), independently, the measurement is ``p_ji + e`` with

* ``sigma * n1``: isotropic Gaussian error, ``n1`` standard normal in R^3;
* ``range_fraction * d * n2 * u``: range error along the line of sight, ``n2`` standard
  normal (UVDAR: about 0.1);
* ``lateral_fraction * d * (n3 - (n3 . u) u)``: lateral error across the line of sight,
  ``n3`` standard normal in R^3 (in 2-D with its z set to 0 first; UVDAR: about 0.012).

In 2-D scenarios the z of ``e`` is then set to 0: the error stays horizontal. Draws per call
with P > 0 observations, from the sensing generator, in this order: ``n1`` (P, 3), ``n2``
(P, 1), ``n3`` (P, 3), whatever the settings; no draw when every setting is 0 or P = 0.

Not modelled: bias, correlation between observations or over time, outliers, a range that
depends on the error (see :mod:`shoal.world.sensors.error_template` to add such a model).
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from numpy.typing import NDArray
from pydantic import Field

from shoal.config import MAX_DISTANCE
from shoal.world.sensors.errors import BaseErrorConfig, ErrorModel

__all__ = ["GaussianConfig", "GaussianError", "NoiseConfig"]


class GaussianConfig(BaseErrorConfig):
    """Settings of the ``gaussian`` error model (the default): three standard deviations."""

    # Left out of dumps: a mapping without ``model`` is ``gaussian``, and a resolved scenario
    # without it reads back the same, so the scenario.yaml of existing run folders still
    # matches the scenario that made them.
    model: Literal["gaussian"] = Field(
        "gaussian",
        exclude=True,
        description="error model 'gaussian': isotropic, range and lateral Gaussian errors [-]",
    )
    sigma: float = Field(
        0.0,
        ge=0,
        le=MAX_DISTANCE,
        description="isotropic Gaussian std [m]; at most 1000 m (the largest sensing range)",
    )
    range_fraction: float = Field(
        0.0,
        ge=0,
        le=10.0,
        description="range error std as a fraction of the distance [-]; at most 10 (UVDAR: "
        "about 0.1)",
    )
    lateral_fraction: float = Field(
        0.0,
        ge=0,
        le=10.0,
        description="lateral error std as a fraction of the distance [-]; at most 10 (UVDAR: "
        "about 0.012)",
    )

    @property
    def enabled(self) -> bool:
        """Whether any error is added (some standard deviation > 0)."""
        return self.sigma > 0 or self.range_fraction > 0 or self.lateral_fraction > 0


#: The name the ``gaussian`` configuration had before error models were pluggable.
NoiseConfig = GaussianConfig


class GaussianError(ErrorModel):
    """Isotropic, range and lateral Gaussian errors (see the module docstring).

    Parameters
    ----------
    config : GaussianConfig
        ``sigma`` m, ``range_fraction`` and ``lateral_fraction`` (fractions of the distance).
    planar : bool
        Whether the scenario is 2-D (the error then stays horizontal).
    """

    config_class = GaussianConfig
    config: GaussianConfig

    def apply(self, relative: NDArray[np.float64], rng: np.random.Generator) -> NDArray[np.float64]:
        """``relative`` (P, 3) m plus the error; ``relative`` itself if no error is added."""
        noise, rel = self.config, relative
        if not noise.enabled or len(rel) == 0:
            return rel
        dist = np.linalg.norm(rel, axis=1, keepdims=True)
        los = np.divide(rel, dist, out=np.zeros_like(rel), where=dist > 0)
        err = noise.sigma * rng.standard_normal(rel.shape)
        err += los * (noise.range_fraction * dist * rng.standard_normal((len(rel), 1)))
        lateral = rng.standard_normal(rel.shape)
        if self.planar:
            lateral[:, 2] = 0.0
        lateral -= los * np.einsum("ij,ij->i", lateral, los)[:, None]
        err += lateral * (noise.lateral_fraction * dist)
        if self.planar:
            err[:, 2] = 0.0
        return rel + err
