"""issue 33 item 6: a run folder names its newest weights (`trainer.run.resolve`), and a run that stops before
its last step (`--stop-after`, SIGTERM, Ctrl-C) says where its checkpoint is and how to continue."""

from __future__ import annotations

import json
import os
import signal
import types

import pytest
import torch

from trainer.cli import main
from trainer.model.any2full import Any2Full
from trainer.model.checkpoint import save_checkpoint
from trainer.run.resolve import CheckpointNotFound, resolve_checkpoint


def fake_checkpoint(run, step: int) -> None:
    """A checkpoint folder as CheckpointManager.save leaves it (state.json + latest.json; the weights are not read)."""
    d = run / "checkpoints" / f"step_{step:08d}"
    d.mkdir(parents=True)
    (d / "state.json").write_text(json.dumps({"step": step}))
    (run / "checkpoints" / "latest.json").write_text(json.dumps({"step": step, "dir": d.name}))


def test_a_run_folder_names_its_newest_weights(tmp_path, monkeypatch):
    run = tmp_path / "runs" / "tiny_cpu"
    run.mkdir(parents=True)
    (run / "config.yaml").write_text("out_dir: runs/tiny_cpu\n")
    (run / "checkpoints" / "best").mkdir(parents=True)
    (run / "checkpoints" / "best" / "state.json").write_text(json.dumps({"step": 2}))
    fake_checkpoint(run, 3)
    # stopped at step 3 (best is step 2): the newest checkpoint, not best
    r = resolve_checkpoint(run)
    assert (r.kind, r.path, r.run_dir) == ("checkpoint", run / "checkpoints" / "step_00000003", run)
    # the README's old file path says where the checkpoint is instead of "not found"
    with pytest.raises(CheckpointNotFound, match=r"model.safetensors: not written: the run stopped before its last "
                                                 r"step; its newest checkpoint is .*step_00000003 \(--checkpoint "):
        resolve_checkpoint(run / "model.safetensors")
    # finished at step 6: its final weights
    torch.manual_seed(0)
    model = Any2Full("vitt", input_size=42)
    fake_checkpoint(run, 6)
    save_checkpoint(model, run / "model.safetensors", {"step": 6})
    assert resolve_checkpoint(run).path == run / "model.safetensors"
    monkeypatch.chdir(tmp_path)  # no --checkpoint: the newest run under runs/, the same rule
    assert resolve_checkpoint(None).path.resolve() == run / "model.safetensors"
    # resumed for more steps and stopped again at 8: the checkpoint is newer than the final file
    fake_checkpoint(run, 8)
    assert resolve_checkpoint(run).path == run / "checkpoints" / "step_00000008"


def _fit_args(tmp_path, monkeypatch, behaviour):
    """`trainer fit` with its config loader and Trainer replaced: `behaviour(cfg)` plays the run."""
    import trainer.commands.fit as fit_cmd

    out = tmp_path / "runs" / "tiny_cpu"
    cfg = types.SimpleNamespace(out_dir=str(out), optim=types.SimpleNamespace(steps=6),
                                checkpoint=types.SimpleNamespace(every=2), skipped_sources=[])

    class FakeTrainer:
        def __init__(self, cfg, allow_data_mismatch=False):
            self.cfg = cfg

        def fit(self, resume=False, stop_after=None, overwrite=False):
            behaviour(self.cfg, stop_after)
            return {}

    monkeypatch.setattr(fit_cmd, "load_config", lambda path, over: cfg)
    monkeypatch.setattr(fit_cmd, "Trainer", FakeTrainer)
    return out


def test_a_stopped_fit_says_where_its_checkpoint_is(tmp_path, monkeypatch, capsys):
    def stop_after(cfg, n):  # --stop-after 3: step 3's checkpoint, no model.safetensors
        fake_checkpoint(tmp_path / "runs" / "tiny_cpu", 3)

    out = _fit_args(tmp_path, monkeypatch, stop_after)
    argv = ["fit", "--config", "configs/train/tiny_cpu.yaml", "--set", "optim.steps=6", "--stop-after", "3"]
    assert main(argv) == 0
    said = capsys.readouterr().out
    assert (f"trainer fit: stopped (--stop-after 3) at step 3 of 6: its checkpoint is {out}/checkpoints/step_00000003"
            f" ({out}/model.safetensors is written when the run finishes); continue with `trainer fit --config "
            f"configs/train/tiny_cpu.yaml --set optim.steps=6 --resume`; `--checkpoint {out}` evaluates") in said, said

    def sigterm(cfg, n):  # a scheduler's SIGTERM after step 2's checkpoint
        fake_checkpoint(tmp_path / "b" / "runs" / "tiny_cpu", 2)
        os.kill(os.getpid(), signal.SIGTERM)

    out = _fit_args(tmp_path / "b", monkeypatch, sigterm)
    before = signal.getsignal(signal.SIGTERM)
    assert main(["fit", "--config", "c.yaml"]) == 128 + signal.SIGTERM
    err = capsys.readouterr().err
    assert f"trainer fit: stopped (SIGTERM) at step 2 of 6: its checkpoint is {out}/checkpoints/step_00000002" in err
    assert "continue with `trainer fit --config c.yaml --resume`" in err
    assert signal.getsignal(signal.SIGTERM) == before  # the handler is the caller's again

    def finished(cfg, n):
        run = tmp_path / "c" / "runs" / "tiny_cpu"
        fake_checkpoint(run, 6)
        (run / "model.safetensors").write_bytes(b"")

    _fit_args(tmp_path / "c", monkeypatch, finished)
    assert main(["fit", "--config", "c.yaml", "--stop-after", "10"]) == 0
    assert "stopped" not in capsys.readouterr().out
