"""Mitsuba 3 ground truth (`render_frame`) and the Parquet data service (`datagen render`).

Importing this package has no side effects and loads no renderer: the shard schema
(`datagen.schema`) is read by the trainer without Mitsuba. The Mitsuba backend is the subpackage
`datagen.mitsuba`; `datagen.render_frame` is exported lazily from it.
"""


def __getattr__(name: str):
    if name == "render_frame":
        from datagen.mitsuba.renderer import render_frame

        return render_frame
    raise AttributeError(f"module 'datagen' has no attribute {name!r}")
