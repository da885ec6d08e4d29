"""The package's error types (a leaf: it imports nothing of `sensors`, so every module may raise them)."""

from __future__ import annotations


class SensorConfigError(ValueError):
    """A sensor preset, parameter or pattern is invalid; the message names it and the problem."""


class CalibrationError(ValueError):
    """Captures that cannot be fitted; the message names the capture and the problem."""
