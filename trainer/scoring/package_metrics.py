"""Per-package metrics: does each package come out complete, and is its top face flat and where it
should be, so that a suction gripper could pick it (the paper's deployment test, grasp success on
black packages).

Packages are the shapes of a sample's scene (its `scene_json`) whose semantic class is `box_package`
or `poly_bag`. A part stuck on one (a label or tape strip: `parent_id` = the package's instance id)
counts with it, so a package's pixels are the instance map's pixels of the package and its parts,
where the ground truth is valid. Classes by the package's own material: "black" (`BLACK_MATERIALS`;
`black_tape` is a part, never a package) and "other". Figures per package, over its pixels P:

- coverage: the share of P with raw input (raw > 0). It depends on the camera alone.
- median_abs_mm: the median of |pred - gt| over P, in millimetres.
- delta_1.05, delta_1.10: the share of P with max(pred/gt, gt/pred) < 1.05 / 1.10 (ClearGrasp and
  TransCG report these on object masks).
- top_normal_deg, top_offset_mm: a plane is fitted (total least squares) to the predicted and to the
  ground-truth 3-D points of the top face T, the pixels of P whose ground-truth normal (camera frame,
  facing the camera) lies within `TOP_FACE_DEG` of the optical axis pointing back at the camera;
  the angle between the two normals in degrees, and the distance between the two centroids in
  millimetres. 3-D points are planar depth times the pixel's unit-z ray (`scenes.geometry.pixel_rays`).
- grasp_ready: top_normal_deg <= `Thresholds.normal_deg` and top_offset_mm <= `Thresholds.offset_mm`
  (5 degrees and 5 mm by default, `trainer eval --grasp-normal-deg / --grasp-offset-mm`).

A package with fewer than `MIN_PIXELS` valid pixels in view, or a top face of fewer than
`MIN_TOP_PIXELS`, is skipped and counted (a sliver at the image border says nothing about a grasp).
A class's figure is the mean over its packages for coverage, the deltas and grasp_ready, and the
median over its packages for median_abs_mm, top_normal_deg and top_offset_mm (one package the plane
fit gets badly wrong should not hide the others). `eval.json` also gives them per material name.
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
FIGURES = ("median_abs_mm", "delta_1.05", "delta_1.10", "top_normal_deg", "top_offset_mm", "grasp_ready")
_MEDIAN_OVER_PACKAGES = {"median_abs_mm", "top_normal_deg", "top_offset_mm"}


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


def package_figures(pred: np.ndarray, gt: np.ndarray, rays: np.ndarray, normal: np.ndarray, pixels: np.ndarray,
                    thresholds: Thresholds = Thresholds()) -> dict | None:
    """The figures of one package (module docstring) from planar depth maps `pred`, `gt` (H, W) metres,
    the (H, W, 3) unit-z rays, the GT camera-frame normals and the package's (H, W) bool mask; None when
    it is too small to score (`MIN_PIXELS`, `MIN_TOP_PIXELS`)."""
    m = pixels & (gt > 0)
    if np.count_nonzero(m) < MIN_PIXELS:
        return None
    top = m & (normal[..., 2] <= -np.cos(np.radians(TOP_FACE_DEG)))
    if np.count_nonzero(top) < MIN_TOP_PIXELS:
        return None
    p, g = pred[m].astype(np.float64), gt[m].astype(np.float64)
    safe = np.where(p > 0, p, 1.0)
    ratio = np.where(p > 0, np.maximum(safe / g, g / safe), np.inf)
    r = rays[top]
    c_p, n_p = _plane(r * pred[top, None].astype(np.float64))
    c_g, n_g = _plane(r * gt[top, None].astype(np.float64))
    angle = float(np.degrees(np.arccos(min(1.0, abs(float(n_p @ n_g))))))
    offset = float(np.linalg.norm(c_p - c_g) * 1000.0)
    return {"median_abs_mm": float(np.median(np.abs(p - g)) * 1000.0),
            "delta_1.05": float(np.mean(ratio < 1.05)), "delta_1.10": float(np.mean(ratio < 1.10)),
            "top_normal_deg": angle, "top_offset_mm": offset,
            "grasp_ready": float(angle <= thresholds.normal_deg and offset <= thresholds.offset_mm)}


def inpaint_raw(raw: np.ndarray, radius: float = 5.0) -> np.ndarray:
    """What a user does today without a model: the raw depth's holes filled by OpenCV's inpainting,
    on metres as float32. The Navier-Stokes method: OpenCV 5.1's Telea returns garbage on float32
    input, and on millimetre uint16 it would quantize the error being measured. All-empty input
    stays all zero."""
    import cv2

    raw = np.ascontiguousarray(raw, np.float32)
    holes = (raw <= 0).astype(np.uint8)
    if not holes.any() or holes.all():
        return raw.copy()
    return cv2.inpaint(raw, holes, radius, cv2.INPAINT_NS)


def package_masks(sample, packages: list[Package]) -> list[np.ndarray]:
    """(H, W) bool mask of each package with its parts, from the sample's instance map."""
    return [np.isin(sample.instance, pkg.ids) for pkg in packages]


class PackageReport:
    """Accumulates package figures over samples, per pattern (camera), method, class and material."""

    def __init__(self, thresholds: Thresholds = Thresholds()):
        self.thresholds = thresholds
        self.figures = defaultdict(list)  # (pattern, method, class or "material:NAME") -> [figure dicts]
        self.coverage = defaultdict(list)  # (pattern, class or "material:NAME") -> [coverage]
        self.skipped_small = defaultdict(int)  # pattern -> packages too small to score
        self.unlabelled = 0  # samples without package labels (imported captures)
        self.samples = 0

    def add(self, pattern: str, sample, raw: np.ndarray, preds: dict[str, np.ndarray], rays: np.ndarray,
            packages: list[Package], masks: list[np.ndarray] | None = None) -> None:
        """Score every package of `sample` under `pattern` for each method's (H, W) prediction.
        masks: each package's pixels (`package_masks`), when the caller scores several patterns."""
        masks = package_masks(sample, packages) if masks is None else masks
        for pkg, pixels in zip(packages, masks, strict=True):
            scored = {meth: package_figures(pred, sample.depth, rays, sample.normal, pixels, self.thresholds)
                      for meth, pred in preds.items()}
            if any(v is None for v in scored.values()):
                self.skipped_small[pattern] += 1
                continue
            m = pixels & (sample.depth > 0)
            cov = float(np.mean(raw[m] > 0))
            for group in (pkg.cls, f"material:{pkg.material}"):
                self.coverage[(pattern, group)].append(cov)
                for meth, fig in scored.items():
                    self.figures[(pattern, meth, group)].append(fig)

    def summary(self, patterns: list[str], methods: list[str], labels: dict[str, str]) -> dict:
        """JSON-ready figures (module docstring): per pattern, coverage per class and, per method and
        class, every figure with `n`; the same per material under "materials"."""
        out = {"thresholds": {"normal_deg": self.thresholds.normal_deg, "offset_mm": self.thresholds.offset_mm},
               "top_face_deg": TOP_FACE_DEG, "min_pixels": MIN_PIXELS, "min_top_pixels": MIN_TOP_PIXELS,
               "samples_without_labels": self.unlabelled, "patterns": {}}
        for p in patterns:
            groups = sorted({g for (pp, g) in self.coverage if pp == p})
            if not groups:
                continue
            entry = {"label": labels.get(p, p), "skipped_small": self.skipped_small[p], "classes": {}, "materials": {}}
            for g in groups:
                figs = {meth: _aggregate(self.figures[(p, meth, g)]) for meth in methods}
                cov = self.coverage[(p, g)]
                row = {"coverage": float(np.mean(cov)), "n": len(cov), "methods": figs}
                if g.startswith("material:"):
                    entry["materials"][g.split(":", 1)[1]] = row
                else:
                    entry["classes"][g] = row
            out["patterns"][p] = entry
        return out


def _aggregate(figs: list[dict]) -> dict:
    if not figs:
        return {k: float("nan") for k in FIGURES} | {"n": 0}
    out = {k: float(np.median([f[k] for f in figs]) if k in _MEDIAN_OVER_PACKAGES else np.mean([f[k] for f in figs]))
           for k in FIGURES}
    return out | {"n": len(figs)}


METHOD_NAMES = {"model": "Any2Full", "baseline": "MDE + LS", "inpaint": "raw + inpaint"}


def markdown_table(pk: dict) -> str:
    """The per-package table: one row per (pattern, method), the figures per class (black, other)."""
    pats = pk.get("patterns") or {}
    if not pats:
        why = (f"{pk['samples_without_labels']} sample(s) without package labels (imported captures) skipped"
               if pk.get("samples_without_labels") else "no packages in these samples")
        return f"Per-package figures: none ({why})."
    t = pk["thresholds"]
    head = ["Pattern", "Method"]
    for c in CLASSES:
        head += [f"{c} n", f"{c} coverage", f"{c} median mm", f"{c} δ1.05", f"{c} δ1.10", f"{c} normal °",
                 f"{c} offset mm", f"{c} grasp-ready"]
    lines = [f"Per package (grasp-ready: top-face normal ≤ {t['normal_deg']:g}° and offset ≤ {t['offset_mm']:g} mm; "
             f"top face: GT normal within {pk['top_face_deg']:g}° of the camera axis; packages under "
             f"{pk['min_pixels']} pixels skipped)", "",
             "| " + " | ".join(head) + " |", "|" + "|".join(["---", "---"] + ["---:"] * (len(head) - 2)) + "|"]
    for e in pats.values():
        methods = next(iter(e["classes"].values()))["methods"].keys()
        for meth in methods:
            cells = [e["label"], METHOD_NAMES.get(meth, meth)]
            for c in CLASSES:
                row = e["classes"].get(c)
                if row is None:
                    cells += ["0"] + ["–"] * 7
                    continue
                f = row["methods"][meth]
                cells += [str(row["n"]), f"{row['coverage']:.1%}", f"{f['median_abs_mm']:.1f}",
                          f"{f['delta_1.05']:.3f}", f"{f['delta_1.10']:.3f}", f"{f['top_normal_deg']:.2f}",
                          f"{f['top_offset_mm']:.1f}", f"{f['grasp_ready']:.1%}"]
            lines.append("| " + " | ".join(cells) + " |")
    notes = [f"{e['label']}: {e['skipped_small']} package(s) too small to score" for e in pats.values()
             if e["skipped_small"]]
    if pk.get("samples_without_labels"):
        notes.append(f"{pk['samples_without_labels']} sample(s) without package labels (imported captures) skipped")
    return "\n".join(lines + ([""] + notes if notes else []))
