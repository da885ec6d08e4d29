"""Which raw returns a completion keeps (`trainer.model.completion`, docs/completion.md "The keep rule").

A ToF return is wrong to keep in three cases, each a test of `KeepRule` (relative thresholds are fractions of
the return's depth; a pixel's neighbourhood is its 8 neighbours):
- flying pixels: a return with a valid neighbour nearer and one farther by more than `flying_rel` (a pixel
  straddling a depth edge mixes both surfaces' phasors and lands between them);
- isolated returns: fewer than `min_support` neighbours within `support_rel` of its depth (multipath or a lone
  speckle of a dark surface is not a surface). Only on a dense sensor's frame (at least `dense_coverage` of the
  pixels return): every point of a sparse input (LiDAR rings, SfM, random points) is alone by design;
- returns that disagree with the model's shape (`model_rel`, needs the model's depth): the log offset
  log(raw / model) of a return differs from the robust mean offset of the kept returns in its
  `model_window` x `model_window` window by more than `model_rel`. The mixed pixel at the edge of a black
  package over a bright floor is the case this is for: the phasor sum is weighted by amplitude, so a dim top
  and a bright floor read the floor's range (not between the two, where the flying test would see it), and the
  package's outline in the raw depth is eroded by a pixel that reads the floor. `model_side="far"` drops only
  returns that read farther than the model says (mixing with a brighter background and multipath both
  lengthen the range); "both" drops either way. Only returns within `model_near_hole` pixels of a pixel
  without a return are tested: the dim surfaces that mix with a brighter background are the ones whose
  amplitude falls below the camera's threshold and leaves holes, and a return amid returns was measured at a
  good amplitude. Where the model is wrong (a 224-pixel model's blurred step next to a lower package's top)
  the test would drop right returns; next to a hole only, it leaves exact depth with holes (the paper's Hole
  pattern) as it is (docs/completion.md, "The model test next to holes only"). Like the isolation test, only on
  a dense sensor's frame: a sparse input's points (a LiDAR ring's neighbours, SfM) each carry their own noise,
  and none is a mixed pixel.
  With `noise_rel` too, every return of a window whose inlying offsets spread (root mean square about their
  mean) by more than `noise_rel` is dropped: a ToF's range noise grows as 1 / amplitude (docs/tof.md), so a
  dark surface's returns scatter, and a model whose shape is right there is the better estimate of it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

MODEL_SIDES = ("far", "both")


@dataclass(frozen=True)
class KeepRule:
    """Which raw returns the completion keeps (module docstring)."""

    flying_rel: float = 0.03  # a flying pixel is farther than this from a nearer and a farther neighbour
    support_rel: float = 0.02  # a neighbour supports a return when it is within this of its depth
    min_support: int = 2  # returns with fewer supporting neighbours are dropped as isolated
    dense_coverage: float = 0.3  # ... when at least this share of the frame returns (a sparse sensor's are all lone)
    model_rel: float | None = None  # log-offset disagreement with the model that drops a return; None: no test
    model_window: int = 7  # side, in pixels, of the window the local offset is taken over
    model_side: str = "far"  # "far": only returns farther than the model; "both"
    noise_rel: float | None = None  # with model_rel: drop every return of a window whose offsets spread more
    model_near_hole: int | None = 1  # the model test only tests returns this close (pixels) to a hole; None: all

    def __post_init__(self):
        if self.model_side not in MODEL_SIDES:
            raise ValueError(f"model_side must be one of {', '.join(MODEL_SIDES)}, got {self.model_side!r}")
        if self.model_window < 3 or self.model_window % 2 == 0:
            raise ValueError(f"model_window must be an odd number >= 3, got {self.model_window}")
        if self.model_rel is not None and not self.model_rel > 0:
            raise ValueError(f"model_rel must be > 0 or None, got {self.model_rel}")
        if self.noise_rel is not None and not self.noise_rel > 0:
            raise ValueError(f"noise_rel must be > 0 or None, got {self.noise_rel}")
        if self.model_near_hole is not None and not (isinstance(self.model_near_hole, int)
                                                     and self.model_near_hole >= 1):
            raise ValueError(f"model_near_hole must be an integer >= 1 or None, got {self.model_near_hole!r}")

    def mask(self, raw: np.ndarray, model: np.ndarray | None = None) -> np.ndarray:
        """(H, W) bool: the returns of `raw` (> 0) that this rule keeps (`model`: the model's depth, for the
        model-agreement test)."""
        return keep_mask(raw, self, model)


# What `complete_depth`, `trainer predict` and `trainer eval` keep by default: the plain tests and the
# model-agreement test at 3 %, far side, on returns next to a hole (chosen on separate renders,
# docs/completion.md "The default rule" and "The model test next to holes only").
DEFAULT_RULE = KeepRule(model_rel=0.03, model_side="far")


def keep_mask(raw: np.ndarray, rule: KeepRule | None = DEFAULT_RULE, model: np.ndarray | None = None) -> np.ndarray:
    """(H, W) bool of the raw returns kept by `rule` (None keeps every return, raw > 0). The model-agreement
    test runs when the rule has `model_rel`, `model` (metric depth, metres, > 0) is given and the frame is dense."""
    import cv2

    raw = np.ascontiguousarray(raw, np.float32)
    valid = raw > 0
    if rule is None or not valid.any():
        return valid
    box = np.ones((3, 3), np.uint8)
    # Nearest and farthest valid 3x3 neighbour (the pixel itself never passes the strict tests below).
    nmin = cv2.erode(np.where(valid, raw, np.float32(np.inf)), box, borderType=cv2.BORDER_REPLICATE)
    nmax = cv2.dilate(raw, box, borderType=cv2.BORDER_REPLICATE)
    flying = (nmin < raw * (1.0 - rule.flying_rel)) & (nmax > raw * (1.0 + rule.flying_rel))
    keep = valid & ~flying
    if valid.mean() < rule.dense_coverage:
        return keep
    keep &= _supported(raw, rule)
    if rule.model_rel is not None and model is not None:
        bad = disagrees_with_model(raw, keep, model, rule)
        if rule.model_near_hole is not None:
            side = 2 * rule.model_near_hole + 1
            bad &= cv2.dilate((~valid).view(np.uint8), np.ones((side, side), np.uint8),
                              borderType=cv2.BORDER_CONSTANT, borderValue=0) > 0
        keep &= ~bad
    return keep


def _supported(raw: np.ndarray, rule: KeepRule) -> np.ndarray:
    import cv2

    pad = cv2.copyMakeBorder(raw, 1, 1, 1, 1, cv2.BORDER_CONSTANT, value=0)
    h, w = raw.shape
    sup = (rule.support_rel * raw).astype(np.float32)
    support = np.zeros(raw.shape, np.uint16)  # 255 per supporting neighbour (OpenCV's compare gives 0 / 255)
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            if dy or dx:
                # an empty neighbour (0) is |0 - z| = z > sup away, so it never supports
                near = cv2.compare(cv2.absdiff(pad[1 + dy:1 + dy + h, 1 + dx:1 + dx + w], raw), sup, cv2.CMP_LE)
                cv2.add(support, near, dst=support, dtype=cv2.CV_16U)
    return support >= 255 * rule.min_support


def disagrees_with_model(raw: np.ndarray, kept: np.ndarray, model: np.ndarray, rule: KeepRule) -> np.ndarray:
    """(H, W) bool: the `kept` returns whose log offset log(raw / model) is more than `rule.model_rel` from the
    robust local offset (farther only, for model_side "far"). The local offset is a trimmed window mean: the
    mean and spread of the kept offsets in the window, then the mean of those within max(2 sigma, model_rel)
    of it, so a minority of outliers (the eroded ring at a package's edge) does not pull it."""
    import cv2

    model = np.asarray(model, np.float32)
    raw = np.asarray(raw, np.float32)
    kept = np.asarray(kept, bool)
    if model.shape != raw.shape:
        raise ValueError(f"model and raw must be one (H, W) size, got {model.shape} and {raw.shape}")
    # OpenCV's elementwise ops on float32 (one channel, so a float is a scalar): this function in half numpy's
    # time at 640x480
    k = kept.view(np.uint8).astype(np.float32)
    tiny = np.float32(1e-12)
    off = cv2.multiply(cv2.subtract(cv2.log(np.maximum(raw, tiny)), cv2.log(np.maximum(model, tiny))), k)
    size = (rule.model_window, rule.model_window)

    def wsum(a):
        return cv2.boxFilter(a, -1, size, normalize=False, borderType=cv2.BORDER_CONSTANT)

    n = cv2.max(wsum(k), 1.0)
    mu = cv2.divide(wsum(off), n)
    var = cv2.subtract(cv2.divide(wsum(cv2.multiply(off, off)), n), cv2.multiply(mu, mu))
    sd = cv2.sqrt(cv2.max(var, 0.0))
    inl = (kept & (cv2.absdiff(off, mu) <= cv2.max(cv2.add(sd, sd), float(rule.model_rel)))).view(np.uint8)
    inl = inl.astype(np.float32)
    n2 = wsum(inl)
    mu2 = np.where(n2 > 0, cv2.divide(wsum(cv2.multiply(off, inl)), cv2.max(n2, 1.0)), mu)
    d = cv2.subtract(off, mu2)
    bad = d > rule.model_rel if rule.model_side == "far" else np.abs(d) > rule.model_rel
    if rule.noise_rel is not None:
        spread = np.sqrt(wsum(inl * d * d) / np.maximum(n2, 1.0))
        bad |= (n2 > 0) & (spread > rule.noise_rel)
    return kept & bad
