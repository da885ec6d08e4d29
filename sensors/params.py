"""Frozen parameter dataclasses: loading from plain mappings (YAML) with errors that name the key.

Every model's parameters are a `@dataclass(frozen=True)` whose fields are annotated with one of
`float`, `int`, `bool`, `str`, `tuple[float, ...]`, `tuple[int, ...]` or `tuple[str, ...]`.
`build_params(cls, mapping, where)` checks the keys and the types with the project's one config
checker (`scenes.config_check`: an int is accepted for a float; a bool is never a number; a YAML
list becomes a tuple) and then runs the class's own range checks (`__post_init__`), re-raising
every problem as one `SensorConfigError` that names `where` (the preset file or pattern term),
the key and the problem.

A field added to a parameter class after datasets were rendered is declared with `added_field(default)`,
its default being the behaviour those datasets had (e.g. no phase wrapping, no ambient light):
`params_to_dict` leaves it out while it holds that default, so the `sensors_json` of every row and the
dataset identity of the manifest stay byte for byte what they were, and such datasets still resume.
"""

from __future__ import annotations

import dataclasses
import typing
from typing import Any

from scenes.config_check import check_type
from sensors.errors import SensorConfigError

ADDED = "added_after_datasets"  # field metadata key of `added_field`


def added_field(default: Any):
    """A dataclass field added after datasets were made, whose `default` is their behaviour (module docstring)."""
    return dataclasses.field(default=default, metadata={ADDED: True})


def require(cond: bool, key: str, problem: str) -> None:
    """Range check used in parameter classes' `__post_init__`: raises `SensorConfigError`
    "parameter '<key>' <problem>" when `cond` is false."""
    if not cond:
        raise SensorConfigError(f"parameter '{key}' {problem}")


def build_params(cls: type, mapping: dict | None, where: str = "", base: Any = None) -> Any:
    """Build `cls` from `mapping` (unknown keys and wrong types rejected). Fields missing from
    `mapping` take their values from `base` (another instance of `cls`) or the class defaults.
    `where` prefixes every error message (e.g. "configs/sensors/tof_ds77c.yaml")."""
    prefix = f"{where}: " if where else ""
    mapping = {} if mapping is None else mapping
    if not isinstance(mapping, dict):
        raise SensorConfigError(f"{prefix}parameters must be a mapping, got {type(mapping).__name__}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(mapping) - set(fields))
    if unknown:
        raise SensorConfigError(
            f"{prefix}unknown parameter '{unknown[0]}' for {cls.__name__}; valid: {', '.join(sorted(fields))}"
        )
    kwargs = {}
    try:
        for name, value in mapping.items():
            kwargs[name] = check_type(value, hints[name], name, "", SensorConfigError)
        if base is not None:
            return dataclasses.replace(base, **kwargs)
        return cls(**kwargs)
    except SensorConfigError as e:
        raise SensorConfigError(f"{prefix}{e}") from None


def params_to_dict(params: Any) -> dict:
    """JSON-able dict of a parameter dataclass (tuples become lists; floats stay exact); an `added_field`
    holding its default is left out (module docstring)."""
    out = {}
    for f in dataclasses.fields(params):
        v = getattr(params, f.name)
        if f.metadata.get(ADDED) and v == f.default:
            continue
        out[f.name] = list(v) if isinstance(v, tuple) else v
    return out
