"""Completion that keeps what the sensor measured: raw depth where the sensor returned, the model's
shape in the holes, aligned to the measurements around each hole (issue 32 sec. 1, docs/completion.md).

    from trainer.model.completion import complete_depth
    dense = complete_depth(model_depth, raw_depth)            # metres, (H, W) float32

Inputs are planar depth in metres on one (H, W) grid, 0 = no measurement: `model` is the model's output
(Any2Full's `pred`, the ONNX graph's `pred`, any metric depth map; or, with `model_kind="disparity"`, a
relative disparity that is first fitted to the kept raw points by one least-squares scale and shift, as the
paper does), `raw` the sensor's depth. The output:
- equals `raw` bit for bit on every pixel the keep rule (`KeepRule`) keeps;
- in the holes (no return, or a return the rule drops) is the model's depth plus an offset field that is
  harmonic inside the hole (with the default method, for weights that fall across the model's own depth
  steps) and equals raw - model on the kept pixels around it. The offset is smooth, so
  what the model says changes inside a hole (a package edge against the floor) survives unchanged, and it
  meets the measurement at the hole's edge, so no seam is left there. Solving Laplace's equation for the
  offset is the same as a Poisson (gradient-domain) fill of the model's depth with the raw depth as the
  boundary value (Perez et al. 2003).

Methods (`method`):
- "poisson_edge" (default): the offset above in log depth, i.e. a smooth local *scale* of the model's
  depth (a model off by 3 % near a hole stays off by 3 % across it, and the fill never turns negative),
  with edge-aware weights: the offset diffuses weakly across the model's own depth steps (weight
  1 / (1 + (|dlog z| / EDGE_REL)^2) between 4-neighbours), so a package top takes its offset from the
  returns on its own face (tape, labels) before the floor's. EDGE_REL = 0.2 % per pixel: at 2.5 m and
  ~4 mm a pixel, a surface slanted ~50 deg to the ray, or any depth step, halves the coupling.
- "poisson": the same without the weights (every neighbour pair couples with weight 1).
- "poisson_depth": "poisson" with the offset in metres (additive).
- "local_ls": one least-squares scale and shift in disparity per hole (8-connected component), fitted on
  the kept returns within `RING_PX` of it; not continuous at the hole's edge (measured for comparison).
- "global": the paper's output, the model's depth as it is (one global least-squares fit), kept pixels
  not written back; `complete_depth(..., method="global")` returns `model` unchanged.

The harmonic offset is solved by a cascadic multigrid over an image pyramid (coarsest grid solved to
convergence, then Jacobi sweeps per finer level, started from the bilinear upsampling of the coarser
solution), in float32 numpy and OpenCV: about 25-45 ms per 640x480 frame on one core with the keep rule
(`python bench/completion.py --synthetic`), independent of the hole area,
never a solve over the whole image as one system.

The keep rule (`trainer.model.keep_rule.KeepRule`, on by default, `keep=None` keeps every return) drops the
returns that are wrong to keep (flying pixels, isolated returns, and with `model_rel` returns that disagree
with the model's shape) and fills them like holes.
"""

from __future__ import annotations

import numpy as np

from trainer.model.keep_rule import DEFAULT_RULE, KeepRule, keep_mask

__all__ = ["DEFAULT_RULE", "KeepRule", "complete_depth", "harmonic_fill", "keep_mask"]

METHODS = ("poisson", "poisson_depth", "poisson_edge", "local_ls", "global")
DEFAULT_METHOD = "poisson_edge"  # chosen on two separate renders (docs/completion.md, "The edge-aware fill")
EDGE_REL = 0.002  # poisson_edge: a 0.2 % log-depth step between neighbours halves their coupling (weight 1/2)
EDGE_FLOOR = 1e-3  # ... and the weight never drops below this, so every hole stays coupled to some return
RING_PX = 5  # local_ls: returns within this many pixels of a hole fit its scale and shift
COARSEST = 32  # the multigrid's coarsest grid has at most this many pixels on its short side
SWEEPS = 12  # Jacobi sweeps per level above the coarsest; the finest gets twice as many
COARSE_SWEEPS = 300  # sweeps on the coarsest grid (<= 32 x 43 pixels: converged)


def complete_depth(model: np.ndarray, raw: np.ndarray, method: str = DEFAULT_METHOD,
                   keep: KeepRule | None = DEFAULT_RULE, model_kind: str = "depth",
                   min_depth: float = 1e-6, max_depth: float = 1e3) -> np.ndarray:
    """Dense metric depth (H, W) float32, metres: `raw` where `keep` keeps it, the model's shape aligned to
    the kept returns elsewhere (module docstring).

    model: (H, W) the model's metric depth (metres, > 0), or its relative disparity with
    model_kind="disparity" (aligned to the kept returns by one least-squares scale and shift first).
    raw: (H, W) the sensor's depth in metres, 0 = no return. keep: a `KeepRule`, or None to keep every
    return. The fill is clamped to [min_depth, max_depth]; kept returns are copied as they are."""
    if method not in METHODS:
        raise ValueError(f"method must be one of {', '.join(METHODS)}, got {method!r}")
    if model_kind not in ("depth", "disparity"):
        raise ValueError(f"model_kind must be 'depth' or 'disparity', got {model_kind!r}")
    model = np.asarray(model, np.float32)
    raw = np.asarray(raw, np.float32)
    if model.ndim != 2 or model.shape != raw.shape:
        raise ValueError(f"model and raw must be two (H, W) maps of one size, got {model.shape} and {raw.shape}")
    if not (np.isfinite(model).all() and np.isfinite(raw).all()):
        raise ValueError("model and raw depth must be finite (0 = no measurement)")
    if method == "global" and model_kind == "depth":
        return model.copy()
    if model_kind == "disparity":  # aligned on the returns the rule keeps without the model, then tested on it
        model = _align_disparity(model, raw, keep_mask(raw, keep), min_depth, max_depth)
    clipped = np.clip(model, min_depth, max_depth)  # the keep rule's model test and the fill both take it
    kept = keep_mask(raw, keep, clipped)
    if method == "global" or not kept.any():
        return model.copy()
    model = clipped
    if method == "local_ls":
        out = _local_ls(model, raw, kept, min_depth, max_depth)
    else:
        import cv2

        log = method != "poisson_depth"
        # OpenCV's log and exp: float32 to an ulp, 5x numpy's speed at 640x480 (both inputs are > 0 here)
        m = cv2.log(model) if log else model
        r = cv2.log(np.where(kept, raw, np.float32(1.0))) if log else raw
        wx = wy = None
        if method == "poisson_edge":
            lm = m if log else cv2.log(model)
            wx = _edge_weight(np.abs(np.diff(lm, axis=1)))
            wy = _edge_weight(np.abs(np.diff(lm, axis=0)))
        offset = harmonic_fill(np.where(kept, r - m, 0.0).astype(np.float32), kept, wx, wy)
        out = cv2.exp(m + offset) if log else m + offset
        out = np.clip(out, min_depth, max_depth)
    out = out.astype(np.float32)
    out[kept] = raw[kept]
    return out


def _edge_weight(step: np.ndarray) -> np.ndarray:
    return np.maximum(1.0 / (1.0 + (step / EDGE_REL) ** 2), EDGE_FLOOR).astype(np.float32)


def _align_disparity(disp: np.ndarray, raw: np.ndarray, kept: np.ndarray, min_depth: float,
                     max_depth: float) -> np.ndarray:
    """Relative disparity -> metric depth by one least-squares (s, b) on the kept returns (the paper's fit,
    float64 normal equations as `trainer.model.alignment`'s "fixed" solver)."""
    if not kept.any():
        raise ValueError("raw depth has no return the keep rule keeps: nothing to align the disparity to")
    a = disp[kept].astype(np.float64)
    t = 1.0 / raw[kept].astype(np.float64)
    var = float(((a - a.mean()) ** 2).sum())
    if a.size >= 2 and var > 1e-12 * max(float((a * a).sum()), 1e-300):
        s = float(((a - a.mean()) * (t - t.mean())).sum() / var)
        b = float(t.mean() - s * a.mean())
    else:
        s, b = 0.0, float(t.mean())
    d = s * disp.astype(np.float64) + b
    return np.clip(1.0 / np.maximum(d, 1.0 / max_depth), min_depth, max_depth).astype(np.float32)


def _local_ls(model: np.ndarray, raw: np.ndarray, kept: np.ndarray, min_depth: float,
              max_depth: float) -> np.ndarray:
    """Per hole (8-connected component of ~kept), one (s, b) in disparity fitted on the kept returns within
    RING_PX of it (each return counts for its nearest hole); shift-only (s = 1) when the ring has under 3
    returns or no spread, or the fitted scale leaves [0.5, 2]; holes with no return near them keep the model."""
    import cv2

    holes = ~kept
    n_lab, lab = cv2.connectedComponents(holes.astype(np.uint8), connectivity=8)
    # For every kept pixel: its distance to, and the label of, the nearest hole pixel.
    dist, near = cv2.distanceTransformWithLabels(kept.astype(np.uint8), cv2.DIST_L2, 3,
                                                 labelType=cv2.DIST_LABEL_PIXEL)
    ys, xs = np.nonzero(holes)
    pix_lab = np.zeros(int(near.max()) + 1, np.int32)  # distance-transform label -> hole component
    pix_lab[near[ys, xs]] = lab[ys, xs]
    ring = kept & (dist <= RING_PX)
    comp = pix_lab[near[ring]]
    a = 1.0 / model[ring].astype(np.float64)
    t = 1.0 / raw[ring].astype(np.float64)
    cnt = np.bincount(comp, minlength=n_lab).astype(np.float64)
    sa, st = np.bincount(comp, a, n_lab), np.bincount(comp, t, n_lab)
    saa, sat = np.bincount(comp, a * a, n_lab), np.bincount(comp, a * t, n_lab)
    n = np.maximum(cnt, 1.0)
    ma, mt = sa / n, st / n
    var = saa - n * ma * ma
    cov = sat - n * ma * mt
    spread = (cnt >= 3) & (var > 1e-9 * np.maximum(saa, 1e-300))
    s = np.where(spread, cov / np.where(spread, var, 1.0), 1.0)
    bad = ~spread | (s < 0.5) | (s > 2.0)
    s = np.where(bad, 1.0, s)
    b = np.where(cnt > 0, mt - s * ma, 0.0)
    disp = 1.0 / model.astype(np.float64)
    fitted = s[lab] * disp + b[lab]
    out = 1.0 / np.maximum(fitted, 1.0 / max_depth)
    return np.clip(np.where(holes, out, model), min_depth, max_depth).astype(np.float32)


# ---- the harmonic fill -------------------------------------------------------------------------------------
def harmonic_fill(values: np.ndarray, known: np.ndarray, wx: np.ndarray | None = None,
                  wy: np.ndarray | None = None) -> np.ndarray:
    """u (H, W) float32 with u = values on `known` and, on the other pixels, sum_j w_ij (u_j - u_i) = 0 over
    the 4-neighbours j inside the image (a zero-flux image border): Laplace's equation with the known
    pixels as its boundary. wx (H, W-1) / wy (H-1, W) weight the horizontal / vertical neighbour pairs
    (None: all 1). No known pixel: all zero. Cascadic multigrid (module docstring)."""
    values = np.asarray(values, np.float32)
    known = np.asarray(known, bool)
    if not known.any():
        return np.zeros_like(values)
    h, w = values.shape
    uniform = wx is None and wy is None
    if wx is None:
        wx = np.ones((h, w - 1), np.float32)
    if wy is None:
        wy = np.ones((h - 1, w), np.float32)
    levels = [(values * known, known.astype(np.float32), wx, wy)]
    while min(levels[-1][0].shape) > COARSEST:
        levels.append(_restrict(*levels[-1]))
    u = None
    for depth, (val, kn, lx, ly) in enumerate(reversed(levels)):
        kb = kn > 0
        if u is None:
            # The coarsest grid starts from the mean known value, then relaxes to convergence.
            u = np.where(kb, val, val[kb].mean() if kb.any() else 0.0).astype(np.float32)
            sweeps = COARSE_SWEEPS
        else:
            u = _prolong(u, val.shape)
            u[kb] = val[kb]
            sweeps = SWEEPS * (2 if depth == len(levels) - 1 else 1)
        u = _jacobi(u, val, kb, lx, ly, sweeps, uniform)
    return u


def _restrict(val, kn, wx, wy):
    """One pyramid level up: 2x2 blocks (an odd last row / column padded by an edge copy). A coarse pixel is
    known when any of its fine pixels is, with their mean value; a coarse edge's weight is the mean of the
    two fine pair weights crossing it."""
    import cv2

    h, w = val.shape
    ph, pw = h + (h & 1), w + (w & 1)

    def pad(a, shape):
        if a.shape == shape:
            return a
        return cv2.copyMakeBorder(a, 0, shape[0] - a.shape[0], 0, shape[1] - a.shape[1], cv2.BORDER_REPLICATE)

    # INTER_AREA at exactly half size is the 2x2 block mean
    kv = cv2.resize(pad(val * kn, (ph, pw)), (pw // 2, ph // 2), interpolation=cv2.INTER_AREA)
    kk = cv2.resize(pad(kn, (ph, pw)), (pw // 2, ph // 2), interpolation=cv2.INTER_AREA)
    cval = np.where(kk > 0, kv / np.maximum(kk, 1e-12), 0.0).astype(np.float32)
    ckn = (kk > 0).astype(np.float32)
    # The horizontal coarse edge between blocks (i, j) and (i, j+1) is crossed by fine pairs at column 2j+1.
    wxp = pad(wx, (ph, pw - 1))
    cwx = 0.5 * (wxp[0::2, 1::2] + wxp[1::2, 1::2])
    wyp = pad(wy, (ph - 1, pw))
    cwy = 0.5 * (wyp[1::2, 0::2] + wyp[1::2, 1::2])
    return cval, ckn, np.ascontiguousarray(cwx, np.float32), np.ascontiguousarray(cwy, np.float32)


def _prolong(u: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Bilinear upsampling of a coarse level to the finer level's shape (pixel centres aligned)."""
    import cv2

    ph, pw = shape[0] + (shape[0] & 1), shape[1] + (shape[1] & 1)
    up = cv2.resize(u, (pw, ph), interpolation=cv2.INTER_LINEAR)
    return np.ascontiguousarray(up[: shape[0], : shape[1]], np.float32)


_CROSS = np.array([[0, 0.25, 0], [0.25, 0, 0.25], [0, 0.25, 0]], np.float32)


def _jacobi(u, val, kb, wx, wy, sweeps, uniform=False):
    """Weighted Jacobi sweeps of the unknown pixels, the known ones pinned to `val` (which is 0 elsewhere).
    Each sweep is u <- c + free * sum_d w_d shift_d(u) / sum_d w_d, c = val on known pixels and 0 on free
    ones, so no per-sweep mask is needed. Uniform weights: OpenCV's 4-neighbour mean with a replicated
    border (its fixed point is the zero-flux border); else OpenCV's accumulateProduct does the four
    multiply-adds on a zero-padded copy (about 3x numpy's speed at 640x480)."""
    import cv2

    c = np.ascontiguousarray(val, np.float32)
    freef = (~kb).astype(np.float32)
    if uniform:
        cur = cv2.add(cv2.multiply(u.astype(np.float32), freef), c)
        nxt = np.empty_like(cur)
        for _ in range(sweeps):
            cv2.filter2D(cur, -1, _CROSS, dst=nxt, borderType=cv2.BORDER_REPLICATE)
            cv2.multiply(nxt, freef, dst=nxt)
            cv2.add(nxt, c, dst=nxt)
            cur, nxt = nxt, cur
        return cur
    h, w = u.shape
    wl = np.zeros((h, w), np.float32)
    wr = np.zeros((h, w), np.float32)
    wu = np.zeros((h, w), np.float32)
    wd = np.zeros((h, w), np.float32)
    wl[:, 1:] = wx
    wr[:, :-1] = wx
    wu[1:] = wy
    wd[:-1] = wy
    inv = freef / np.maximum(wl + wr + wu + wd, 1e-12)
    for a in (wl, wr, wu, wd):
        a *= inv
    cur = np.zeros((h + 2, w + 2), np.float32)
    nxt = np.zeros((h + 2, w + 2), np.float32)
    cur[1:-1, 1:-1] = u * freef + c
    for _ in range(sweeps):
        d = nxt[1:-1, 1:-1]
        np.copyto(d, c)
        cv2.accumulateProduct(wl, cur[1:-1, :-2], d)
        cv2.accumulateProduct(wr, cur[1:-1, 2:], d)
        cv2.accumulateProduct(wu, cur[:-2, 1:-1], d)
        cv2.accumulateProduct(wd, cur[2:, 1:-1], d)
        cur, nxt = nxt, cur
    return np.ascontiguousarray(cur[1:-1, 1:-1])
