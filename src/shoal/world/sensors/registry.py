"""The sensor error models by name: what ``sensing.<sensor>.noise.model`` picks.

:data:`ERROR_MODELS` holds one register line per shipped model below. :data:`ErrorConfig`,
the type of the ``noise`` field of ``sensing.neighbors`` and ``sensing.interferers``, is the
union of the registered models' configurations discriminated by ``model`` (a mapping without
``model`` is ``gaussian``, the default, so ``noise: {sigma: 0.05}`` is a Gaussian error), and
:func:`make_error_model` builds the model a configuration names.

Adding a model (steps in :mod:`shoal.world.sensors.error_template`): its own file, its line below,
its test. Code outside the package (a test, a script) registers a model at run time with
:func:`register_error_model` before loading the scenario that names it.

This module holds no model; the interface is :mod:`shoal.world.sensors.errors`.
"""

from __future__ import annotations

from typing import Annotated, TypeAlias

from shoal.registry import Registry
from shoal.world.sensors.errors import BaseErrorConfig, ErrorModel

__all__ = ["ERROR_MODELS", "ErrorConfig", "make_error_model", "register_error_model"]

#: The registry of error models: tag (the configuration's ``model``) to model class.
ERROR_MODELS: Registry[ErrorModel] = Registry(
    "error", ErrorModel, BaseErrorConfig, default="gaussian"
)

# The shipped models, one line each ("module:class"; the tag comes from its config_class).
ERROR_MODELS.register("shoal.world.sensors.gaussian:GaussianError")
ERROR_MODELS.register("shoal.world.sensors.uvdar:UvdarError")

#: A sensor error model's configuration: the union over :data:`ERROR_MODELS`, by ``model``.
ErrorConfig: TypeAlias = Annotated[BaseErrorConfig, ERROR_MODELS.field]


def register_error_model(model: type[ErrorModel] | str) -> type[ErrorModel]:
    """Make an error model available to scenarios as ``noise: {model: <tag>, ...}``.

    Parameters
    ----------
    model : type[ErrorModel] or str
        An :class:`~shoal.world.sensors.errors.ErrorModel` subclass whose ``config_class`` has
        ``model: Literal["<tag>"] = "<tag>"``, or ``"package.module:ClassName"``.

    Returns
    -------
    type[ErrorModel]
        The model class (so this also works as a class decorator).

    Raises
    ------
    TypeError
        If the class or its ``config_class`` does not follow the interface.
    ValueError
        If another class is registered under the same tag.
    """
    return ERROR_MODELS.register(model)


def make_error_model(config: BaseErrorConfig, planar: bool) -> ErrorModel:
    """The error model named by ``config.model``.

    Parameters
    ----------
    config : BaseErrorConfig
        A validated configuration of a registered model (e.g. ``sensing.neighbors.noise``).
    planar : bool
        Whether the scenario is 2-D (the error then stays horizontal).

    Returns
    -------
    ErrorModel
        ``Model(config, planar)``, ``Model`` the class registered under ``config.model``.
    """
    return ERROR_MODELS.build(config, planar)
