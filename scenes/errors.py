"""The one error type for bad scene names, configs, overrides and material names."""

from __future__ import annotations


class SceneConfigError(ValueError):
    """A scene name, config file, config override or material name is invalid.

    The message names the offending scene / key / file and says what was expected.
    """
