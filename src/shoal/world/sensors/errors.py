"""The sensor error-model interface: how a measured relative position departs from the truth.

Interface (the template every error model follows)::

    model = make_error_model(config, planar)      # once, from sensing.<sensor>.noise
    measured = model.apply(relative, rng)         # once per sensor per control step

* ``config``: the model's configuration, a subclass of :class:`BaseErrorConfig` tagged by its
  ``model`` field (:attr:`ErrorModel.config_class`); it is the ``noise`` section of
  ``sensing.neighbors`` (relative localisation) or ``sensing.interferers`` (detection).
* ``planar`` (bool): the scenario is 2-D; the error must then stay horizontal (z of every
  measurement equal to the true z).
* ``relative`` (P, 3) m: the true relative positions ``p_ji = p_i - p_j`` of the P
  observations of this control step (observer ``j``, target ``i``), after range and dropout;
  P may be 0. Read only: the model must not modify it.
* ``rng`` (:class:`numpy.random.Generator`): the sensing generator, shared by every sensor
  and by dropout, seeded from the scenario. Every random draw of the model comes from it, in
  an order that depends only on P, so that runs are reproducible.
* returns (P, 3) m: the measured relative positions, in the same order (``relative`` itself
  when the model adds nothing, e.g. all its errors are zero).

The shipped model is ``gaussian`` (:mod:`shoal.world.sensors.gaussian`, the default); the registry
that names the models is :mod:`shoal.world.sensors.registry`, and a new model starts from
:mod:`shoal.world.sensors.error_template`.

This module holds the interface only: not which pairs are observed (range, dropout,
latency: :mod:`shoal.world.sensors.localization`) nor any model.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import ClassVar

import numpy as np
from numpy.typing import NDArray
from pydantic import Field

from shoal.config import ConfigModel

__all__ = ["BaseErrorConfig", "ErrorModel"]


class BaseErrorConfig(ConfigModel):
    """What every error model's configuration has: the model's tag.

    Each model subclasses this with ``model: Literal["<tag>"]`` (the tag as default) and its
    own settings; :data:`shoal.world.sensors.registry.ErrorConfig` is the union of the registered
    ones. Unknown settings, non-finite numbers and booleans for numbers are rejected
    (:class:`~shoal.config.ConfigModel`).
    """

    model: str = Field(description="error model: the tag of a registered model [-]")


class ErrorModel(ABC):
    """The measurement error of one sensor (see the module docstring).

    Parameters
    ----------
    config : BaseErrorConfig
        The model's configuration, an instance of its :attr:`config_class`.
    planar : bool
        Whether the scenario is 2-D (the error then stays horizontal).
    """

    #: The model's configuration class (its ``model`` field names the model's tag).
    config_class: ClassVar[type[BaseErrorConfig]]

    def __init__(self, config: BaseErrorConfig, planar: bool) -> None:
        self.config = config
        self.planar = bool(planar)

    @abstractmethod
    def apply(self, relative: NDArray[np.float64], rng: np.random.Generator) -> NDArray[np.float64]:
        """Measure the relative positions of one control step.

        Parameters
        ----------
        relative : ndarray, shape (P, 3)
            True relative positions ``p_ji``, m (not modified; P may be 0).
        rng : numpy.random.Generator
            Source of every random draw.

        Returns
        -------
        ndarray, shape (P, 3)
            Measured relative positions, m, in the order of ``relative``.
        """
