"""`trainer eval`: the paper's depth-pattern protocols on shards, a Hypersim tree, a real benchmark or captures.

    trainer eval --checkpoint PATH --data [KIND:]PATH [--patterns LIST] [--out DIR] [--split all|train|val|test]
    trainer eval        # the newest run under runs/ on its own held-out split; writes <run>/eval/eval.{json,md}

`--data` is a shard folder or Hypersim tree (detected), or `KIND:PATH` with a reader of
`trainer.data.readers` (kitti_dc, nyu, ibims, void, diode, eth3d, vkitti2, tartanair, folder, rosbag; see
docs/benchmarks.md). On a benchmark the default patterns are its columns of the paper's Table 1
(Hole, Range and its sparse protocol: Random N, LiDAR 64/16/4 L, SfM, or "native", the benchmark's own
sparse input), and the default split is the benchmark's evaluation set.

For every sample and pattern the raw input is drawn with a generator seeded by (seed, sample id,
pattern) (`trainer.data.raw_input.eval_rng`), so two runs evaluate identical inputs. Each pattern is
scored for the model (Any2Full: prompted relative disparity + its own least-squares alignment) and
for the "MDE + least squares" baseline (the same frozen DA-v2 without prompts, aligned globally in
disparity to the same raw input, `trainer.scoring.metrics.align_least_squares`). Metrics are AbsREL and RMSE
(metres) on all valid ground-truth pixels, averaged over samples, as in the paper's Table 1; the
table is printed as Markdown and written with every metric as JSON.

On shards whose rows describe their scene (warehouse packages), a second table scores each package
(`trainer.scoring.package_metrics`): coverage, median error, deltas, the top face's tilt and offset, and the
share that is grasp-ready, per class (black / other) and per material, for the model, the MDE + LS
baseline and the raw input filled by OpenCV's inpainting. Captures without ground truth are scored
with `--holdout FRACTION` (`trainer.evaluation.holdout`): part of the sensor's own depth is hidden and scored.

Patterns (comma-separated; parentheses may hold commas): sensors presets applied on the fly
("holes", "range_20_80", "random_500", "sfm_orb", ...), baked shard columns ("raw_lidar_hdl64",
"column:raw_mixed_ds77c") or sensors grammar strings. Default: Hole, Range, Sparse-Random (500),
Sparse-SfM plus every raw_* column the shards carry (Sparse-LiDAR 64/16/4 L, Mixed, ToF, ...).
"""

from __future__ import annotations

from pathlib import Path

from trainer.data.errors import DataError
from trainer.data.raw_input import RawInput

IMAGE_SPACE_PATTERNS = ["holes", "range_20_80", "random_500", "sfm_orb"]


def split_patterns(text: str) -> list[str]:
    out, depth, cur = [], 0, ""
    for ch in text:
        if ch == "," and depth == 0:
            out.append(cur.strip())
            cur = ""
            continue
        depth += ch == "("
        depth -= ch == ")"
        cur += ch
    out.append(cur.strip())
    return [p for p in out if p]


def open_eval_data(path: str | Path, split: str | None, val_fraction: float, patterns: list[str] | None,
                   holdout: float | None = None, seed: int = 0, packages: bool = True):
    """(dataset, patterns): a ShardDataset, HypersimDataset or dataset reader, and the pattern list
    (defaults resolved). split None: the benchmark's evaluation set, or "all". holdout: score a reader
    without ground truth on a hidden fraction of its own raw depth (`trainer.evaluation.holdout`). packages: also
    read what the per-package report needs from shards (labels, normals, scene_json)."""
    from trainer.data.build import check_reader_columns, configure_shards
    from trainer.data.hypersim import HypersimDataset
    from trainer.data.readers import READERS, open_reader, split_source
    from trainer.data.shards import OPTIONAL_COLUMNS, ShardDataset

    kind, path = split_source(str(path))
    if kind in READERS:
        ds = open_reader(kind, path, split, val_fraction)
        if holdout is not None:
            from trainer.evaluation.holdout import HoldoutDataset

            if "raw_native" not in ds.available_raw:
                raise DataError(f"{path}: --holdout scores the sensor's own depth, and this {kind} data has none")
            if patterns and patterns != ["native"]:
                raise DataError(f"{path}: --holdout takes only the native input (the other patterns are drawn "
                                f"from ground truth), got --patterns {','.join(patterns)}")
            try:
                return HoldoutDataset(ds, holdout, seed), ["native"]
            except ValueError as e:
                raise DataError(f"{path}: {e}") from None
        if not getattr(ds, "has_gt", True):  # the reader knows whether its frames carry ground truth
            raise DataError(f"{path}: no ground truth ({getattr(ds, 'missing_gt', 'no gt/ folder')}), so there is "
                            "nothing to score: use "
                            f"--holdout 0.2 to score on hidden raw pixels, or trainer predict --input "
                            f"{kind}:{path} to complete the frames")
        pats = patterns or ds.default_patterns()
        check_reader_columns(ds, path, kind, [RawInput(x) for x in pats])
        return ds, pats
    if holdout is not None:
        raise DataError(f"{path}: --holdout is for captures without ground truth (KIND:PATH readers such as "
                        "folder:); shards and Hypersim trees have dense ground truth")
    split = split or "all"
    p = Path(path)
    is_hypersim = kind == "hypersim" or (kind is None and p.is_dir()
                                         and any(c.is_dir() and c.name.startswith("ai_") for c in p.iterdir()))
    if is_hypersim:
        ds = HypersimDataset(p, split=split, val_fraction=val_fraction)
        pats = patterns or list(IMAGE_SPACE_PATTERNS)
        return ds, pats
    if split == "test":
        raise DataError(f"{path}: shards have no test partition; use --split all (a dedicated test render) or val")
    ds = ShardDataset(p, split=split, val_fraction=val_fraction)
    pats = patterns or (list(IMAGE_SPACE_PATTERNS) + sorted(ds.available_raw or []))
    ds = configure_shards(ds, str(path), [RawInput(x) for x in pats])
    if packages and "scene_json" in ds.optional_columns:
        ds.keep_labels({c for c in ds.columns if c in OPTIONAL_COLUMNS} | {"instance", "normal", "scene_json"})
    return ds, pats


