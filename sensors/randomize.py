"""Randomized presets: a parameter given as a range or a list of choices, drawn once per sample.

In a preset's `params`, a value may be a distribution instead of a fixed value:

    amplitude_min: {log_uniform: [0.01, 0.05]}     # log-uniform in [lo, hi], lo > 0
    sigma0_m: {uniform: [0.001, 0.005]}            # uniform in [lo, hi]; an int field draws an
                                                   # integer in [lo, hi] inclusive
    offset_m: {uniform: [[0, 0, 0], [0.06, 0, 0]]} # a tuple field: per component
    specular: {choice: [true, false]}              # one of the listed values, equally likely
    width,height: {choice: [[224, 172], [640, 480]]}   # several keys drawn together

Each sample draws its own values from a stream of its own, `param_rng(S, i, preset name)`, with S the
dataset seed and i the sample index (a shard's `sample_id` is `<scene>/<S>/<i>`), so the draw is the
same at render time and at training time, in every epoch and worker, and the sensor-noise streams
(and so every fixed preset's bytes) are untouched. Keys (and key groups) are drawn in sorted order,
one draw each, so the draw depends on the preset's ranges only, never on the order they are written in.

Checks when a preset loads, each one `SensorConfigError` naming the file and the key: an unknown key;
lo > hi; a log-uniform range not above 0; `uniform` on a bool or str field (use `choice`); an empty
choice list, or a joint choice whose entries do not hold one value per key; and every extreme (each
range's ends, each choice) is built through the parameter class's own checks, so a range outside a
parameter's valid domain fails at load time, not at sample 3000.
"""

from __future__ import annotations

import dataclasses
import typing
import zlib
from dataclasses import dataclass
from typing import Any

import numpy as np

from sensors.errors import SensorConfigError
from sensors.params import build_params

KINDS = ("uniform", "log_uniform", "choice")
STREAM_PARAMS = 0x50524D  # "PRM": apart from datagen.seeding's scene / render / sensor streams


def param_rng(seed: int, index: int, name: str) -> np.random.Generator:
    """The parameter stream of preset `name` for sample `index` of a dataset with seed `seed`."""
    return np.random.default_rng([int(seed), int(index), STREAM_PARAMS, zlib.crc32(name.encode("utf-8"))])


def is_distribution(value: Any) -> bool:
    return isinstance(value, dict) and len(value) == 1 and next(iter(value)) in KINDS


@dataclass(frozen=True)
class Draw:
    """One drawn key, or several drawn together (a joint choice). `values` is (lo, hi) for the ranges
    and the option list for a choice (one tuple per option for a joint choice)."""

    keys: tuple[str, ...]
    kind: str
    values: tuple

    def sample(self, rng: np.random.Generator, hints: dict) -> dict:
        if self.kind == "choice":
            pick = self.values[int(rng.integers(len(self.values)))]
            return dict(zip(self.keys, pick, strict=True)) if len(self.keys) > 1 else {self.keys[0]: pick}
        (key,) = self.keys
        lo, hi = (np.asarray(v, np.float64) for v in self.values)
        if self.kind == "log_uniform":
            v = np.exp(rng.uniform(np.log(lo), np.log(hi)))
        elif hints[key] is int:
            v = rng.integers(lo.astype(np.int64), hi.astype(np.int64) + 1)
        else:
            v = rng.uniform(lo, hi)
        v = np.asarray(v)
        return {key: tuple(v.tolist()) if v.ndim else v.item()}

    def extremes(self) -> list[dict]:
        """The values a check must accept: each range's ends, each choice."""
        if self.kind == "choice":
            return [dict(zip(self.keys, v, strict=True)) if len(self.keys) > 1 else {self.keys[0]: v}
                    for v in self.values]
        return [{self.keys[0]: v} for v in self.values]

    def to_dict(self) -> dict:
        def plain(v):
            return [plain(x) for x in v] if isinstance(v, tuple | list) else v

        return {",".join(self.keys): {self.kind: plain(self.values)}}


@dataclass(frozen=True)
class ParamSpace:
    """The drawn keys of a randomized preset (module docstring), over a model's parameter class."""

    cls: type
    draws: tuple[Draw, ...]

    def sample(self, rng: np.random.Generator) -> dict:
        hints = typing.get_type_hints(self.cls)
        out = {}
        for d in self.draws:
            out.update(d.sample(rng, hints))
        return out

    def extremes(self) -> list[dict]:
        return [e for d in self.draws for e in d.extremes()]

    def drawn_keys(self) -> set[str]:
        return {k for d in self.draws for k in d.keys}

    def to_dict(self) -> dict:
        out = {}
        for d in self.draws:
            out.update(d.to_dict())
        return out


def split_params(cls: type, mapping: dict | None, where: str) -> tuple[dict, ParamSpace | None]:
    """(fixed mapping with each drawn key at its low end / first choice, ParamSpace or None) of a
    preset's `params`, every range checked (module docstring)."""
    mapping = dict(mapping or {})
    if not isinstance(mapping, dict):
        raise SensorConfigError(f"{where}: parameters must be a mapping, got {type(mapping).__name__}")
    hints = typing.get_type_hints(cls)
    fields = {f.name for f in dataclasses.fields(cls)}
    fixed, draws = {}, []
    for raw_key, value in mapping.items():
        if not is_distribution(value):
            fixed[raw_key] = value
            continue
        keys = tuple(k.strip() for k in str(raw_key).split(","))
        kind, spec = next(iter(value.items()))
        at = f"{where}: parameter '{raw_key}'"
        unknown = [k for k in keys if k not in fields]
        if unknown:
            raise SensorConfigError(f"{where}: unknown parameter '{unknown[0]}' for {cls.__name__}; "
                                    f"valid: {', '.join(sorted(fields))}")
        draws.append(_draw(keys, kind, spec, hints, at))
    if not draws:
        return fixed, None
    seen = [k for d in draws for k in d.keys]
    twice = sorted({k for k in seen if seen.count(k) > 1} | (set(seen) & set(fixed)))
    if twice:
        raise SensorConfigError(f"{where}: parameter '{twice[0]}' is given twice")
    space = ParamSpace(cls, tuple(sorted(draws, key=lambda d: d.keys)))
    base = dict(fixed)
    for e in [d.extremes()[0] for d in space.draws]:
        base.update(e)
    build_params(cls, base, where)  # the fixed values with every drawn key at its first extreme
    for e in space.extremes():
        build_params(cls, {**base, **e}, where)  # each extreme through the class's own checks
    return base, space


def _draw(keys: tuple[str, ...], kind: str, spec, hints: dict, at: str) -> Draw:
    if kind == "choice":
        if not isinstance(spec, list) or not spec:
            raise SensorConfigError(f"{at}: choice must be a non-empty list")
        if len(keys) > 1:
            bad = [v for v in spec if not (isinstance(v, list) and len(v) == len(keys))]
            if bad:
                raise SensorConfigError(f"{at}: each choice must list {len(keys)} values ({', '.join(keys)}), "
                                        f"got {bad[0]!r}")
            return Draw(keys, kind, tuple(tuple(_tuple(x) for x in v) for v in spec))
        return Draw(keys, kind, tuple(_tuple(v) for v in spec))
    if len(keys) > 1:
        raise SensorConfigError(f"{at}: keys drawn together take a choice, not {kind}")
    hint = hints[keys[0]]
    if hint in (bool, str) or typing.get_origin(hint) is tuple and typing.get_args(hint)[0] is str:
        raise SensorConfigError(f"{at}: {kind} needs a numeric parameter; use choice for a {_name(hint)}")
    if not (isinstance(spec, list) and len(spec) == 2):
        raise SensorConfigError(f"{at}: {kind} takes [lo, hi], got {spec!r}")
    lo, hi = (np.asarray(v, np.float64) if _numeric(v) else None for v in spec)
    if lo is None or hi is None or lo.shape != hi.shape or not (np.isfinite(lo).all() and np.isfinite(hi).all()):
        raise SensorConfigError(f"{at}: {kind} takes [lo, hi] of finite numbers (lists of one size for a "
                                f"tuple parameter), got {spec!r}")
    if (lo > hi).any():
        raise SensorConfigError(f"{at}: {kind} range has lo > hi ({spec[0]!r} > {spec[1]!r})")
    if kind == "log_uniform" and not (lo > 0).all():
        raise SensorConfigError(f"{at}: log_uniform range must lie above 0, got {spec!r}")
    if typing.get_origin(hint) is tuple and typing.get_args(hint)[0] is int:
        raise SensorConfigError(f"{at}: {kind} on a tuple of integers is not supported; use choice")
    if hint is int and (kind == "log_uniform" or lo.ndim or not all(float(x).is_integer() for x in (lo, hi))):
        raise SensorConfigError(f"{at}: an integer parameter takes uniform with integer bounds, got {spec!r}")
    return Draw(keys, kind, (_tuple(spec[0]), _tuple(spec[1])))


def _numeric(v) -> bool:
    if isinstance(v, list):
        return bool(v) and all(isinstance(x, int | float) and not isinstance(x, bool) for x in v)
    return isinstance(v, int | float) and not isinstance(v, bool)


def _tuple(v):
    return tuple(v) if isinstance(v, list) else v


def _name(hint) -> str:
    return getattr(hint, "__name__", str(hint))
