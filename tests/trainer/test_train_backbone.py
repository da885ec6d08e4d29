"""`model.train_backbone`: the tiny CPU recipe trains DA-v2 (encoder + DPT head) with the SAPE, its weights go into
every checkpoint, `--resume` continues exactly, and eval / predict / export load the trained backbone; the
paper recipes keep the backbone frozen."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
import yaml
from safetensors.torch import load_file, save_file
from shard_fixtures import write_shards

from trainer.cli import main as trainer_main
from trainer.model.any2full import is_sape_key
from trainer.run.config import ConfigError, config_from_dict
from trainer.run.resolve import load_model
from trainer.run.runtime import build_model
from trainer.run.state import ResumeError, load_trainable
from trainer.training.defaults import CONFIG_DIR
from trainer.training.fit import Trainer
from trainer.training.logging_utils import read_jsonl

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def shards(tmp_path_factory):
    return write_shards(tmp_path_factory.mktemp("bb_data") / "render", n=16, per_shard=8, row_group=4)


def config(shards: Path, out: Path, steps: int = 12, **optim) -> dict:
    return {
        "out_dir": str(out), "seed": 5, "device": "cpu", "amp": "none", "deterministic": True,
        "model": {"encoder": "vitt", "mode": "fixed", "input_size": 42, "train_backbone": True},
        "data": {"sources": [{"path": str(shards), "kind": "shards", "name": "render"}],
                 "crop": [42, 56], "raw_input": "paper", "val_fraction": 0.25, "shuffle_buffer": 8, "num_workers": 0},
        "optim": {"lr": 2e-3, "steps": steps, "warmup_steps": 2, "batch_size": 2, "grad_accum": 1,
                  "backbone_lr_mult": 0.5, **optim},
        "checkpoint": {"every": 4, "keep_last": 2},
        "log": {"every": 2, "image_every": 0, "tensorboard": False, "progress": False},
        "val": {"every": 6, "max_samples": 2, "patterns": ["paper"]},
    }


def dav2_state(model) -> dict[str, torch.Tensor]:
    return {n: p.detach().clone() for n, p in model.named_parameters() if not is_sape_key(n)}


def test_backbone_trains_is_saved_resumes_exactly_and_loads(shards, tmp_path):
    cfg = config_from_dict(config(shards, tmp_path / "a"))
    init = dav2_state(build_model(cfg, torch.device("cpu")))
    tr = Trainer(cfg)
    full = tr.fit()
    # two optimizer groups: the SAPE at lr, DA-v2 at lr * backbone_lr_mult
    assert [g["name"] for g in tr.opt.param_groups] == ["sape", "backbone"]
    assert tr.opt.param_groups[1]["initial_lr"] == pytest.approx(0.5 * tr.opt.param_groups[0]["initial_lr"])
    trained = dav2_state(tr.model)
    for key in ("pretrained.patch_embed.proj.weight", "pretrained.blocks.0.attn.qkv.weight",
                "depth_head.scratch.output_conv2.2.weight"):
        assert not torch.equal(trained[key], init[key]), key  # encoder and head both moved
    moved = sum(not torch.equal(trained[k], init[k]) for k in init)
    assert moved > 0.9 * len(init), (moved, len(init))

    # every checkpoint holds the backbone; eval / predict / export (load_model) rebuild the trained model
    ckpt_file = tmp_path / "a" / "checkpoints" / "step_00000012" / "sape.safetensors"
    assert set(trained) <= set(load_file(str(ckpt_file)))
    for name in ("a/checkpoints/step_00000012", "a/model.safetensors", "a"):
        model, _, _ = load_model(tmp_path / name, torch.device("cpu"))
        got = dav2_state(model)
        if name != "a":  # the run folder resolves to best/ (the lowest val AbsREL), possibly an earlier step
            assert all(torch.equal(got[k], trained[k]) for k in trained), name
        else:
            assert any(not torch.equal(got[k], init[k]) for k in init)

    # a checkpoint of a training backbone without its backbone weights is refused, not silently rebuilt at random
    sape_only = {k: v for k, v in load_file(str(ckpt_file)).items() if is_sape_key(k)}
    save_file(sape_only, str(tmp_path / "sape_only.safetensors"))
    with pytest.raises(ResumeError, match="missing"):
        load_trainable(build_model(cfg, torch.device("cpu")), tmp_path / "sape_only.safetensors")

    # killed after step 5, resumed: the same losses, the same curve, the same final weights (backbone included)
    cfg_b = config_from_dict(config(shards, tmp_path / "b"))
    first = Trainer(cfg_b).fit(stop_after=5)
    tb = Trainer(cfg_b)
    second = tb.fit(resume=True)
    assert [h["loss"] for h in first["history"] + second["history"]] == [h["loss"] for h in full["history"]]
    strip = ("data_s", "step_s", "samples_per_s")

    def curve(d):
        return [{k: v for k, v in r.items() if k not in strip} for r in read_jsonl(d / "metrics.jsonl")]

    assert curve(tmp_path / "b") == curve(tmp_path / "a")
    assert all(torch.equal(v, tb.model.state_dict()[k]) for k, v in tr.model.state_dict().items())

    # trainer eval on the run's held-out split scores the trained model
    assert trainer_main(["eval", "--checkpoint", str(tmp_path / "a" / "model.safetensors"), "--data", str(shards),
                         "--split", "val", "--patterns", "random(60)", "--out", str(tmp_path / "e")]) == 0


def test_frozen_backbone_stays_frozen_and_one_group(shards, tmp_path):
    raw = config(shards, tmp_path / "f", steps=3)
    raw["model"]["train_backbone"] = False
    raw["optim"].pop("backbone_lr_mult")
    cfg = config_from_dict(raw)
    init = dav2_state(build_model(cfg, torch.device("cpu")))
    tr = Trainer(cfg)
    tr.fit()
    assert len(tr.opt.param_groups) == 1
    assert all(torch.equal(v, init[k]) for k, v in dav2_state(tr.model).items())


def test_config_rules_and_shipped_recipes(shards, tmp_path):
    raw = config(shards, tmp_path / "c")
    raw["model"]["train_backbone"] = False
    with pytest.raises(ConfigError, match="optim.backbone_lr_mult: applies only with model.train_backbone"):
        config_from_dict(raw)
    raw["model"]["train_backbone"] = True
    raw["optim"]["backbone_lr_mult"] = 0.0
    with pytest.raises(ConfigError, match="optim.backbone_lr_mult: must be > 0"):
        config_from_dict(raw)
    # the paper recipes on the official DA-v2 weights freeze it; the tiny CPU recipe (no tiny weights exist) trains it
    for f in sorted(CONFIG_DIR.glob("paper_*.yaml")):
        assert not (yaml.safe_load(f.read_text()).get("model") or {}).get("train_backbone", False), f
    cpu = yaml.safe_load((CONFIG_DIR / "tiny_cpu.yaml").read_text())
    assert cpu["model"]["train_backbone"] is True and cpu["model"]["backbone_weights"] is None


def test_cpu_training_leaves_a_core_to_each_loader_worker(monkeypatch):
    from trainer.run.runtime import cpu_threads

    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    monkeypatch.setattr("os.sched_getaffinity", lambda pid: {0, 1}, raising=False)
    monkeypatch.setattr(torch, "get_num_threads", lambda: 2)
    assert cpu_threads(torch.device("cpu"), 1) == 1  # 2 cores, 1 worker: 1 thread
    assert cpu_threads(torch.device("cpu"), 0) is None  # 2 threads on 2 cores: kept
    assert cpu_threads(torch.device("cuda"), 1) is None
    monkeypatch.setenv("OMP_NUM_THREADS", "2")  # the user's choice wins
    assert cpu_threads(torch.device("cpu"), 1) is None
