"""Resumable training state on disk: checkpoints written atomically, last K kept plus the best.

Layout under `<out_dir>/checkpoints/`:
    step_00001000/   sape.safetensors  the trainable parameters, safetensors: the SAPE, and with
                                       `model.train_backbone` the DA-v2 encoder and DPT head too
                     optim.pt          optimizer + LR-scheduler state dicts (tensors and numbers only,
                                       loaded with torch.load(weights_only=True))
                     state.json        step, micro-batches consumed, best AbsREL, python / numpy / torch
                                       RNG states (JSON, no pickle), the resolved config
    best/            the same files for the step with the lowest validation AbsREL
    latest.json      {"step": N, "dir": "step_0000000N"}

A checkpoint directory is written as `<name>.tmp-<pid>/`, every file and the directory fsynced, and
renamed into place (then the parent fsynced), so a killed run or a power cut leaves either the
previous checkpoint or the new one, never half of one. `resolve_resume` still verifies what it
loads: when the newest checkpoint is unreadable (a truncated `optim.pt` from a disk that lied about
its fsync, a file damaged later) it falls back to the newest one that loads, and says so. A frozen backbone is not
copied into every checkpoint (hundreds of MB for ViT-L); `state.json` records how it was built
(encoder, mode, backbone weights path, init seed) and `trainer.run.resolve` rebuilds it from that. A
training backbone (`model.train_backbone`) is trainable, so it is saved and loaded with the SAPE.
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

from scenes.atomic import atomic_write_text as _atomic_write_text
from scenes.atomic import fsync_dir

SAPE_FILE = "sape.safetensors"
OPTIM_FILE = "optim.pt"
STATE_FILE = "state.json"
LATEST = "latest.json"
BEST = "best"


class ResumeError(ValueError):
    """A checkpoint that cannot be resumed from (missing, corrupt or from another model)."""


def fsync_path(path: str | os.PathLike) -> None:
    """fsync a file, or a directory (best effort where a filesystem cannot fsync directories)."""
    if os.path.isdir(path):
        fsync_dir(path)
        return
    with open(path, "rb+") as f:
        os.fsync(f.fileno())


def atomic_write_text(path: Path, text: str) -> None:
    """Write text under a temporary name, fsync it, rename it into place and fsync the folder
    (scenes.atomic): readers never see half a file; after a crash the file is the old or the new one."""
    _atomic_write_text(path, text)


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
        try:
            save_file(trainable_state(model), str(tmp / SAPE_FILE))
            if optimizer is not None:
                torch.save({"optimizer": optimizer.state_dict(), "scheduler": scheduler.state_dict()}, tmp / OPTIM_FILE)
            (tmp / STATE_FILE).write_text(json.dumps(state, indent=1))
            for f in tmp.iterdir():
                fsync_path(f)
            fsync_path(tmp)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)  # e.g. a full disk: no half checkpoint is left
            raise
        old = None
        if final.exists():  # replace an existing directory: move it aside first, then swap in
            old = self.dir / f"{name}.old-{os.getpid()}"
            os.replace(final, old)
        os.replace(tmp, final)
        fsync_path(self.dir)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
        return final

    def save(self, step: int, model, optimizer, scheduler, state: dict) -> Path:
        """Write step `step`'s checkpoint, point latest.json at it, then prune to `keep_last`.

        Refuses a state whose loss is not finite (the caller stops first, see trainer.run.guard), so
        a NaN never becomes a checkpoint nor prunes good ones."""
        for key in ("loss", "val_absrel"):
            v = state.get(key)
            if isinstance(v, float) and not np.isfinite(v):
                raise ResumeError(f"{self.dir}: refusing to save step {step}: {key} is {v}")
        name = f"step_{step:08d}"
        path = self._write_dir(name, model, optimizer, scheduler, state)
        atomic_write_text(self.dir / LATEST, json.dumps({"step": step, "dir": name}))
        self._prune(keep=path)
        return path

    def save_best(self, model, state: dict) -> Path:
        return self._write_dir(BEST, model, None, None, state)

    def _steps(self) -> list[Path]:
        """Finished step folders, oldest first (by step number, not by name)."""
        out = []
        for p in self.dir.glob("step_*"):
            tail = p.name[len("step_"):]
            if p.is_dir() and tail.isdigit():
                out.append((int(tail), p))
        return [p for _, p in sorted(out)]

    def _prune(self, keep: Path | None = None) -> None:
        """Keep the newest `keep_last` step folders; never the one just written (`keep`)."""
        steps = [p for p in self._steps() if p != keep]
        for p in steps[:max(0, len(steps) - (self.keep_last - (keep is not None)))]:
            shutil.rmtree(p, ignore_errors=True)

    def resolve_resume(self, warn=None, set_aside: bool = True) -> tuple[Path | None, list[str]]:
        """The newest checkpoint that loads (latest.json's first, then step folders newest first) and
        the problems of the newer ones it skipped; (None, problems) when there is none.

        `warn(msg)` (optional) is called once per skipped checkpoint. With `set_aside`, a skipped step
        folder is renamed `corrupt-step_N` (kept for inspection, never loaded or counted by pruning)
        once a good one is found, so the resumed run's own checkpoints are not pruned in its favour."""
        problems: list[str] = []
        candidates: list[Path] = []
        try:
            latest = self.latest()
        except ResumeError as e:
            latest = None
            problems.append(str(e))
        if latest is not None:
            candidates.append(latest)
        candidates += [p for p in reversed(self._steps()) if p not in candidates]
        bad: list[Path] = []
        for p in candidates:
            try:
                verify_checkpoint(p)
            except ResumeError as e:
                problems.append(str(e))
                bad.append(p)
                if warn is not None:
                    warn(f"skipping unreadable checkpoint: {e}")
                continue
            if set_aside:
                for b in bad:
                    if b.is_dir():
                        os.replace(b, b.with_name(f"corrupt-{b.name}"))
            return p, problems
        return None, problems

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


def _first_sentence(e: Exception) -> str:
    """The first sentence of a library's error (torch's run on for several lines)."""
    return str(e).splitlines()[0].split(". ")[0][:200] if str(e) else type(e).__name__


def read_optim(ckpt: Path) -> dict:
    """optim.pt of a checkpoint as {"optimizer": ..., "scheduler": ...}; ResumeError naming the file
    when it is missing, truncated or not what `save` wrote."""
    f = Path(ckpt) / OPTIM_FILE
    try:
        d = torch.load(f, map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise ResumeError(f"{f}: not found") from None
    except Exception as e:  # torch raises RuntimeError / EOFError / UnpicklingError for damaged files
        raise ResumeError(f"{f}: unreadable, truncated or corrupt ({_first_sentence(e)})") from None
    if not (isinstance(d, dict) and isinstance(d.get("optimizer"), dict) and isinstance(d.get("scheduler"), dict)):
        raise ResumeError(f"{f}: not an optimizer checkpoint (expected 'optimizer' and 'scheduler' state dicts)")
    return d


def verify_checkpoint(ckpt: Path) -> None:
    """Read every file of a step checkpoint without applying it; ResumeError names the bad file."""
    ckpt = Path(ckpt)
    st = read_state(ckpt)
    if not isinstance(st, dict) or not isinstance(st.get("step"), int) or "rng" not in st:
        raise ResumeError(f"{ckpt / STATE_FILE}: lacks step / rng (not a trainer checkpoint)")
    f = ckpt / SAPE_FILE
    try:
        load_file(str(f))
    except Exception as e:  # safetensors raises its own error types for truncated files
        raise ResumeError(f"{f}: unreadable safetensors file ({_first_sentence(e)})") from None
    read_optim(ckpt)


def load_optim(ckpt: Path, optimizer, scheduler) -> None:
    d = read_optim(ckpt)
    f = Path(ckpt) / OPTIM_FILE
    try:
        optimizer.load_state_dict(d["optimizer"])
        scheduler.load_state_dict(d["scheduler"])
    except (KeyError, ValueError, RuntimeError) as e:
        raise ResumeError(f"{f}: does not match this optimizer ({e})") from None
