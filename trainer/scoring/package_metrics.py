"""Per-package metrics: does each package come out complete, and is its top face flat and where it
should be, so that a suction gripper could pick it (the paper's deployment test, grasp success on
black packages).

Packages are the shapes of a sample's scene (its `scene_json`) whose semantic class is `box_package`
or `poly_bag`. A part stuck on one (a label or tape strip: `parent_id` = the package's instance id)
counts with it, so a package's pixels are the instance map's pixels of the package and its parts,
where the ground truth is valid. Classes by the package's own material: "black" (`BLACK_MATERIALS`;
`black_tape` is a part, never a package) and "other". Figures per package, over its pixels P:

- coverage: the share of P with raw input (raw > 0). It depends on the camera alone.
- median_abs_mm, p90_abs_mm: the median and the 90th percentile of |pred - gt| over P, in millimetres.
  When the camera covers most of a package these see mostly the measured pixels: a prediction that
  copies the raw input and puts 5 m into a 40 % hole still has a 0 mm median.
- hole_median_abs_mm, hole_p90_abs_mm: the same over the pixels of P without raw input (raw <= 0),
  the pixels a completion has to fill; NaN for a package the camera covers entirely (the class figure
  is then over the packages that have holes, `n_holes` of them).
- delta_1.05, delta_1.10: the share of P with max(pred/gt, gt/pred) < 1.05 / 1.10 (ClearGrasp and
  TransCG report these on object masks).
- top_normal_deg, top_offset_mm: a plane is fitted (total least squares) to the predicted and to the
  ground-truth 3-D points of the top face T, the pixels of P whose ground-truth normal (camera frame,
  facing the camera) lies within `TOP_FACE_DEG` of the optical axis pointing back at the camera
  (`top_face`); the angle between the two normals in degrees, and the distance between the two
  centroids in millimetres. 3-D points are planar depth times the pixel's unit-z ray
  (`scenes.geometry.pixel_rays`).
- grasp_ready: top_normal_deg <= `Thresholds.normal_deg` and top_offset_mm <= `Thresholds.offset_mm`
  (5 degrees and 5 mm by default, `trainer eval --grasp-normal-deg / --grasp-offset-mm`).

Skipped packages are counted per pattern and class, for four reasons apart (`SKIP_REASONS`):
"not_visible" (no valid pixel in the frame: out of view or fully hidden behind other packages),
"too_small" (fewer than `MIN_PIXELS` valid pixels: a sliver at the border says nothing about a
grasp), "top_too_small" (a top face of fewer than `MIN_TOP_PIXELS`: a package seen from its side)
and "no_raw_input" (a frame whose raw input under that pattern has fewer than 2 points, which the
scoring loop skips: no alignment exists; counted only for packages the other three would score).
Scored and skipped packages add up to every package of every labelled frame.

A class's figure is the mean over its packages for coverage, the deltas and grasp_ready, and the
median over its packages for the millimetre and degree figures (one package the plane fit gets
badly wrong should not hide the others). `eval.json` also gives them per material name.

Distance bins: near, mid and far thirds of the scene's package depths, what a grasp planner meets
from the top of a pile down to the floor. A package's depth is the median ground-truth depth of its
pixels; the bin edges are the 1/3 and 2/3 quantiles of the depths of every package scored in the
evaluation (under any pattern, each package once), so a bin holds a third of the packages and the
same package falls in the same bin for every pattern and method. near: depth <= the first edge, mid:
up to the second, far: beyond. The edges (metres) are in `eval.json` ("distance_edges_m") and in the
table's heading.
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass

import numpy as np

PACKAGE_CLASSES = ("box_package", "poly_bag")
BLACK_MATERIALS = frozenset({"black_cardboard", "black_poly_mailer", "black_plastic_wrap"})
CLASSES = ("black", "other")
TOP_FACE_DEG = 25.0  # a box lid under a tilted camera stays in; a box side (~90 deg) never does
MIN_PIXELS = 64
MIN_TOP_PIXELS = 32
FIGURES = ("median_abs_mm", "p90_abs_mm", "hole_median_abs_mm", "hole_p90_abs_mm", "delta_1.05", "delta_1.10",
           "top_normal_deg", "top_offset_mm", "grasp_ready")
_MEDIAN_OVER_PACKAGES = {"median_abs_mm", "p90_abs_mm", "hole_median_abs_mm", "hole_p90_abs_mm", "top_normal_deg",
                         "top_offset_mm"}
SKIP_REASONS = ("not_visible", "too_small", "top_too_small", "no_raw_input")
SKIP_TEXT = {"not_visible": "out of view or hidden", "too_small": f"under {MIN_PIXELS} px",
             "top_too_small": f"top face under {MIN_TOP_PIXELS} px", "no_raw_input": "frame with < 2 raw points"}
BINS = ("near", "mid", "far")


@dataclass(frozen=True)
class Thresholds:
    """What a grasp tolerates: the top face's tilt error (degrees) and its centroid's error (mm)."""

    normal_deg: float = 5.0
    offset_mm: float = 5.0


@dataclass(frozen=True)
class Package:
    """One package of a scene: its instance id, the ids of its parts, its material and class."""

    instance_id: int
    part_ids: tuple[int, ...]
    material: str
    cls: str

    @property
    def ids(self) -> tuple[int, ...]:
        return (self.instance_id,) + self.part_ids


def packages_of(scene: dict | None) -> list[Package] | None:
    """The packages of a parsed `scene_json`; None when it has no shapes (an imported capture's row)."""
    if not isinstance(scene, dict) or not isinstance(scene.get("shapes"), list):
        return None
    from scenes.materials import SEMANTIC_IDS

    wanted = {SEMANTIC_IDS[c] for c in PACKAGE_CLASSES}
    parts = defaultdict(list)
    for s in scene["shapes"]:
        if int(s.get("parent_id", 0)):
            parts[int(s["parent_id"])].append(int(s["instance_id"]))
    out = []
    for s in scene["shapes"]:
        if int(s.get("semantic", -1)) in wanted and not int(s.get("parent_id", 0)):
            mat = str((s.get("material") or {}).get("name", ""))
            out.append(Package(int(s["instance_id"]), tuple(parts.get(int(s["instance_id"]), ())), mat,
                               "black" if mat in BLACK_MATERIALS else "other"))
    return out


def _plane(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(centroid, unit normal) of the total-least-squares plane through (N, 3) points."""
    c = points.mean(axis=0)
    _, _, vt = np.linalg.svd(points - c, full_matrices=False)
    return c, vt[-1]


def top_face(pixels: np.ndarray, normal: np.ndarray) -> np.ndarray:
    """(H, W) bool: the pixels of `pixels` whose ground-truth camera-frame normal lies within
    `TOP_FACE_DEG` of the axis pointing back at the camera (normal z <= -cos(TOP_FACE_DEG)); a pixel
    without a normal (all zero) is never top."""
    return pixels & (normal[..., 2] <= -np.cos(np.radians(TOP_FACE_DEG)))


def skip_reason(gt: np.ndarray, normal: np.ndarray, pixels: np.ndarray) -> str | None:
    """Why a package (its (H, W) mask `pixels`) cannot be scored from the ground truth alone, or None:
    "not_visible", "too_small" or "top_too_small" (module docstring)."""
    m = pixels & (gt > 0)
    n = int(np.count_nonzero(m))
    if n == 0:
        return "not_visible"
    if n < MIN_PIXELS:
        return "too_small"
    if np.count_nonzero(top_face(m, normal)) < MIN_TOP_PIXELS:
        return "top_too_small"
    return None


def _p50_p90_mm(err: np.ndarray) -> tuple[float, float]:
    if err.size == 0:
        return float("nan"), float("nan")
    q = np.percentile(err, (50.0, 90.0)) * 1000.0
    return float(q[0]), float(q[1])


def package_figures(pred: np.ndarray, gt: np.ndarray, rays: np.ndarray, normal: np.ndarray, pixels: np.ndarray,
                    thresholds: Thresholds = Thresholds(), raw: np.ndarray | None = None) -> dict | None:
    """The figures of one package (module docstring) from planar depth maps `pred`, `gt` (H, W) metres,
    the (H, W, 3) unit-z rays, the GT camera-frame normals and the package's (H, W) bool mask; None when
    it cannot be scored (`skip_reason`). raw: the (H, W) raw input the prediction completed, whose
    missing pixels (raw <= 0) are the holes of the hole figures (NaN without it)."""
    if skip_reason(gt, normal, pixels) is not None:
        return None
    m = pixels & (gt > 0)
    top = top_face(m, normal)
    p, g = pred[m].astype(np.float64), gt[m].astype(np.float64)
    safe = np.where(p > 0, p, 1.0)
    ratio = np.where(p > 0, np.maximum(safe / g, g / safe), np.inf)
    err = np.abs(p - g)
    med, p90 = _p50_p90_mm(err)
    hole_med, hole_p90 = _p50_p90_mm(err[raw[m] <= 0]) if raw is not None else (float("nan"), float("nan"))
    r = rays[top]
    c_p, n_p = _plane(r * pred[top, None].astype(np.float64))
    c_g, n_g = _plane(r * gt[top, None].astype(np.float64))
    angle = float(np.degrees(np.arccos(min(1.0, abs(float(n_p @ n_g))))))
    offset = float(np.linalg.norm(c_p - c_g) * 1000.0)
    return {"median_abs_mm": med, "p90_abs_mm": p90, "hole_median_abs_mm": hole_med, "hole_p90_abs_mm": hole_p90,
            "delta_1.05": float(np.mean(ratio < 1.05)), "delta_1.10": float(np.mean(ratio < 1.10)),
            "top_normal_deg": angle, "top_offset_mm": offset,
            "grasp_ready": float(angle <= thresholds.normal_deg and offset <= thresholds.offset_mm)}


INPAINT_MIN_COVERAGE = 0.05


def inpaint_raw(raw: np.ndarray, radius: float = 5.0, min_coverage: float = INPAINT_MIN_COVERAGE) -> np.ndarray | None:
    """What a user does today without a model: the raw depth's holes filled by OpenCV's inpainting,
    on metres as float32. The Navier-Stokes method: OpenCV 5.1's Telea returns garbage on float32
    input, and on millimetre uint16 it would quantize the error being measured. All-empty input
    stays all zero. None where the raw input covers less than `min_coverage` of the frame (a sparse
    pattern: Sparse-Random, Sparse-SfM, a LiDAR's lines), which no camera user fills by inpainting and
    which costs OpenCV 0.3-0.45 s a 640x480 frame (docs/eval_speed.md); the report shows "–" there."""
    import cv2

    raw = np.ascontiguousarray(raw, np.float32)
    holes = (raw <= 0).astype(np.uint8)
    if not holes.any() or holes.all():
        return raw.copy()
    if 1.0 - float(holes.mean()) < min_coverage:
        return None
    return cv2.inpaint(raw, holes, radius, cv2.INPAINT_NS)


def _box(mask: np.ndarray) -> tuple[slice, slice]:
    """The bounding box of a (H, W) bool mask, as slices (empty slices for an empty mask)."""
    rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
    if rows.size == 0:
        return slice(0, 0), slice(0, 0)
    return slice(int(rows[0]), int(rows[-1]) + 1), slice(int(cols[0]), int(cols[-1]) + 1)


def package_masks(sample, packages: list[Package]) -> list[np.ndarray]:
    """(H, W) bool mask of each package with its parts, from the sample's instance map."""
    return [np.isin(sample.instance, pkg.ids) for pkg in packages]


class PackageReport:
    """Accumulates package figures over samples, per pattern (camera), method, class and material."""

    def __init__(self, thresholds: Thresholds = Thresholds()):
        self.thresholds = thresholds
        # pattern -> [(package key, class, material, depth m, coverage, {method: figures})]
        self.records = defaultdict(list)
        self.skipped = defaultdict(lambda: {c: dict.fromkeys(SKIP_REASONS, 0) for c in CLASSES})  # pattern -> ...
        self.unlabelled = 0  # samples without package labels (imported captures)
        self.samples = 0

    def add(self, pattern: str, sample, raw: np.ndarray, preds: dict[str, np.ndarray], rays: np.ndarray,
            packages: list[Package], masks: list[np.ndarray] | None = None) -> None:
        """Score every package of `sample` under `pattern` for each method's (H, W) prediction, completed
        from `raw` (a method whose prediction is None, `inpaint_raw` on a sparse pattern, is left out).
        masks: each package's pixels (`package_masks`), when the caller scores several patterns."""
        masks = package_masks(sample, packages) if masks is None else masks
        for pkg, pixels in zip(packages, masks, strict=True):
            box = _box(pixels)  # every figure is over the package's pixels: its bounding box is enough
            gt, normal, pixels = sample.depth[box], sample.normal[box], pixels[box]
            why = skip_reason(gt, normal, pixels)
            if why is not None:
                self.skipped[pattern][pkg.cls][why] += 1
                continue
            r, ray = raw[box], rays[box]
            scored = {meth: package_figures(pred[box], gt, ray, normal, pixels, self.thresholds, r)
                      for meth, pred in preds.items() if pred is not None}  # None: a method not run here
            m = pixels & (gt > 0)
            self.records[pattern].append(((sample.key, pkg.instance_id), pkg.cls, pkg.material,
                                          float(np.median(gt[m])), float(np.mean(r[m] > 0)), scored))

    def skip_sample(self, patterns: list[str], sample) -> None:
        """Count the packages of a sample the scoring loop skips under `patterns` (its raw input there has
        fewer than 2 points): "no_raw_input" for those that would be scored, else their own reason."""
        pkgs = packages_of(sample.scene) if sample.scene is not None else None
        if not pkgs or sample.instance is None or sample.normal is None:
            return
        for pkg, pixels in zip(pkgs, package_masks(sample, pkgs), strict=True):
            why = skip_reason(sample.depth, sample.normal, pixels) or "no_raw_input"
            for p in patterns:
                self.skipped[p][pkg.cls][why] += 1

    def distance_edges(self) -> list[float] | None:
        """The near / mid and mid / far edges (metres): the 1/3 and 2/3 quantiles of the depths of every
        scored package, each once (module docstring); None before any package is scored."""
        depth = {rec[0]: rec[3] for recs in self.records.values() for rec in recs}
        if not depth:
            return None
        return [float(v) for v in np.quantile(np.fromiter(depth.values(), np.float64), (1 / 3, 2 / 3))]

    def summary(self, patterns: list[str], methods: list[str], labels: dict[str, str]) -> dict:
        """JSON-ready figures (module docstring): per pattern, coverage per class and, per method and
        class, every figure with `n`; the same per material under "materials" and per distance bin under
        "distance"; the skipped packages per class and reason under "skipped"."""
        edges = self.distance_edges()
        out = {"thresholds": {"normal_deg": self.thresholds.normal_deg, "offset_mm": self.thresholds.offset_mm},
               "top_face_deg": TOP_FACE_DEG, "min_pixels": MIN_PIXELS, "min_top_pixels": MIN_TOP_PIXELS,
               "samples_without_labels": self.unlabelled, "distance_edges_m": edges,
               "inpaint_min_coverage": INPAINT_MIN_COVERAGE, "patterns": {}}
        for p in patterns:
            recs = self.records.get(p, [])
            skipped = self.skipped[p] if p in self.skipped else None
            if not recs and not (skipped and any(any(v.values()) for v in skipped.values())):
                continue
            groups = defaultdict(list)
            for rec in recs:
                _, cls, mat, depth, _, _ = rec
                groups[("classes", cls)].append(rec)
                groups[("materials", mat)].append(rec)
                if edges is not None:
                    b = BINS[int(np.searchsorted(edges, depth, side="left"))]
                    groups[("distance", b, cls)].append(rec)
            entry = {"label": labels.get(p, p), "skipped": {c: dict(v) for c, v in (skipped or {}).items()},
                     "classes": {}, "materials": {}, "distance": {b: {} for b in BINS}}
            for g in sorted(groups, key=str):
                rows = groups[g]
                row = {"coverage": float(np.mean([r[4] for r in rows])), "n": len(rows),
                       "methods": {meth: _aggregate([r[5][meth] for r in rows if meth in r[5]]) for meth in methods}}
                if g[0] == "distance":
                    entry["distance"][g[1]][g[2]] = row
                else:
                    entry[g[0]][g[1]] = row
            out["patterns"][p] = entry
        return out


def _aggregate(figs: list[dict]) -> dict:
    if not figs:
        return {k: float("nan") for k in FIGURES} | {"n": 0, "n_holes": 0}
    out = {}
    for k in FIGURES:
        v = np.array([f[k] for f in figs], np.float64)
        v = v[np.isfinite(v)] if k.startswith("hole_") else v
        out[k] = float("nan") if v.size == 0 else float(np.median(v) if k in _MEDIAN_OVER_PACKAGES else np.mean(v))
    return out | {"n": len(figs), "n_holes": int(sum(np.isfinite(f["hole_median_abs_mm"]) for f in figs))}


METHOD_NAMES = {"model": "Any2Full", "completed": "Any2Full completed", "baseline": "MDE + LS",
                "inpaint": "raw + inpaint"}


def _cells(f: dict, keys) -> list[str]:
    fmt = {"median_abs_mm": "{:.1f}", "p90_abs_mm": "{:.1f}", "hole_median_abs_mm": "{:.1f}",
           "hole_p90_abs_mm": "{:.1f}", "delta_1.05": "{:.3f}", "delta_1.10": "{:.3f}", "top_normal_deg": "{:.2f}",
           "top_offset_mm": "{:.1f}", "grasp_ready": "{:.1%}"}
    return ["–" if f[k] != f[k] else fmt[k].format(f[k]) for k in keys]


_TABLE = ("median_abs_mm", "hole_median_abs_mm", "hole_p90_abs_mm", "delta_1.05", "delta_1.10", "top_normal_deg",
          "top_offset_mm", "grasp_ready")
_TABLE_HEAD = ("median mm", "hole median mm", "hole p90 mm", "δ1.05", "δ1.10", "normal °", "offset mm", "grasp-ready")
_BIN_TABLE = ("median_abs_mm", "hole_median_abs_mm", "top_normal_deg", "top_offset_mm", "grasp_ready")
_BIN_HEAD = ("median mm", "hole median mm", "normal °", "offset mm", "grasp-ready")


def markdown_table(pk: dict) -> str:
    """The per-package tables: one row per (pattern, method), the figures per class (black, other); the
    same per distance bin; and what was skipped, per class and reason."""
    pats = pk.get("patterns") or {}
    scored = {k: e for k, e in pats.items() if e["classes"]}
    if not scored:
        why = (f"{pk['samples_without_labels']} sample(s) without package labels (imported captures) skipped"
               if pk.get("samples_without_labels") else "no packages in these samples")
        return "\n".join([f"Per-package figures: none ({why})."] + _skip_notes(pats))
    t = pk["thresholds"]
    head = ["Pattern", "Method"]
    for c in CLASSES:
        head += [f"{c} n", f"{c} coverage"] + [f"{c} {h}" for h in _TABLE_HEAD]
    lines = [f"Per package (grasp-ready: top-face normal ≤ {t['normal_deg']:g}° and offset ≤ {t['offset_mm']:g} mm; "
             f"top face: GT normal within {pk['top_face_deg']:g}° of the camera axis; hole: the package's pixels "
             f"without raw input; packages under {pk['min_pixels']} pixels or with a top face under "
             f"{pk['min_top_pixels']} skipped)", "",
             "| " + " | ".join(head) + " |", "|" + "|".join(["---", "---"] + ["---:"] * (len(head) - 2)) + "|"]
    for e in scored.values():
        methods = next(iter(e["classes"].values()))["methods"].keys()
        for meth in methods:
            cells = [e["label"], METHOD_NAMES.get(meth, meth)]
            for c in CLASSES:
                row = e["classes"].get(c)
                if row is None:
                    cells += ["0"] + ["–"] * (1 + len(_TABLE))
                    continue
                cells += [str(row["n"]), f"{row['coverage']:.1%}"] + _cells(row["methods"][meth], _TABLE)
            lines.append("| " + " | ".join(cells) + " |")
    edges = pk.get("distance_edges_m")
    if edges:
        head = ["Pattern", "Method", "Distance"]
        for c in CLASSES:
            head += [f"{c} n"] + [f"{c} {h}" for h in _BIN_HEAD]
        span = {"near": f"near (≤ {edges[0]:.2f} m)", "mid": f"mid ({edges[0]:.2f}–{edges[1]:.2f} m)",
                "far": f"far (> {edges[1]:.2f} m)"}
        lines += ["", "Per package by distance (thirds of the scored packages' median GT depths)", "",
                  "| " + " | ".join(head) + " |", "|" + "|".join(["---"] * 3 + ["---:"] * (len(head) - 3)) + "|"]
        for e in scored.values():
            methods = next(iter(e["classes"].values()))["methods"].keys()
            for meth in methods:
                for b in BINS:
                    cells = [e["label"], METHOD_NAMES.get(meth, meth), span[b]]
                    for c in CLASSES:
                        row = e["distance"][b].get(c)
                        if row is None:
                            cells += ["0"] + ["–"] * len(_BIN_TABLE)
                            continue
                        cells += [str(row["n"])] + _cells(row["methods"][meth], _BIN_TABLE)
                    lines.append("| " + " | ".join(cells) + " |")
    notes = _skip_notes(pats)
    sparse = [e["label"] for e in scored.values() if any(
        row["methods"].get("inpaint", {}).get("n", 1) == 0 for row in e["classes"].values())]
    if sparse:
        notes.append(f"raw + inpaint not run on {', '.join(sparse)}: raw input under "
                     f"{pk.get('inpaint_min_coverage', INPAINT_MIN_COVERAGE):.0%} of the frame (a sparse pattern)")
    if pk.get("samples_without_labels"):
        notes.append(f"{pk['samples_without_labels']} sample(s) without package labels (imported captures) skipped")
    return "\n".join(lines + ([""] + notes if notes else []))


def _skip_notes(pats: dict) -> list[str]:
    notes = []
    for e in pats.values():
        parts = []
        for c in CLASSES:
            counts = (e.get("skipped") or {}).get(c) or {}
            why = [f"{counts[r]} {SKIP_TEXT[r]}" for r in SKIP_REASONS if counts.get(r)]
            if why:
                parts.append(f"{c}: " + ", ".join(why))
        if parts:
            notes.append(f"{e['label']}: packages skipped: " + "; ".join(parts))
    return notes
