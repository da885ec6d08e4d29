"""Training augmentation: random scale + crop to a multiple of 14, horizontal flip, colour jitter.

Geometry: the image is first scaled so the crop just fits ("lower bound" rule of Depth Anything
v2's resize) times a random factor in [scale_min, scale_max], then cropped at a random offset and
optionally mirrored. RGB is resampled with INTER_AREA when shrinking (anti-aliased) and
INTER_LINEAR when growing; ground-truth depth and label maps with nearest neighbour (no mixed
depths across edges); baked sparse raw depth is *scattered* (every valid point lands at its scaled
pixel, the nearest return wins), since nearest-neighbour resizing drops or duplicates sparse points
(docs/depth_models.md §2.11, item 4). K is updated for the scale and the crop; a mirror maps cx to
W - cx. A mirrored image is the view of the mirrored scene, so the camera-frame normals and the
sensor rig poses are mirrored too (x -> -x): geometry-aware sensors (a ToF with a baseline) then
measure the mirrored scene consistently. NIR reflectance and normals resample with nearest
neighbour, like the other label maps.

Colour jitter (brightness, contrast, saturation, hue) runs after raw-depth sampling so sensor
models that look at the rendered colour (dark/highlight holes) see the true image.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import cv2
import numpy as np

from trainer.data.sample import Sample

if TYPE_CHECKING:  # annotations only: the data room imports nothing of trainer.run
    from trainer.run.config import AugmentConfig


def resize_sparse(raw: np.ndarray, out_h: int, out_w: int, window: tuple[int, int, int, int] | None = None,
                  flip: bool = False) -> np.ndarray:
    """Scatter-resample a sparse depth map: each valid pixel centre maps to its scaled position;
    where several land on one pixel the nearest (smallest depth) wins. Growing keeps points
    isolated (no duplication).

    window (y0, x0, h, w): return only that crop of the (out_h, out_w) result (mirrored when `flip`),
    placing just the points that land in it instead of building the whole resized map."""
    h, w = raw.shape
    y0, x0, ch, cw = window if window is not None else (0, 0, out_h, out_w)
    out = np.zeros((ch, cw), np.float32)
    flat_in = np.flatnonzero(raw > 0)  # 1-D nonzero + divmod: ~2x cheaper than 2-D np.nonzero
    if flat_in.size == 0:
        return out
    z = raw.reshape(-1)[flat_in]
    r, c = np.divmod(flat_in, w)
    rr = np.minimum(((r + 0.5) * (out_h / h)).astype(np.int64), out_h - 1) - y0
    cc = np.minimum(((c + 0.5) * (out_w / w)).astype(np.int64), out_w - 1) - x0
    inside = (rr >= 0) & (rr < ch) & (cc >= 0) & (cc < cw)
    if not inside.all():
        rr, cc, z = rr[inside], cc[inside], z[inside]
    if flip:
        cc = cw - 1 - cc
    flat = rr * cw + cc
    if out_h >= h and out_w >= w:  # growing maps distinct pixels to distinct pixels: no collisions
        out.reshape(-1)[flat] = z
        return out
    order = np.argsort(-z, kind="stable")  # far first, so the nearest is written last and wins
    out.reshape(-1)[flat[order]] = z[order]
    return out


def _is_dense(raw: np.ndarray) -> bool:
    return float(np.count_nonzero(raw > 0) / raw.size) > 0.3 if raw.size else False


def random_geometry(sample: Sample, crop: tuple[int, int], aug: AugmentConfig | None,
                    rng: np.random.Generator) -> Sample:
    """Scale, crop to exactly `crop` = (H, W) and maybe flip; returns a new Sample."""
    ch, cw = crop
    h, w = sample.height, sample.width
    fit = max(ch / h, cw / w)
    s = fit * (rng.uniform(aug.scale_min, aug.scale_max) if aug is not None else 1.0)
    nh, nw = max(ch, int(round(h * s))), max(cw, int(round(w * s)))
    sy, sx = nh / h, nw / w
    y0 = int(rng.integers(0, nh - ch + 1))
    x0 = int(rng.integers(0, nw - cw + 1))
    flip = bool(aug is not None and aug.hflip and rng.random() < 0.5)

    def geo(a: np.ndarray, interp: int) -> np.ndarray:
        if (nh, nw) != (h, w):
            a = cv2.resize(a, (nw, nh), interpolation=interp)
        a = a[y0:y0 + ch, x0:x0 + cw]
        # cv2.flip reads the strided crop and writes the mirror in one pass (numpy's [:, ::-1] copy
        # of an interleaved RGB crop is ~50x slower)
        return cv2.flip(a, 1) if flip else np.ascontiguousarray(a)

    shrink = nh < h or nw < w
    rgb = geo(sample.rgb, cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)
    depth = geo(sample.depth, cv2.INTER_NEAREST)
    inst = geo(sample.instance, cv2.INTER_NEAREST) if sample.instance is not None else None
    sem = geo(sample.semantic, cv2.INTER_NEAREST) if sample.semantic is not None else None
    nir = geo(sample.nir, cv2.INTER_NEAREST) if sample.nir is not None else None
    normal = rig = None
    if sample.normal is not None:
        normal = geo(sample.normal, cv2.INTER_NEAREST)
        if flip:  # the mirrored image is the view of the mirrored scene: camera-frame x changes sign
            normal = normal * np.float32([-1.0, 1.0, 1.0])
    if sample.rig is not None:
        rig = {k: _MIRROR @ T @ _MIRROR for k, T in sample.rig.items()} if flip else dict(sample.rig)
    raw = {}
    for k, r in sample.raw.items():
        if _is_dense(r):  # ToF-like dense maps with holes: nearest keeps holes as holes
            raw[k] = geo(r, cv2.INTER_NEAREST)
        else:
            raw[k] = resize_sparse(r, nh, nw, (y0, x0, ch, cw), flip)
    K = sample.K.astype(np.float64).copy()
    K[0, :] *= sx
    K[1, :] *= sy
    K[0, 2] -= x0
    K[1, 2] -= y0
    if flip:
        K[0, 2] = cw - K[0, 2]
    return Sample(key=sample.key, rgb=rgb, depth=depth, K=K, instance=inst, semantic=sem, raw=raw,
                  source=sample.source, normal=normal, nir=nir, rig=rig)


_MIRROR = np.diag([-1.0, 1.0, 1.0, 1.0])  # camera-frame mirror x -> -x (conjugates a rig pose)


_LUMA = np.array([0.299, 0.587, 0.114])  # ITU-R BT.601 luma weights (as torchvision's rgb_to_grayscale)
# RGB <-> YIQ (NTSC): a hue rotation is a rotation of the (I, Q) chroma plane.
_YIQ = np.array([[0.299, 0.587, 0.114], [0.596, -0.274, -0.322], [0.211, -0.523, 0.312]])
_YIQ_INV = np.linalg.inv(_YIQ)


def color_jitter(rgb: np.ndarray, strength: float, hue: float, rng: np.random.Generator) -> np.ndarray:
    """Random brightness, contrast and saturation factors in [1 - strength, 1 + strength] (applied in a
    random order, as torchvision's ColorJitter) and a hue rotation of up to +-hue turns.

    Every step is affine in RGB (brightness: scale; contrast: blend with the mean luma; saturation:
    blend with the per-pixel luma; hue: rotation of the YIQ chroma plane), so the whole jitter is
    composed into one 3x4 matrix and applied in a single `cv2.transform` pass on uint8 with one final
    clip (torchvision clips after every step; the difference only matters for saturated pixels). This
    keeps the loader far above 100 samples/s at 640x480."""
    if strength <= 0 and hue <= 0:
        return rgb
    A = np.eye(3)
    t = np.zeros(3)
    if strength > 0:
        mean_rgb = np.array(cv2.mean(rgb)[:3]) / 255.0
        factors = rng.uniform(1.0 - strength, 1.0 + strength, size=3)
        for op in rng.permutation(3):
            f = float(factors[op])
            if op == 0:  # brightness
                A, t = f * A, f * t
            elif op == 1:  # contrast: blend with the image's mean luma after the previous steps
                m = float(_LUMA @ (A @ mean_rgb + t))
                A, t = f * A, f * t + (1.0 - f) * m
            else:  # saturation: blend with each pixel's luma
                S = f * np.eye(3) + (1.0 - f) * np.outer(np.ones(3), _LUMA)
                A, t = S @ A, S @ t
    if hue > 0:
        th = 2.0 * np.pi * float(rng.uniform(-hue, hue))
        c, s_ = np.cos(th), np.sin(th)
        R = _YIQ_INV @ np.array([[1.0, 0.0, 0.0], [0.0, c, -s_], [0.0, s_, c]]) @ _YIQ
        A, t = R @ A, R @ t
    M = np.concatenate([A, (255.0 * t)[:, None]], axis=1)
    return cv2.transform(np.ascontiguousarray(rgb), M)  # uint8 in, uint8 out (saturating)
