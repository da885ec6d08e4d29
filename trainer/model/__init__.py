"""The network (DINOv2 + DPT + SAPE), what shapes its input and output, and the official checkpoint
layouts. Imports nothing else of `trainer`. `trainer.model.X` for the old flat module's names
(`from trainer.model import Any2Full`) still resolves, lazily (`trainer.moved`)."""


def __getattr__(name: str):
    from trainer.moved import old_attr

    return old_attr(__name__, name)
