"""Reading mesh files (OBJ / PLY / STL / GLB / glTF) with trimesh: the triangle mesh, a GLB's embedded texture
coordinates and base-colour image, and the closed-solid check the packer needs.

Errors are `AssetError`s naming the file. trimesh is imported on demand.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from scenes.errors import AssetError


def load_trimesh(path: Path):
    import trimesh

    try:
        loaded = trimesh.load(str(path), process=False)
    except Exception as e:  # trimesh raises many types (ValueError, KeyError, zipfile errors, ...)
        msg = str(e).splitlines()[0] if str(e) else ""
        raise AssetError(f"{path}: cannot be read as a mesh ({type(e).__name__}: {msg})") from None
    if isinstance(loaded, trimesh.Scene):
        geoms = [g for g in loaded.dump() if isinstance(g, trimesh.Trimesh)] if loaded.geometry else []
        if not geoms:
            raise AssetError(f"{path}: no faces (the file holds no triangle mesh)")
        mesh = geoms[0] if len(geoms) == 1 else trimesh.util.concatenate(geoms)
        return mesh, len(geoms)
    if not isinstance(loaded, trimesh.Trimesh):
        raise AssetError(f"{path}: no faces (loaded a {type(loaded).__name__}, e.g. a point cloud)")
    return loaded, 1


def embedded_uv(mesh, n_geoms: int) -> np.ndarray | None:
    import trimesh

    vis = getattr(mesh, "visual", None)
    if n_geoms != 1 or not isinstance(vis, trimesh.visual.TextureVisuals) or vis.uv is None:
        return None
    mat = vis.material
    img = getattr(mat, "baseColorTexture", None) if mat is not None else None
    if img is None:
        img = getattr(mat, "image", None)
    if img is None or len(vis.uv) != len(mesh.vertices):
        return None
    uv = np.asarray(vis.uv, np.float64).copy()
    uv[:, 1] = 1.0 - uv[:, 1]  # trimesh keeps v up (image row 0 at v = 1); the renderer's bitmap rows run with v
    return uv


_IMAGES: dict[tuple[str, int], np.ndarray] = {}


def texture_image(path) -> np.ndarray:
    """Linear-RGB float32 (H, W, 3) base colour of a textured GLB: its base-colour texture (sRGB-decoded)
    times baseColorFactor. Cached per file and modification time."""
    import trimesh

    path = str(path)
    key = (path, os.stat(path).st_mtime_ns)
    if key in _IMAGES:
        return _IMAGES[key]
    mesh, n = load_trimesh(Path(path))
    vis = mesh.visual
    mat = getattr(vis, "material", None)
    img = getattr(mat, "baseColorTexture", None) or getattr(mat, "image", None)
    if n != 1 or not isinstance(vis, trimesh.visual.TextureVisuals) or img is None:
        raise AssetError(f"{path}: no embedded base-colour texture")
    srgb = np.asarray(img.convert("RGB"), np.float64) / 255.0
    lin = np.where(srgb <= 0.04045, srgb / 12.92, ((srgb + 0.055) / 1.055) ** 2.4)
    factor = getattr(mat, "baseColorFactor", None)
    if factor is not None:
        f = np.asarray(factor, np.float64)[:3]
        lin = lin * (f / 255.0 if f.max() > 1.0 else f)  # trimesh stores the factor as uint8 or float
    out = np.clip(lin, 0.0, 1.0).astype(np.float32)
    _IMAGES[key] = out
    return out


def solid_problem(mesh) -> str | None:
    """Why a mesh is not a closed, consistently wound 2-manifold (None when it is one)."""
    import trimesh

    m = trimesh.Trimesh(vertices=mesh.vertices, faces=mesh.faces, process=True)  # merges duplicate vertices
    edges = np.sort(m.edges, axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    open_edges, over = int((counts == 1).sum()), int((counts > 2).sum())
    if open_edges or over:
        parts = ([f"{open_edges} open edge(s)"] if open_edges else []) + (
            [f"{over} edge(s) shared by more than two faces"] if over else [])
        return "not a closed manifold solid (" + ", ".join(parts) + ")"
    if not m.is_winding_consistent:
        return "not a closed manifold solid (inconsistent face winding)"
    if abs(m.volume) < 1e-15:
        return "empty: encloses no volume"
    return None
