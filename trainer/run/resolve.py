"""One checkpoint resolver for fit, eval and predict: what a `--checkpoint` argument (or its absence)
names on disk.

Accepted, in this order:
- nothing: the newest training run under `runs/` of the current folder (`trainer fit`'s default
  out_dir parent): its final `model.safetensors` when the run finished, else its best / latest
  checkpoint;
- a run folder (the `out_dir` of `trainer fit`): its newest weights: the final `model.safetensors` of a
  finished run, else (a run stopped by `--stop-after`, a signal or a kill, or resumed for more steps
  since it finished) its latest checkpoint; `checkpoints/best/` is named as a checkpoint folder;
- a checkpoint folder (`sape.safetensors` + `state.json`);
- a weights file: our `.safetensors` or an official Any2Full / DA-v2 `.pth` / `.pth.tar`.
Every failure is a `CheckpointNotFound` naming the path and what was looked for.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

RUNS_DIR = "runs"
FINAL_WEIGHTS = "model.safetensors"


class CheckpointNotFound(FileNotFoundError):
    """No checkpoint where one was named (or, with none named, no training run under runs/)."""


@dataclass(frozen=True)
class Resolved:
    """kind: "checkpoint" (a trainer checkpoint folder) or "weights" (a file); path: that folder or file;
    run_dir: the training run it belongs to, when known (its config.yaml defines the held-out split)."""

    kind: str
    path: Path
    run_dir: Path | None


def _run_of(p: Path) -> Path | None:
    for cand in (p, p.parent, p.parent.parent):
        if (cand / "config.yaml").is_file():
            return cand
    return None


def _step_of_weights(path: Path) -> int | None:
    """The training step `trainer fit` recorded in a final weights file (None when it recorded none)."""
    from trainer.model.checkpoint import read_metadata

    try:
        return int(read_metadata(path).get("step", ""))
    except (ValueError, OSError):
        return None


def _from_run(run: Path) -> Resolved:
    """A run folder's newest weights (module docstring)."""
    from trainer.run.state import BEST, STATE_FILE, CheckpointManager, ResumeError, read_state

    ck, final = run / "checkpoints", run / FINAL_WEIGHTS
    try:
        latest = CheckpointManager(run, 1).latest()
        latest_step = read_state(latest).get("step") if latest is not None else None
    except ResumeError as e:
        if not final.is_file():
            raise CheckpointNotFound(str(e)) from None
        latest, latest_step = None, None
    if final.is_file():
        step = _step_of_weights(final)
        if latest is None or step is None or not isinstance(latest_step, int) or step >= latest_step:
            return Resolved("weights", final, run)
    if latest is not None:
        return Resolved("checkpoint", latest, run)
    if (ck / BEST / STATE_FILE).is_file():
        return Resolved("checkpoint", ck / BEST, run)
    raise CheckpointNotFound(f"{run}: run folder without checkpoints (no {FINAL_WEIGHTS}, {ck}/latest.json or "
                             f"{ck}/{BEST})")


def newest_run(root: str | Path = RUNS_DIR) -> Path:
    """The most recently written training run under `root` (by its newest checkpoint or final weights)."""
    root = Path(root)
    runs = [p for p in root.iterdir() if p.is_dir() and (p / "config.yaml").is_file()] if root.is_dir() else []
    if not runs:
        raise CheckpointNotFound(f"{root}/: no training run found (run `trainer fit` first, or pass --checkpoint)")

    def stamp(run: Path) -> float:
        files = [run / FINAL_WEIGHTS, run / "checkpoints" / "latest.json", run / "config.yaml"]
        return max(f.stat().st_mtime for f in files if f.exists())

    return max(runs, key=stamp)


def resolve_checkpoint(path: str | Path | None) -> Resolved:
    """What `path` names (module docstring); None = the newest run under ./runs."""
    if path is None:
        return _from_run(newest_run())
    p = Path(path)
    if p.is_dir():
        from trainer.run.state import STATE_FILE

        if (p / "checkpoints").is_dir() or (p / FINAL_WEIGHTS).is_file():
            return _from_run(p)
        if (p / STATE_FILE).is_file():
            return Resolved("checkpoint", p, _run_of(p.parent))
        raise CheckpointNotFound(f"{p}: neither a run folder (no checkpoints/ or {FINAL_WEIGHTS}) nor a checkpoint "
                                 f"folder (no {STATE_FILE})")
    if p.is_file():
        return Resolved("weights", p, _run_of(p.parent) if p.name == FINAL_WEIGHTS else None)
    if p.name == FINAL_WEIGHTS and (p.parent / "checkpoints").is_dir():  # a run stopped before its last step
        try:
            stopped = _from_run(p.parent)
        except CheckpointNotFound:
            stopped = None
        if stopped is not None:
            raise CheckpointNotFound(f"{p}: not written: the run stopped before its last step; its newest checkpoint "
                                     f"is {stopped.path} (--checkpoint {p.parent} picks it; `trainer fit --resume` "
                                     "finishes the run)")
    raise CheckpointNotFound(f"{p}: checkpoint not found")


def run_config(run_dir: Path | None) -> dict:
    """The config.yaml `trainer fit` wrote in a run folder ({} when there is none or it is unreadable)."""
    import yaml

    if run_dir is None or not (run_dir / "config.yaml").is_file():
        return {}
    try:
        d = yaml.safe_load((run_dir / "config.yaml").read_text()) or {}
    except (OSError, yaml.YAMLError):
        return {}
    return d if isinstance(d, dict) else {}


def load_model(path: str | Path | None, device, input_size: int | None = None, **overrides):
    """(model in eval mode, description, (run folder or None, training config dict)) for what
    `resolve_checkpoint(path)` finds. A checkpoint folder rebuilds the frozen backbone as the run built
    it (its state.json config) and loads the SAPE; a weights file is our safetensors model file or an
    official Any2Full .pth / .pth.tar (`trainer.model.checkpoint.model_from_checkpoint`, which takes
    `encoder`, `mode`, `min_depth`, `max_depth` and `input_size` overrides). The config is the
    checkpoint's own, else the run's config.yaml, else {}."""
    from trainer.model.checkpoint import CheckpointError, model_from_checkpoint
    from trainer.run.config import config_from_dict
    from trainer.run.runtime import build_model
    from trainer.run.state import ResumeError, load_trainable, read_state

    r = resolve_checkpoint(path)
    if r.kind == "checkpoint":
        try:
            st = read_state(r.path)
        except ResumeError as e:
            raise CheckpointNotFound(str(e)) from None
        cfg = config_from_dict(st["config"], f"{r.path}/state.json")
        model = build_model(cfg, device)
        load_trainable(model, r.path / "sape.safetensors")
        return model.eval(), f"{r.path} (step {st['step']})", (r.run_dir, st["config"])
    if input_size:
        overrides["input_size"] = input_size
    try:
        model = model_from_checkpoint(r.path, **{k: v for k, v in overrides.items() if v is not None})
    except CheckpointError as e:
        raise CheckpointNotFound(str(e)) from None
    return model.to(device).eval(), str(r.path), (r.run_dir, run_config(r.run_dir))
