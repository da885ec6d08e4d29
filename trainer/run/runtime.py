"""What fit, eval and predict share at run time: the device / process group, the model as a config
builds it, and the conversion of a collated batch into model inputs."""

from __future__ import annotations

import os
from pathlib import Path

import torch

from trainer.run.config import ConfigError, TrainConfig


def launched_by_torchrun() -> bool:
    """A launcher (torchrun, or one that sets the same variables) started this process: the DDP path,
    even with a process group of one (`torchrun --nproc_per_node 1`)."""
    return "WORLD_SIZE" in os.environ and "MASTER_ADDR" in os.environ


def backend_for(device: torch.device) -> str:
    """The process group's backend: NCCL for CUDA devices, gloo for the CPU."""
    return "nccl" if device.type == "cuda" else "gloo"


class Dist:
    """Process-group bookkeeping; a single process without a launcher.

    Under `torchrun` (any WORLD_SIZE, 1 included) the process group is initialised, NCCL on CUDA and
    gloo on the CPU, and the model is wrapped in DistributedDataParallel: `--nproc_per_node 1` runs the
    multi-GPU code on one GPU."""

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
        if self.world > 1 or launched_by_torchrun():
            torch.distributed.init_process_group(backend=backend_for(self.device))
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

    def mean_(self, t: torch.Tensor) -> torch.Tensor:
        """In place: the mean of `t` over the ranks (a device collective, no host sync)."""
        if self.initialized:
            torch.distributed.all_reduce(t)
            t.div_(self.world)
        return t

    def max_(self, t: torch.Tensor) -> torch.Tensor:
        """In place: the maximum of `t` over the ranks (a device collective, no host sync)."""
        if self.initialized:
            torch.distributed.all_reduce(t, op=torch.distributed.ReduceOp.MAX)
        return t

    def close(self) -> None:
        if self.initialized:
            torch.distributed.destroy_process_group()


def build_model(cfg: TrainConfig, device: torch.device):
    """Any2Full from the config; the random init is seeded so `trainer eval` can rebuild it."""
    from trainer.model.any2full import Any2Full

    m = cfg.model
    torch.manual_seed(cfg.seed)
    model = Any2Full(encoder=m.encoder, mode=m.mode, min_depth=m.min_depth, max_depth=m.max_depth,
                     input_size=m.input_size)
    if m.backbone_weights:
        from trainer.model.checkpoint import load_dav2

        if not Path(m.backbone_weights).is_file():
            raise ConfigError(f"{cfg.source_file}: model.backbone_weights: file not found: {m.backbone_weights} "
                              f"(the official Depth Anything V2 checkpoint depth_anything_v2_{m.encoder}.pth; put it "
                              "there or pass --backbone-weights PATH)")
        load_dav2(model, m.backbone_weights)
    if m.init_weights:
        from trainer.model.checkpoint import load_any2full

        if not Path(m.init_weights).is_file():
            raise ConfigError(f"{cfg.source_file}: model.init_weights: file not found: {m.init_weights} "
                              f"(an official Any2Full_{m.encoder}.pth, or pass --init-weights PATH)")
        load_any2full(model, m.init_weights)
    model.freeze_backbone()
    if m.train_backbone:  # no pretrained weights to keep (the tiny CPU recipe): DA-v2 trains with the SAPE
        model.unfreeze_backbone()
    return model.to(device)


def param_groups(model, lr: float, backbone_lr_mult: float) -> list[dict]:
    """The optimizer's parameter groups: the SAPE at `lr`; with a training backbone, DA-v2 (encoder + DPT
    head) as a second group at `lr * backbone_lr_mult`. A frozen backbone gives one group, as before."""
    from trainer.model.any2full import is_sape_key

    named = [(n, p) for n, p in model.named_parameters() if p.requires_grad]
    sape = [p for n, p in named if is_sape_key(n)]
    dav2 = [p for n, p in named if not is_sape_key(n)]
    groups = [{"params": sape, "lr": lr, "name": "sape"}]
    if dav2:
        groups.append({"params": dav2, "lr": lr * backbone_lr_mult, "name": "backbone"})
    return groups


def host_sync_is_free(device: torch.device) -> bool:
    """On the CPU a host read of a tensor waits for nothing (no queue of kernels): fit checks the loss
    every step there; on CUDA at log intervals only (trainer.training.fit)."""
    return device.type == "cpu"


def cpu_threads(device: torch.device, num_workers: int) -> int | None:
    """Intra-op threads for training on the CPU: one core left to each DataLoader worker (2 cores and 1
    worker: 1 thread). Two threads beside a worker on 2 cores oversubscribe them, and OpenMP's spin-waiting
    made a step of the CPU recipe 5x slower on a shared 2-core machine (docs/cpu_recipe.md). None: keep
    torch's setting (a CUDA device, OMP_NUM_THREADS set by the user, or already few enough)."""
    if device.type != "cpu" or "OMP_NUM_THREADS" in os.environ:
        return None
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    want = max(1, cores - num_workers)
    return want if want < torch.get_num_threads() else None


def pin_memory(device: torch.device) -> bool:
    """DataLoader pin_memory: page-locked batches, so the host-to-device copies run asynchronously."""
    return device.type == "cuda" and torch.cuda.is_available()


def amp_enabled(cfg: TrainConfig, device: torch.device) -> bool:
    """bf16 autocast: `amp: bf16` on CUDA; on the CPU only with `amp_cpu: true` (the CUDA recipe's numerics,
    testable on a CPU; slower there)."""
    return cfg.amp == "bf16" and (device.type == "cuda" or cfg.amp_cpu)


def autocast(device: torch.device, enabled: bool):
    """The bf16 autocast region of the training forward, for the device's own type."""
    return torch.autocast(device.type, dtype=torch.bfloat16, enabled=enabled)


def to_model_inputs(batch: dict, device: torch.device) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """uint8 (B,H,W,3) -> ImageNet-normalized (B,3,H,W) float32; depth/raw (B,1,H,W) float32 on device."""
    from trainer.model.preprocess import normalize_rgb

    rgb = batch["rgb"].to(device, non_blocking=True).permute(0, 3, 1, 2).float().div_(255.0)
    return (normalize_rgb(rgb), batch["depth"].to(device, non_blocking=True),
            batch["raw"].to(device, non_blocking=True))
