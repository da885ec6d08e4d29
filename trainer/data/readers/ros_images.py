"""Decoding of the ROS messages a depth camera records: `sensor_msgs` Image, CompressedImage, CameraInfo.

`rosbags` deserializes a message into plain fields and has no image helpers, so this module turns
those fields into this project's arrays (docs/rosbag.md):

    colour  Image rgb8 / bgr8 / rgba8 / bgra8, mono8 (grey, repeated into three channels);
            CompressedImage JPEG / PNG ("jpeg", "png", "rgb8; jpeg compressed bgr8", ...)
            -> (H, W, 3) uint8 RGB
    depth   Image 16UC1 (millimetres, the ROS convention, REP 118) or 32FC1 (metres; NaN / inf = no
            return); CompressedImage "16UC1; png compressed", and compressed_depth_image_transport's
            "compressedDepth" PNG: a 12-byte header (int32 format, float32 depthQuantA, depthQuantB,
            little-endian) then a 16-bit PNG holding millimetres (16UC1) or quantised inverse depth
            (32FC1: z = A / (q - B), q = 0 no return); its RVL variant is refused
            -> (H, W) float32 planar z in metres, 0 = no measurement
    camera  CameraInfo K, D, distortion_model, width, height -> `Camera` (K in this project's
            pixel-centre convention: OpenCV's cx, cy + 0.5, as `folder.parse_K`)

Header stamps are read from the serialized bytes without deserializing the image (`header_stamp`):
every message here starts with std_msgs/Header, CDR (ROS 2) as int32 sec + uint32 nanosec after the
4-byte encapsulation header, ROS 1 as uint32 seq, uint32 secs, uint32 nsecs.

Errors are `MessageError` with the problem alone; the reader adds the bag and the topic.
"""

from __future__ import annotations

import io
import struct
from dataclasses import dataclass

import numpy as np

COLOUR_CHANNELS = {"rgb8": (3, False), "bgr8": (3, True), "rgba8": (4, False), "bgra8": (4, True)}
MONO = "mono8"
DEPTH_METRES_PER_UNIT = {"16UC1": 1e-3, "32FC1": 1.0}
IMAGE = "sensor_msgs/msg/Image"
COMPRESSED = "sensor_msgs/msg/CompressedImage"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
COMPRESSED_DEPTH_HEADER = 12  # int32 format + float32 depthParam[2]
DISTORTION_MODELS = ("plumb_bob", "rational_polynomial")
KNOWN = ("rgb8, bgr8, rgba8, bgra8, mono8, 16UC1 (mm), 32FC1 (m); CompressedImage jpeg / png and "
         "'compressedDepth png'")


class MessageError(ValueError):
    """A message this module cannot decode (the text names the problem, not the bag or topic)."""


def header_stamp(raw: bytes | memoryview, ros2: bool) -> int:
    """The std_msgs/Header stamp (ns since the epoch) at the start of a serialized message."""
    b = bytes(raw[:12])
    if len(b) < 12:
        raise MessageError(f"message of {len(raw)} bytes is too short to hold a header")
    if ros2:
        endian = "<" if b[1] == 1 else ">"  # CDR encapsulation: 0x0001 little-endian, 0x0000 big-endian
        sec, nsec = struct.unpack(endian + "iI", b[4:12])
    else:
        sec, nsec = struct.unpack("<II", b[4:12])
    return int(sec) * 1_000_000_000 + int(nsec)


def message_stamp(msg) -> int:
    st = msg.header.stamp
    return int(st.sec) * 1_000_000_000 + int(st.nanosec)


def _format_parts(fmt: str) -> tuple[str, str]:
    """CompressedImage.format -> (encoding before ';' or '', the rest), e.g. "16UC1; compressedDepth png"."""
    enc, sep, rest = fmt.partition(";")
    return (enc.strip(), rest.strip()) if sep else ("", fmt.strip())


def image_kind(msgtype: str, msg) -> tuple[str, str]:
    """("colour" | "mono" | "depth", encoding label) of an image message, from its encoding or format
    string alone (no pixel decoding); MessageError for an encoding this module does not decode."""
    if msgtype == IMAGE:
        enc = msg.encoding
        if enc in COLOUR_CHANNELS:
            return "colour", enc
        if enc == MONO:
            return "mono", enc
        if enc in DEPTH_METRES_PER_UNIT:
            return "depth", enc
        raise MessageError(f"unknown encoding {enc!r} (known: {KNOWN})")
    if msgtype != COMPRESSED:
        raise MessageError(f"{msgtype} is not an image message")
    enc, rest = _format_parts(msg.format)
    low = rest.lower()
    if "compresseddepth" in low:
        codec = low.split("compresseddepth", 1)[1].strip() or "png"  # bare "compressedDepth" is PNG (older plugin)
        if codec != "png" or enc not in DEPTH_METRES_PER_UNIT:
            raise MessageError(f"unknown encoding {msg.format!r} (known: {KNOWN})")
        return "depth", f"{enc} compressedDepth png"
    if enc == "16UC1" and "png" in low:
        return "depth", "16UC1 png"
    if enc == MONO:
        return "mono", f"mono8 {low.split()[0] if low else 'compressed'}"
    if enc in ("", *COLOUR_CHANNELS) and ("jpeg" in low or "jpg" in low or "png" in low):
        return "colour", f"{enc or 'colour'} {'png' if 'png' in low else 'jpeg'}"
    raise MessageError(f"unknown encoding {msg.format!r} (known: {KNOWN})")


def _image_rows(msg, bytes_per_pixel: int) -> np.ndarray:
    """The pixel bytes of an Image as (H, W * bytes_per_pixel) uint8, row padding (`step`) removed."""
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    data = np.frombuffer(memoryview(msg.data), np.uint8) if not isinstance(msg.data, np.ndarray) else msg.data
    if h <= 0 or w <= 0:
        raise MessageError(f"image is {w}x{h}")
    if step < w * bytes_per_pixel or data.size < step * h:
        raise MessageError(f"{msg.encoding} {w}x{h} needs {step} x {h} bytes (step >= {w * bytes_per_pixel}), "
                           f"the message holds {data.size}")
    return data[: step * h].reshape(h, step)[:, : w * bytes_per_pixel]


def _colour_from_image(msg) -> np.ndarray:
    enc = msg.encoding
    if enc == MONO:
        g = _image_rows(msg, 1)
        return np.repeat(g[:, :, None], 3, axis=2)
    ch, bgr = COLOUR_CHANNELS[enc]
    a = _image_rows(msg, ch).reshape(int(msg.height), int(msg.width), ch)[:, :, :3]
    return np.array(a[:, :, ::-1] if bgr else a, np.uint8, order="C")  # a writable copy of the message buffer


def _depth_from_image(msg) -> np.ndarray:
    enc = msg.encoding
    size = 2 if enc == "16UC1" else 4
    rows = np.ascontiguousarray(_image_rows(msg, size))
    dtype = np.dtype("u2" if size == 2 else "f4").newbyteorder(">" if msg.is_bigendian else "<")
    return _metres(rows.view(dtype).reshape(int(msg.height), int(msg.width)), enc)


def _metres(a: np.ndarray, enc: str) -> np.ndarray:
    """Stored depth -> float32 metres with 0 for no return (NaN, inf, <= 0)."""
    d = a.astype(np.float32) * np.float32(DEPTH_METRES_PER_UNIT[enc])
    return np.where(np.isfinite(d) & (d > 0), d, 0.0).astype(np.float32)


def _decode(data: bytes, what: str) -> np.ndarray:
    """A JPEG / PNG as stored (Pillow: a damaged file raises instead of printing libpng's warnings)."""
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(io.BytesIO(data)) as im:
            if im.mode not in ("L", "RGB", "RGBA", "P", "I;16", "I;16B", "I"):
                im = im.convert("RGB")
            elif im.mode == "P":
                im = im.convert("RGBA")
            return np.asarray(im)
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError, Image.DecompressionBombError) as e:
        raise MessageError(f"{what} is not a readable JPEG / PNG: {e}") from None


def _png16(data: bytes) -> np.ndarray:
    img = _decode(data, "depth PNG")
    if img.ndim != 2 or img.dtype.itemsize != 2:
        raise MessageError(f"depth PNG must be single-channel 16-bit, got {img.dtype} {img.shape}")
    return img.astype(np.uint16)


def _compressed_depth(enc: str, data: bytes) -> np.ndarray:
    """compressed_depth_image_transport's PNG form (module docstring) -> metres."""
    if data[COMPRESSED_DEPTH_HEADER:COMPRESSED_DEPTH_HEADER + 8] == PNG_SIGNATURE:
        header, png = data[:COMPRESSED_DEPTH_HEADER], data[COMPRESSED_DEPTH_HEADER:]
    elif data[:8] == PNG_SIGNATURE and enc == "16UC1":  # the earliest plugin wrote 16UC1 without a header
        header, png = None, data
    else:
        raise MessageError("compressedDepth data is not a PNG after the 12-byte header")
    q = _png16(png)
    if enc == "16UC1":
        return _metres(q, enc)
    _, quant_a, quant_b = struct.unpack("<iff", header)
    with np.errstate(divide="ignore", invalid="ignore"):
        z = np.float32(quant_a) / (q.astype(np.float32) - np.float32(quant_b))
    return _metres(np.where(q > 0, z, 0.0), "32FC1")


def decode_colour(msgtype: str, msg) -> np.ndarray:
    """(H, W, 3) uint8 RGB of a colour or mono8 image message."""
    kind, _ = image_kind(msgtype, msg)
    if kind == "depth":
        raise MessageError(f"holds depth ({msg.encoding if msgtype == IMAGE else msg.format}), not colour")
    if msgtype == IMAGE:
        return _colour_from_image(msg)
    img = _decode(bytes(msg.data), f"compressed data ({msg.format!r})")
    if img.dtype != np.uint8:
        raise MessageError(f"compressed colour must be 8-bit, got {img.dtype}")
    if img.ndim == 2:
        return np.repeat(img[:, :, None], 3, axis=2)
    return np.array(img[:, :, :3], np.uint8, order="C")


def decode_depth(msgtype: str, msg) -> np.ndarray:
    """(H, W) float32 metres (0 = no return) of a depth image message."""
    kind, _ = image_kind(msgtype, msg)
    if kind != "depth":
        raise MessageError(f"holds {kind} ({msg.encoding if msgtype == IMAGE else msg.format}), not depth")
    if msgtype == IMAGE:
        return _depth_from_image(msg)
    enc, rest = _format_parts(msg.format)
    data = bytes(msg.data)
    if "compresseddepth" in rest.lower():
        return _compressed_depth(enc, data)
    return _metres(_png16(data), "16UC1")


def image_size(msgtype: str, msg) -> tuple[int, int]:
    """(width, height) of an image message (a compressed one is decoded for it)."""
    if msgtype == IMAGE:
        return int(msg.width), int(msg.height)
    kind, _ = image_kind(msgtype, msg)
    a = decode_depth(msgtype, msg) if kind == "depth" else decode_colour(msgtype, msg)
    return a.shape[1], a.shape[0]


@dataclass(frozen=True)
class Camera:
    """One camera of the bag, from its CameraInfo.

    K: 3x3 in this project's convention (pixel (0, 0)'s centre at (0.5, 0.5): CameraInfo's cx, cy + 0.5);
    coeffs: OpenCV's Brown-Conrady (k1, k2, p1, p2[, k3[, k4, k5, k6]]) padded to 8, or () for none;
    rectified: the image topic is rectified (image_rect*), so K is P's left 3x3 and coeffs are ().
    """

    info_topic: str
    frame_id: str
    width: int
    height: int
    K: np.ndarray
    coeffs: tuple
    model: str
    rectified: bool
    msg: object  # the recorded CameraInfo, written back beside the completed depth

    @property
    def K_opencv(self) -> np.ndarray:
        K = self.K.copy()
        K[0, 2] -= 0.5
        K[1, 2] -= 0.5
        return K

    def describe(self) -> str:
        if self.rectified:
            return "rectified (K from P)"
        return f"{self.model} undistorted" if self.coeffs else "no distortion"


def info_field(msg, lower: str):
    """CameraInfo's matrices are k, d, r, p in ROS 2 and K, D, R, P in ROS 1."""
    return getattr(msg, lower) if hasattr(msg, lower) else getattr(msg, lower.upper())


def camera_from_info(msg, info_topic: str, rectified: bool) -> Camera:
    """A `Camera` from a CameraInfo message; MessageError for an uncalibrated K or an unknown lens model."""
    from scenes.distortion import check_distortion, k_from_opencv

    K = np.asarray(info_field(msg, "k"), np.float64).reshape(3, 3)
    P = np.asarray(info_field(msg, "p"), np.float64).reshape(3, 4)
    D = [float(v) for v in info_field(msg, "d")]
    model = str(msg.distortion_model or "")
    if rectified and P[0, 0] > 0 and P[1, 1] > 0:
        K = P[:, :3].copy()
    if not np.isfinite(K).all() or K[0, 0] <= 0 or K[1, 1] <= 0 or not np.allclose(K[2], [0, 0, 1]):
        raise MessageError(f"K {K.ravel().tolist()} is not a camera matrix (fx, fy > 0, last row 0 0 1): "
                           "record a calibrated camera")
    coeffs: tuple = ()
    if not rectified and any(D):
        if model not in DISTORTION_MODELS:
            raise MessageError(f"distortion model {model!r} is not supported: OpenCV's Brown-Conrady with 4, 5 or "
                               f"8 coefficients ({', '.join(DISTORTION_MODELS)}) only")
        try:
            coeffs = check_distortion(D, "D")
        except ValueError as e:
            raise MessageError(str(e)) from None
    return Camera(info_topic, msg.header.frame_id.lstrip("/"), int(msg.width), int(msg.height), k_from_opencv(K),
                  coeffs, model, rectified, msg)


def _fxfycxcy(k: np.ndarray) -> list[float]:
    k = k.reshape(3, 3)
    return [round(float(v), 3) for v in (k[0, 0], k[1, 1], k[0, 2], k[1, 2])]


def calibration_change(cam: Camera, msg, log_time: int, bag_name: str, storage: str) -> str | None:
    """Why a later CameraInfo `msg` of `cam` ends the read (a recalibration, a zoom, a new image size: one
    calibration per camera is used), with where to split the bag; None when it repeats the first."""
    first = cam.msg
    for name in ("k", "d", "p"):
        a, b = (np.asarray(info_field(m, name), np.float64) for m in (first, msg))
        if a.shape == b.shape and np.allclose(a, b, rtol=1e-7, atol=1e-9):
            continue
        stamp = message_stamp(msg)
        what = (f"K (fx, fy, cx, cy) {_fxfycxcy(a)} -> {_fxfycxcy(b)}" if name == "k" and a.size == b.size == 9
                else f"{name.upper()} {np.round(a, 6).tolist()} -> {np.round(b, 6).tolist()}")
        split = (f"rosbag filter {bag_name} before.bag 't.to_nsec() < {log_time}'" if storage == "ros1"
                 else "ros2 bag convert, one output bag per part")
        return (f"{cam.info_topic}: the calibration changes at stamp "
                f"{stamp // 1_000_000_000}.{stamp % 1_000_000_000:09d} (log time {log_time} ns): {what}; "
                f"one CameraInfo per camera is used, so split the bag at that log time into parts of one "
                f"calibration each ({split}) and read each part")
    if (int(msg.width), int(msg.height)) != (int(first.width), int(first.height)):
        return (f"{cam.info_topic}: the image size changes from {first.width}x{first.height} "
                f"to {msg.width}x{msg.height} at log time {log_time} ns; split the bag there")
    return None
