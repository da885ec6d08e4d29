"""The texture vocabulary of `Material.texture` (a leaf: imports nothing of the project).

`Material.texture` is None or a dict with exactly these keys (the whole vocabulary the renderer
must support):

    {"kind": "checker" | "stripes" | "noise",
     "scale": float,            # metres: checker square edge, stripe period, noise feature size
     "albedo2": [r, g, b],      # linear RGB of the second colour; `Material.albedo` is the first
     "seed": int}               # noise only: lattice seed of the value noise

or, for imported meshes with their own texture coordinates (`Shape.uv`),

    {"kind": "image", "path": str}   # a textured GLB; `scenes.mesh_files.texture_image(path)` is its linear RGB

`scenes.textures` evaluates and bakes the patterns.
"""

from __future__ import annotations

TEXTURE_KINDS = ("checker", "stripes", "noise")
TEXTURE_KEYS = ("kind", "scale", "albedo2", "seed", "path")
IMAGE_TEXTURE = "image"  # an imported mesh's own texture (see the module docstring)
