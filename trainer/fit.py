"""`trainer fit`: train the Scale-Aware Prompt Encoder on a frozen Depth Anything v2.

    trainer fit --config configs/train/tiny_cpu.yaml [--resume] [--backbone-weights PATH] [--set KEY=VALUE]

Recipe (paper §3.3 and Supp. "Loss Definition"): frozen DA-v2 encoder + DPT head, trainable SAPE;
Adam, linear warm-up then cosine decay; loss = 0.5 (L_ssi + L_gm + L_anchor + L_rssim) on the
model's relative disparity (`trainer.losses.Any2FullLoss`). bf16 autocast on CUDA only (CPU runs
in float32); gradient accumulation; clipping of the global gradient norm.

Multi-GPU: run under `torchrun --nproc_per_node=N -m trainer.cli fit ...`; when WORLD_SIZE > 1 the
process group is initialised (NCCL on CUDA, gloo on CPU), each rank streams its own slice of the
data and gradients are averaged by DistributedDataParallel. `optim.batch_size` is the global batch,
so a config trains the same way on 1 or N devices.

Exact resume: the data stream is a pure function of (seed, micro-batch position), checkpoints hold
the SAPE weights, optimizer, scheduler and RNG states, so `--resume` continues bit-identically
(on CPU with `deterministic: true`; CUDA kernels add their own nondeterminism unless disabled).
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

from trainer.config import ConfigError, TrainConfig, load_config, merge, parse_set, to_dict
from trainer.data.errors import DataError
from trainer.errors import CLIError
from trainer.train_state import (
    CheckpointManager,
    ResumeError,
    load_optim,
    load_trainable,
    read_state,
    rng_state,
    set_rng_state,
)


def add_parser(sub) -> None:
    p = sub.add_parser("fit", help="train the SAPE (frozen DA-v2 backbone) from a YAML config")
    p.add_argument("--config", required=True, help="configs/train/NAME.yaml")
    p.add_argument("--resume", action="store_true", help="continue from the latest checkpoint in out_dir")
    p.add_argument("--backbone-weights", default=None, help="official depth_anything_v2_vit*.pth (overrides config)")
    p.add_argument("--out-dir", default=None, help="override out_dir")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config key, e.g. --set optim.steps=100 (repeatable)")
    p.add_argument("--stop-after", type=int, default=None, metavar="N",
                   help="checkpoint and exit after N more steps (for preemptible jobs; continue with --resume)")


def run(args) -> int:
    try:
        over = parse_set(args.set)
        if args.backbone_weights:
            over = merge(over, {"model": {"backbone_weights": args.backbone_weights}})
        if args.out_dir:
            over["out_dir"] = args.out_dir
        cfg = load_config(args.config, over)
        Trainer(cfg).fit(resume=args.resume, stop_after=args.stop_after)
    except (ConfigError, DataError, ResumeError) as e:
        raise CLIError(str(e)) from None
    return 0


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


class Dist:
    """Process-group bookkeeping; a single process when WORLD_SIZE is unset or 1."""

    def __init__(self, device_pref: str):
        self.world = int(os.environ.get("WORLD_SIZE", "1"))
        self.rank = int(os.environ.get("RANK", "0"))
        self.local_rank = int(os.environ.get("LOCAL_RANK", "0"))
        cuda = torch.cuda.is_available() and device_pref != "cpu"
        if device_pref == "cuda" and not torch.cuda.is_available():
            raise ConfigError("device: cuda requested but no CUDA device is available")
        self.device = torch.device(f"cuda:{self.local_rank}" if cuda else "cpu")
        if cuda:
            torch.cuda.set_device(self.device)
        self.initialized = False
        if self.world > 1:
            torch.distributed.init_process_group(backend="nccl" if cuda else "gloo")
            self.initialized = True

    @property
    def main(self) -> bool:
        return self.rank == 0

    def barrier(self) -> None:
        if self.initialized:
            torch.distributed.barrier()

    def mean(self, values: dict[str, float]) -> dict[str, float]:
        if not self.initialized or not values:
            return values
        keys = sorted(values)
        t = torch.tensor([values[k] for k in keys], dtype=torch.float64, device=self.device)
        torch.distributed.all_reduce(t)
        return {k: float(v) / self.world for k, v in zip(keys, t.tolist())}

    def close(self) -> None:
        if self.initialized:
            torch.distributed.destroy_process_group()


def build_model(cfg: TrainConfig, device: torch.device):
    """Any2Full from the config; the random init is seeded so `trainer eval` can rebuild it."""
    from trainer.model import Any2Full

    m = cfg.model
    torch.manual_seed(cfg.seed)
    model = Any2Full(encoder=m.encoder, mode=m.mode, min_depth=m.min_depth, max_depth=m.max_depth,
                     input_size=m.input_size)
    if m.backbone_weights:
        from trainer.checkpoint import load_dav2

        if not Path(m.backbone_weights).is_file():
            raise ConfigError(f"{cfg.source_file}: model.backbone_weights: file not found: {m.backbone_weights}")
        load_dav2(model, m.backbone_weights)
    if m.init_weights:
        from trainer.checkpoint import load_any2full

        if not Path(m.init_weights).is_file():
            raise ConfigError(f"{cfg.source_file}: model.init_weights: file not found: {m.init_weights}")
        load_any2full(model, m.init_weights)
    model.freeze_backbone()
    return model.to(device)


def to_model_inputs(batch: dict, device: torch.device) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """uint8 (B,H,W,3) -> ImageNet-normalized (B,3,H,W) float32; depth/raw (B,1,H,W) float32 on device."""
    from trainer.preprocess import normalize_rgb

    rgb = batch["rgb"].to(device, non_blocking=True).permute(0, 3, 1, 2).float().div_(255.0)
    return (normalize_rgb(rgb), batch["depth"].to(device, non_blocking=True),
            batch["raw"].to(device, non_blocking=True))


class Trainer:
    def __init__(self, cfg: TrainConfig):
        self.cfg = cfg

    def _micro_batch(self, world: int) -> int:
        o = self.cfg.optim
        if o.batch_size % (o.grad_accum * world):
            raise ConfigError(f"{self.cfg.source_file}: optim.batch_size: {o.batch_size} is not divisible by "
                              f"grad_accum ({o.grad_accum}) x world size ({world})")
        return o.batch_size // (o.grad_accum * world)

    def fit(self, resume: bool = False, stop_after: int | None = None) -> dict:
        """Train to `optim.steps` (or `stop_after` more steps, then checkpoint and return)."""
        from trainer.data.build import build_train_stream, build_val_sets
        from trainer.data.raw_input import RawInput
        from trainer.evaluate import evaluate
        from trainer.logging_utils import JsonlLog, TensorBoard, image_panel
        from trainer.losses import Any2FullLoss

        cfg = self.cfg
        out = Path(cfg.out_dir)
        was_deterministic = torch.are_deterministic_algorithms_enabled()
        if cfg.deterministic:
            os.environ.setdefault("CUBLAS_WORKSPACE_CONFIG", ":4096:8")
            torch.use_deterministic_algorithms(True)
        dist = Dist(cfg.device)
        try:
            micro = self._micro_batch(dist.world)
            ckpts = CheckpointManager(out, cfg.checkpoint.keep_last)
            start_step, best, resumed_from = 0, float("inf"), None
            if resume:
                resumed_from = ckpts.latest()
                if resumed_from is None:
                    raise ResumeError(f"{ckpts.dir}: --resume given but no checkpoint found")
                st = read_state(resumed_from)
                start_step, best = int(st["step"]), float(st.get("best_absrel", float("inf")))
                if int(st.get("world", 1)) != dist.world and dist.main:
                    # each rank's data slice depends on the world size: training continues correctly
                    # from an exact position, but samples of the current epoch may repeat or be skipped
                    print(f"trainer fit: warning: {resumed_from} was written with world size {st.get('world')}, "
                          f"resuming with {dist.world}; the data order changes from here", file=sys.stderr)
            model = build_model(cfg, dist.device)
            params = model.trainable_parameters()
            opt = torch.optim.Adam(params, lr=cfg.optim.lr, betas=tuple(cfg.optim.betas),
                                   weight_decay=cfg.optim.weight_decay)
            o = cfg.optim
            sched = torch.optim.lr_scheduler.LambdaLR(
                opt, lambda s: lr_factor(s, o.warmup_steps, o.steps, o.schedule, o.min_lr_ratio))
            if resumed_from is not None:
                load_trainable(model, resumed_from / "sape.safetensors")
                load_optim(resumed_from, opt, sched)
                set_rng_state(st["rng"])
            ddp_model = model
            if dist.initialized:
                ddp_model = torch.nn.parallel.DistributedDataParallel(
                    model, device_ids=[dist.device.index] if dist.device.type == "cuda" else None)
            loss_fn = Any2FullLoss(weights=(cfg.loss.ssi, cfg.loss.gm, cfg.loss.anchor, cfg.loss.rssim))
            stream = build_train_stream(cfg, micro, dist.rank, dist.world, start_batch=start_step * o.grad_accum)
            val_inputs = [RawInput(p) for p in cfg.val.patterns]
            val_sets = build_val_sets(cfg, val_inputs) if dist.main and cfg.val.max_samples > 0 else []
            loader = torch.utils.data.DataLoader(
                stream, batch_size=None, num_workers=cfg.data.num_workers,
                worker_init_fn=_worker_init, pin_memory=dist.device.type == "cuda",
                prefetch_factor=2 if cfg.data.num_workers else None,
                multiprocessing_context="fork" if cfg.data.num_workers and os.name == "posix" else None)
            use_amp = cfg.amp == "bf16" and dist.device.type == "cuda"

            log = tb = None
            if dist.main:
                out.mkdir(parents=True, exist_ok=True)
                (out / "config.yaml").write_text(yaml.safe_dump(to_dict(cfg), sort_keys=False))
                log = JsonlLog(out / "metrics.jsonl", resume_step=start_step if resume else None)
                tb = TensorBoard(out / "tb" if cfg.log.tensorboard else None,
                                 purge_step=start_step + 1 if resume else None)
                counts = model.parameter_counts()
                print(f"trainer fit: {cfg.model.encoder} SAPE {counts['trainable']:,} trainable / "
                      f"{counts['total']:,} params, device {dist.device}, world {dist.world}, micro-batch {micro} x "
                      f"accum {o.grad_accum}, steps {start_step}->{o.steps}", flush=True)

            def validate(step: int) -> float | None:
                if not dist.main or not val_sets:
                    return None
                res = evaluate(model, val_sets, cfg.val.patterns, dist.device, seed=cfg.seed,
                               max_samples=cfg.val.max_samples, baseline=False, use_amp=use_amp)
                absrel = res["average"]["model"]["absrel"]
                rec = {"step": step, "val_absrel": absrel, "val_rmse": res["average"]["model"]["rmse"]}
                log.write(rec)
                tb.scalars(step, {"absrel": absrel, "rmse": rec["val_rmse"]}, prefix="val/")
                return absrel

            def state_dict(step: int, val_absrel: float | None) -> dict:
                return {"step": step, "micro_batches": step * o.grad_accum, "best_absrel": best,
                        "val_absrel": val_absrel, "rng": rng_state(), "config": to_dict(cfg), "world": dist.world}

            def after_validation(step: int, val_absrel: float | None) -> None:
                nonlocal best
                if dist.main and val_absrel is not None and val_absrel < best:
                    best = val_absrel
                    ckpts.save_best(model, state_dict(step, val_absrel))

            def save(step: int, val_absrel: float | None) -> None:
                if dist.main:
                    ckpts.save(step, model, opt, sched, state_dict(step, val_absrel))

            bar = None
            if dist.main and cfg.log.progress:
                from tqdm import tqdm

                bar = tqdm(total=o.steps, initial=start_step, desc="fit", unit="step", dynamic_ncols=True)
            it = iter(loader)
            history: list[dict] = []
            step = start_step
            t_data = t_step = 0.0
            n_since = 0
            last_val = None
            model.train()
            end = o.steps if stop_after is None else min(o.steps, start_step + max(0, stop_after))
            while step < end:
                t0 = time.perf_counter()
                opt.zero_grad(set_to_none=True)
                sums: dict[str, float] = {}
                data_s = 0.0
                for m in range(o.grad_accum):
                    td = time.perf_counter()
                    batch = next(it)
                    rgb, gt, raw = to_model_inputs(batch, dist.device)
                    data_s += time.perf_counter() - td
                    sync = contextlib.nullcontext() if (m == o.grad_accum - 1 or not dist.initialized) \
                        else ddp_model.no_sync()
                    with sync:
                        with torch.autocast("cuda", dtype=torch.bfloat16, enabled=use_amp):
                            outp = ddp_model(rgb, raw)
                        loss, terms = loss_fn(outp["disparity"].float(), gt, raw)
                        (loss / o.grad_accum).backward()
                    for k, v in terms.items():
                        sums[k] = sums.get(k, 0.0) + float(v) / o.grad_accum
                if o.clip_grad_norm > 0:
                    gnorm = float(torch.nn.utils.clip_grad_norm_(params, o.clip_grad_norm))
                else:
                    gnorm = float(torch.linalg.vector_norm(torch.stack(
                        [p.grad.norm() for p in params if p.grad is not None])))
                opt.step()
                lr = sched.get_last_lr()[0]
                sched.step()
                step += 1
                t_data += data_s
                t_step += time.perf_counter() - t0
                n_since += 1
                terms = dist.mean(sums)
                rec = {"step": step, "loss": terms["total"], **{k: v for k, v in terms.items() if k != "total"},
                       "lr": lr, "grad_norm": gnorm}
                history.append(rec)
                if bar is not None:
                    bar.update(1)
                    bar.set_postfix(loss=f"{terms['total']:.4f}", lr=f"{lr:.2e}")
                if dist.main and (step % cfg.log.every == 0 or step == o.steps):
                    rec_full = dict(rec, data_s=t_data / n_since, step_s=t_step / n_since,
                                    samples_per_s=n_since * o.batch_size / max(t_step, 1e-9))
                    log.write(rec_full)
                    tb.scalars(step, rec_full)
                    t_data = t_step = 0.0
                    n_since = 0
                if dist.main and cfg.log.image_every and step % cfg.log.image_every == 0:
                    self._panel(tb, out, step, batch, outp, image_panel)
                last_val = None
                if cfg.val.every and step % cfg.val.every == 0 and step < o.steps:
                    last_val = validate(step)
                    after_validation(step, last_val)
                    model.train()
                if step % cfg.checkpoint.every == 0 and step < end:
                    save(step, last_val)
                    dist.barrier()
            final_val = last_val
            if step == o.steps:
                final_val = validate(step)
                after_validation(step, final_val)
            save(step, final_val)
            if dist.main and step == o.steps:
                from trainer.checkpoint import save_checkpoint

                save_checkpoint(model, out / "model.safetensors", {"step": step, "val_absrel": final_val})
            dist.barrier()
            if bar is not None:
                bar.close()
            if log is not None:
                log.close()
                tb.close()
            return {"history": history, "final_val_absrel": final_val, "out_dir": str(out)}
        finally:
            dist.close()
            torch.use_deterministic_algorithms(was_deterministic)

    @staticmethod
    def _panel(tb, out: Path, step: int, batch: dict, outp: dict, image_panel) -> None:
        from datagen import viz

        rgb = batch["rgb"][0].numpy()
        raw = batch["raw"][0, 0].numpy()
        gt = batch["depth"][0, 0].numpy()
        pred = outp["pred"][0, 0].detach().float().cpu().numpy()
        panel = image_panel(rgb, raw, pred, gt)
        tb.image("train/panel", step, panel)
        viz.write_png(out / "panels" / f"step_{step:08d}.png", panel)


def _worker_init(worker_id: int) -> None:
    from trainer.data.batches import worker_init

    worker_init(worker_id)
    np.seterr(all="ignore")
