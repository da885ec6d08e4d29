"""Per-package metrics (`trainer.scoring.package_metrics`): a perfect prediction scores 0 mm and 100 %
grasp-ready; a known 1 cm offset and a known 10 degree tilt of the top face give the figures the
geometry says; parts (a label) count with their package; black and other classes are told apart by
material; the hole figures see what a copy of the raw input hides; top faces are told from sides by
their normals; skipped packages are counted per class and reason (the scoring loop's frames without 2
raw points included); distance bins are thirds of the scored packages' depths; and `evaluate()` feeds
the inpaint baseline the pattern's raw input, never the ground truth."""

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
    skip_reason,
    top_face,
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
    assert r["skipped"]["other"] == {"not_visible": 0, "too_small": 1, "top_too_small": 0, "no_raw_input": 0}
    assert not any(r["skipped"]["black"].values())  # the 3x3 sliver is the only one skipped
    for cls in ("black", "other"):
        row = r["classes"][cls]
        f = row["methods"]["model"]
        assert row["n"] == 1 and row["coverage"] == 1.0
        assert f["median_abs_mm"] == f["p90_abs_mm"] == 0 and f["top_normal_deg"] == pytest.approx(0, abs=1e-4)
        assert f["hole_median_abs_mm"] != f["hole_median_abs_mm"] and f["n_holes"] == 0  # no hole: NaN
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
    sparse = np.zeros((H, W), np.float32)
    sparse.flat[::25] = 1.0  # 4 % of the frame: a sparse pattern, not inpainted
    assert inpaint_raw(sparse) is None and inpaint_raw(sparse, min_coverage=0.03) is not None


def test_a_method_not_run_on_a_sparse_pattern_shows_as_such():
    s = scene_sample()
    sparse = np.zeros((H, W), np.float32)
    sparse.flat[::40] = s.depth.flat[::40]
    rep = PackageReport()
    rep.add("random_500", s, sparse, {"model": s.depth, "inpaint": inpaint_raw(sparse)}, pixel_rays(K, W, H),
            packages_of(s.scene))
    pk = rep.summary(["random_500"], ["model", "inpaint"], {"random_500": "Sparse-Random (500)"})
    row = pk["patterns"]["random_500"]["classes"]["black"]
    assert row["n"] == 1 and row["methods"]["model"]["n"] == 1 and row["methods"]["inpaint"]["n"] == 0
    md = markdown_table(pk)
    assert "raw + inpaint not run on Sparse-Random (500): raw input under 5% of the frame" in md
    assert "| Sparse-Random (500) | raw + inpaint | 1 | 0.0% | – |" in md


def test_markdown_table_has_one_row_per_method_and_the_thresholds():
    s = scene_sample()
    rep = PackageReport()
    rep.add("holes", s, s.depth, {"model": s.depth, "inpaint": s.depth}, pixel_rays(K, W, H), packages_of(s.scene))
    md = markdown_table(rep.summary(["holes"], ["model", "inpaint"], {"holes": "Hole"}))
    assert "≤ 5°" in md and "| Hole | Any2Full |" in md and "| Hole | raw + inpaint |" in md
    assert "Hole: packages skipped: other: 1 under 64 px" in md and "hole median mm" in md
    empty = PackageReport()
    empty.unlabelled = 3
    assert "3 sample(s) without package labels" in markdown_table(empty.summary(["holes"], ["model"], {}))


def test_hole_figures_see_what_a_copy_of_the_raw_input_hides():
    """The review's case: a prediction that copies the raw input where it has one and puts 5 m into
    a 40 % hole has a 0 mm median over the package, and a 4 m one over its hole."""
    s = scene_sample()
    raw = s.depth.copy()
    raw[30:60, 45:57] = 0  # 12 of the brown box's 30 columns: a 40 % hole
    pred = np.where(raw > 0, raw, np.float32(5.0))
    f = report_for(lambda s: pred, raw=raw)["patterns"]["raw_tof_ds77c"]["classes"]["other"]
    assert f["coverage"] == pytest.approx(0.6)
    m = f["methods"]["model"]
    assert m["median_abs_mm"] == 0.0  # the present column, blind to the hole
    assert m["hole_median_abs_mm"] == pytest.approx(3900.0, rel=1e-5)  # 5 m - 1.1 m
    assert m["hole_p90_abs_mm"] == pytest.approx(3900.0, rel=1e-5)
    assert m["p90_abs_mm"] == pytest.approx(3900.0, rel=1e-5) and m["n_holes"] == 1
    # the hole figures are over the hole alone: a fill 1 cm off gives 10 mm whatever the rest does
    fig = package_figures(np.where(raw > 0, raw, s.depth + np.float32(0.01)), s.depth, pixel_rays(K, W, H),
                          s.normal, s.instance == 3, raw=raw)
    assert fig["median_abs_mm"] == 0.0 and fig["hole_median_abs_mm"] == pytest.approx(10.0, abs=1e-3)


def tilted_box() -> tuple[Sample, np.ndarray]:
    """A box seen from a tilted camera: its lid (rows 10-29) faces the camera 20 degrees off the axis
    (within TOP_FACE_DEG), its front side (rows 30-49) 65 degrees off, its left side is seen edge-on
    (normal along x) and one lid pixel has no normal. Returns the sample and the lid mask."""
    s = scene_sample()
    s.instance[:] = 0
    s.instance[10:50, 8:38] = 1
    lid = np.zeros((H, W), bool)
    lid[10:30, 9:38] = True
    lid[12, 12] = False
    a, b = np.radians(20.0), np.radians(65.0)
    s.normal[10:30, 8:38] = (0.0, -np.sin(a), -np.cos(a))
    s.normal[30:50, 8:38] = (0.0, -np.sin(b), -np.cos(b))
    s.normal[10:50, 8] = (-1.0, 0.0, 0.0)
    s.normal[12, 12] = 0.0
    return s, lid


def test_top_face_is_chosen_by_the_ground_truth_normals():
    s, lid = tilted_box()
    box = s.instance == 1
    assert np.array_equal(top_face(box, s.normal), lid)
    rays = pixel_rays(K, W, H)
    # an error on the sides moves the median, not the top face: still grasp-ready
    side_off = np.where(box & ~lid, s.depth + np.float32(0.05), s.depth).astype(np.float32)
    f = package_figures(side_off, s.depth, rays, s.normal, box)
    assert f["median_abs_mm"] == pytest.approx(50.0, abs=1e-3)  # 621 of the 1200 pixels are off
    assert f["top_offset_mm"] == pytest.approx(0, abs=1e-6) and f["grasp_ready"] == 1.0
    # the same error on the lid is what the top-face figures see
    lid_off = np.where(lid, s.depth + np.float32(0.05), s.depth).astype(np.float32)
    g = package_figures(lid_off, s.depth, rays, s.normal, box)
    assert g["top_offset_mm"] > 45 and g["grasp_ready"] == 0.0
    # a package seen only from its sides has no top face to score
    s.normal[10:30, 8:38] = s.normal[30, 10]
    assert skip_reason(s.depth, s.normal, box) == "top_too_small"
    assert package_figures(s.depth, s.depth, rays, s.normal, box) is None


def test_skipped_packages_are_counted_apart_per_class_and_reason():
    s = scene_sample()
    shapes = s.scene["shapes"]
    box = SEMANTIC_IDS["box_package"]
    shapes.append({"instance_id": 6, "parent_id": 0, "semantic": box, "material": {"name": "black_poly_mailer"}})
    shapes.append({"instance_id": 7, "parent_id": 0, "semantic": box, "material": {"name": "brown_cardboard"}})
    s.instance[45:60, 5:20] = 7  # a brown box seen from its side: no top face
    s.depth[45:60, 5:20] = 1.2
    s.normal[45:60, 5:20] = (1.0, 0.0, 0.0)
    pk = packages_of(s.scene)
    rep = PackageReport()
    rays = pixel_rays(K, W, H)
    rep.add("holes", s, s.depth, {"model": s.depth}, rays, pk)  # instance 6 never appears: out of view
    rep.skip_sample(["holes", "range_20_80"], s)  # a frame whose raw input had < 2 points there
    r = rep.summary(["holes", "range_20_80"], ["model"], {})["patterns"]
    assert r["holes"]["skipped"] == {
        "black": {"not_visible": 2, "too_small": 0, "top_too_small": 0, "no_raw_input": 1},
        "other": {"not_visible": 0, "too_small": 2, "top_too_small": 2, "no_raw_input": 1}}
    assert r["range_20_80"]["classes"] == {} and r["range_20_80"]["skipped"]["black"]["no_raw_input"] == 1
    # scored + skipped = every package of every frame it was offered, per pattern
    n = sum(row["n"] for row in r["holes"]["classes"].values())
    assert n + sum(sum(v.values()) for v in r["holes"]["skipped"].values()) == 2 * len(pk)
    md = markdown_table(rep.summary(["holes", "range_20_80"], ["model"], {"holes": "Hole", "range_20_80": "Range"}))
    assert ("Hole: packages skipped: black: 2 out of view or hidden, 1 frame with < 2 raw points; other: 2 under "
            "64 px, 2 top face under 32 px, 1 frame with < 2 raw points") in md
    assert ("Range: packages skipped: black: 1 out of view or hidden, 1 frame with < 2 raw points; other: 1 under "
            "64 px, 1 top face under 32 px, 1 frame with < 2 raw points") in md


def test_distance_bins_are_thirds_of_the_scored_packages_depths():
    rep = PackageReport()
    rays = pixel_rays(K, W, H)
    for i, dz in enumerate((0.0, 1.0, 2.0)):  # packages at 1.0 / 1.1, 2.0 / 2.1, 3.0 / 3.1 m
        s = scene_sample()
        s.key = f"warehouse_black/0/{i}"
        s.depth[s.instance > 0] += np.float32(dz)
        pred = s.depth + np.float32(0.001 * (i + 1))  # 1, 2, 3 mm off: each bin its own error
        rep.add("holes", s, s.depth, {"model": pred}, rays, packages_of(s.scene))
    pk = rep.summary(["holes"], ["model"], {"holes": "Hole"})
    assert pk["distance_edges_m"] == pytest.approx(np.quantile([1.0, 1.1, 2.0, 2.1, 3.0, 3.1], (1 / 3, 2 / 3)))
    d = pk["patterns"]["holes"]["distance"]
    for b, mm in (("near", 1.0), ("mid", 2.0), ("far", 3.0)):
        for cls in ("black", "other"):
            assert d[b][cls]["n"] == 1
            assert d[b][cls]["methods"]["model"]["median_abs_mm"] == pytest.approx(mm, abs=1e-3)
    md = markdown_table(pk)
    assert "| Hole | Any2Full | near (≤ 1.70 m) | 1 | 1.0 |" in md and "far (> 2.40 m)" in md


def evaluated(monkeypatch, samples, patterns, **kw):
    """evaluate() on a list of samples with a tiny random model; every inpaint_raw input recorded."""
    import torch

    from trainer.model.any2full import Any2Full
    from trainer.scoring import package_metrics
    from trainer.scoring.score import evaluate

    seen = []
    real = package_metrics.inpaint_raw

    def spy(raw, *a, **k):
        seen.append(raw.copy())
        return real(raw, *a, **k)

    monkeypatch.setattr(package_metrics, "inpaint_raw", spy)
    torch.manual_seed(0)
    model = Any2Full("vitt", mode="fixed", input_size=42)
    rep = PackageReport()
    res = evaluate(model, [samples], patterns, torch.device("cpu"), packages=rep, **kw)
    return res, seen


def test_evaluate_feeds_the_inpaint_baseline_the_raw_input_not_the_ground_truth(monkeypatch):
    s = scene_sample()
    raw = s.depth + np.float32(0.02)  # a camera 2 cm off everywhere...
    raw[s.instance == 1] = 0  # ...that loses the black lid (its label still returns)
    s.raw = {"raw_x": raw}
    empty = scene_sample()
    empty.key = "warehouse_black/0/1"
    empty.raw = {"raw_x": np.zeros((H, W), np.float32)}  # < 2 raw points: skipped, its packages counted
    res, seen = evaluated(monkeypatch, [s, empty], ["column:raw_x"])
    assert len(seen) == 1 and np.array_equal(seen[0], raw)  # the pattern's raw input, this sample's
    assert res["results"]["column:raw_x"]["skipped"] == 1
    e = res["packages"]["patterns"]["column:raw_x"]
    other = e["classes"]["other"]["methods"]["inpaint"]
    assert other["median_abs_mm"] == pytest.approx(20.0, abs=0.01)  # GT would give 0
    black = e["classes"]["black"]
    assert black["coverage"] == pytest.approx(np.mean(raw[np.isin(s.instance, (1, 2))] > 0))
    assert black["methods"]["inpaint"]["hole_median_abs_mm"] > 1.0  # the lid is filled, not read from GT
    assert set(black["methods"]) == {"model", "baseline", "inpaint"}
    assert e["skipped"]["black"]["no_raw_input"] == 1 and e["skipped"]["other"]["no_raw_input"] == 1
    assert e["skipped"]["other"]["too_small"] == 2  # the sliver, in both frames
    _, seen = evaluated(monkeypatch, [s], ["random_500"])  # a pattern drawn from GT: 500 of its points
    assert len(seen) == 1 and np.count_nonzero(seen[0]) == 500
    assert np.array_equal(seen[0][seen[0] > 0], s.depth[seen[0] > 0])


def test_eval_command_wires_no_packages_and_the_grasp_thresholds(tmp_path, monkeypatch):
    import json

    import torch
    from shard_fixtures import write_shards

    from trainer.cli import main
    from trainer.model.any2full import Any2Full
    from trainer.scoring import score

    shards = write_shards(tmp_path / "d", n=3, per_shard=3)
    torch.manual_seed(0)
    w = tmp_path / "Any2Full_vitt.pth"
    torch.save(Any2Full("vitt", input_size=42).state_dict(), w)
    reports = []
    real = score.evaluate

    def spy(*a, **k):
        reports.append(k.get("packages"))
        return real(*a, **k)

    monkeypatch.setattr("trainer.commands.eval.evaluate", spy)
    base = ["eval", "--checkpoint", str(w), "--input-size", "42", "--data", str(shards), "--patterns", "holes"]
    assert main(base + ["--grasp-normal-deg", "7", "--grasp-offset-mm", "3", "--out", str(tmp_path / "a")]) == 0
    r = json.loads((tmp_path / "a" / "eval.json").read_text())
    assert r["packages"]["thresholds"] == {"normal_deg": 7.0, "offset_mm": 3.0}
    assert reports[-1].thresholds == Thresholds(7.0, 3.0)
    assert r["packages"]["samples_without_labels"] == 3  # the fixture's scene_json names no shapes
    assert main(base + ["--no-packages", "--out", str(tmp_path / "b")]) == 0
    assert reports[-1] is None and "packages" not in json.loads((tmp_path / "b" / "eval.json").read_text())
