"""Trainer-side faults: a corrupt last checkpoint falls back to the newest good one, a truncated
optim.pt gives one error naming the file, a NaN is never saved nor prunes good checkpoints, a fresh
run into a folder that holds a run is refused, pruning never deletes the checkpoint just written,
the dataset manifest is checked, and out-of-range config values are named."""

from __future__ import annotations

import math
import os

import pytest
import torch

from trainer.run import guard as run_guard
from trainer.run.state import CheckpointManager, ResumeError, load_optim, read_state, rng_state

pytestmark = pytest.mark.slow  # the fit-level tests train a tiny model


def _parts(seed: int = 0):
    torch.manual_seed(seed)
    model = torch.nn.Linear(3, 2)
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda s: 1.0)
    model(torch.ones(1, 3)).sum().backward()
    opt.step()
    sched.step()
    return model, opt, sched


def _state(step: int, **kw) -> dict:
    return {"step": step, "rng": rng_state(), **kw}


def test_truncated_optim_names_the_file_and_resume_falls_back_to_the_newest_good(tmp_path):
    model, opt, sched = _parts()
    cm = CheckpointManager(tmp_path, keep_last=3)
    for step in (10, 20, 30):
        cm.save(step, model, opt, sched, _state(step))
    last = tmp_path / "checkpoints" / "step_00000030"
    f = last / "optim.pt"
    os.truncate(f, f.stat().st_size // 2)
    with pytest.raises(ResumeError, match=r"step_00000030/optim.pt: unreadable, truncated or corrupt"):
        load_optim(last, opt, sched)
    warned = []
    got, problems = cm.resolve_resume(warn=warned.append)
    assert got == tmp_path / "checkpoints" / "step_00000020" and read_state(got)["step"] == 20
    assert len(problems) == 1 and "optim.pt" in problems[0] and len(warned) == 1
    load_optim(got, opt, sched)  # the fallback loads for real
    ck = tmp_path / "checkpoints"
    assert (ck / "corrupt-step_00000030").is_dir() and not last.exists()  # set aside, not deleted
    # a damaged safetensors file and a latest.json pointing nowhere are skipped the same way
    (ck / "step_00000020" / "sape.safetensors").write_bytes(b"\x00" * 10)
    (ck / "latest.json").write_text('{"step": 99, "dir": "step_00000099"}')
    got, problems = cm.resolve_resume()
    assert got.name == "step_00000010" and len(problems) == 2 and "step_00000099" in problems[0]
    (ck / "step_00000010" / "state.json").write_text("{")
    got, problems = cm.resolve_resume()
    assert got is None and "corrupt JSON" in problems[-1]
    assert (ck / "step_00000010").is_dir()  # nothing is set aside when there is no good one


def test_writes_leave_no_temporaries_and_nan_is_never_saved(tmp_path):
    model, opt, sched = _parts()
    cm = CheckpointManager(tmp_path, keep_last=1)
    cm.save(1, model, opt, sched, _state(1, loss=0.5))
    with pytest.raises(ResumeError, match="refusing to save step 2: loss is nan"):
        cm.save(2, model, opt, sched, _state(2, loss=float("nan")))
    names = sorted(p.name for p in (tmp_path / "checkpoints").iterdir())
    assert names == ["latest.json", "step_00000001"]  # the good one was not pruned, nothing half-written


def test_pruning_never_deletes_the_checkpoint_just_written(tmp_path):
    model, opt, sched = _parts()
    old = CheckpointManager(tmp_path / "run", keep_last=2)
    for step in (500, 600):
        old.save(step, model, opt, sched, _state(step))
    new = CheckpointManager(tmp_path / "run", keep_last=2)
    path = new.save(5, model, opt, sched, _state(5))
    assert path.is_dir() and new.latest() == path
    assert sorted(p.name for p in (tmp_path / "run" / "checkpoints").glob("step_*")) == \
        ["step_00000005", "step_00000600"]


def test_fresh_run_into_a_folder_with_a_run_is_refused(tmp_path):
    out = tmp_path / "run"
    run_guard.check_out_dir(out, resume=False, overwrite=False)  # new folder: fine
    out.mkdir()
    (out / "metrics.jsonl").write_text('{"step": 1}\n')
    (out / "checkpoints").mkdir()
    with pytest.raises(run_guard.GuardError, match="already holds a run .*--resume.*--overwrite"):
        run_guard.check_out_dir(out, resume=False, overwrite=False)
    assert (out / "metrics.jsonl").exists()
    run_guard.check_out_dir(out, resume=True, overwrite=False)
    run_guard.check_out_dir(out, resume=False, overwrite=True)
    assert run_guard.holds_run(out) == []
    (tmp_path / "f").write_text("x")
    with pytest.raises(run_guard.GuardError, match="is a file"):
        run_guard.check_out_dir(tmp_path / "f", resume=False, overwrite=False)


def test_non_finite_loss_stops_with_step_ids_and_last_good_checkpoint():
    run_guard.check_finite_loss(3, 0.25, ["a/0/1"], None)
    with pytest.raises(run_guard.NonFiniteLoss) as e:
        run_guard.check_finite_loss(7, float("inf"), [f"warehouse/1/{i}" for i in range(10)], "runs/x/step_5")
    msg = str(e.value)
    assert msg.startswith("step 7: loss is inf") and "warehouse/1/0" in msg and "(+2 more)" in msg
    assert "runs/x/step_5" in msg and "--resume" in msg and e.value.sample_ids[-1] == "warehouse/1/9"


def test_dataset_manifest_is_checked(tmp_path):
    from shard_fixtures import write_shards

    from datagen import manifest
    from datagen.writer import ShardInfo, sha256_file

    ds = tmp_path / "ds"
    with pytest.raises(run_guard.GuardError, match="no manifest.json"):
        run_guard.dataset_fingerprint(ds)
    shards = write_shards(ds, 4, h=6, w=8, per_shard=2)
    manifest.start_run(ds, {"scene": "synthetic"}, 2, manifest.run_record([], "local", 1))
    p0 = shards / "part-00000.parquet"
    manifest.record_shard(ds, ShardInfo(p0.name, 2, 0, 2, sha256_file(p0), p0.stat().st_size))
    with pytest.raises(run_guard.GuardError, match=r"incomplete \(1 of 2 shards missing"):
        run_guard.dataset_fingerprint(ds)
    before = run_guard.dataset_fingerprint(ds, allow_incomplete=True)
    p1 = shards / "part-00001.parquet"
    manifest.record_shard(ds, ShardInfo(p1.name, 2, 2, 4, sha256_file(p1), p1.stat().st_size))
    now = run_guard.dataset_fingerprint(ds)
    with pytest.raises(run_guard.GuardError, match=r"shards changed .*added \['part-00001.parquet'\]"):
        run_guard.check_same_dataset(before, now)
    run_guard.check_same_dataset(now, run_guard.dataset_fingerprint(ds / "shards"))  # DIR/shards works too
    p1.unlink()
    with pytest.raises(run_guard.GuardError, match="missing on disk"):
        run_guard.dataset_fingerprint(ds)


@pytest.mark.parametrize("key,value,expect", [
    ("optim.clip_grad_norm", math.nan, "optim.clip_grad_norm"),
    ("optim.min_lr_ratio", -0.1, "optim.min_lr_ratio"),
    ("loss.ssi", -1.0, "loss.ssi"),
    ("seed", -3, "seed"),
    ("optim.lr", math.inf, "optim.lr"),
    ("data.augment.hue_jitter", 2.0, "data.augment.hue_jitter"),
])
def test_config_range_problems_name_the_key(key, value, expect):
    from trainer.run.config import TrainConfig

    cfg = TrainConfig()
    assert run_guard.config_range_problems(cfg) == []
    obj = cfg
    *path, last = key.split(".")
    for p in path:
        obj = getattr(obj, p)
    setattr(obj, last, value)
    problems = run_guard.config_range_problems(cfg)
    assert [k for k, _ in problems] == [expect], problems


def test_all_zero_loss_weights_are_refused():
    from trainer.run.config import TrainConfig

    cfg = TrainConfig()
    for k in ("ssi", "gm", "anchor", "rssim"):
        setattr(cfg.loss, k, 0.0)
    assert run_guard.config_range_problems(cfg) == [("loss", "at least one loss weight must be > 0")]


# -- through Trainer.fit (a real tiny vitt Any2Full on synthetic shards) -----------------------------
@pytest.fixture(scope="module")
def shards(tmp_path_factory):
    from shard_fixtures import write_shards

    return write_shards(tmp_path_factory.mktemp("fit_data") / "render", n=12, per_shard=6, row_group=3)


def _cfg(shards, out, **optim):
    from shard_fixtures import tiny_fit_config

    return tiny_fit_config(shards, out, optim)


def test_fit_refuses_a_fresh_run_into_a_run_and_resumes_past_a_corrupt_last_checkpoint(shards, tmp_path):
    from trainer.training.fit import Trainer

    full = Trainer(_cfg(shards, tmp_path / "a")).fit()
    with pytest.raises(run_guard.GuardError, match="already holds a run"):
        Trainer(_cfg(shards, tmp_path / "a")).fit()
    assert (tmp_path / "a" / "model.safetensors").is_file()  # the refused run touched nothing
    b = tmp_path / "b"
    Trainer(_cfg(shards, b)).fit(stop_after=4)
    optim = b / "checkpoints" / "step_00000004" / "optim.pt"
    os.truncate(optim, optim.stat().st_size // 3)  # the last save did not reach the disk whole
    again = Trainer(_cfg(shards, b)).fit(resume=True)  # falls back to step 2
    assert [h["step"] for h in again["history"]] == [3, 4]
    assert [h["loss"] for h in again["history"]] == [h["loss"] for h in full["history"][2:]]
    assert (b / "checkpoints" / "corrupt-step_00000004").is_dir()
    redo = Trainer(_cfg(shards, tmp_path / "a")).fit(overwrite=True)
    assert [h["loss"] for h in redo["history"]] == [h["loss"] for h in full["history"]]


def test_fit_stops_on_a_non_finite_loss_without_saving(shards, tmp_path):
    from trainer.training.fit import Trainer

    out = tmp_path / "nan"
    # a learning rate of 1e30 without clipping blows the SAPE weights up: the loss turns non-finite
    with pytest.raises(run_guard.NonFiniteLoss) as e:
        Trainer(_cfg(shards, out, lr=1e30, clip_grad_norm=0.0, steps=8)).fit()
    assert e.value.step >= 2 and len(e.value.sample_ids) == 2 and "stopped without stepping or saving" in str(e.value)
    steps = sorted(p.name for p in (out / "checkpoints").glob("step_*")) if (out / "checkpoints").is_dir() else []
    saved = [int(s[5:]) for s in steps]
    assert all(s < e.value.step for s in saved)  # nothing saved at or after the bad step


def test_fit_reads_the_dataset_manifest(tmp_path):
    """An incomplete datagen dataset is refused; a resume whose shards changed since the run started
    is refused (the sample order would differ) unless --allow-data-mismatch."""
    import shutil

    from shard_fixtures import write_shards

    from datagen import manifest
    from datagen.writer import ShardInfo, sha256_file
    from trainer.training.fit import Trainer

    ds = tmp_path / "ds"
    sh = write_shards(ds, 12, per_shard=6, row_group=3)
    manifest.start_run(ds, {"scene": "synthetic"}, 2, manifest.run_record([], "local", 1))

    def record(j):
        p = sh / f"part-{j:05d}.parquet"
        manifest.record_shard(ds, ShardInfo(p.name, 6, 6 * j, 6 * j + 6, sha256_file(p), p.stat().st_size))

    record(0)
    run = tmp_path / "run"
    with pytest.raises(run_guard.GuardError, match=r"incomplete \(1 of 2 shards missing"):
        Trainer(_cfg(sh, run)).fit()
    assert not (run / "checkpoints").exists()
    record(1)
    Trainer(_cfg(sh, run)).fit(stop_after=2)
    other = write_shards(tmp_path / "other", 12, per_shard=6, row_group=3, seed=1)
    shutil.copy(other / "part-00001.parquet", sh / "part-00001.parquet")
    record(1)  # the dataset was re-rendered in part under the run
    with pytest.raises(run_guard.GuardError, match=r"shards changed .*replaced \['part-00001.parquet'\]"):
        Trainer(_cfg(sh, run)).fit(resume=True)
    res = Trainer(_cfg(sh, run), allow_data_mismatch=True).fit(resume=True)
    assert [h["step"] for h in res["history"]] == [3, 4]
