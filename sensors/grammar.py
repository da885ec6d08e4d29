"""Composition grammar for training-time raw-depth sampling.

    pattern := term ('+' term)*
    term    := [weight '*'] chain            weight: a positive number (default 1)
    chain   := call ('|' call)*              apply left to right, each on the previous output
    call    := NAME ['(' [arg (',' arg)*] ')']
    arg     := value | NAME '=' value
    value   := number ['~' number] | NAME        number: ['-'] digits [unit], unit: '%' or 'm'

Example (OMNI-DC's default, with our models): "0.5*random(100~2000)+0.25*sfm+0.25*hole".
One term is drawn per sample with probability weight / sum(weights), then its chain runs, e.g.
"0.5*random(500)|outliers(0~0.05) + 0.5*range(20~80)".

Calls:
    random(N) | random(a~b) | random(p%)       N points, N ~ U{a..b}, or p % of valid pixels
    sfm | sfm(orb|sift|fast[, N]) | orb(N) | sift(N) | fast(N)
    hole | holes | hole(highlight, black, spatter, blocks, semantic)   random composition, or only
                                              the listed masks (each applied with probability 1)
    range(a~b) | range(a%~b%) | range(a m ~ b m)   percentile band, or a metric band with 'm'
    noise(s) | noise(s%)                      Gaussian sigma in metres, or relative to depth
    outliers(p) | outliers(a~b)               OMNI-DC Bernoulli outliers
    tof(...), mixed(...), lidar(...)          source models (keywords only); must start a chain
    <preset>(key=value, ...)                  any preset of sensors.names() with overrides
Keyword arguments (key=value) override the model's parameters on every call. Errors raise
`SensorConfigError` with the position in the spec.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Any

import numpy as np

from sensors.base import RawDepth
from sensors.errors import SensorConfigError
from sensors.holes import KINDS
from sensors.presets import get, names
from sensors.sensor import Sensor, make

_TOKEN = re.compile(
    r"\s*(?:(?P<num>(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)(?P<unit>%|m(?![A-Za-z0-9_]))?"
    r"|(?P<name>[A-Za-z_][A-Za-z0-9_]*)|(?P<sym>[+*|(),~=-]))"
)


@dataclass
class _Tok:
    kind: str  # "num", "name", "sym", "end"
    text: str
    pos: int
    value: Any = None
    unit: str = ""


def _tokenize(spec: str) -> list[_Tok]:
    toks: list[_Tok] = []
    i = 0
    while i < len(spec):
        if spec[i:].strip() == "":
            break
        m = _TOKEN.match(spec, i)
        if not m or m.end() == i:
            j = i + len(spec[i:]) - len(spec[i:].lstrip())
            raise _err(spec, j, f"unexpected character {spec[j]!r}")
        start = m.start(m.lastgroup) if m.lastgroup else i
        if m.group("num") is not None:
            text = m.group("num")
            val: Any = float(text) if any(c in text for c in ".eE") else int(text)
            toks.append(_Tok("num", text, m.start("num"), val, m.group("unit") or ""))
        elif m.group("name") is not None:
            toks.append(_Tok("name", m.group("name"), start))
        else:
            toks.append(_Tok("sym", m.group("sym"), start))
        i = m.end()
    toks.append(_Tok("end", "", len(spec)))
    return toks


def _err(spec: str, pos: int, msg: str) -> SensorConfigError:
    return SensorConfigError(f"pattern {spec!r}: {msg} at position {pos}\n  {spec}\n  {' ' * pos}^")


@dataclass
class _Arg:
    key: str | None
    lo: Any
    hi: Any  # None unless a~b
    unit: str
    pos: int


@dataclass(frozen=True)
class Pattern:
    """A parsed composition: `terms[k]` is a chain of sensors drawn with probability `weights[k]`."""

    spec: str
    weights: tuple[float, ...]
    terms: tuple[tuple[Sensor, ...], ...]

    def __call__(self, frame, rng: np.random.Generator) -> RawDepth:
        k = int(rng.choice(len(self.terms), p=np.asarray(self.weights)))
        depth = None
        extras: dict[str, np.ndarray] = {}
        for sensor in self.terms[k]:
            raw = sensor(frame, rng, depth=depth)
            depth = raw.depth
            extras.update(raw.extras)
        extras["term"] = np.array(k)
        return RawDepth(depth, extras)

    def to_dict(self) -> dict:
        return {"spec": self.spec,
                "terms": [{"weight": w, "chain": [s.to_dict() for s in chain]}
                          for w, chain in zip(self.weights, self.terms)]}


class _Parser:
    def __init__(self, spec: str):
        self.spec = spec
        self.toks = _tokenize(spec)
        self.i = 0

    @property
    def tok(self) -> _Tok:
        return self.toks[self.i]

    def error(self, msg: str, tok: _Tok | None = None) -> SensorConfigError:
        t = tok or self.tok
        return _err(self.spec, t.pos, msg)

    def expect(self, sym: str) -> _Tok:
        t = self.tok
        if t.kind != "sym" or t.text != sym:
            raise self.error(f"expected '{sym}', got {t.text or 'end of pattern'!r}")
        self.i += 1
        return t

    def accept(self, sym: str) -> bool:
        if self.tok.kind == "sym" and self.tok.text == sym:
            self.i += 1
            return True
        return False

    def parse(self) -> Pattern:
        if self.tok.kind == "end":
            raise self.error("empty pattern")
        weights, terms = [], []
        while True:
            w, chain = self.term()
            weights.append(w)
            terms.append(chain)
            if not self.accept("+"):
                break
        if self.tok.kind != "end":
            raise self.error(f"expected '+', '|' or end of pattern, got {self.tok.text!r}")
        total = sum(weights)
        return Pattern(self.spec, tuple(w / total for w in weights), tuple(terms))

    def term(self) -> tuple[float, tuple[Sensor, ...]]:
        weight = 1.0
        if self.tok.kind == "num" and self.toks[self.i + 1].text == "*":
            t = self.tok
            if t.unit or float(t.value) <= 0:
                raise self.error("a weight must be a positive number", t)
            weight = float(t.value)
            self.i += 2
        chain = [self.call()]
        while self.accept("|"):
            t = self.tok
            s = self.call()
            if s.is_source:
                raise self.error(f"{s.model!r} is a source sensor and must come first in a chain", t)
            chain.append(s)
        return weight, tuple(chain)

    def call(self) -> Sensor:
        t = self.tok
        if t.kind != "name":
            raise self.error(f"expected a pattern name, got {t.text or 'end of pattern'!r}")
        self.i += 1
        args: list[_Arg] = []
        if self.accept("("):
            if not self.accept(")"):
                while True:
                    args.append(self.arg())
                    if self.accept(")"):
                        break
                    self.expect(",")
        try:
            return _build(t.text, args, self)
        except SensorConfigError as e:
            if str(e).startswith("pattern "):
                raise
            msg = str(e) if str(e).startswith("unknown pattern") else f"{t.text}: {e}"
            raise self.error(msg, t) from None

    def number(self) -> tuple[Any, str]:
        sign = -1 if self.accept("-") else 1
        t = self.tok
        if t.kind != "num":
            raise self.error("expected a number")
        self.i += 1
        return sign * t.value, t.unit

    def arg(self) -> _Arg:
        t = self.tok
        key = None
        if t.kind == "name" and self.toks[self.i + 1].text == "=":
            key = t.text
            self.i += 2
        v = self.tok
        if v.kind == "num" or (v.text == "-" and self.toks[self.i + 1].kind == "num"):
            lo, unit = self.number()
            hi = None
            if self.accept("~"):
                h = self.tok
                if h.kind != "num" and h.text != "-":
                    raise self.error("expected a number after '~'")
                hi, hunit = self.number()
                if hunit and unit and hunit != unit:
                    raise self.error("both ends of a range need the same unit", h)
                unit = unit or hunit
            return _Arg(key, lo, hi, unit, v.pos)
        if v.kind == "name":
            self.i += 1
            val: Any = {"true": True, "false": False}.get(v.text.lower(), v.text)
            return _Arg(key, val, None, "", v.pos)
        raise self.error(f"expected a value, got {v.text or 'end of pattern'!r}")


def _kw(args: list[_Arg], p: _Parser) -> dict:
    out = {}
    for a in args:
        if a.key is None:
            continue
        if a.hi is not None or a.unit:
            raise _err(p.spec, a.pos, f"keyword '{a.key}' takes a plain value")
        out[a.key] = a.lo
    return out


def _positional(args: list[_Arg]) -> list[_Arg]:
    return [a for a in args if a.key is None]


def _no_positional(name: str, args: list[_Arg], p: _Parser) -> None:
    pos = _positional(args)
    if pos:
        raise _err(p.spec, pos[0].pos, f"{name} takes keyword arguments only (key=value)")


def _one(name: str, args: list[_Arg], p: _Parser, max_n: int = 1) -> list[_Arg]:
    pos = _positional(args)
    if len(pos) > max_n:
        raise _err(p.spec, pos[max_n].pos, f"{name} takes at most {max_n} positional argument(s)")
    return pos


def _build(name: str, args: list[_Arg], p: _Parser) -> Sensor:
    kw = _kw(args, p)
    if name == "random":
        pos = _one(name, args, p)
        base: dict[str, Any] = {}
        if pos:
            a = pos[0]
            if a.unit == "%":
                if a.hi is not None:
                    raise _err(p.spec, a.pos, "random takes one percentage, not a range")
                base["fraction"] = float(a.lo) / 100.0
            elif a.unit:
                raise _err(p.spec, a.pos, "random takes a count or a percentage")
            else:
                base["n_points"] = a.lo
                if a.hi is not None:
                    base["n_max"] = a.hi
        return make("random", name="random", **{**base, **kw})
    if name in ("sfm", "orb", "sift", "fast"):
        base = {} if name == "sfm" else {"detector": name}
        for a in _one(name, args, p, 2):
            if isinstance(a.lo, str):
                base["detector"] = a.lo
            elif a.hi is None and not a.unit:
                base["n_points"] = a.lo
            else:
                raise _err(p.spec, a.pos, f"{name} takes a detector name and a point count")
        return make("sfm", name=name, **{**base, **kw})
    if name in ("hole", "holes"):
        pos = _positional(args)
        base = {}
        if pos:
            for k in KINDS:
                base[f"p_{k}"] = 0.0
            for a in pos:
                if a.lo not in KINDS:
                    raise _err(p.spec, a.pos, f"unknown hole mask {a.lo!r}; valid: {', '.join(KINDS)}")
                base[f"p_{a.lo}"] = 1.0
        return make("holes", name=name, **{**base, **kw})
    if name == "range":
        pos = _one(name, args, p)
        base = {}
        if pos:
            a = pos[0]
            if a.hi is None:
                raise _err(p.spec, a.pos, "range takes a band low~high")
            base = {"mode": "metric" if a.unit == "m" else "percentile", "low": a.lo, "high": a.hi}
        return make("range", name=name, **{**base, **kw})
    if name == "noise":
        base = {}
        for a in _one(name, args, p):
            if a.hi is not None or isinstance(a.lo, str):
                raise _err(p.spec, a.pos, "noise takes one sigma (metres, or % of depth)")
            base = {"sigma_rel": float(a.lo) / 100.0} if a.unit == "%" else {"sigma_m": a.lo}
        return make("noise", name=name, **{**base, **kw})
    if name == "outliers":
        base = {}
        for a in _one(name, args, p):
            if isinstance(a.lo, str) or a.unit:
                raise _err(p.spec, a.pos, "outliers takes a probability p or a range a~b")
            base = {"outlier_p": a.lo} if a.hi is None else {"outlier_p": a.lo, "outlier_p_max": a.hi}
        return make("noise", name=name, **{**base, **kw})
    if name in ("tof", "mixed", "lidar"):
        _no_positional(name, args, p)
        return make(name, name=name, **kw)
    if name in names():
        _no_positional(name, args, p)
        return get(name, **kw)
    valid = ["random", "sfm", "orb", "sift", "fast", "hole", "range", "noise", "outliers", "tof", "mixed", "lidar"]
    presets = ", ".join(names())
    raise SensorConfigError(f"unknown pattern {name!r}; valid: {', '.join(valid)} or a preset ({presets})")


def parse_pattern(spec: str) -> Pattern:
    """Parse a composition spec (module docstring) into a callable `Pattern`."""
    if not isinstance(spec, str):
        raise SensorConfigError(f"pattern must be a string, got {type(spec).__name__}")
    return _Parser(spec).parse()
