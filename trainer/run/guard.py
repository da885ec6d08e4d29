"""Guards `trainer fit` runs against the faults that lose a run: a fresh run into a folder that holds
another, a non-finite loss, a dataset that is incomplete or not the one the run started on, and
config values outside their ranges. Each check is a plain function that raises one `GuardError`
whose message names the file or key, the problem and what to do.

Where `trainer.training.fit` calls them (one line each):
- `check_out_dir(out_dir, resume, overwrite)`            before anything is written to out_dir;
- `dataset_fingerprint(paths, allow_incomplete)`          when building the train stream; store the
  result in state.json and compare on resume with `check_same_dataset(saved, now)`;
- `NonFiniteWatch`                                        the same guard without a host sync per step:
  each micro-batch's loss and the step's gradient norm are checked on the device, a bad step is skipped
  there (fused Adam's `found_inf`), and `check(last_good)` (one sync) raises `check_finite_loss`'s error
  for the first bad step; fit calls it every step on the CPU, at log intervals on CUDA, and always
  before it validates or saves (so a NaN is never stepped, saved, nor allowed to prune checkpoints);
- `config_range_problems(cfg)`                            from trainer.run.config's check, one error per item.
"""

from __future__ import annotations

import math
import shutil
from pathlib import Path

RUN_MARKERS = ("metrics.jsonl", "checkpoints", "model.safetensors", "config.yaml")


class GuardError(ValueError):
    """A run that must not go on as asked (the message says what to do instead)."""


class NonFiniteLoss(GuardError):
    """The loss of a batch is NaN or infinite."""

    def __init__(self, message: str, step: int, sample_ids: list[str], last_good: str | None):
        super().__init__(message)
        self.step = step
        self.sample_ids = list(sample_ids)
        self.last_good = last_good


def holds_run(out_dir: str | Path) -> list[str]:
    """The run artefacts in out_dir (empty: a new or empty folder)."""
    out = Path(out_dir)
    if not out.is_dir():
        return []
    return [m for m in RUN_MARKERS if (out / m).exists()]


def check_out_dir(out_dir: str | Path, resume: bool, overwrite: bool) -> None:
    """Refuse a fresh run into a folder that holds a run; with overwrite=True clear it first.

    A fresh run there would delete the old metrics.jsonl, overwrite latest.json, and its first
    pruning would delete its own checkpoint (the old run's step folders sort higher): afterwards
    neither run could be resumed."""
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise GuardError(f"out_dir {out}: is a file, not a folder")
    if resume and overwrite:
        raise GuardError("--resume and --overwrite exclude each other")
    found = holds_run(out)
    if resume or not found:
        return
    if not overwrite:
        raise GuardError(f"out_dir {out}: already holds a run ({', '.join(found)}); continue it with --resume, "
                         "start over with --overwrite (deletes it), or choose another out_dir")
    for name in found + ["tb", "panels", "eval.json", "eval.md"]:
        p = out / name
        if p.is_dir():
            shutil.rmtree(p)
        elif p.exists():
            p.unlink()


def check_finite_loss(step: int, loss: float, sample_ids: list[str], last_good: str | Path | None,
                      grad_norm: float | None = None) -> None:
    """Stop on a NaN/inf loss (or, when given, gradient norm) with the step, the batch's sample ids and the
    checkpoint to go back to."""
    if math.isfinite(float(loss)) and (grad_norm is None or math.isfinite(float(grad_norm))):
        return
    what = (f"loss is {float(loss)}" if not math.isfinite(float(loss)) else
            f"gradient norm is {float(grad_norm)} (loss {float(loss)})")
    raise non_finite(step, what, sample_ids, last_good)


def non_finite(step: int, what: str, sample_ids: list[str], last_good: str | Path | None) -> NonFiniteLoss:
    """The error that stops a run at `step` ("step 7: loss is nan on the batch of samples [...]; ...")."""
    ids = list(sample_ids)
    shown = ", ".join(ids[:8]) + (f" ... (+{len(ids) - 8} more)" if len(ids) > 8 else "")
    back = (f"the last good checkpoint is {last_good} (trainer fit --resume continues from it)" if last_good
            else "no checkpoint was written yet")
    return NonFiniteLoss(f"step {step}: {what} on the batch of samples [{shown}]; stopped without "
                         f"stepping or saving; {back}", step, ids, str(last_good) if last_good else None)


class NonFiniteWatch:
    """`check_finite_loss` without a host sync per step (the CUDA recipe).

        watch.loss(step, loss, sample_ids)      # each micro-batch, after the forward: device ops only
        opt.found_inf = watch.found_inf(step, grad_norm, all_reduce)  # before opt.step(): 1.0 = skip it
        watch.check(last_good)                  # one host sync: raises for the first bad step, if any

    The optimizer must honour `found_inf` on the device (fused Adam: the update and the step count are
    left as they were), so a bad step never reaches the weights although it is only seen later. Under DDP
    `all_reduce` takes the flag's maximum over ranks, so every rank skips the same steps and stops at the
    same check. Sample ids are kept on the host for the steps since the last check."""

    def __init__(self, device):
        import torch

        self._torch = torch
        z = torch.zeros((), dtype=torch.int64, device=device)
        self._first_micro, self._first_step = z, z.clone()  # 0 = none yet (micro-batches and steps count from 1)
        self._loss = torch.zeros((), dtype=torch.float32, device=device)
        self._gnorm_loss, self._gnorm = self._loss.clone(), self._loss.clone()
        self._step_bad = torch.zeros((), dtype=torch.bool, device=device)
        self._step_loss = self._loss.clone()
        self._micro = 0
        self._ids: dict[int, tuple[int, list[str]]] = {}  # micro-batch number -> (step, sample ids)
        self._step_ids: dict[int, list[str]] = {}

    def loss(self, step: int, loss, sample_ids) -> None:
        t = self._torch
        self._micro += 1
        ids = list(sample_ids)
        self._ids[self._micro] = (step, ids)
        self._step_ids.setdefault(step, []).extend(ids)
        loss = loss.detach().float()
        bad = ~t.isfinite(loss)
        first = bad & (self._first_micro == 0)
        self._first_micro = t.where(first, self._micro, self._first_micro)
        self._loss = t.where(first, loss, self._loss)
        self._step_loss = t.where(self._step_bad, self._step_loss, loss)  # the step's first bad loss, else the last
        self._step_bad = self._step_bad | bad

    def found_inf(self, step: int, grad_norm, all_reduce=None):
        """float32 0-d tensor on the device: 1.0 when this step's losses or gradient norm are not finite."""
        t = self._torch
        bad = (self._step_bad | ~t.isfinite(grad_norm.detach())).to(t.int32)
        if all_reduce is not None:
            all_reduce(bad)
        bad = bad > 0
        first = bad & (self._first_step == 0)
        self._first_step = t.where(first, step, self._first_step)
        self._gnorm = t.where(first, grad_norm.detach().float(), self._gnorm)
        self._gnorm_loss = t.where(first, self._step_loss, self._gnorm_loss)
        self._step_bad = t.zeros_like(self._step_bad)
        return bad.to(t.float32)

    def check(self, last_good: str | Path | None) -> None:
        """Raise `NonFiniteLoss` for the first bad micro-batch (else the first bad step) since the run began."""
        micro, step = (int(v) for v in self._torch.stack([self._first_micro, self._first_step]).tolist())
        if micro:
            at, ids = self._ids[micro]
            check_finite_loss(at, float(self._loss), ids, last_good)
        if step:
            ids, loss, gnorm = self._step_ids.get(step, []), float(self._gnorm_loss), float(self._gnorm)
            check_finite_loss(step, loss, ids, last_good, grad_norm=gnorm)
            raise non_finite(step, f"another rank's loss is not finite (here loss {loss}, gradient norm {gnorm})",
                             ids, last_good)
        self._ids.clear()
        self._step_ids.clear()


def dataset_fingerprint(path: str | Path, allow_incomplete: bool = False) -> dict:
    """What a datagen dataset folder (DIR, or DIR/shards) holds, from its manifest:
    {"path", "dataset", "shards": {name: sha256}}.

    Refuses a folder without a manifest, an incomplete dataset (unless allow_incomplete) and a
    manifest that records shards missing on disk. The fingerprint is cheap (no hashing): it
    compares the manifest's records, which `datagen validate` ties to the bytes."""
    from datagen import manifest

    p = Path(path)
    if p.name == "shards" and not (p / manifest.MANIFEST_NAME).exists():  # a source may name DIR/shards
        p = p.parent
    try:
        m = manifest.read(p)
    except manifest.ManifestError as e:
        raise GuardError(f"{e}; run datagen validate {p}") from None
    if m is None:
        raise GuardError(f"{p}: no {manifest.MANIFEST_NAME} (not a datagen dataset folder); render it with "
                         "datagen render, or point data.sources at the dataset folder")
    if not m.get("complete") and not allow_incomplete:
        missing = [n for n in manifest.expected_shard_names(m) if n not in m["shards"]]
        raise GuardError(f"{p}: dataset is incomplete ({len(missing)} of {m['num_shards']} shards missing, e.g. "
                         f"{missing[:1]}); finish it with datagen render ... --resume, or allow it explicitly")
    shards_dir = p / "shards"
    gone = [n for n in m["shards"] if not (shards_dir / n).is_file()]
    if gone:
        raise GuardError(f"{p}: manifest records {len(gone)} shard(s) missing on disk (e.g. {gone[0]}); "
                         f"run datagen validate {p}")
    return {"path": str(p), "dataset": m["dataset"], "shards": {k: v["sha256"] for k, v in sorted(m["shards"].items())}}


def dataset_fingerprints(sources, allow_incomplete: bool = False) -> dict[str, dict]:
    """{source name: fingerprint} of the `kind: shards` sources that are datagen datasets; a shard
    folder without a manifest (not written by `datagen render`: converted or hand-made data) is
    trained as is (`datagen validate` cannot vouch for it either)."""
    from datagen import manifest

    out = {}
    for s in sources:
        if getattr(s, "kind", "shards") != "shards":
            continue
        p = Path(s.path)
        root = p.parent if p.name == "shards" and not (p / manifest.MANIFEST_NAME).exists() else p
        if not (root / manifest.MANIFEST_NAME).exists():
            continue
        out[s.name] = dataset_fingerprint(root, allow_incomplete)
    return out


def check_same_dataset(saved: dict | None, now: dict) -> None:
    """On --resume: the dataset must be the one the run started on (its sample order depends on the
    shard list, so added or replaced shards would make the resumed run differ from an uninterrupted one)."""
    if saved is None:
        return
    if saved.get("dataset") != now.get("dataset"):
        raise GuardError(f"{now['path']}: holds another dataset than the run started on; resume with the "
                         "original data or start a new run")
    a, b = saved.get("shards", {}), now.get("shards", {})
    if a != b:
        added = sorted(set(b) - set(a))
        changed = sorted(k for k in set(a) & set(b) if a[k] != b[k])
        removed = sorted(set(a) - set(b))
        raise GuardError(f"{now['path']}: shards changed since the run started (added {added[:3]}, replaced "
                         f"{changed[:3]}, removed {removed[:3]}); the sample order would differ from an "
                         "uninterrupted run; resume with the original shards or start a new run")


def _finite(x) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)


def config_range_problems(cfg) -> list[tuple[str, str]]:
    """(key, problem) for every numeric training-config value outside its range (beyond the checks
    trainer.run.config already makes): NaN/inf anywhere, negative seeds, weights, ratios and rates."""
    out: list[tuple[str, str]] = []

    def need(key: str, value, ok: bool, what: str) -> None:
        if not _finite(value) or not ok:
            out.append((key, f"must be {what}, got {value!r}"))

    need("seed", cfg.seed, _finite(cfg.seed) and cfg.seed >= 0, "an integer >= 0")
    o = cfg.optim
    need("optim.lr", o.lr, _finite(o.lr) and o.lr > 0, "a finite number > 0")
    need("optim.weight_decay", o.weight_decay, _finite(o.weight_decay) and o.weight_decay >= 0, "finite and >= 0")
    need("optim.min_lr_ratio", o.min_lr_ratio, _finite(o.min_lr_ratio) and 0 <= o.min_lr_ratio <= 1, "in [0, 1]")
    need("optim.clip_grad_norm", o.clip_grad_norm, _finite(o.clip_grad_norm) and o.clip_grad_norm >= 0,
         "finite and >= 0 (0 = no clipping)")
    for i, b in enumerate(o.betas):
        need(f"optim.betas[{i}]", b, _finite(b) and 0 <= b < 1, "in [0, 1)")
    weights = {k: getattr(cfg.loss, k) for k in ("ssi", "gm", "anchor", "rssim")}
    for k, v in weights.items():
        need(f"loss.{k}", v, _finite(v) and v >= 0, "finite and >= 0")
    if all(_finite(v) for v in weights.values()) and sum(weights.values()) <= 0:
        out.append(("loss", "at least one loss weight must be > 0"))
    m = cfg.model
    need("model.min_depth", m.min_depth, _finite(m.min_depth) and m.min_depth > 0, "finite and > 0")
    need("model.max_depth", m.max_depth, _finite(m.max_depth) and m.max_depth > 0, "finite and > 0")
    d = cfg.data
    need("data.val_fraction", d.val_fraction, _finite(d.val_fraction) and 0 <= d.val_fraction < 1, "in [0, 1)")
    for i, s in enumerate(d.sources):
        need(f"data.sources[{i}].weight", s.weight, _finite(s.weight) and s.weight > 0, "finite and > 0")
    a = d.augment
    need("data.augment.scale_min", a.scale_min, _finite(a.scale_min) and a.scale_min > 0, "finite and > 0")
    need("data.augment.scale_max", a.scale_max, _finite(a.scale_max) and a.scale_max >= a.scale_min,
         "finite and >= scale_min")
    need("data.augment.color_jitter", a.color_jitter, _finite(a.color_jitter) and a.color_jitter >= 0, ">= 0")
    need("data.augment.hue_jitter", a.hue_jitter, _finite(a.hue_jitter) and 0 <= a.hue_jitter <= 0.5, "in [0, 0.5]")
    for key in ("every", "image_every"):
        v = getattr(cfg.log, key)
        need(f"log.{key}", v, _finite(v) and v >= 0, "an integer >= 0")
    need("val.every", cfg.val.every, _finite(cfg.val.every) and cfg.val.every >= 0, "an integer >= 0")
    return out
