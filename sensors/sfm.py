"""SfM / VIO-like sparse points: depth at image keypoints (the paper's "Sparse-SfM" pattern).

Visual(-inertial) odometry and SfM triangulate points where the image has trackable corners, so
their sparse depth clusters on texture and edges and is absent on blank walls. The model detects
keypoints on the rendered RGB with OpenCV (ORB, SIFT or FAST), keeps those on valid depth, and
takes the `n_points` strongest (highest detector response; `selection: random` draws them
uniformly instead). VOID's XIVO points come at 1500 / 500 / 150 per 640x480 frame (docs/sensors.md §5);
OMNI-DC and PriorDA fall back to random points when fewer than 20 keypoints are found (1000 and
2000 respectively); `fallback_points` sets that count here (0 = no fallback).
Optional triangulation error: multiplicative log-normal noise exp(N(0, noise_rel)) on each
point's depth (depth uncertainty of a triangulated point grows with its depth).
Extras: "keypoints" (N, 2) float32 (x, y) pixel coordinates of the kept points (pixel-centre
convention: pixel (c, r) spans [c, c+1)), "fallback" bool scalar.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from sensors.base import ModelSpec, RawDepth, finalize_depth, input_depth
from sensors.params import require
from sensors.random_sparse import sample_valid

DETECTORS = ("orb", "sift", "fast")


@dataclass(frozen=True)
class SfmParams:
    detector: str = "orb"
    n_points: int = 500
    selection: str = "strongest"
    noise_rel: float = 0.0
    fallback_points: int = 1000
    min_keypoints: int = 20
    fast_threshold: int = 20

    def __post_init__(self):
        require(self.detector in DETECTORS, "detector", f"must be one of {', '.join(DETECTORS)}, got {self.detector!r}")
        require(self.n_points >= 1, "n_points", f"must be >= 1, got {self.n_points}")
        require(self.selection in ("strongest", "random"), "selection", "must be 'strongest' or 'random'")
        require(self.noise_rel >= 0, "noise_rel", f"must be >= 0, got {self.noise_rel}")
        require(self.fallback_points >= 0, "fallback_points", "must be >= 0")
        require(self.min_keypoints >= 0, "min_keypoints", "must be >= 0")
        require(0 < self.fast_threshold < 256, "fast_threshold", "must be in (0, 256)")


def detect(gray: np.ndarray, p: SfmParams) -> tuple[np.ndarray, np.ndarray]:
    """Keypoints as ((K, 2) float32 x, y, (K,) float32 response)."""
    if p.detector == "orb":
        det = cv2.ORB_create(nfeatures=max(4 * p.n_points, 500))
    elif p.detector == "sift":
        det = cv2.SIFT_create(nfeatures=max(4 * p.n_points, 500))
    else:
        det = cv2.FastFeatureDetector_create(threshold=p.fast_threshold, nonmaxSuppression=True)
    kps = det.detect(gray, None)
    if not kps:
        return np.zeros((0, 2), np.float32), np.zeros(0, np.float32)
    xy = np.array([k.pt for k in kps], np.float32)
    resp = np.array([k.response for k in kps], np.float32)
    return xy, resp


def simulate_sfm(frame, p: SfmParams, rng: np.random.Generator, depth: np.ndarray | None = None) -> RawDepth:
    d = input_depth(frame, depth)
    h, w = d.shape
    gray = cv2.cvtColor(np.ascontiguousarray(frame.rgb), cv2.COLOR_RGB2GRAY)
    xy, resp = detect(gray, p)
    # OpenCV keypoint coordinates have pixel centres at integers, so pixel = round(pt)
    col = np.clip(np.rint(xy[:, 0]).astype(np.int64), 0, w - 1)
    row = np.clip(np.rint(xy[:, 1]).astype(np.int64), 0, h - 1)
    pix = row * w + col
    ok = d.ravel()[pix] > 0
    pix, resp = pix[ok], resp[ok]
    # one point per pixel: keep the strongest response
    order = np.lexsort((-resp, pix))
    first = np.ones(len(order), bool)
    first[1:] = pix[order][1:] != pix[order][:-1]
    pix, resp = pix[order][first], resp[order][first]
    fallback = len(pix) < p.min_keypoints and p.fallback_points > 0
    if fallback:
        pix = sample_valid(d, p.fallback_points, rng)
    elif len(pix) > p.n_points:
        if p.selection == "strongest":
            pix = pix[np.argsort(-resp, kind="stable")[: p.n_points]]
        else:
            pix = rng.choice(pix, size=p.n_points, replace=False)
    vals = d.ravel()[pix]
    if p.noise_rel > 0:
        vals = vals * np.exp(p.noise_rel * rng.standard_normal(len(vals))).astype(np.float32)
    out = np.zeros(d.shape, np.float32)
    out.ravel()[pix] = vals
    kp = np.stack([pix % w + 0.5, pix // w + 0.5], axis=1).astype(np.float32)
    return RawDepth(finalize_depth(out), {"keypoints": kp, "fallback": np.array(fallback)})


MODEL = ModelSpec(SfmParams, simulate_sfm, False)
