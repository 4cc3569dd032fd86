"""The base of every configuration model, the bounds they share, and the error they raise.

Every configuration class of shoal (parameters, scenario sections, plug-in settings)
subclasses :class:`ConfigModel`, which makes three rules hold for all of them:

* unknown keys are rejected (``extra="forbid"``: a typo in a file is an error, not a default);
* every number is finite: NaN and +-inf are rejected wherever a float goes
  (``allow_inf_nan=False``), inside tuples and lists too;
* a boolean is not a number: ``max_speed: true`` is rejected instead of read as 1 m/s,
  wherever the field's type asks for an ``int`` or ``float`` (inside tuples and lists too),
  unless the field also accepts ``bool``.

The module also holds the physical bounds shared by several fields (each documented where it
is defined) and :class:`ParamsError`, the error of every bad input.
"""

from __future__ import annotations

import functools
import types
import typing
from collections.abc import Sequence
from typing import Annotated, Any, Literal, Union

from pydantic import BaseModel, ConfigDict, Field, model_validator
from pydantic_core import PydanticCustomError

__all__ = [
    "BOOL_FOR_NUMBER",
    "MAX_ACCELERATION",
    "MAX_COORDINATE",
    "MAX_DISTANCE",
    "MAX_DURATION",
    "MAX_GAIN",
    "MAX_LATENCY",
    "MAX_SPEED",
    "ConfigModel",
    "Coordinate",
    "ParamsError",
    "Position",
    "Velocity",
    "user_loc",
]


class ParamsError(ValueError):
    """A parameter set, scenario or input file that cannot be used; the message names the field
    (or file) and the value."""


#: The error type of a boolean given where a number goes (``ValidationError.errors()``).
BOOL_FOR_NUMBER = "bool_for_number"

#: Largest absolute coordinate of a position, m (1000 km from the origin): float64 keeps such a
#: position to about 1e-10 m, and squared distances stay far from overflow.
MAX_COORDINATE = 1e6
#: Largest speed anywhere in a scenario, m/s: no multirotor flies near 100 m/s (racing drones
#: reach about 50 m/s).
MAX_SPEED = 100.0
#: Largest acceleration bound, m/s^2 (about 10 g, beyond any multirotor's thrust).
MAX_ACCELERATION = 100.0
#: Largest distance parameter (ranges, thresholds, radii), m: sensing and radio of small UAVs
#: reach tens of metres; 1 km is far beyond.
MAX_DISTANCE = 1000.0
#: Largest duration of a run (and of any time parameter that is not a delay), s: 24 h, longer
#: than any UAV battery lasts.
MAX_DURATION = 86_400.0
#: Largest delay (sensor latency, radio latency), s: a message or measurement older than a
#: minute is a lost one (model that with a drop probability).
MAX_LATENCY = 60.0
#: Largest force gain of the swarm model (any unit): a gain a million times the calibrated
#: ones only saturates the vehicle's acceleration bound; the bound keeps the arithmetic finite.
MAX_GAIN = 1e6

#: One coordinate of a position, m, within +-:data:`MAX_COORDINATE`.
Coordinate = Annotated[float, Field(ge=-MAX_COORDINATE, le=MAX_COORDINATE)]
#: A position (x, y, z), m.
Position = tuple[Coordinate, Coordinate, Coordinate]
#: One component of a velocity, m/s, within +-:data:`MAX_SPEED`.
VelocityComponent = Annotated[float, Field(ge=-MAX_SPEED, le=MAX_SPEED)]
#: A velocity (vx, vy, vz), m/s.
Velocity = tuple[VelocityComponent, VelocityComponent, VelocityComponent]


def _strip(tp: Any) -> Any:
    while typing.get_origin(tp) is Annotated:
        tp = typing.get_args(tp)[0]
    return tp


def _is_number(tp: Any) -> bool:
    tp = _strip(tp)
    return isinstance(tp, type) and issubclass(tp, int | float) and not issubclass(tp, bool)


@functools.lru_cache(maxsize=4096)
def _numbers_only(tp: Any) -> bool:
    """Whether ``tp`` is a number, or a list/tuple nesting only numbers (no union)."""
    tp = _strip(tp)
    if _is_number(tp):
        return True
    origin = typing.get_origin(tp)
    if origin not in (list, tuple, Sequence):
        return False
    args = [a for a in typing.get_args(tp) if a is not Ellipsis]
    return bool(args) and all(_numbers_only(a) for a in args)


def _first_bool(value: Any, path: str) -> str | None:
    """Path of the first boolean in nested lists/tuples ``value``, or None (fast: no types)."""
    if value is True or value is False:
        return path
    if isinstance(value, list | tuple):
        for k, v in enumerate(value):
            if v is True or v is False:
                return f"{path}[{k}]"
            if isinstance(v, list | tuple):
                found = _first_bool(v, f"{path}[{k}]")
                if found is not None:
                    return found
    return None


def _bool_where(tp: Any, value: Any, path: str) -> str | None:
    """Where in ``value`` a boolean stands for a number of type ``tp`` (a path such as
    ``[2][0]``, ``""`` for the value itself), or None if nowhere."""
    try:
        if _numbers_only(tp):
            return _first_bool(value, path)
    except TypeError:  # an unhashable annotation: take the general path
        pass
    tp = _strip(tp)
    origin = typing.get_origin(tp)
    if origin in (Union, types.UnionType):
        args = [_strip(a) for a in typing.get_args(tp) if a is not type(None)]
        if any(a is bool for a in args):
            return None
        for a in args:
            found = _bool_where(a, value, path)
            if found is not None:
                return found
        return None
    if isinstance(value, bool):
        return path if _is_number(tp) else None
    if origin in (list, tuple, set, frozenset, Sequence) and isinstance(value, list | tuple):
        args = typing.get_args(tp)
        if origin is tuple and args and args[-1] is not Ellipsis:
            pairs = zip(args, value, strict=False)
        else:
            pairs = ((args[0] if args else Any, v) for v in value)
        for k, (a, v) in enumerate(pairs):
            found = _bool_where(a, v, f"{path}[{k}]")
            if found is not None:
                return found
    return None


class ConfigModel(BaseModel):
    """Base of every configuration model (see the module docstring): unknown keys, non-finite
    numbers and booleans given for numbers are rejected; instances are frozen."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    @model_validator(mode="before")
    @classmethod
    def _no_bool_for_number(cls, data: Any) -> Any:
        if not isinstance(data, dict):
            return data
        for name, field in cls.model_fields.items():
            if name not in data:
                continue
            where = _bool_where(field.annotation, data[name], "")
            if where is not None:
                raise PydanticCustomError(
                    BOOL_FOR_NUMBER,
                    "{field}{where} = {value}: expected a number, got a boolean (true/false "
                    "are not numbers)",
                    {"field": name, "where": where, "value": _bool_at(data[name], where)},
                )
        return data


def _bool_at(value: Any, where: str) -> str:
    for index in where.strip("[]").split("]["):
        if index:
            value = value[int(index)]
    return str(value).lower()


def _models_in(tp: Any) -> list[type[BaseModel]]:
    """The models a field's annotation can hold (through Optional, unions, lists, dicts)."""
    tp = _strip(tp)
    if isinstance(tp, type) and issubclass(tp, BaseModel):
        return [tp]
    out: list[type[BaseModel]] = []
    for arg in typing.get_args(tp):
        out.extend(_models_in(arg))
    return out


def _member(choices: Sequence[Any], label: str) -> Any:
    """The choice of a union that pydantic's error location labels ``label``: the model whose
    tag (a ``Literal`` field) is ``label``, the model of that name, or the type whose name
    starts the label (``list[...]``); None when none is."""
    for tp in choices:
        if isinstance(tp, type) and issubclass(tp, BaseModel):
            tags = (
                typing.get_args(_strip(f.annotation))
                for f in tp.model_fields.values()
                if typing.get_origin(_strip(f.annotation)) is Literal
            )
            if tp.__name__ == label or any(label in t for t in tags):
                return tp
    head = label.split("[", 1)[0]
    for tp in choices:
        name = getattr(typing.get_origin(tp) or tp, "__name__", "")
        if name and name == head:
            return tp
    return None


def _field_type(tp: Any, part: str) -> Any:
    """The type at ``part`` (a field name, list index or mapping key) inside type ``tp``, or
    None when unknown."""
    if isinstance(tp, type) and issubclass(tp, BaseModel):
        field = tp.model_fields.get(part)
        return field.annotation if field is not None else None
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin in (list, set, frozenset, Sequence) and args:
        return args[0]
    if origin is tuple and args:
        if args[-1] is Ellipsis:
            return args[0]
        return args[int(part)] if part.isdigit() and int(part) < len(args) else None
    if origin is dict and len(args) == 2:
        return args[1]
    return None


def user_loc(model: type[BaseModel], loc: Sequence[Any]) -> tuple[str, ...]:
    """The path of the field a validation error of ``model`` names, as the user writes it:
    pydantic's error location ``loc`` without the labels it puts in at each union of several
    choices (the tag of a discriminated union such as an interferer's ``waypoints``, or a
    choice's type name such as ``list[...]``), which are no keys of the data."""
    out: list[str] = []
    tp: Any = _strip(model)
    for raw in loc:
        part = str(raw)
        while typing.get_origin(tp) in (Union, types.UnionType):
            choices = [_strip(a) for a in typing.get_args(tp) if a is not type(None)]
            if len(choices) > 1:
                break
            tp = choices[0]  # X | None: no label
        if typing.get_origin(tp) in (Union, types.UnionType):
            tp = _strip(_member(choices, part))
            continue  # a choice's label, not a key of the data
        out.append(part)
        tp = _strip(_field_type(tp, part)) if tp is not None else None
    return tuple(out)


def close_field(model: type[BaseModel], loc: Sequence[Any], extra: Sequence[str] = ()) -> str:
    """The known field of ``model`` closest in spelling to an unknown one at ``loc`` (its
    path of names and list indices), or "" when none is close (difflib); ``extra``: more
    names valid at the top level (the parameter sections a ``--set`` path may start with)."""
    import difflib

    models: list[type[BaseModel]] = [model]
    for part in loc[:-1]:
        if isinstance(part, int) or str(part).isdigit():
            continue  # a list entry: the same models
        nxt: list[type[BaseModel]] = []
        for m in models:
            f = m.model_fields.get(str(part))
            if f is not None:
                nxt.extend(_models_in(f.annotation))
        models = nxt
    names = {n for m in models for n in m.model_fields}
    if len(loc) == 1:
        names |= set(extra)
    names.discard(str(loc[-1]))  # a field of another choice of a union is not this one's
    found = difflib.get_close_matches(str(loc[-1]), sorted(names), n=1, cutoff=0.6)
    return found[0] if found else ""
