"""The parameters of a stage's config dataclass: meaning, unit and limits, declared once (ROS-free).

A stage config (``odometry/``, ``perception/``, ``mapping/``, ``objects/``, ``reasoning/``) declares
each field with :func:`setting`::

    @dataclass(frozen=True)
    class VoxelConfig:
        voxel_size: float = setting(0.05, "m; one vertex per voxel", lo=0.0, lo_open=True)
        stride: int = setting(2, "px between back-projected pixels", lo=1)
        backend: str = setting("sgbm", "depth backend", choices=("sgbm", "ground_truth"))

The metadata is read by the node base (``OsirisNode.declare_config`` turns every field into a ROS
parameter with a ParameterDescriptor: description, IntegerRange/FloatingPointRange, read_only) and
by :func:`validate` / :func:`convert`, which tests and scripts can call on a config without ROS.

Field kinds (:func:`field_kind`): ``bool``, ``int``, ``float``, ``str``, a sequence of one of them
(``tuple[int, ...]``, ``list[str]``, ``frozenset[int]``), or a nested config dataclass, whose fields
are parameters named ``<field>.<name>``. A field whose type is none of these cannot be a parameter.
"""

from __future__ import annotations

import dataclasses
import math
import typing
from collections.abc import Sequence
from dataclasses import MISSING, dataclass
from typing import Any

METADATA_KEY = "osiris_setting"
SCALARS = {"bool": bool, "int": int, "float": float, "str": str}
_CONTAINERS = (tuple, list, frozenset, set, Sequence)


class SettingError(ValueError):
    """A value that does not fit its setting: names the parameter and what was expected."""


@dataclass(frozen=True)
class Setting:
    """Meaning and limits of one config field (``lo``/``hi`` inclusive unless ``*_open``)."""

    description: str
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False
    choices: tuple | None = None
    read_only: bool = True  # True: the stage reads it once, a change at run time would be ignored

    def expected(self, kind: str) -> str:
        """What a valid value looks like, in words (for error messages and descriptors)."""
        base = {"bool": "true or false", "int": "an integer", "float": "a number", "str": "a string"}
        scalar = kind.removesuffix("[]")
        text = base.get(scalar, scalar)
        if self.choices is not None:
            text = f"one of {list(self.choices)}"
        bounds = []
        if self.lo is not None:
            bounds.append(f"{'>' if self.lo_open else '>='} {self.lo:g}")
        if self.hi is not None:
            bounds.append(f"{'<' if self.hi_open else '<='} {self.hi:g}")
        if bounds:
            text += " " + " and ".join(bounds)
        return f"a list, each {text}" if kind.endswith("[]") else text

    def check(self, name: str, value: Any, kind: str) -> None:
        """Raise :class:`SettingError` if ``value`` (already of ``kind``) is out of range or choice."""
        items = list(value) if kind.endswith("[]") else [value]
        for item in items:
            if self.choices is not None and item not in self.choices:
                raise SettingError(f"parameter {name}={value!r}: expected {self.expected(kind)}")
            if isinstance(item, bool) or not isinstance(item, int | float):
                continue
            if isinstance(item, float) and not math.isfinite(item):
                raise SettingError(f"parameter {name}={value!r}: expected a finite number")
            low_bad = self.lo is not None and (item <= self.lo if self.lo_open else item < self.lo)
            high_bad = self.hi is not None and (item >= self.hi if self.hi_open else item > self.hi)
            if low_bad or high_bad:
                raise SettingError(f"parameter {name}={value!r}: expected {self.expected(kind)}")


def setting(
    default: Any = MISSING,
    description: str = "",
    *,
    lo: float | None = None,
    hi: float | None = None,
    lo_open: bool = False,
    hi_open: bool = False,
    choices: Sequence | None = None,
    read_only: bool = True,
    default_factory: Any = MISSING,
) -> Any:
    """A ``dataclasses.field`` whose metadata carries the field's description, range and choices.

    A list, set or dict default is copied per instance (``default_factory``).
    """
    meta = {
        METADATA_KEY: Setting(
            description, lo, hi, lo_open, hi_open, tuple(choices) if choices is not None else None, read_only
        )
    }
    if isinstance(default, list | set | dict):
        value = default
        return dataclasses.field(default_factory=lambda: type(value)(value), metadata=meta)
    return dataclasses.field(default=default, default_factory=default_factory, metadata=meta)


def setting_of(f: dataclasses.Field) -> Setting:
    """The :class:`Setting` of a field (an undescribed plain field gets an empty one)."""
    return f.metadata.get(METADATA_KEY) or Setting("")


def field_kind(hint: Any) -> str:
    """``bool|int|float|str``, ``<scalar>[]`` for a sequence/set of one, or ``config`` (dataclass)."""
    if dataclasses.is_dataclass(hint) and isinstance(hint, type):
        return "config"
    for name, cls in SCALARS.items():
        if hint is cls:
            return name
    origin = typing.get_origin(hint)
    if origin in _CONTAINERS or (isinstance(origin, type) and issubclass(origin, Sequence | frozenset | set)):
        args = [a for a in typing.get_args(hint) if a is not Ellipsis]
        if len(set(args)) == 1 and field_kind(args[0]) in SCALARS:
            return field_kind(args[0]) + "[]"
    raise TypeError(f"type {hint!r} cannot be a parameter (expected bool, int, float, str, a sequence "
                    "of one of them, or a config dataclass)")


def _container(hint: Any) -> type:
    origin = typing.get_origin(hint)
    return origin if origin in (tuple, list, frozenset, set) else tuple


@dataclass(frozen=True)
class Parameter:
    """One leaf of a config: its dotted name, field kind, default, setting and python type hint."""

    name: str
    kind: str
    default: Any
    setting: Setting
    hint: Any


def parameters(config_cls: type, prefix: str = "") -> list[Parameter]:
    """Every parameter of ``config_cls`` (nested dataclasses flattened as ``field.name``), in order."""
    hints = typing.get_type_hints(config_cls)
    defaults = config_cls()
    out: list[Parameter] = []
    for f in dataclasses.fields(config_cls):
        if not f.init:
            continue
        kind = field_kind(hints[f.name])
        name = f"{prefix}{f.name}"
        if kind == "config":
            out.extend(parameters(hints[f.name], f"{name}."))
            continue
        default = getattr(defaults, f.name)
        out.append(Parameter(name, kind, to_plain(default, kind), setting_of(f), hints[f.name]))
    return out


def to_plain(value: Any, kind: str) -> Any:
    """A field value as a plain python value (lists for sequences, sorted sets), as ROS holds it."""
    if kind.endswith("[]"):
        return sorted(value) if isinstance(value, set | frozenset) else list(value)
    return value


def convert(name: str, value: Any, kind: str, hint: Any, spec: Setting) -> Any:
    """``value`` (e.g. as read from ROS) as the field's type, checked; else :class:`SettingError`.

    An integer is accepted where a number is expected; a bool is never a number.
    """
    scalar = kind.removesuffix("[]")
    expected = spec.expected(kind)
    if kind.endswith("[]"):
        if isinstance(value, str | bytes) or not isinstance(value, Sequence | set | frozenset):
            raise SettingError(f"parameter {name}={value!r}: expected {expected}")
        items = [_scalar(name, v, scalar, expected) for v in value]
        spec.check(name, items, kind)
        return _container(hint)(items)
    converted = _scalar(name, value, scalar, expected)
    spec.check(name, converted, kind)
    return converted


def _scalar(name: str, value: Any, scalar: str, expected: str) -> Any:
    if scalar == "float" and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if scalar in ("int", "float") and isinstance(value, bool):
        raise SettingError(f"parameter {name}={value!r}: expected {expected}")
    if not isinstance(value, SCALARS[scalar]):
        raise SettingError(f"parameter {name}={value!r}: expected {expected}")
    return value


def build(config_cls: type, values: dict[str, Any], prefix: str = "") -> Any:
    """A ``config_cls`` from dotted ``values`` (missing ones take the default), every one converted.

    The dataclass's own ``__post_init__`` checks (ValueError) become :class:`SettingError`.
    """
    hints = typing.get_type_hints(config_cls)
    kwargs: dict[str, Any] = {}
    for f in dataclasses.fields(config_cls):
        if not f.init:
            continue
        name = f"{prefix}{f.name}"
        kind = field_kind(hints[f.name])
        if kind == "config":
            kwargs[f.name] = build(hints[f.name], values, f"{name}.")
        elif name in values:
            kwargs[f.name] = convert(name, values[name], kind, hints[f.name], setting_of(f))
    try:
        return config_cls(**kwargs)
    except SettingError:
        raise
    except (ValueError, TypeError) as exc:
        raise SettingError(f"parameters {prefix or ''}{config_cls.__name__}: {exc}") from None


def validate(config: Any, prefix: str = "") -> None:
    """Check every field of a config instance against its type and setting (:class:`SettingError`)."""
    hints = typing.get_type_hints(type(config))
    for f in dataclasses.fields(config):
        if not f.init:
            continue
        name = f"{prefix}{f.name}"
        kind = field_kind(hints[f.name])
        value = getattr(config, f.name)
        if kind == "config":
            validate(value, f"{name}.")
        else:
            convert(name, to_plain(value, kind), kind, hints[f.name], setting_of(f))
