"""One rendered frame of a generated scene as a contact sheet (for people checking scenes).

Tiles: RGB | planar depth (turbo, near = warm, black = no hit) with a metric scale bar |
camera-frame normals | instance ids | semantic classes | NIR reflectance (grey, 0..1).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np


def frame_sheet(frame) -> np.ndarray:
    """Contact-sheet image (uint8 RGB) of a `Frame`."""
    from datagen import viz

    lo, hi = viz.depth_range(frame.depth)
    depth = viz.with_scale_bar(viz.colorize_depth(frame.depth, lo, hi), lo, hi)
    nir = (np.clip(frame.nir_reflectance, 0.0, 1.0) * 255).astype(np.uint8)
    row1 = [viz.label_tile(frame.rgb, "RGB"), viz.label_tile(depth, "depth [m]"),
            viz.label_tile(viz.colorize_normals(frame.normal), "normal (camera)")]
    row2 = [viz.label_tile(viz.colorize_labels(frame.instance), "instance"),
            viz.label_tile(viz.colorize_labels(frame.semantic), "semantic"),
            viz.label_tile(np.repeat(nir[..., None], 3, axis=-1), "NIR reflectance")]
    return viz.grid([row1, row2])


def scene_sheet(name: str, seed: int, out_png, spp: int = 4, **overrides) -> Path:
    """Generate scene `name` with `seed` (config `overrides` as in `scenes.generate`), render camera 0
    with `spp` samples per pixel (denoised) and write the contact sheet to `out_png` (atomically).
    Returns the written path."""
    import scenes
    from datagen import viz
    from datagen.mitsuba.renderer import render_frame

    out = Path(out_png)
    if out.suffix.lower() != ".png":
        raise ValueError(f"{out}: preview output must be a .png file")
    scene = scenes.generate(name, int(seed), **overrides)
    frame = render_frame(scene, camera=0, spp=spp, denoise=True, seed=int(seed))
    viz.write_png(out, frame_sheet(frame))
    return out
