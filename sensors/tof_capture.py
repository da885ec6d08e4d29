"""ToF calibration captures: the `Capture` record and its .npz files, and the fitted preset's YAML.

A capture (.npz) of a flat matte target: `depth` (planar metres, 0 = invalid) or `depth_mm` (uint16),
`amplitude` (the camera's amplitude / IR image), `K` (3x3; this project's pixel-centre convention, or
OpenCV's with `opencv_k`), optional `gt` (planar metres), `distortion` (OpenCV order) and `ambient` (the
ambient level B per pixel in the amplitude's unit: the camera's ambient / grey-value image taken with the
illuminator off, or its documented ambient channel). Errors name the file (CalibrationError).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from scenes import distortion as lens
from scenes.atomic import atomic_write_text
from sensors.errors import CalibrationError
from sensors.params import params_to_dict


@dataclass
class Capture:
    """One frame: depth (H, W) float32 planar metres (0 = invalid), amplitude (H, W) float32,
    K (3, 3) (this project's pixel-centre convention), optional gt (H, W) planar metres, lens
    distortion (OpenCV order) and ambient (H, W) float32, the ambient level B in the amplitude's unit."""

    depth: np.ndarray
    amplitude: np.ndarray
    K: np.ndarray
    gt: np.ndarray | None = None
    distortion: tuple[float, ...] = ()
    name: str = "capture"
    ambient: np.ndarray | None = None


def load_capture(path: str | Path, opencv_k: bool = False) -> Capture:
    """A capture from an .npz with keys depth (planar metres, or depth_mm uint16 millimetres),
    amplitude, K (3x3), optional gt (metres), distortion and ambient (module docstring). Errors name the file."""
    path = Path(path)
    try:
        z = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as e:
        raise CalibrationError(f"{path}: cannot read as .npz: {e}") from None
    keys = set(z.files)
    if "depth" in keys:
        depth = np.asarray(z["depth"], np.float32)
    elif "depth_mm" in keys:
        depth = np.asarray(z["depth_mm"], np.float32) / 1000.0
    else:
        raise CalibrationError(f"{path}: missing key 'depth' (metres) or 'depth_mm'; has {sorted(keys)}")
    for k in ("amplitude", "K"):
        if k not in keys:
            raise CalibrationError(f"{path}: missing key '{k}'; has {sorted(keys)}")
    K = np.asarray(z["K"], np.float64)
    if K.shape != (3, 3) or not (K[0, 0] > 0 and K[1, 1] > 0):
        raise CalibrationError(f"{path}: K must be a 3x3 intrinsics matrix with positive focal lengths, got {K!r}")
    if opencv_k:
        K = lens.k_from_opencv(K)
    try:
        dist = lens.check_distortion(tuple(np.asarray(z["distortion"], np.float64).ravel()) if "distortion" in keys
                                     else (), f"{path}: distortion")
    except ValueError as e:
        raise CalibrationError(str(e)) from None
    gt = np.asarray(z["gt"], np.float32) if "gt" in keys else None
    amp = np.asarray(z["amplitude"], np.float32)
    if depth.ndim != 2 or amp.shape != depth.shape or (gt is not None and gt.shape != depth.shape):
        raise CalibrationError(f"{path}: depth {depth.shape}, amplitude {amp.shape}"
                               + (f", gt {gt.shape}" if gt is not None else "") + " must all be the same (H, W)")
    if not np.all(np.isfinite(depth)) or (depth < 0).any():
        raise CalibrationError(f"{path}: depth must be finite and >= 0 (0 = invalid)")
    amb = np.asarray(z["ambient"], np.float32) if "ambient" in keys else None
    if amb is not None and (amb.shape != depth.shape or not np.all(np.isfinite(amb)) or (amb < 0).any()):
        raise CalibrationError(f"{path}: ambient must be a finite (H, W) image >= 0 like depth {depth.shape}, "
                               f"got {amb.shape}")
    return Capture(depth=depth, amplitude=amp, K=K, gt=gt, distortion=dist, name=str(path), ambient=amb)


def write_preset(path: str | Path, fit, base_name: str) -> None:
    """The fitted preset (a `sensors.tof_calibrate.FitResult`) as configs/sensors-style YAML, written
    atomically (scenes.atomic)."""
    path = Path(path)
    rep = fit.report
    fitted = ", ".join(k for k, v in rep["fitted"].items() if v)
    kept = ", ".join(k for k, v in rep["fitted"].items() if not v)
    desc = (f"Fitted by `sensors calibrate-tof` from {len(rep['captures'])} capture(s) "
            f"({', '.join(sorted(set(rep['truth'])))} as truth), starting from preset {base_name}. Fitted: {fitted}"
            + (f"; kept from the base: {kept}" if kept else "") + ". Amplitudes are in the camera's unit. "
            f"Median |range residual| {rep['residual_median_abs_m'] * 1000:.2f} mm over {rep['valid_pixels']} pixels.")
    params = params_to_dict(fit.params)
    doc = {"description": desc, "model": "tof", "params": params}
    text = yaml.safe_dump(doc, sort_keys=False, width=100)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, text)
