"""One typed-config checker for scene configs, sensor parameters and training configs.

`check_type(value, tp, key, where, error)` checks a value read from YAML against a type annotation
and returns it converted (a YAML list becomes a tuple for tuple annotations, an int becomes a float
for float ones). Every failure raises `error` (each package's own ValueError subclass) with the
same wording everywhere:

    <where>: <key>: expected <type>, got <type of value> <value>

Rules: a bool is never a number; an int is a float, a float (even 64.0) is never an int; floats
must be finite; a float annotation also accepts a numeric string, because YAML 1.1 reads
"5e-5" (no dot) as a string. Supported annotations: bool, int, float, str, None, Literal[...],
unions (X | None), list[X], tuple[X, ...] and fixed tuple[X, Y, Z]. Dataclasses (nested mappings) are
built by the caller's `nested(value, tp, key)`, which knows its field rules.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from typing import Any, Literal


def type_name(tp: Any) -> str:
    """A readable name of an annotation ("int", "list of float", "one of 'a', 'b'", "float or null")."""
    origin = typing.get_origin(tp)
    if origin is Literal:
        return "one of " + ", ".join(repr(a) for a in typing.get_args(tp))
    if origin in (typing.Union, types.UnionType):
        return " or ".join(type_name(a) for a in typing.get_args(tp))
    if origin is list:
        (arg,) = typing.get_args(tp)
        return f"list of {type_name(arg)}"
    if origin is tuple:
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return f"list of {type_name(args[0])}"
        return f"list of {len(args)} ({', '.join(type_name(a) for a in args)})"
    if tp is type(None):
        return "null"
    name = getattr(tp, "__name__", str(tp))
    return {"float": "number", "bool": "true or false"}.get(name, name)


def _value_name(v: Any) -> str:
    return f"{type(v).__name__} {v!r}"


def check_type(value: Any, tp: Any, key: str, where: str, error: type[Exception] = ValueError,
               nested: typing.Callable[[Any, Any, str], Any] | None = None) -> Any:
    """`value` checked against annotation `tp` and converted (module docstring); raises `error`."""
    if dataclasses.is_dataclass(tp):
        if nested is None:
            raise TypeError(f"config annotation {tp!r} at {key} needs a `nested` builder")
        if not isinstance(value, dict):
            prefix = f"{where}: " if where else ""
            raise error(f"{prefix}{key}: expected mapping, got {_value_name(value)}")
        return nested(value, tp, key)

    def bad(what: str | None = None) -> Exception:
        prefix = f"{where}: " if where else ""
        return error(f"{prefix}{key}: expected {what or type_name(tp)}, got {_value_name(value)}")

    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(tp)
        if value is None:
            if type(None) in args:
                return None
            raise bad()
        for a in args:
            if a is type(None):
                continue
            try:
                return check_type(value, a, key, where, error, nested)
            except error:
                continue
        raise bad()
    if origin is Literal:
        if value not in typing.get_args(tp) or isinstance(value, bool) != any(isinstance(a, bool)
                                                                            for a in typing.get_args(tp)):
            raise bad()
        return value
    if origin is list:
        (arg,) = typing.get_args(tp)
        if not isinstance(value, list):
            raise bad()
        return [check_type(v, arg, f"{key}[{i}]", where, error, nested) for i, v in enumerate(value)]
    if origin is tuple:
        args = typing.get_args(tp)
        if not isinstance(value, list | tuple):
            raise bad()
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(check_type(v, args[0], f"{key}[{i}]", where, error, nested) for i, v in enumerate(value))
        if len(value) != len(args):
            raise bad()
        return tuple(check_type(v, a, f"{key}[{i}]", where, error, nested)
                     for i, (v, a) in enumerate(zip(value, args)))
    if tp is type(None):
        if value is not None:
            raise bad()
        return None
    if tp is bool:
        if not isinstance(value, bool):
            raise bad()
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise bad()
        return int(value)
    if tp is float:
        if isinstance(value, bool):
            raise bad()
        v = value
        if isinstance(v, str):
            try:
                v = float(v)
            except ValueError:
                raise bad() from None
        if not isinstance(v, int | float):
            raise bad()
        if not math.isfinite(float(v)):
            raise bad("a finite number")
        return float(v)
    if tp is str:
        if not isinstance(value, str):
            raise bad()
        return value
    raise TypeError(f"unsupported config annotation {tp!r} at {key}")  # a bug in the caller's types
