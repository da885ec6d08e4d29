"""The error types for bad scene names, configs, overrides, material names and assets (a leaf: imports
nothing of the project)."""

from __future__ import annotations


class SceneConfigError(ValueError):
    """A scene name, config file, config override or material name is invalid.

    The message names the offending scene / key / file and says what was expected.
    """


class AssetError(SceneConfigError):
    """A bad asset folder, asset file or user material (the message names the file)."""
