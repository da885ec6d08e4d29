"""End to end on CPU: tiny shards + a tiny Hypersim tree -> `trainer fit` (real tiny `vitt` Any2Full, real
sensors patterns) -> the loss falls -> `trainer eval` prints the table -> interrupted + resumed == uninterrupted."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml
from reader_fixtures import write_tartanair, write_vkitti2
from shard_fixtures import write_hypersim, write_shards

from trainer.cli import main as trainer_main
from trainer.run.config import config_from_dict
from trainer.training.fit import Trainer, lr_factor
from trainer.training.logging_utils import read_jsonl

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    root = tmp_path_factory.mktemp("train_data")
    shards = write_shards(root / "render", n=24, per_shard=8, row_group=4)
    hs = write_hypersim(root / "hypersim", scenes=("ai_001_001", "ai_001_002"), frames=3)
    return shards, hs


def tiny_config(shards: Path, hs: Path, out: Path, **over) -> dict:
    cfg = {
        "out_dir": str(out), "seed": 3, "device": "cpu", "amp": "none", "deterministic": True,
        "model": {"encoder": "vitt", "mode": "fixed", "input_size": 42},
        "data": {
            "sources": [
                {"path": str(shards), "kind": "shards", "name": "render", "weight": 2.0},
                {"path": str(hs), "kind": "hypersim", "name": "hypersim", "weight": 1.0},
            ],
            "crop": [42, 56], "raw_input": "paper", "val_fraction": 0.2, "shuffle_buffer": 8, "num_workers": 0,
        },
        "optim": {"lr": 2e-3, "steps": 30, "warmup_steps": 3, "batch_size": 4, "grad_accum": 2,
                  "clip_grad_norm": 1.0, "min_lr_ratio": 0.1},
        "checkpoint": {"every": 10, "keep_last": 2},
        "log": {"every": 5, "image_every": 10, "tensorboard": True, "progress": False},
        "val": {"every": 15, "max_samples": 3, "patterns": ["paper"]},
    }
    for k, v in over.items():
        cfg[k] = {**cfg[k], **v} if isinstance(v, dict) else v
    return cfg


def losses(history):
    return [h["loss"] for h in history]


def test_fit_learns_checkpoints_and_logs(data, tmp_path, capsys):
    shards, hs = data
    out = tmp_path / "run"
    res = Trainer(config_from_dict(tiny_config(shards, hs, out))).fit()
    ls = losses(res["history"])
    assert len(ls) == 30
    assert sum(ls[-8:]) / 8 < 0.9 * sum(ls[:8]) / 8, ls  # the SAPE learns
    ck = out / "checkpoints"
    assert sorted(p.name for p in ck.glob("step_*")) == ["step_00000020", "step_00000030"]  # keep_last=2
    assert (ck / "best" / "sape.safetensors").is_file()
    assert json.loads((ck / "latest.json").read_text())["step"] == 30
    assert (out / "model.safetensors").is_file() and not list(ck.glob("*.tmp-*"))
    recs = read_jsonl(out / "metrics.jsonl")
    assert [r["step"] for r in recs if "loss" in r] == [5, 10, 15, 20, 25, 30]
    assert [r["step"] for r in recs if "val_absrel" in r] == [15, 30]
    assert list((out / "panels").glob("step_*.png")) and list((out / "tb").iterdir())

    # eval: the Markdown table with model and baseline rows, written as JSON; identical on a rerun
    # default patterns: the paper's image-space protocols + every baked raw_* column of the shards
    argv = ["eval", "--checkpoint", str(out), "--data", str(shards), "--split", "val"]
    assert trainer_main(argv + ["--out", str(tmp_path / "e1")]) == 0
    assert trainer_main(argv + ["--out", str(tmp_path / "e2")]) == 0
    r1 = json.loads((tmp_path / "e1" / "eval.json").read_text())
    r2 = json.loads((tmp_path / "e2" / "eval.json").read_text())
    assert r1["results"] == r2["results"]
    # the run's final weights file evaluates on the same held-out split (val_fraction from config.yaml beside it)
    assert trainer_main(["eval", "--checkpoint", str(out / "model.safetensors"), "--data", str(shards),
                         "--split", "val", "--out", str(tmp_path / "e3")]) == 0
    r3 = json.loads((tmp_path / "e3" / "eval.json").read_text())
    assert r3["n_samples"] == r1["n_samples"] > 0
    md = (tmp_path / "e1" / "eval.md").read_text()
    assert "| Any2Full |" in md and "| MDE + LS |" in md and "Sparse-LiDAR 64L AbsREL" in md
    assert r1["patterns"] == ["holes", "range_20_80", "random_500", "sfm_orb", "raw_lidar_hdl64", "raw_tof_ds77c"]
    for p in r1["patterns"]:
        assert r1["results"][p]["n"] > 0
        assert 0 < r1["results"][p]["model"]["absrel"] < 10
    # the Hypersim tree evaluates too (baked columns do not exist there and are reported as such)
    assert trainer_main(["eval", "--checkpoint", str(out / "model.safetensors"), "--data", str(hs),
                         "--split", "val", "--patterns", "hole,random(60),range(20~80),raw_lidar_hdl64"]) == 0
    assert "not available in this data: Sparse-LiDAR 64L" in capsys.readouterr().out


def test_resume_reproduces_uninterrupted_run(data, tmp_path):
    shards, hs = data
    over = {"optim": {"steps": 16}, "checkpoint": {"every": 4}, "val": {"every": 8, "max_samples": 2},
            "log": {"every": 2, "image_every": 0, "tensorboard": False, "progress": False}}
    full = Trainer(config_from_dict(tiny_config(shards, hs, tmp_path / "a", **over))).fit()
    cfg_b = config_from_dict(tiny_config(shards, hs, tmp_path / "b", **over))
    first = Trainer(cfg_b).fit(stop_after=7)  # "killed" after step 7: the last checkpoint is step 7
    assert len(first["history"]) == 7
    second = Trainer(cfg_b).fit(resume=True)
    assert losses(first["history"]) + losses(second["history"]) == losses(full["history"])
    strip = ("data_s", "step_s", "samples_per_s")

    def curve(d):
        return [{k: v for k, v in r.items() if k not in strip} for r in read_jsonl(d / "metrics.jsonl")]

    assert curve(tmp_path / "b") == curve(tmp_path / "a")


def test_lr_schedule_warmup_then_cosine():
    f = [lr_factor(s, 10, 110, "cosine", 0.0) for s in range(110)]
    assert f[0] == pytest.approx(0.1) and f[9] == pytest.approx(1.0)
    assert f[10] == pytest.approx(1.0) and f[60] == pytest.approx(0.5) and f[-1] < 1e-3
    assert all(a >= b for a, b in zip(f[10:], f[11:]))


def test_bad_inputs_give_one_clear_error(data, tmp_path, capsys):
    shards, hs = data
    good = tiny_config(shards, hs, tmp_path / "r")

    def fit_with(cfg: dict) -> str:
        path = tmp_path / "c.yaml"
        path.write_text(yaml.safe_dump(cfg))
        assert trainer_main(["fit", "--config", str(path)]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1
        return err[0]

    typo = json.loads(json.dumps(good))
    typo["optim"]["lrr"] = 1e-3
    assert "unknown key 'optim.lrr' (did you mean 'lr'?)" in fit_with(typo)
    wrong = json.loads(json.dumps(good))
    wrong["optim"]["steps"] = "many"
    assert "optim.steps: expected int" in fit_with(wrong)
    for key, value, needle in (("min_lr_ratio", -0.5, "optim.min_lr_ratio: must be in [0, 1]"),
                               ("clip_grad_norm", float("nan"), "optim.clip_grad_norm: expected a finite number")):
        bad = json.loads(json.dumps(good))
        bad["optim"][key] = value
        assert needle in fit_with(bad)
    crop = json.loads(json.dumps(good))
    crop["data"]["crop"] = [40, 56]
    assert "data.crop" in fit_with(crop)
    nocol = json.loads(json.dumps(good))
    nocol["data"]["sources"][0]["raw_input"] = "raw_lidar_hdl16"
    assert "missing shard column(s) raw_lidar_hdl16" in fit_with(nocol)
    broken = tmp_path / "broken"
    write_shards(broken, n=4, drop_columns=["K"])
    miss = json.loads(json.dumps(good))
    miss["data"]["sources"] = [{"path": str(broken / "shards")}]
    assert "missing shard column(s) K" in fit_with(miss)
    nodepth = write_hypersim(tmp_path / "hs_nodepth", frames=1, skip_depth=True)
    hsbad = json.loads(json.dumps(good))
    hsbad["data"]["sources"] = [{"path": str(nodepth), "kind": "hypersim"}]
    assert "depth file missing" in fit_with(hsbad)
    assert trainer_main(["fit", "--config", str(tmp_path / "nope.yaml")]) == 2
    assert "config file not found" in capsys.readouterr().err
    assert trainer_main(["fit", "--config", str(tmp_path / "c.yaml"), "--resume",
                         "--set", f"out_dir={tmp_path / 'empty'}",
                         "--set", f"data.sources=[{{path: {shards}}}]"]) == 2
    assert "no checkpoint found" in capsys.readouterr().err


def test_shipped_configs_read_datagen_default_paths(tmp_path, monkeypatch):
    """Every shipped training config reads what `datagen render --scene NAME` writes (data/NAME) for
    scene names of `scenes.names()`, plus data/hypersim; run from a folder holding exactly those."""
    import scenes
    from trainer.run.config import load_config

    root = Path(__file__).resolve().parents[2] / "configs" / "train"
    for name in scenes.names():
        write_shards(tmp_path / "data" / name, n=2, h=24, w=32, scene=name)
    write_hypersim(tmp_path / "data" / "hypersim", frames=1, h=24, w=32)
    # the paper's own mix (paper_vits_original.yaml) also reads VKITTI2 and TartanAir at data/<kind>
    write_vkitti2(tmp_path / "data" / "vkitti2", h=24, w=32, frames=1)
    write_tartanair(tmp_path / "data" / "tartanair", frames=1)
    monkeypatch.chdir(tmp_path)
    configs = sorted(p for p in root.glob("*.yaml") if not p.name.endswith("_render.yaml"))
    assert {"tiny_cpu.yaml", "paper_vits.yaml", "paper_vitl.yaml", "warehouse_tof.yaml"} <= {p.name for p in configs}
    for path in configs:
        cfg = load_config(path)
        assert cfg.data.sources, path
        for s in cfg.data.sources:
            assert Path(s.path).exists(), (path.name, s.path)
            assert s.name in set(scenes.names()) | {"hypersim", "vkitti2", "tartanair"}, (path.name, s.name)
            assert Path(s.path).resolve().is_relative_to((tmp_path / "data").resolve()), (path.name, s.path)
    p = load_config(root / "paper_vits.yaml")
    assert (p.optim.lr, p.optim.steps, p.optim.warmup_steps, p.optim.batch_size) == (5e-5, 224_000, 10_000, 16)
    assert (p.loss.ssi, p.loss.gm, p.loss.anchor, p.loss.rssim) == (0.5, 0.5, 0.5, 0.5)
    tiny = load_config(root / "tiny_cpu.yaml")  # discovery: every dataset under data/, weight 1 each
    assert sorted(s.name for s in tiny.data.sources) == sorted([*scenes.names(), "hypersim"])
    assert {s.weight for s in tiny.data.sources} == {1.0} and tiny.data.discover is None


def test_torchrun_ddp_two_ranks(data, tmp_path):
    """`torchrun --nproc_per_node=2` (gloo on CPU): the same fit code, ranks on disjoint data, one checkpoint."""
    import os
    import socket
    import subprocess
    import sys

    shards, hs = data
    cfg = tiny_config(shards, hs, tmp_path / "ddp", optim={"steps": 3, "warmup_steps": 1, "grad_accum": 1},
                      checkpoint={"every": 2}, val={"every": 0, "max_samples": 1},
                      log={"every": 1, "image_every": 0, "tensorboard": False, "progress": False})
    path = tmp_path / "ddp.yaml"
    path.write_text(yaml.safe_dump(cfg))
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    root = Path(__file__).resolve().parents[2]
    env = dict(os.environ, PYTHONPATH=str(root), OMP_NUM_THREADS="1")
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node=2", f"--master_port={port}",
           "-m", "trainer.cli", "fit", "--config", str(path)]
    r = subprocess.run(cmd, cwd=root, env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "world 2, micro-batch 2" in r.stdout
    recs = [x for x in read_jsonl(tmp_path / "ddp" / "metrics.jsonl") if "loss" in x]
    assert [x["step"] for x in recs] == [1, 2, 3]
    assert json.loads((tmp_path / "ddp" / "checkpoints" / "latest.json").read_text())["step"] == 3
