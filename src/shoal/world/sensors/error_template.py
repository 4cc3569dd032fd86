"""Template of a sensor error model: copy this file to add one.

An error model turns the true relative positions a sensor observes in one control step into
the measured ones. This template is a complete, working model (isotropic Gaussian noise whose
standard deviation grows with the distance) so that a copy runs before it is changed; it is
not registered, so scenarios cannot name it.

Adding a model ``<name>``
-------------------------
1. Copy this file to ``src/shoal/world/sensors/<name>.py``; rename :class:`TemplateErrorConfig`
   and :class:`TemplateError`, set the tag (``model: Literal["<name>"] =
   Field("<name>", ...)``), replace the settings and :meth:`TemplateError.apply`, and
   rewrite this docstring (the error's formula, units, the draws, what it does not model).
2. Add its line to :mod:`shoal.world.sensors.registry`:
   ``ERROR_MODELS.register("shoal.world.sensors.<name>:<Name>Error")``. Scenarios then take
   ``sensing.neighbors.noise: {model: <name>, ...}`` (or ``sensing.interferers.noise``). (Code
   outside the package calls :func:`~shoal.world.sensors.registry.register_error_model` with the
   class instead.)
3. Write ``tests/test_error_<name>.py``: the statistics of the error, that 2-D keeps z,
   that P = 0 works, that the same seed gives the same measurements, and what is particular
   to the model (``tests/test_sensing.py`` has these checks for ``gaussian`` and for this
   template).

Nothing else changes: :class:`~shoal.world.sensors.localization.Sensing` reads only this interface.

Inputs and outputs
------------------
Configuration (:class:`TemplateErrorConfig`, validated from ``sensing.<sensor>.noise``):
``model`` [-], the tag, and the model's own settings, here ``sigma`` m and ``growth`` [-].

Constructor ``TemplateError(config, planar)``: the configuration and whether the scenario is
2-D (``planar``; the error must then leave z unchanged).

:meth:`~TemplateError.apply` ``(relative, rng)``, once per sensor per control step:

* ``relative`` (P, 3) m: true relative positions ``p_ji = p_i - p_j`` (observer ``j``,
  target ``i``) of the P observations, after range and dropout; P may be 0; read only;
* ``rng`` (:class:`numpy.random.Generator`): the sensing generator; every draw comes from it,
  in an order that depends only on P (reproducible runs);
* returns (P, 3) m: the measured relative positions, in the same order.

The template's model
--------------------
``p_ji + (sigma + growth * ||p_ji||) * n``, ``n`` standard normal in R^3 (z of ``n`` set to 0
in 2-D). Draws: ``n`` (P, 3) per call, none when both settings are 0 or P = 0.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from numpy.typing import NDArray
from pydantic import Field

from shoal.world.sensors.errors import BaseErrorConfig, ErrorModel

__all__ = ["TemplateError", "TemplateErrorConfig"]


class TemplateErrorConfig(BaseErrorConfig):
    """Settings of the template error model.

    Every field has a default and a description ending in its unit in brackets.
    """

    model: Literal["template"] = Field(
        "template", description="error model 'template': noise growing with distance [-]"
    )
    sigma: float = Field(0.0, ge=0, description="std of the error at distance 0 [m]")
    growth: float = Field(0.0, ge=0, description="increase of the std per metre of distance [-]")


class TemplateError(ErrorModel):
    """Isotropic Gaussian error growing with the distance (see the module docstring).

    Parameters
    ----------
    config : TemplateErrorConfig
        ``sigma`` m and ``growth`` (m of std per m of distance).
    planar : bool
        Whether the scenario is 2-D (z is then left unchanged).
    """

    config_class = TemplateErrorConfig
    config: TemplateErrorConfig

    def apply(self, relative: NDArray[np.float64], rng: np.random.Generator) -> NDArray[np.float64]:
        """``relative`` (P, 3) m plus the error (see the module docstring)."""
        cfg = self.config
        if (cfg.sigma == 0 and cfg.growth == 0) or len(relative) == 0:
            return relative
        std = cfg.sigma + cfg.growth * np.linalg.norm(relative, axis=1, keepdims=True)
        err = std * rng.standard_normal(relative.shape)
        if self.planar:
            err[:, 2] = 0.0
        return relative + err
