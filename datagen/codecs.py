"""Byte codecs of the shard columns (`datagen.schema` is the column table they serve).

Arrays are raw little-endian bytes (`encode_array` / `decode_array`), the sensor rig JSON of
row-major T_cam_sensor matrices (`encode_rig` / `decode_rig`), LiDAR returns an Nx5 float32 list
(`decode_points`), [0, 1] material maps uint8 with q = round(255 x) (`encode_unit` / `decode_unit`),
and the RGB image QOI (version 3) or PNG (versions 1-2), told apart by the magic bytes
(`encode_rgb` / `decode_rgb`). Imports neither Mitsuba nor torch; `datagen.schema` re-exports every
name here.
"""

from __future__ import annotations

import json

import numpy as np

MATERIAL_SCALE = 255.0  # a `MATERIAL_COLUMNS` map in [0, 1] is stored as q = round(MATERIAL_SCALE x), uint8
POINT_FIELDS = ("x", "y", "z", "intensity", "ring")  # the columns of a `points_<name>` value


def encode_array(a: np.ndarray, dtype: str) -> bytes:
    """Raw little-endian bytes of `a` as `dtype`; ValueError when an integer array does not fit it (a
    silent wrap-around would corrupt labels)."""
    a = np.asarray(a)
    dt = np.dtype(dtype)
    if dt.kind in "iu" and a.dtype != dt and a.size:
        info = np.iinfo(dt)
        lo, hi = a.min(), a.max()
        if not (info.min <= lo and hi <= info.max):  # NaN fails too
            raise ValueError(f"{a.dtype} array with values in [{lo}, {hi}] does not fit {dt.name} "
                             f"[{info.min}, {info.max}]")
    return np.ascontiguousarray(a, dtype=dt).tobytes()


def decode_array(buf: bytes, dtype: str, height: int, width: int, channels: int = 1) -> np.ndarray:
    """Zero-copy (read-only) view of the stored bytes as an (height, width[, channels]) array of
    `dtype`; copied only when the bytes are not aligned to the element size (OpenCV and some numpy
    paths need it). The byte length is checked before any view is made."""
    dt = np.dtype(dtype)
    want = height * width * channels
    if len(buf) != want * dt.itemsize:
        shape = f"{height}x{width}" + (f"x{channels}" if channels > 1 else "")
        raise ValueError(f"array has {len(buf)} bytes, expected {shape} {dt.name} ({want * dt.itemsize} bytes)")
    a = np.frombuffer(buf, dtype=dt)
    if not a.flags.aligned:
        a = a.copy()
    return a.reshape((height, width, channels) if channels > 1 else (height, width))


def encode_rig(rig: dict, T_world_cam: np.ndarray) -> str:
    """{sensor: T_world_sensor} -> the rig_json column: {sensor: row-major T_cam_sensor}."""
    T_cw = np.linalg.inv(np.asarray(T_world_cam, np.float64))
    return json.dumps({k: [float(x) for x in (T_cw @ np.asarray(v, np.float64)).reshape(16)]
                       for k, v in sorted((rig or {}).items())}, separators=(",", ":"))


def decode_rig(text: str | None) -> dict[str, np.ndarray]:
    """The rig_json column -> {sensor: (4, 4) float64 T_cam_sensor}."""
    return {k: np.asarray(v, np.float64).reshape(4, 4) for k, v in json.loads(text or "{}").items()}


def decode_points(buf: bytes) -> np.ndarray:
    """A `points_<name>` column -> (N, 5) float32 [x, y, z, intensity, ring] (LiDAR frame, metres)."""
    a = np.frombuffer(buf, dtype=np.dtype("<f4"))
    if a.size % len(POINT_FIELDS):
        raise ValueError(f"point list has {a.size} floats, not a multiple of {len(POINT_FIELDS)}")
    return a.reshape(-1, len(POINT_FIELDS))


def round_significand(a: np.ndarray, bits: int) -> np.ndarray:
    """float32 `a` rounded to `bits` significant bits (implicit bit included; round half to even), as
    float32: relative error <= 2^-bits, range and zeros unchanged. The dropped low mantissa bits become
    zeros, which BYTE_STREAM_SPLIT puts in byte planes that zstd stores in almost nothing. For finite values
    (inf and NaN are not shard values); `bits` in [1, 24]."""
    if not 1 <= bits <= 24:
        raise ValueError(f"bits must be in [1, 24], got {bits}")
    u = np.ascontiguousarray(a, np.float32).view(np.uint32)
    drop = 24 - bits
    if drop == 0:
        return u.view(np.float32).copy()
    half = np.uint32((1 << (drop - 1)) - 1)
    odd = (u >> np.uint32(drop)) & np.uint32(1)
    out = (u + half + odd) & np.uint32((0xFFFFFFFF << drop) & 0xFFFFFFFF)
    return out.view(np.float32)


def encode_unit(a: np.ndarray) -> bytes:
    """A [0, 1] map (a `MATERIAL_COLUMNS` value) as uint8 bytes, q = round(255 a)."""
    q = np.rint(np.clip(np.asarray(a, np.float32), 0.0, 1.0) * np.float32(MATERIAL_SCALE))
    return q.astype(np.uint8).tobytes()


def unit_from_q(q: np.ndarray) -> np.ndarray:
    """Stored uint8 q of a `MATERIAL_COLUMNS` map -> float32 q / 255 in [0, 1]."""
    return np.asarray(q).astype(np.float32) * np.float32(1.0 / MATERIAL_SCALE)


def decode_unit(buf: bytes, height: int, width: int) -> np.ndarray:
    """A `MATERIAL_COLUMNS` value (bytes) -> (height, width) float32 in [0, 1]."""
    return unit_from_q(decode_array(buf, "|u1", height, width))


def encode_png(rgb: np.ndarray) -> bytes:
    """uint8 sRGB (H, W, 3) -> PNG bytes (lossless, deterministic for a given libpng/zlib)."""
    import cv2

    a = np.ascontiguousarray(rgb)
    if a.dtype != np.uint8 or a.ndim != 3 or a.shape[2] != 3:
        raise ValueError(f"rgb must be uint8 (H, W, 3), got {a.dtype} {a.shape}")
    ok, buf = cv2.imencode(".png", cv2.cvtColor(a, cv2.COLOR_RGB2BGR))
    if not ok:
        raise ValueError("PNG encoding failed")
    return buf.tobytes()


QOI_MAGIC = b"qoif"
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def encode_rgb(rgb: np.ndarray) -> bytes:
    """uint8 sRGB (H, W, 3) -> QOI bytes (lossless, deterministic; the version-3 `rgb` format).

    QOI over PNG: on rendered 640x480-class frames it decodes ~5x faster (2 vs 12-14 ms per frame, the largest
    single cost of the training loader) and encodes ~5x faster, at ~5 % more bytes (docs/shard_codecs.md)."""
    import qoi

    a = np.ascontiguousarray(rgb)
    if a.dtype != np.uint8 or a.ndim != 3 or a.shape[2] != 3:
        raise ValueError(f"rgb must be uint8 (H, W, 3), got {a.dtype} {a.shape}")
    return qoi.encode(a, qoi.QOIColorSpace.SRGB)


def rgb_size(buf) -> tuple[int, int] | None:
    """(width, height) from a QOI or PNG header, without decoding; None when it is neither."""
    import struct

    b = bytes(buf[:24]) if isinstance(buf, bytes | bytearray | memoryview | np.ndarray) else b""
    if len(b) >= 14 and b[:4] == QOI_MAGIC:
        return struct.unpack(">II", b[4:12])
    if len(b) >= 24 and b[:8] == PNG_MAGIC and b[12:16] == b"IHDR":
        return struct.unpack(">II", b[16:24])
    return None


def decode_rgb(buf) -> np.ndarray:
    """QOI (version 3) or PNG (versions 1-2) bytes -> uint8 sRGB (H, W, 3), told apart by the magic bytes;
    ValueError when the bytes are neither a 3-channel QOI nor an 8-bit 3-channel PNG."""
    head = bytes(buf[:4])
    if head == QOI_MAGIC:
        import qoi

        try:
            img = qoi.decode(buf if isinstance(buf, bytes | bytearray | memoryview) else memoryview(buf))
        except (RuntimeError, ValueError) as e:
            raise ValueError(f"rgb bytes are not a valid QOI image: {e}") from None
        if img.ndim != 3 or img.shape[2] != 3:
            raise ValueError(f"rgb QOI image has {img.shape[2] if img.ndim == 3 else 1} channels, expected 3")
        return img
    return decode_png(bytes(buf))


def decode_png(buf: bytes) -> np.ndarray:
    """PNG bytes -> uint8 sRGB (H, W, 3); ValueError when the bytes are not a colour PNG."""
    import cv2

    img = cv2.imdecode(np.frombuffer(buf, np.uint8), cv2.IMREAD_UNCHANGED)
    if img is None or img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3:
        raise ValueError("rgb bytes are not an 8-bit 3-channel PNG")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
