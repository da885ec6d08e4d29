"""Per-package metrics (`trainer.scoring.package_metrics`): a perfect prediction scores 0 mm and 100 %
grasp-ready; a known 1 cm offset and a known 10 degree tilt of the top face give the figures the
geometry says; parts (a label) count with their package; black and other classes are told apart by
material; slivers are skipped and counted."""

from __future__ import annotations

import numpy as np
import pytest

from scenes.geometry import pixel_rays
from scenes.materials import SEMANTIC_IDS
from trainer.data.sample import Sample
from trainer.scoring.package_metrics import (
    PackageReport,
    Thresholds,
    inpaint_raw,
    markdown_table,
    package_figures,
    packages_of,
)

H, W = 64, 80
K = np.array([[90.0, 0, W / 2], [0, 90.0, H / 2], [0, 0, 1]])


def scene_sample() -> Sample:
    """A floor at 1.3 m, a black box lid (instance 1) at 1.0 m with a label (instance 2, its part),
    a brown box (instance 3) at 1.1 m, and a 3x3 sliver (instance 4)."""
    depth = np.full((H, W), 1.3, np.float32)
    inst = np.zeros((H, W), np.int32)
    depth[10:40, 8:38] = 1.0
    inst[10:40, 8:38] = 1
    inst[20:26, 15:25] = 2
    depth[30:60, 45:75] = 1.1
    inst[30:60, 45:75] = 3
    depth[2:5, 60:63] = 1.2
    inst[2:5, 60:63] = 4
    normal = np.zeros((H, W, 3), np.float32)
    normal[..., 2] = -1.0  # every surface faces the camera
    box, label = SEMANTIC_IDS["box_package"], SEMANTIC_IDS["label"]
    shapes = [{"instance_id": 1, "parent_id": 0, "semantic": box, "material": {"name": "black_cardboard"}},
              {"instance_id": 2, "parent_id": 1, "semantic": label, "material": {"name": "white_label"}},
              {"instance_id": 3, "parent_id": 0, "semantic": box, "material": {"name": "brown_cardboard"}},
              {"instance_id": 4, "parent_id": 0, "semantic": SEMANTIC_IDS["poly_bag"],
               "material": {"name": "grey_poly_mailer"}},
              {"instance_id": 5, "parent_id": 0, "semantic": SEMANTIC_IDS["floor"], "material": {"name": "concrete"}}]
    sem = np.zeros((H, W), np.int32)
    return Sample(key="warehouse_black/0/0", rgb=np.zeros((H, W, 3), np.uint8), depth=depth, K=K,
                  instance=inst, semantic=sem, normal=normal, scene={"shapes": shapes})


def test_packages_of_groups_parts_and_classes():
    pk = packages_of(scene_sample().scene)
    assert [(p.instance_id, p.ids, p.cls) for p in pk] == [(1, (1, 2), "black"), (3, (3,), "other"),
                                                          (4, (4,), "other")]
    assert packages_of({"source": "folder", "key": "x"}) is None  # an imported row: no labels


def report_for(pred_fn, raw=None) -> dict:
    s = scene_sample()
    raw = s.depth if raw is None else raw
    rep = PackageReport()
    rep.add("raw_tof_ds77c", s, raw, {"model": pred_fn(s)}, pixel_rays(K, W, H), packages_of(s.scene))
    return rep.summary(["raw_tof_ds77c"], ["model"], {"raw_tof_ds77c": "ToF DS77C"})


def test_perfect_prediction_is_exact_and_grasp_ready():
    r = report_for(lambda s: s.depth.copy())["patterns"]["raw_tof_ds77c"]
    assert r["skipped_small"] == 1  # the 3x3 sliver
    for cls in ("black", "other"):
        row = r["classes"][cls]
        f = row["methods"]["model"]
        assert row["n"] == 1 and row["coverage"] == 1.0
        assert f["median_abs_mm"] == 0 and f["top_normal_deg"] == pytest.approx(0, abs=1e-4)
        assert f["top_offset_mm"] == pytest.approx(0, abs=1e-9)
        assert f["delta_1.05"] == f["delta_1.10"] == f["grasp_ready"] == 1.0
    assert set(r["materials"]) == {"black_cardboard", "brown_cardboard"}


def test_one_centimetre_offset():
    s = scene_sample()
    top = np.isin(s.instance, (1, 2))
    r = report_for(lambda s: s.depth + np.float32(0.01))["patterns"]["raw_tof_ds77c"]["classes"]["black"]
    f = r["methods"]["model"]
    # every top-face point moves by 1 cm along its own unit-z ray: the centroid by 1 cm x mean ray
    want = 10.0 * np.linalg.norm(pixel_rays(K, W, H)[top].mean(axis=0))
    assert f["median_abs_mm"] == pytest.approx(10.0, abs=1e-3)
    assert f["top_offset_mm"] == pytest.approx(want, rel=1e-4) and f["top_offset_mm"] > 5
    assert f["top_normal_deg"] == pytest.approx(0, abs=1e-3)
    assert f["grasp_ready"] == 0.0 and f["delta_1.05"] == 1.0  # 1.01 < 1.05, but 10 mm > 5 mm


def test_known_tilt_of_the_top_face():
    s = scene_sample()
    rays = pixel_rays(K, W, H)
    theta = np.radians(10.0)
    top = s.instance == 1
    c = (rays[top] * 1.0).mean(axis=0)  # tilt about the lid's centroid, so the offset stays small
    n = np.array([0.0, np.sin(theta), -np.cos(theta)])
    tilted = (n @ c) / (rays @ n)  # the planar depth of the tilted plane through c along each ray
    pred = np.where(np.isin(s.instance, (1, 2)), tilted, s.depth).astype(np.float32)
    fig = package_figures(pred, s.depth, rays, s.normal, np.isin(s.instance, (1, 2)), Thresholds(5.0, 5.0))
    assert fig["top_normal_deg"] == pytest.approx(10.0, abs=0.01)
    assert fig["grasp_ready"] == 0.0
    loose = package_figures(pred, s.depth, rays, s.normal, np.isin(s.instance, (1, 2)), Thresholds(12.0, 50.0))
    assert loose["grasp_ready"] == 1.0  # the thresholds are parameters, not constants


def test_coverage_is_the_cameras_and_inpaint_fills_holes():
    s = scene_sample()
    raw = s.depth.copy()
    raw[s.instance == 1] = 0  # a black lid the ToF lost; its label still returns
    r = report_for(lambda s: inpaint_raw(raw), raw=raw)["patterns"]["raw_tof_ds77c"]["classes"]
    inside = np.isin(s.instance, (1, 2))
    assert r["black"]["coverage"] == pytest.approx(np.mean(raw[inside] > 0))
    assert r["other"]["coverage"] == 1.0
    filled = inpaint_raw(raw)
    assert (filled[inside] > 0).all() and np.array_equal(filled[raw > 0], raw[raw > 0])
    assert inpaint_raw(np.zeros((4, 4), np.float32)).max() == 0


def test_markdown_table_has_one_row_per_method_and_the_thresholds():
    s = scene_sample()
    rep = PackageReport()
    rep.add("holes", s, s.depth, {"model": s.depth, "inpaint": s.depth}, pixel_rays(K, W, H), packages_of(s.scene))
    md = markdown_table(rep.summary(["holes"], ["model", "inpaint"], {"holes": "Hole"}))
    assert "≤ 5°" in md and "| Hole | Any2Full |" in md and "| Hole | raw + inpaint |" in md
    assert "1 package(s) too small" in md
    empty = PackageReport()
    empty.unlabelled = 3
    assert "3 sample(s) without package labels" in markdown_table(empty.summary(["holes"], ["model"], {}))
