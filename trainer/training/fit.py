"""The training loop of `trainer fit` (`trainer.commands.fit`): the Scale-Aware Prompt Encoder on a
frozen Depth Anything v2.

    trainer fit                                   # the device's default recipe on the datasets under data/
    trainer fit --config configs/train/NAME.yaml [--resume] [--backbone-weights PATH] [--set KEY=VALUE]

Recipe (paper §3.3 and Supp. "Loss Definition"): frozen DA-v2 encoder + DPT head, trainable SAPE;
Adam, linear warm-up then cosine decay; loss = 0.5 (L_ssi + L_gm + L_anchor + L_rssim) on the
model's relative disparity (`trainer.training.losses.Any2FullLoss`). bf16 autocast on CUDA (on the CPU
with `amp_cpu: true`); gradient accumulation; clipping of the global gradient norm; `compile: true` runs the
training forward through torch.compile (off by default: no GPU measurement shows a gain yet).

Without --config the recipe is chosen for the device (`trainer.training.defaults`): a small one that learns
in minutes on a CPU, the paper's ViT-S on CUDA; its data are the datasets `datagen render` wrote
under data/ (and a Hypersim tree at data/hypersim).

Multi-GPU: run under `torchrun --nproc_per_node=N -m trainer.cli fit ...`; under torchrun (N = 1 too)
the process group is initialised (NCCL on CUDA, gloo on CPU), each rank streams its own slice of the
data and gradients are averaged by DistributedDataParallel. `optim.batch_size` is the global batch,
so a config trains the same way on 1 or N devices.

Exact resume: the data stream is a pure function of (seed, micro-batch position), checkpoints hold
the SAPE weights, optimizer, scheduler and RNG states, so `--resume` continues bit-identically
(only with `deterministic: true` and `compile: false`; otherwise at the same step and state, not bit for bit).
"""

from __future__ import annotations

import contextlib
import math
import os
import sys
import time
from pathlib import Path

import numpy as np
import torch
import yaml

from trainer.run.config import ConfigError, TrainConfig, to_dict
from trainer.run.guard import GuardError, NonFiniteWatch, check_out_dir, check_same_dataset, dataset_fingerprints
from trainer.run.runtime import (
    Dist,
    amp_enabled,
    autocast,
    build_model,
    cpu_threads,
    host_sync_is_free,
    param_groups,
    pin_memory,
    to_model_inputs,
)
from trainer.run.state import (
    CheckpointManager,
    ResumeError,
    load_optim,
    load_trainable,
    read_state,
    rng_state,
    set_rng_state,
)
from trainer.training.step_log import StepRecords


# ---------------------------------------------------------------------------------------------------------
def lr_factor(step: int, warmup: int, total: int, schedule: str, floor: float) -> float:
    """LR multiplier at optimizer step `step` (0-based): linear warm-up over `warmup` steps from
    1/warmup to 1, then cosine from 1 to `floor` at `total` (SGDR without restarts)."""
    if warmup > 0 and step < warmup:
        return (step + 1) / warmup
    if schedule == "constant":
        return 1.0
    t = (step - warmup) / max(1, total - warmup)
    return floor + (1.0 - floor) * 0.5 * (1.0 + math.cos(math.pi * min(1.0, t)))


class Trainer:
    """One training run of `cfg`: `fit()` restores, builds the loader, then steps, logs, validates
    and checkpoints until `optim.steps` (or `stop_after` more steps)."""

    def __init__(self, cfg: TrainConfig, allow_data_mismatch: bool = False):
        self.cfg = cfg
        self.out = Path(cfg.out_dir)
        self.allow_data_mismatch = allow_data_mismatch

    def _micro_batch(self, world: int) -> int:
        o = self.cfg.optim
        if o.batch_size % (o.grad_accum * world):
            raise ConfigError(f"{self.cfg.source_file}: optim.batch_size: {o.batch_size} is not divisible by "
                              f"grad_accum ({o.grad_accum}) x world size ({world})")
        return o.batch_size // (o.grad_accum * world)

    # -- the loop ----------------------------------------------------------------------------------
    def fit(self, resume: bool = False, stop_after: int | None = None, overwrite: bool = False) -> dict:
        """Train to `optim.steps` (or `stop_after` more steps, then checkpoint and return). A fresh run
        into a folder that holds a run is refused unless `overwrite` (trainer.run.guard)."""
        cfg, o = self.cfg, self.cfg.optim
        was_deterministic = torch.are_deterministic_algorithms_enabled()
        if cfg.deterministic:
            os.environ.setdefault("CUBLAS_WORKSPACE_CONFIG", ":4096:8")
            torch.use_deterministic_algorithms(True)
        self.dist = Dist(cfg.device)
        was_threads, threads = torch.get_num_threads(), cpu_threads(self.dist.device, cfg.data.num_workers)
        if threads:
            torch.set_num_threads(threads)
        try:
            if self.dist.main:
                check_out_dir(self.out, resume, overwrite)
            self.restore(resume)
            self.make_loader()
            self.open_logs(resume)
            end = o.steps if stop_after is None else min(o.steps, self.start_step + max(0, stop_after))
            self.model.train()
            it = iter(self.loader)
            history: list[dict] = []
            last_val = None
            while self.step < end:
                rec, batch, outp = self.train_step(it)
                history.append(rec)
                self.log_step(rec, batch, outp)
                last_val = None
                if cfg.val.every and self.step % cfg.val.every == 0 and self.step < o.steps:
                    last_val = self.validate_and_keep_best()
                if self.step % cfg.checkpoint.every == 0 and self.step < end:
                    self.save(last_val)
                    self.dist.barrier()
            final_val = self.validate_and_keep_best() if self.step == o.steps else last_val
            self.save(final_val)
            self.finish(final_val)
            return {"history": history, "final_val_absrel": final_val, "out_dir": str(self.out)}
        finally:
            self.dist.close()
            torch.use_deterministic_algorithms(was_deterministic)
            torch.set_num_threads(was_threads)

    # -- named steps -------------------------------------------------------------------------------
    def restore(self, resume: bool) -> None:
        """Model, optimizer and scheduler; with `resume`, their state and the RNGs from the latest checkpoint."""
        cfg, o, dist = self.cfg, self.cfg.optim, self.dist
        self.micro = self._micro_batch(dist.world)
        self.ckpts = CheckpointManager(self.out, cfg.checkpoint.keep_last)
        self.start_step, self.best, resumed_from, st = 0, float("inf"), None, None
        if resume:
            # the newest checkpoint that loads; a damaged newer one is named and set aside
            resumed_from, skipped = self.ckpts.resolve_resume(
                warn=(lambda m: print(f"trainer fit: warning: {m}", file=sys.stderr)) if dist.main else None)
            if resumed_from is None:
                raise ResumeError(f"{self.ckpts.dir}: --resume given but no checkpoint found"
                                  + (f" that loads ({'; '.join(skipped)})" if skipped else ""))
            st = read_state(resumed_from)
            self.start_step, self.best = int(st["step"]), float(st.get("best_absrel", float("inf")))
            if int(st.get("world", 1)) != dist.world and dist.main:
                # each rank's data slice depends on the world size: training continues correctly
                # from an exact position, but samples of the current epoch may repeat or be skipped
                print(f"trainer fit: warning: {resumed_from} was written with world size {st.get('world')}, "
                      f"resuming with {dist.world}; the data order changes from here", file=sys.stderr)
        self.resume_state = st
        self.model = build_model(cfg, dist.device)
        self.params = self.model.trainable_parameters()
        groups = param_groups(self.model, o.lr, o.backbone_lr_mult)  # SAPE (+ DA-v2 with model.train_backbone)
        # fused: skips a non-finite step on the device (found_inf, trainer.run.guard.NonFiniteWatch)
        self.opt = torch.optim.Adam(groups, lr=o.lr, betas=tuple(o.betas), weight_decay=o.weight_decay, fused=True)
        self.sched = torch.optim.lr_scheduler.LambdaLR(
            self.opt, lambda s: lr_factor(s, o.warmup_steps, o.steps, o.schedule, o.min_lr_ratio))
        if resumed_from is not None:
            load_trainable(self.model, resumed_from / "sape.safetensors")
            load_optim(resumed_from, self.opt, self.sched)
            set_rng_state(st["rng"])
        self.ddp_model = self.model
        if dist.initialized:
            self.ddp_model = torch.nn.parallel.DistributedDataParallel(
                self.model, device_ids=[dist.device.index] if dist.device.type == "cuda" else None)
        from trainer.training.losses import Any2FullLoss

        self.loss_fn = Any2FullLoss(weights=(cfg.loss.ssi, cfg.loss.gm, cfg.loss.anchor, cfg.loss.rssim))
        self.step = self.start_step
        self.use_amp = amp_enabled(cfg, dist.device)
        self.watch, self.records = NonFiniteWatch(dist.device), StepRecords()
        self.sync_every = 1 if host_sync_is_free(dist.device) else max(1, cfg.log.every)

    def make_loader(self) -> None:
        """The training stream from the current position, and the held-out sets (main rank)."""
        from trainer.data.build import build_train_stream, build_val_sets
        from trainer.data.raw_input import RawInput

        cfg, dist = self.cfg, self.dist
        self.check_datasets()
        stream = build_train_stream(cfg, self.micro, dist.rank, dist.world,
                                    start_batch=self.start_step * cfg.optim.grad_accum)
        val_inputs = [RawInput(p) for p in cfg.val.patterns]
        self.val_sets = build_val_sets(cfg, val_inputs) if dist.main and cfg.val.max_samples > 0 else []
        nw = cfg.data.num_workers
        self.loader = torch.utils.data.DataLoader(
            stream, batch_size=None, num_workers=nw, worker_init_fn=_worker_init,
            pin_memory=pin_memory(dist.device), prefetch_factor=2 if nw else None,
            multiprocessing_context="fork" if nw and os.name == "posix" else None)

    def check_datasets(self) -> None:
        """The datagen datasets must be complete and, on resume, hold the shards the run started on
        (the sample order depends on them), unless allow_data_mismatch (trainer.run.guard)."""
        warn = (lambda m: print(f"trainer fit: warning: {m}", file=sys.stderr)) if self.dist.main else None
        self.datasets = dataset_fingerprints(self.cfg.data.sources, self.allow_data_mismatch)
        saved = (self.resume_state or {}).get("datasets") or {}
        for name, fp in self.datasets.items():
            try:
                check_same_dataset(saved.get(name), fp)
            except GuardError as e:
                if not self.allow_data_mismatch:
                    raise GuardError(f"{e} (or pass --allow-data-mismatch)") from None
                if warn is not None:
                    warn(str(e))

    def open_logs(self, resume: bool) -> None:
        from trainer.training.logging_utils import JsonlLog, TensorBoard

        cfg, o = self.cfg, self.cfg.optim
        self.log = self.tb = self.bar = None
        self.t_data = self.t_step = 0.0
        self.n_since = 0
        if not self.dist.main:
            return
        self.out.mkdir(parents=True, exist_ok=True)
        (self.out / "config.yaml").write_text(yaml.safe_dump(to_dict(cfg), sort_keys=False))
        self.log = JsonlLog(self.out / "metrics.jsonl", resume_step=self.start_step if resume else None)
        self.tb = TensorBoard(self.out / "tb" if cfg.log.tensorboard else None,
                              purge_step=self.start_step + 1 if resume else None)
        counts = self.model.parameter_counts()
        what = "SAPE + backbone + head" if cfg.model.train_backbone else "SAPE"
        print(f"trainer fit: {cfg.model.encoder} {what} {counts['trainable']:,} trainable / {counts['total']:,} "
              f"params, device {self.dist.device}, world {self.dist.world}, micro-batch {self.micro} x "
              f"accum {o.grad_accum}, steps {self.start_step}->{o.steps}", flush=True)
        if cfg.log.progress:
            from tqdm import tqdm

            self.bar = tqdm(total=o.steps, initial=self.start_step, desc="fit", unit="step", dynamic_ncols=True)

    def train_step(self, it) -> tuple[dict, dict, dict]:
        """One optimizer step over `grad_accum` micro-batches; returns (record, last batch, last output).

        No host sync in this loop between sync points (`sync_point`: every step on the CPU, every `log.every`
        on CUDA, before each validation and save); the syncs that remain per step, in the model and the
        loss: `trainer.training.step_log`."""
        o, dist = self.cfg.optim, self.dist
        t0 = time.perf_counter()
        self.opt.zero_grad(set_to_none=True)
        sums: dict[str, torch.Tensor] = {}
        data_s = 0.0
        fwd = self._forward_module()
        for m in range(o.grad_accum):
            td = time.perf_counter()
            batch = next(it)
            rgb, gt, raw = to_model_inputs(batch, dist.device)
            data_s += time.perf_counter() - td
            sync = contextlib.nullcontext() if (m == o.grad_accum - 1 or not dist.initialized) \
                else self.ddp_model.no_sync()
            with sync:
                with autocast(dist.device, self.use_amp):
                    outp = fwd(rgb, raw)
                loss, terms = self.loss_fn(outp["disparity"].float(), gt, raw)
                self.watch.loss(self.step + 1, loss, batch.get("key", []))  # on the device: no sync
                (loss / o.grad_accum).backward()
            for k, v in terms.items():
                sums[k] = sums[k] + v / o.grad_accum if k in sums else v / o.grad_accum
        if o.clip_grad_norm > 0:
            gnorm = torch.nn.utils.clip_grad_norm_(self.params, o.clip_grad_norm)
        else:
            gnorm = torch.linalg.vector_norm(torch.stack([p.grad.norm() for p in self.params if p.grad is not None]))
        # a non-finite loss or gradient (any rank's) skips the update on the device
        self.opt.found_inf = self.watch.found_inf(self.step + 1, gnorm, dist.max_)
        self.opt.step()
        lr = self.sched.get_last_lr()[0]
        self.sched.step()
        self.step += 1
        rec = self.records.add(self.step, sums, gnorm, lr)
        if self.step % self.sync_every == 0 or self.step == o.steps:
            self.sync_point()
        self.t_data += data_s
        self.t_step += time.perf_counter() - t0
        self.n_since += 1
        return rec, batch, outp

    def sync_point(self) -> None:
        """The host reads the device: the pending records' values, then the NaN guard (raises
        `NonFiniteLoss` for the first bad step). Every rank at the same steps (a collective under DDP)."""
        self.records.flush(self.dist)
        self.watch.check(self._last_good())

    def log_step(self, rec: dict, batch: dict, outp: dict) -> None:
        cfg, o = self.cfg, self.cfg.optim
        if self.bar is not None:
            self.bar.update(1)
            if rec["loss"] is not None:  # filled in at a sync point (every step on the CPU)
                self.bar.set_postfix(loss=f"{rec['loss']:.4f}", lr=f"{rec['lr']:.2e}")
        if not self.dist.main:
            return
        if self.step % cfg.log.every == 0 or self.step == o.steps:
            full = dict(rec, data_s=self.t_data / self.n_since, step_s=self.t_step / self.n_since,
                        samples_per_s=self.n_since * o.batch_size / max(self.t_step, 1e-9))
            self.log.write(full)
            self.tb.scalars(self.step, full)
            self.t_data = self.t_step = 0.0
            self.n_since = 0
        if cfg.log.image_every and self.step % cfg.log.image_every == 0:
            self._panel(batch, outp)

    def validate_and_keep_best(self) -> float | None:
        """Held-out AbsREL (main rank; None without validation data); saves `best/` when it improves."""
        from trainer.scoring.score import evaluate

        self.sync_point()  # a NaN step stops the run before anything is scored or saved
        if not self.dist.main or not self.val_sets:
            return None
        cfg = self.cfg
        res = evaluate(self.model, self.val_sets, cfg.val.patterns, self.dist.device, seed=cfg.seed,
                       max_samples=cfg.val.max_samples, baseline=False, use_amp=self.use_amp)
        absrel = res["average"]["model"]["absrel"]
        rec = {"step": self.step, "val_absrel": absrel, "val_rmse": res["average"]["model"]["rmse"]}
        self.log.write(rec)
        self.tb.scalars(self.step, {"absrel": absrel, "rmse": rec["val_rmse"]}, prefix="val/")
        if absrel is not None and absrel < self.best:
            self.best = absrel
            self.ckpts.save_best(self.model, self._state(absrel))
        self.model.train()
        return absrel

    def save(self, val_absrel: float | None) -> None:
        self.sync_point()  # never saves after a non-finite step (trainer.run.guard.NonFiniteWatch)
        if self.dist.main:
            self.ckpts.save(self.step, self.model, self.opt, self.sched, self._state(val_absrel))

    def finish(self, final_val: float | None) -> None:
        """Final weights (a finished run), then close the logs."""
        if self.dist.main and self.step == self.cfg.optim.steps:
            from trainer.model.checkpoint import save_checkpoint

            save_checkpoint(self.model, self.out / "model.safetensors", {"step": self.step, "val_absrel": final_val})
        self.dist.barrier()
        if self.bar is not None:
            self.bar.close()
        if self.log is not None:
            self.log.close()
            self.tb.close()

    # -- helpers -----------------------------------------------------------------------------------
    def _forward_module(self):
        """The training forward: the (DDP-wrapped) model, through `torch.compile` with `compile: true`
        (compiled once per run; checkpoints still hold the plain model's keys)."""
        if getattr(self, "_fwd_of", None) is not self.ddp_model:
            self._fwd_of = self.ddp_model
            self._fwd = torch.compile(self.ddp_model) if self.cfg.compile else self.ddp_model
        return self._fwd

    def _last_good(self) -> Path | None:
        try:
            return self.ckpts.latest()
        except ResumeError:
            return None

    def _state(self, val_absrel: float | None) -> dict:
        return {"step": self.step, "micro_batches": self.step * self.cfg.optim.grad_accum, "best_absrel": self.best,
                "val_absrel": val_absrel, "rng": rng_state(), "config": to_dict(self.cfg), "world": self.dist.world,
                "datasets": self.datasets}

    def _panel(self, batch: dict, outp: dict) -> None:
        from datagen import viz
        from trainer.training.logging_utils import image_panel

        rgb = batch["rgb"][0].numpy()
        raw = batch["raw"][0, 0].numpy()
        gt = batch["depth"][0, 0].numpy()
        pred = outp["pred"][0, 0].detach().float().cpu().numpy()
        panel = image_panel(rgb, raw, pred, gt)
        self.tb.image("train/panel", self.step, panel)
        viz.write_png(self.out / "panels" / f"step_{self.step:08d}.png", panel)


def _worker_init(worker_id: int) -> None:
    from trainer.data.batches import worker_init

    worker_init(worker_id)
    np.seterr(all="ignore")
