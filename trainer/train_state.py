"""Resumable training state on disk: checkpoints written atomically, last K kept plus the best.

Layout under `<out_dir>/checkpoints/`:
    step_00001000/   sape.safetensors  the trainable (SAPE) parameters, safetensors
                     optim.pt          optimizer + LR-scheduler state dicts (tensors and numbers only,
                                       loaded with torch.load(weights_only=True))
                     state.json        step, micro-batches consumed, best AbsREL, python / numpy / torch
                                       RNG states (JSON, no pickle), the resolved config
    best/            the same files for the step with the lowest validation AbsREL
    latest.json      {"step": N, "dir": "step_0000000N"}

A checkpoint directory is written as `<name>.tmp-<pid>/` and renamed into place, so a killed run
leaves either the previous checkpoint or the new one, never half of one. The frozen backbone is not
copied into every checkpoint (hundreds of MB for ViT-L); `state.json` records how it was built
(encoder, mode, backbone weights path, init seed) and `trainer.evaluate` rebuilds it from that.
"""

from __future__ import annotations

import json
import os
import random
import shutil
from pathlib import Path

import numpy as np
import torch
from safetensors.torch import load_file, save_file

SAPE_FILE = "sape.safetensors"
OPTIM_FILE = "optim.pt"
STATE_FILE = "state.json"
LATEST = "latest.json"
BEST = "best"


class ResumeError(ValueError):
    """A checkpoint that cannot be resumed from (missing, corrupt or from another model)."""


def atomic_write_text(path: Path, text: str) -> None:
    """Write text under a temporary name, then rename it into place (readers never see half a file)."""
    tmp = path.with_name(f"{path.name}.tmp-{os.getpid()}")
    tmp.write_text(text)
    os.replace(tmp, path)


def rng_state() -> dict:
    """Python, numpy (legacy global) and torch RNG states as JSON-able data."""
    py = random.getstate()
    np_state = np.random.get_state()
    out = {
        "python": [py[0], list(py[1]), py[2]],
        "numpy": [np_state[0], np_state[1].tolist(), int(np_state[2]), int(np_state[3]), float(np_state[4])],
        "torch": torch.get_rng_state().tolist(),
    }
    if torch.cuda.is_available():
        out["cuda"] = [s.tolist() for s in torch.cuda.get_rng_state_all()]
    return out


def set_rng_state(state: dict) -> None:
    v, inner, gauss = state["python"]
    random.setstate((v, tuple(inner), gauss))
    n = state["numpy"]
    np.random.set_state((n[0], np.array(n[1], dtype=np.uint32), n[2], n[3], n[4]))
    torch.set_rng_state(torch.tensor(state["torch"], dtype=torch.uint8))
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all([torch.tensor(s, dtype=torch.uint8) for s in state["cuda"]])


def trainable_state(model: torch.nn.Module) -> dict[str, torch.Tensor]:
    return {n: p.detach().cpu().contiguous() for n, p in model.named_parameters() if p.requires_grad}


def load_trainable(model: torch.nn.Module, path: Path) -> None:
    """Load SAPE weights saved by `save`; every trainable parameter must be present with its shape."""
    try:
        tensors = load_file(str(path))
    except Exception as e:  # safetensors raises its own error types for truncated files
        raise ResumeError(f"{path}: unreadable safetensors file: {e}") from None
    params = dict(model.named_parameters())
    want = {n for n, p in params.items() if p.requires_grad}
    missing, unexpected = sorted(want - set(tensors)), sorted(set(tensors) - set(params))
    bad = [n for n, t in tensors.items() if n in params and tuple(t.shape) != tuple(params[n].shape)]
    if missing or unexpected or bad:
        raise ResumeError(f"{path}: does not match the model: missing {missing[:5]}, unexpected {unexpected[:5]}, "
                          f"shape mismatch {bad[:5]}")
    with torch.no_grad():
        for n, t in tensors.items():
            params[n].copy_(t.to(params[n].device, params[n].dtype))


class CheckpointManager:
    def __init__(self, out_dir: str | Path, keep_last: int):
        self.dir = Path(out_dir) / "checkpoints"
        self.keep_last = int(keep_last)

    def _write_dir(self, name: str, model, optimizer, scheduler, state: dict) -> Path:
        self.dir.mkdir(parents=True, exist_ok=True)
        final = self.dir / name
        tmp = self.dir / f"{name}.tmp-{os.getpid()}"
        if tmp.exists():
            shutil.rmtree(tmp)
        tmp.mkdir()
        save_file(trainable_state(model), str(tmp / SAPE_FILE))
        if optimizer is not None:
            torch.save({"optimizer": optimizer.state_dict(), "scheduler": scheduler.state_dict()}, tmp / OPTIM_FILE)
        (tmp / STATE_FILE).write_text(json.dumps(state, indent=1))
        old = None
        if final.exists():  # replace an existing directory: move it aside first, then swap in
            old = self.dir / f"{name}.old-{os.getpid()}"
            os.replace(final, old)
        os.replace(tmp, final)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
        return final

    def save(self, step: int, model, optimizer, scheduler, state: dict) -> Path:
        name = f"step_{step:08d}"
        path = self._write_dir(name, model, optimizer, scheduler, state)
        atomic_write_text(self.dir / LATEST, json.dumps({"step": step, "dir": name}))
        self._prune()
        return path

    def save_best(self, model, state: dict) -> Path:
        return self._write_dir(BEST, model, None, None, state)

    def _prune(self) -> None:
        steps = sorted(p for p in self.dir.glob("step_*") if p.is_dir() and ".tmp-" not in p.name)
        for p in steps[:-self.keep_last]:
            shutil.rmtree(p, ignore_errors=True)

    def latest(self) -> Path | None:
        f = self.dir / LATEST
        if not f.is_file():
            return None
        try:
            name = json.loads(f.read_text())["dir"]
        except (ValueError, KeyError) as e:
            raise ResumeError(f"{f}: corrupt ({e})") from None
        p = self.dir / name
        if not (p / STATE_FILE).is_file():
            raise ResumeError(f"{f}: points to {p}, which has no {STATE_FILE}")
        return p


def read_state(ckpt: Path) -> dict:
    f = Path(ckpt) / STATE_FILE
    try:
        return json.loads(f.read_text())
    except FileNotFoundError:
        raise ResumeError(f"{f}: not found (not a trainer checkpoint directory)") from None
    except ValueError as e:
        raise ResumeError(f"{f}: corrupt JSON ({e})") from None


def load_optim(ckpt: Path, optimizer, scheduler) -> None:
    f = Path(ckpt) / OPTIM_FILE
    try:
        d = torch.load(f, map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise ResumeError(f"{f}: not found") from None
    optimizer.load_state_dict(d["optimizer"])
    scheduler.load_state_dict(d["scheduler"])
