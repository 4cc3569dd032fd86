"""Registries of plug-in models: the mechanism behind the ``model``-tagged configurations.

A plug-in point (the vehicle model, the sensor error model) has an interface class, a
configuration base class with a ``model`` field, and one :class:`Registry` that holds its
models by tag. A model is a subclass of the interface with a class attribute
``config_class``: a subclass of the configuration base whose ``model`` field is
``Literal["<tag>"]`` with that tag as its default. From the registry come

* the field type of a configuration (:attr:`Registry.field`, used as
  ``Annotated[ConfigBase, registry.field]``): a union discriminated by ``model`` over every
  registered model, a mapping without ``model`` meaning the registry's default tag; a
  mapping is validated by the chosen model's configuration class, and a setting that class
  does not have is rejected naming the setting, the model and the models that have it;
* the model built from a validated configuration (:meth:`Registry.build`).

The union is resolved when a configuration is validated, not when the class that holds the
field is defined, so a model registered at run time (a test, a user's script) is accepted by
:class:`~shoal.sim.scenario.Scenario` without rebuilding it. Serialising writes the fields of the
configuration's own class.

This module holds no model and knows no plug-in point: see :mod:`shoal.world.vehicles.registry` and
:mod:`shoal.world.sensors.errors`.
"""

from __future__ import annotations

import importlib
import typing
from collections.abc import Mapping
from typing import Any, Generic, TypeVar

from pydantic import BaseModel, ValidationError
from pydantic_core import InitErrorDetails, PydanticCustomError, core_schema

__all__ = ["Registry"]

M = TypeVar("M")


class Registry(Generic[M]):
    """The models of one plug-in point, by tag (see the module docstring).

    Parameters
    ----------
    kind : str
        What the models are, for messages (``"vehicle"``, ``"error"``).
    interface : type
        The class every model subclasses.
    config_base : type[pydantic.BaseModel]
        The class every model's configuration subclasses; it has a ``model`` field.
    default : str
        The tag a configuration without ``model`` means.
    """

    def __init__(
        self, kind: str, interface: type[M], config_base: type[BaseModel], default: str
    ) -> None:
        self.kind = kind
        self.interface = interface
        self.config_base = config_base
        self.default = default
        self._models: dict[str, type[M]] = {}
        #: The pydantic marker of the configuration field: ``Annotated[config_base, field]``.
        self.field = _ConfigField(self)

    # -- registering --------------------------------------------------------------------------
    def register(self, model: type[M] | str) -> type[M]:
        """Add a model; returns it (so this also works as a class decorator).

        Parameters
        ----------
        model : type or str
            The model class, or ``"package.module:ClassName"`` to import it from.

        Returns
        -------
        type
            The model class.

        Raises
        ------
        TypeError
            If the class does not subclass the interface or its ``config_class`` has no
            ``model`` field of one literal tag (with that tag as default).
        ValueError
            If another class is registered under the same tag.
        """
        if isinstance(model, str):
            module, _, name = model.partition(":")
            model = getattr(importlib.import_module(module), name)
        tag = self._tag(model)
        known = self._models.get(tag)
        if known is not None and known is not model:
            raise ValueError(
                f"{self.kind} model {tag!r} is already registered "
                f"({known.__module__}.{known.__qualname__})"
            )
        self._models[tag] = model
        return model

    def unregister(self, tag: str) -> None:
        """Remove the model registered as ``tag`` (for tests; a no-op if there is none)."""
        self._models.pop(tag, None)

    @property
    def tags(self) -> tuple[str, ...]:
        """The registered tags, in the order they were registered."""
        return tuple(self._models)

    def model(self, tag: str) -> type[M]:
        """The model class registered as ``tag`` (KeyError naming the known tags if none)."""
        try:
            return self._models[tag]
        except KeyError:
            raise KeyError(
                f"no {self.kind} model {tag!r}; registered: {', '.join(self._models)}"
            ) from None

    # -- using --------------------------------------------------------------------------------
    def validate(self, data: Any) -> Any:
        """A validated configuration from a mapping (or a configuration, returned as is).

        Raises
        ------
        pydantic.ValidationError
            Naming the setting, as in a scenario file.
        """
        return self._validate(data)

    def build(self, config: Any, *args: Any) -> M:
        """The model of ``config.model``, built as ``Model(config, *args)``."""
        return self.model(config.model)(config, *args)  # type: ignore[call-arg]

    # -- internals ----------------------------------------------------------------------------
    def _tag(self, model: Any) -> str:
        if not (isinstance(model, type) and issubclass(model, self.interface)):
            raise TypeError(f"{model!r}: a {self.kind} model subclasses {self.interface.__name__}")
        config = getattr(model, "config_class", None)
        if not (isinstance(config, type) and issubclass(config, self.config_base)):
            raise TypeError(
                f"{model.__qualname__}.config_class must subclass {self.config_base.__name__}"
            )
        field = config.model_fields.get("model")
        tags = typing.get_args(field.annotation) if field is not None else ()
        if len(tags) != 1 or not isinstance(tags[0], str) or field.default != tags[0]:
            raise TypeError(
                f"{config.__qualname__}.model must be Literal['<tag>'] with the tag as default"
            )
        return tags[0]

    def _validate(self, value: Any) -> Any:
        if isinstance(value, self.config_base):
            tag = getattr(value, "model", None)
            model = self._models.get(tag) if isinstance(tag, str) else None
            if model is None or not isinstance(value, model.config_class):  # type: ignore[attr-defined]
                raise self._error([self._unknown(tag)])
            return value
        if not isinstance(value, Mapping):
            raise self._error(
                [
                    InitErrorDetails(
                        type=PydanticCustomError(
                            "model_settings",
                            "expected the {kind} model's settings (a mapping with 'model')",
                            {"kind": self.kind},
                        ),
                        loc=(),
                        input=value,
                    )
                ]
            )
        tag = value.get("model", self.default)
        model = self._models.get(tag) if isinstance(tag, str) else None
        if model is None:
            raise self._error([self._unknown(tag)])
        config: type[BaseModel] = model.config_class  # type: ignore[attr-defined]
        extra = [k for k in value if k not in config.model_fields]
        if extra:
            raise self._error([self._not_a_setting(tag, config, k, value[k]) for k in extra])
        return config.model_validate(value)

    def _unknown(self, tag: Any) -> InitErrorDetails:
        return InitErrorDetails(
            type=PydanticCustomError(
                "unknown_model",
                "no {kind} model of this name; registered: {tags}",
                {"kind": self.kind, "tags": ", ".join(self._models)},
            ),
            loc=("model",),
            input=tag,
        )

    def _not_a_setting(
        self, tag: str, config: type[BaseModel], key: Any, value: Any
    ) -> InitErrorDetails:
        own = [k for k in config.model_fields if k != "model"]
        others = [
            t
            for t, m in self._models.items()
            if t != tag and key in m.config_class.model_fields  # type: ignore[attr-defined]
        ]
        where = f"; a setting of: {', '.join(others)}" if others else " (check the spelling)"
        return InitErrorDetails(
            type=PydanticCustomError(
                "not_a_model_setting",
                "not a setting of {kind} model {tag} (its settings: {own}){where}",
                {"kind": self.kind, "tag": repr(tag), "own": ", ".join(own), "where": where},
            ),
            loc=(key,),
            input=value,
        )

    def _error(self, errors: list[InitErrorDetails]) -> ValidationError:
        return ValidationError.from_exception_data(self.config_base.__name__, errors)


class _ConfigField:
    """Pydantic schema of a configuration field of a :class:`Registry` (see there)."""

    def __init__(self, registry: Registry[Any]) -> None:
        self.registry = registry

    def __repr__(self) -> str:
        return f"<{self.registry.kind} model configuration>"

    def __get_pydantic_core_schema__(self, source: Any, handler: Any) -> core_schema.CoreSchema:
        registry = self.registry
        # The JSON schema lists the models registered when the holder class was defined;
        # validation always asks the registry.
        shipped = [handler.generate_schema(m.config_class) for m in registry._models.values()]
        return core_schema.no_info_plain_validator_function(
            registry._validate,
            json_schema_input_schema=core_schema.union_schema(shipped) if shipped else None,
            serialization=core_schema.plain_serializer_function_ser_schema(_dump, info_arg=True),
        )


def _dump(value: BaseModel, info: core_schema.SerializationInfo) -> Any:
    """The configuration through its own class (its fields, not only the base class's)."""
    return value.model_dump(
        mode=info.mode,
        by_alias=bool(info.by_alias),
        exclude_unset=info.exclude_unset,
        exclude_defaults=info.exclude_defaults,
        exclude_none=info.exclude_none,
        round_trip=info.round_trip,
    )
