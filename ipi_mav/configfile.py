"""Typed dataclass <-> JSON: the one config-file format of the programs (``--config FILE.json``).

:func:`dumps` / :func:`write` turn a (frozen) dataclass into JSON, :func:`loads` /
:func:`read` turn the JSON back into the dataclass, checked against its type hints,
so that ``loads(type(c), dumps(c)) == c`` for every valid config ``c`` (property-tested
in ``tests/test_configs.py``). What is understood:

* nested dataclasses: a JSON object with one key per ``init`` field (a missing key takes
  the field's default; an unknown key, or a missing key without a default, is a
  :class:`~ipi_mav.errors.ConfigError` naming the field, as ``sim.sitl.rate_hz``);
  the class's own ``__post_init__`` checks run, their ConfigError is prefixed with the
  field's path;
* ``bool``, ``int`` (JSON integers, never booleans), ``str``, ``float`` (a JSON number;
  the non-finite values, which JSON cannot spell, as the strings ``"NaN"``,
  ``"Infinity"`` and ``"-Infinity"``; Python's float ``repr`` makes every finite float
  exact both ways);
* ``X | None`` and other unions (the first alternative that accepts the value wins, in the
  order written), ``Literal[...]``, ``tuple[X, ...]`` and ``tuple[X, Y, Z]`` (JSON
  arrays), ``dict[str, X]``, :class:`pathlib.Path` (a string), :class:`enum.Enum` and
  ``StrEnum`` (by value).

Anything else in a type hint is refused when the value is met (ConfigError), so a class
that cannot be written down is found by the round-trip test, not at run time.
"""

from __future__ import annotations

import dataclasses
import enum
import functools
import json
import math
import os
import types
import typing
from pathlib import Path
from typing import Any, TypeVar

from ipi_mav.errors import ConfigError

__all__ = ["dumps", "from_data", "loads", "overlay", "read", "to_data", "write"]

T = TypeVar("T")

_NON_FINITE = {"NaN": math.nan, "Infinity": math.inf, "-Infinity": -math.inf}


@functools.cache
def _hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def _fields(cls: type) -> list[dataclasses.Field[Any]]:
    return [f for f in dataclasses.fields(cls) if f.init]


def _kind(value: object) -> str:
    return "null" if value is None else type(value).__name__


def _bad(where: str, tp: Any, value: object) -> ConfigError:
    name = getattr(tp, "__name__", None) or str(tp).replace("typing.", "")
    return ConfigError(f"{where or 'config'}: expected {name}, got {_kind(value)} {value!r}")


def _is_union(tp: Any) -> bool:
    return typing.get_origin(tp) in (typing.Union, types.UnionType)


def to_data(value: object, tp: Any = None, where: str = "") -> Any:
    """``value`` (of type ``tp``; None: the value's own class) as JSON-ready data."""
    if tp is None:
        tp = type(value)
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if _is_union(tp):
        for alt in args:
            try:
                return to_data(value, alt, where)
            except ConfigError:
                continue
        raise _bad(where, tp, value)
    if origin is typing.Literal:
        if value in args and type(value) in {type(a) for a in args}:
            return value
        raise ConfigError(f"{where}: {value!r} is not one of {list(args)}")
    if tp is type(None):
        if value is None:
            return None
        raise _bad(where, tp, value)
    if isinstance(tp, type) and dataclasses.is_dataclass(tp):
        if not isinstance(value, tp):
            raise _bad(where, tp, value)
        hints = _hints(tp)
        return {f.name: to_data(getattr(value, f.name), hints[f.name], _join(where, f.name))
                for f in _fields(tp)}
    if origin is tuple:
        if not isinstance(value, tuple):
            raise _bad(where, tp, value)
        return [to_data(v, t, f"{where}[{i}]") for i, (v, t) in enumerate(_tuple_items(
            tp, args, value, where))]
    if origin is dict:
        if not isinstance(value, dict) or not all(isinstance(k, str) for k in value):
            raise _bad(where, tp, value)
        return {k: to_data(v, args[1], _join(where, k)) for k, v in value.items()}
    return _scalar_to_data(value, tp, where)


def _scalar_to_data(value: object, tp: Any, where: str) -> Any:
    if tp is bool:
        if isinstance(value, bool):
            return value
    elif tp is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
    elif tp is float:
        if isinstance(value, int | float) and not isinstance(value, bool):
            v = float(value)
            if math.isfinite(v):
                return v
            return "NaN" if math.isnan(v) else ("Infinity" if v > 0 else "-Infinity")
    elif tp is str:
        if isinstance(value, str):
            return value
    elif tp is Path:
        if isinstance(value, Path):
            return str(value)
    elif isinstance(tp, type) and issubclass(tp, enum.Enum):
        if isinstance(value, tp):
            return to_data(value.value, type(value.value), where)
    else:
        raise ConfigError(f"{where}: type {tp!r} cannot be written to a config file")
    raise _bad(where, tp, value)


def _tuple_items(tp: Any, args: tuple[Any, ...], value: tuple[Any, ...] | list[Any],
                 where: str) -> list[tuple[Any, Any]]:
    if len(args) == 2 and args[1] is Ellipsis:
        return [(v, args[0]) for v in value]
    if args == ((),):  # tuple[()]
        args = ()
    if len(value) != len(args):
        raise ConfigError(f"{where}: expected {len(args)} items, got {len(value)}")
    return list(zip(value, args, strict=True))


def _join(where: str, name: str) -> str:
    return f"{where}.{name}" if where else name


def from_data(tp: Any, data: Any, where: str = "") -> Any:
    """The value of type ``tp`` that :func:`to_data` wrote as ``data`` (checked)."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if _is_union(tp):
        if data is None and type(None) in args:
            return None
        alts = [a for a in args if a is not type(None)]
        if len(alts) == 1:  # X | None: X's own error, naming the inner field
            return from_data(alts[0], data, where)
        for alt in alts:
            try:
                return from_data(alt, data, where)
            except ConfigError:
                continue
        raise _bad(where, tp, data)
    if origin is typing.Literal:
        for a in args:
            if data == a and type(data) is type(a):
                return a
        raise ConfigError(f"{where}: {data!r} is not one of {list(args)}")
    if tp is type(None):
        if data is None:
            return None
        raise _bad(where, tp, data)
    if isinstance(tp, type) and dataclasses.is_dataclass(tp):
        return _dataclass_from_data(tp, data, where)
    if origin is tuple:
        if not isinstance(data, list):
            raise _bad(where, tp, data)
        return tuple(from_data(t, v, f"{where}[{i}]")
                     for i, (v, t) in enumerate(_tuple_items(tp, args, data, where)))
    if origin is dict:
        if not isinstance(data, dict):
            raise _bad(where, tp, data)
        return {k: from_data(args[1], v, _join(where, k)) for k, v in data.items()}
    return _scalar_from_data(tp, data, where)


def _dataclass_from_data(tp: type, data: Any, where: str) -> Any:
    if not isinstance(data, dict):
        raise _bad(where, tp, data)
    hints = _hints(tp)
    fields = {f.name: f for f in _fields(tp)}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ConfigError(f"{_join(where, unknown[0])}: unknown field of {tp.__name__} "
                          f"(known: {', '.join(fields)})")
    kwargs: dict[str, Any] = {}
    for name, f in fields.items():
        if name in data:
            kwargs[name] = from_data(hints[name], data[name], _join(where, name))
        elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            raise ConfigError(f"{_join(where, name)}: missing (a {tp.__name__} needs it)")
    try:
        return tp(**kwargs)
    except ConfigError as exc:
        raise ConfigError(f"{where or tp.__name__}: {exc}") from None
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{where or tp.__name__}: {exc}") from None


def _scalar_from_data(tp: Any, data: Any, where: str) -> Any:
    if tp is bool:
        if isinstance(data, bool):
            return data
    elif tp is int:
        if isinstance(data, int) and not isinstance(data, bool):
            return data
    elif tp is float:
        if isinstance(data, int | float) and not isinstance(data, bool):
            return float(data)
        if isinstance(data, str) and data in _NON_FINITE:
            return _NON_FINITE[data]
    elif tp is str:
        if isinstance(data, str):
            return data
    elif tp is Path:
        if isinstance(data, str):
            return Path(data)
    elif isinstance(tp, type) and issubclass(tp, enum.Enum):
        for member in tp:
            if member.value == data and type(member.value) is type(data):
                return member
        raise ConfigError(f"{where}: {data!r} is not one of {[m.value for m in tp]}")
    else:
        raise ConfigError(f"{where}: type {tp!r} cannot be read from a config file")
    raise _bad(where, tp, data)


def dumps(config: object) -> str:
    """``config`` (a dataclass instance) as JSON text (strict JSON: no NaN tokens)."""
    if not dataclasses.is_dataclass(config) or isinstance(config, type):
        raise ConfigError(f"dumps needs a dataclass instance, got {_kind(config)}")
    return json.dumps(to_data(config), indent=1, allow_nan=False) + "\n"


def loads(cls: type[T], text: str) -> T:
    """The ``cls`` instance the JSON ``text`` describes.

    Raises
    ------
    ConfigError
        Not JSON, an unknown or missing field, a value of the wrong type or out of range.
    """
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ConfigError(f"not a JSON config: {exc}") from None
    result: T = from_data(cls, data)
    return result


def write(path: str | os.PathLike[str], config: object) -> None:
    """Write ``config`` to ``path`` as JSON (atomically)."""
    from ipi_mav.fileio import atomic_write_text

    atomic_write_text(Path(path), dumps(config))


def read(cls: type[T], path: str | os.PathLike[str]) -> T:
    """Read a ``cls`` from the JSON file at ``path`` (ConfigError names the file)."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"config file {path}: {exc.strerror or exc}") from None
    try:
        return loads(cls, text)
    except ConfigError as exc:
        raise ConfigError(f"config file {path}: {exc}") from None


def overlay(base: T, default: T, changed: T) -> T:
    """``base`` with every leaf field where ``changed`` differs from ``default`` taken from
    ``changed`` (nested dataclasses field by field).

    This is how the programs combine ``--config FILE.json`` (``base``) with options given
    beside it: ``changed`` is the setup the command line describes, ``default`` the one an
    empty command line describes. An option given with its default value changes nothing.
    """
    if not dataclasses.is_dataclass(base) or isinstance(base, type):
        return changed if _differs(changed, default) else base
    updates: dict[str, Any] = {}
    for f in _fields(type(base)):
        b, d, c = (getattr(x, f.name) for x in (base, default, changed))
        if dataclasses.is_dataclass(b) and type(b) is type(d) is type(c):
            new = overlay(b, d, c)
        else:
            new = c if _differs(c, d) else b
        if new is not b:
            updates[f.name] = new
    return dataclasses.replace(base, **updates) if updates else base


def _differs(a: object, b: object) -> bool:
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return False
    return bool(a != b)
