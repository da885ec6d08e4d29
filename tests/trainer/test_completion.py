"""Completion that keeps what the sensor measured (`trainer.model.completion`, issue 32 sec. 1): kept returns
come out bit for bit, a hole's fill meets its boundary without a seam while the model's own steps survive,
the keep rule drops flying pixels and isolated returns, and `trainer predict` completes by default while
`--complete global` gives the paper's output."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as spl

from trainer.model.completion import METHODS, KeepRule, complete_depth, harmonic_fill, keep_mask

H, W = 60, 80
FILLS = ("poisson", "poisson_depth", "poisson_edge")


def plane(a=0.002, b=-0.001, c=1.5):
    """A tilted plane's planar depth (metres) on the grid: z = c + a x + b y."""
    y, x = np.mgrid[:H, :W]
    return (c + a * x + b * y).astype(np.float32)


def box_hole():
    """A 24 x 30 hole in the middle, and a sprinkle of one-pixel holes."""
    hole = np.zeros((H, W), bool)
    hole[18:42, 25:55] = True
    hole[::7, ::9] = True
    return hole


def exact_harmonic(values, known):
    """Laplace's equation on the unknown pixels, zero-flux image border, by a direct sparse solve."""
    idx = -np.ones(values.shape, np.int64)
    unknown = ~known
    n = int(unknown.sum())
    idx[unknown] = np.arange(n)
    ys, xs = np.nonzero(unknown)
    rows, cols, vals, diag, rhs = [], [], [], np.zeros(n), np.zeros(n)
    for dy, dx in ((0, 1), (0, -1), (1, 0), (-1, 0)):
        yy, xx = ys + dy, xs + dx
        inside = (yy >= 0) & (yy < H) & (xx >= 0) & (xx < W)
        diag += inside
        j = np.full(n, -1)
        j[inside] = idx[yy[inside], xx[inside]]
        free = j >= 0
        rows.append(np.nonzero(free)[0])
        cols.append(j[free])
        vals.append(-np.ones(int(free.sum())))
        fixed = inside & (j < 0)
        rhs[fixed] += values[yy[fixed], xx[fixed]]
    a = sp.csc_matrix((np.concatenate(vals + [diag]), (np.concatenate(rows + [np.arange(n)]),
                                                        np.concatenate(cols + [np.arange(n)]))), shape=(n, n))
    out = values.astype(np.float64).copy()
    out[unknown] = spl.spsolve(a, rhs)
    return out


def test_harmonic_fill_matches_a_direct_sparse_solve():
    rng = np.random.default_rng(0)
    known = ~box_hole()
    known[:, :3] &= rng.random((H, 3)) < 0.5  # holes on the image border too (zero-flux there)
    y, x = np.mgrid[:H, :W]
    values = np.where(known, 0.01 * np.sin(x / 9.0) + 0.02 * y / H + rng.normal(0, 1e-3, (H, W)), 0)
    exact = exact_harmonic(values, known)
    u = harmonic_fill(values.astype(np.float32), known)
    assert np.array_equal(u[known], values[known].astype(np.float32))
    err = np.abs(u - exact)[~known]
    # the field spans 0.03; the multigrid leaves a low-frequency error in the 24 x 30 hole of ~1 % of that
    assert err.max() < 4e-4 and np.median(err) < 2e-4
    assert np.array_equal(harmonic_fill(values.astype(np.float32), np.zeros((H, W), bool)), np.zeros((H, W)))


@pytest.mark.parametrize("method", METHODS)
def test_kept_returns_are_the_raw_depth_bit_for_bit(method):
    rng = np.random.default_rng(1)
    gt = plane()
    raw = np.where(box_hole(), 0, gt + rng.normal(0, 0.002, (H, W))).astype(np.float32)
    model = (1.07 * gt + 0.05).astype(np.float32)  # off by a scale and a shift, as a global fit leaves it
    for rule in (KeepRule(), None):
        out = complete_depth(model, raw, method, keep=rule)
        assert out.dtype == np.float32 and out.shape == (H, W) and np.isfinite(out).all()
        if method == "global":
            assert np.array_equal(out, model)  # the paper's output, untouched
            continue
        kept = keep_mask(raw, rule)
        assert kept.sum() > 0.8 * (raw > 0).sum()
        assert np.array_equal(out[kept], raw[kept])


@pytest.mark.parametrize("method", FILLS)
def test_a_plane_is_filled_continuous_with_its_boundary(method):
    gt = plane()
    hole = box_hole()
    raw = np.where(hole, 0, gt).astype(np.float32)
    model = (1.07 * gt + 0.05).astype(np.float32)
    out = complete_depth(model, raw, method)
    # A model that is an affine map of the truth: the fill lands on the true plane, within 0.5 mm of 1.5 m
    assert np.max(np.abs(out - gt)[hole]) < 5e-4
    # No seam: across the hole's edge, neighbouring pixels differ by what the plane does (2 mm / px), not more
    dx = np.abs(np.diff(out, axis=1))
    dy = np.abs(np.diff(out, axis=0))
    assert dx.max() < 0.0025 and dy.max() < 0.0015
    # the global fit it starts from has a seam of ~10 cm there
    assert np.max(np.abs(np.diff(np.where(hole, model, raw), axis=1))) > 0.05


def step_scene():
    """Floor at 2.0 m, a 40 x 40 package top at 1.7 m, with no return on the top (a black package), and the
    model's depth: the right step, off by 4 % and 3 cm as a global fit over the whole image leaves it."""
    gt = np.full((H, W), 2.0, np.float32)
    top = np.zeros((H, W), bool)
    top[10:50, 20:60] = True
    gt[top] = 1.7
    raw = np.where(top, 0, gt).astype(np.float32)
    model = (1.04 * gt + 0.03).astype(np.float32)
    return gt, top, raw, model


@pytest.mark.parametrize("method", FILLS + ("local_ls",))
def test_the_models_step_survives_the_fill(method):
    gt, top, raw, model = step_scene()
    out = complete_depth(model, raw, method)
    inner = np.zeros_like(top)
    inner[14:46, 24:56] = True  # the top away from its edge
    step = np.median(out[~top]) - np.median(out[inner])
    assert step > 0.25  # the model's 0.31 m step, not smoothed away (the truth is 0.30 m)
    assert np.max(np.abs(out[~top] - gt[~top])) == 0  # the floor is the measured floor
    if method in ("poisson", "poisson_edge"):
        # the log offset carries the model's 4 % + 3 cm error of the floor onto the top: within 2 cm there
        assert np.max(np.abs(out[inner] - 1.7)) < 0.02
        # the top stays flat: the fill's tilt is what the offset field does across 32 px, under 0.3 mm / px
        assert np.max(np.abs(np.diff(out[inner].reshape(32, 32), axis=1))) < 3e-4


def test_the_default_fill_takes_the_offset_from_the_packages_own_returns():
    gt, top, raw, model = step_scene()
    raw = raw.copy()
    raw[29:31, 20:60] = gt[29:31, 20:60]  # a tape strip across the top returns
    out_edge = complete_depth(model, raw)  # the default method is the edge-aware one
    out_plain = complete_depth(model, raw, "poisson")
    inner = top.copy()
    inner[29:31] = False
    err_edge = np.median(np.abs(out_edge[inner] - gt[inner]))
    err_plain = np.median(np.abs(out_plain[inner] - gt[inner]))
    assert err_edge < 0.5 * err_plain


def test_the_default_fill_holds_a_blurred_models_top_to_its_own_returns():
    """A model at a third of the output's resolution blurs the package's step over ~5 pixels, as the CPU
    recipe's 224-pixel model does at 640x480; the edge weights still part the top from the floor, so the top
    takes its level from the tape strip on it (under 2 mm off), not from the floor around it (3.6 cm off with
    uniform weights, 1.1 cm with the weights' old 1 % scale)."""
    import cv2

    gt, top, raw, model = step_scene()
    raw = raw.copy()
    raw[29:31, 20:60] = gt[29:31, 20:60]  # a tape strip across the top returns
    blurred = cv2.blur(model, (5, 5), borderType=cv2.BORDER_REPLICATE)
    inner = top.copy()
    inner[29:31] = False
    assert np.median(np.abs(complete_depth(blurred, raw)[inner] - gt[inner])) < 0.002
    assert np.median(np.abs(complete_depth(blurred, raw, "poisson")[inner] - gt[inner])) > 0.02


def test_keep_rule_drops_a_flying_pixel_and_an_isolated_return():
    gt, top, raw, model = step_scene()
    raw = gt.copy()  # every pixel returns
    raw[10, 40] = 1.85  # a flying pixel on the top's edge, halfway between the top (1.7) and the floor (2.0)
    raw[30, 5] = 1.2  # a lone spike on the floor
    raw[55, 70] = 0.0
    lone = np.where(top, 0, gt).astype(np.float32)
    lone[30, 40] = 1.2  # an isolated return inside the black top's hole (multipath)
    for x in ((10, 40), (30, 5)):
        assert not keep_mask(raw)[x]
    assert keep_mask(raw).sum() == (raw > 0).sum() - 2  # nothing else: edges, corners, border pixels stay
    assert not keep_mask(lone)[30, 40]
    assert keep_mask(raw, None)[10, 40] and keep_mask(lone, None)[30, 40]  # the rule switched off
    assert abs(complete_depth(model, lone)[30, 40] - 1.7) < 0.02
    sparse = np.zeros((H, W), np.float32)
    sparse[::6, ::6] = 2.0  # a sparse sensor: every point alone by design, all kept
    assert np.array_equal(keep_mask(sparse), sparse > 0)
    out = complete_depth(model, raw)
    assert abs(out[10, 40] - 1.7) < 0.02  # filled as part of the top it lies on (the model's side of the edge)
    assert abs(out[30, 5] - 2.0) < 0.01
    assert out[10, 40] == out[10, 40] and complete_depth(model, raw, keep=None)[10, 40] == np.float32(1.85)


def test_disparity_input_is_aligned_first():
    gt, top, raw, _ = step_scene()
    raw = raw.copy()
    raw[29:31, 20:60] = gt[29:31, 20:60]  # a tape strip on the top: two depths to fit a scale and shift to
    disp = (0.3 / gt + 0.1).astype(np.float32)  # relative disparity: an affine map of 1 / z
    out = complete_depth(disp, raw, model_kind="disparity")
    assert np.max(np.abs(out - gt)) < 1e-4


def test_bad_input_is_refused():
    gt, top, raw, model = step_scene()
    with pytest.raises(ValueError, match="method"):
        complete_depth(model, raw, "nearest")
    with pytest.raises(ValueError, match="one size"):
        complete_depth(model[:-1], raw)
    with pytest.raises(ValueError, match="finite"):
        complete_depth(np.where(top, np.nan, model), raw)
    assert np.array_equal(complete_depth(model, np.zeros_like(raw)), model)  # no return: the model as it is


def test_predict_completes_by_default_and_global_is_todays_output(tmp_path, capsys):
    import torch

    from trainer.cli import main
    from trainer.model.any2full import Any2Full
    from trainer.model.checkpoint import save_checkpoint

    torch.manual_seed(0)
    model = Any2Full("vitt", input_size=42)
    save_checkpoint(model, tmp_path / "m.safetensors")
    rng = np.random.default_rng(0)
    import cv2

    rgb = rng.integers(0, 255, (30, 44, 3), dtype=np.uint8)
    cv2.imwrite(str(tmp_path / "f.png"), rgb)
    y, x = np.mgrid[:30, :44]
    raw = (1.5 + 0.01 * x).astype(np.float32)
    raw[8:22, 10:30] = 0  # a hole
    np.save(tmp_path / "d.npy", raw)
    base = ["predict", "--rgb", str(tmp_path / "f.png"), "--depth", str(tmp_path / "d.npy"),
            "--checkpoint", str(tmp_path / "m.safetensors")]
    assert main(base + ["--out", str(tmp_path / "c")]) == 0
    assert main(base + ["--out", str(tmp_path / "g"), "--complete", "global"]) == 0
    completed, glob = np.load(tmp_path / "c" / "f.npy"), np.load(tmp_path / "g" / "f.npy")
    # today's output: the model's forward as it is
    from trainer.model.preprocess import normalize_rgb

    rgb_f = torch.from_numpy(cv2.cvtColor(rgb, cv2.COLOR_BGR2RGB).astype(np.float32) / 255.0).permute(2, 0, 1)
    with torch.no_grad():
        ref = model(normalize_rgb(rgb_f)[None], torch.from_numpy(raw)[None, None],
                    generator=torch.Generator().manual_seed(0))["pred"][0, 0].numpy()
    assert np.array_equal(glob, ref)
    kept = keep_mask(raw)
    assert np.array_equal(completed[kept], raw[kept])
    assert not np.array_equal(glob[kept], raw[kept])  # the global fit rewrites the measurement
    assert np.array_equal(completed, complete_depth(glob, raw))
    out = capsys.readouterr().out
    assert "completed: kept" in out and "global" in out


def test_evaluate_scores_completed_beside_the_global_fit():
    import torch

    from trainer.data.sample import Sample
    from trainer.model.any2full import Any2Full
    from trainer.scoring.score import evaluate, markdown_table

    torch.manual_seed(0)
    model = Any2Full("vitt", mode="fixed", input_size=42)
    gt, top, raw, _ = step_scene()
    raw = raw.copy()
    raw[29:31, 20:60] = gt[29:31, 20:60]  # tape on the top: two depths for the global fit
    rng = np.random.default_rng(0)
    s = Sample(key="s0", rgb=rng.integers(0, 255, (H, W, 3), dtype=np.uint8), depth=gt,
               K=np.array([[60.0, 0, W / 2], [0, 60.0, H / 2], [0, 0, 1]]), raw={"raw_tof": raw})
    res = evaluate(model, [[s]], ["column:raw_tof"], torch.device("cpu"), complete=True)
    r = res["results"]["column:raw_tof"]
    # completed keeps the floor the sensor measured and fills the top with the model's shape: a random model's
    # global fit is far off, the completion is off on the top only
    assert r["completed"]["absrel"] < r["model"]["absrel"]
    assert set(res["average"]) == {"model", "completed", "baseline"}
    md = markdown_table(res)
    assert "| Any2Full completed |" in md and "| Any2Full |" in md and "one global least-squares fit" in md
    assert "completed" not in evaluate(model, [[s]], ["column:raw_tof"], torch.device("cpu"))["average"]
