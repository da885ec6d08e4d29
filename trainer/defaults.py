"""What bare `trainer fit` trains: the device's default recipe on the datasets under data/.

- CPU: `configs/train/tiny_cpu.yaml`, a tiny encoder that learns in minutes on two cores;
- CUDA: `configs/train/paper_vits.yaml`, the paper's ViT-S recipe.
Either way `data.discover: data` replaces the recipe's sources by the datasets found under data/
(`trainer.data.discover`), each at the weight the recipe gives a source of that name (else 1).
"""

from __future__ import annotations

from pathlib import Path

DATA_DIR = "data"
CONFIG_DIR = Path(__file__).resolve().parents[1] / "configs" / "train"
DEVICE_CONFIGS = {"cpu": "tiny_cpu.yaml", "cuda": "paper_vits.yaml"}


def default_config() -> tuple[Path, str]:
    """(config path, device kind) for this machine."""
    import torch

    device = "cuda" if torch.cuda.is_available() else "cpu"
    return CONFIG_DIR / DEVICE_CONFIGS[device], device


def describe_choice(path: Path, device: str, cfg) -> str:
    """What bare `trainer fit` chose, and how to override it (printed before training)."""
    lines = [f"trainer fit: no --config given: {device.upper()} default {path} "
             f"({cfg.model.encoder}, {cfg.optim.steps} steps, batch {cfg.optim.batch_size})",
             f"trainer fit: datasets found under {DATA_DIR}/:"]
    for s in cfg.data.sources:
        lines.append(f"    {s.name:<20} {s.kind:<9} weight {s.weight:g}  {s.path}")
    lines.append("trainer fit: override with --config configs/train/NAME.yaml, --set KEY=VALUE "
                 "(e.g. --set optim.steps=100), or render more data with `datagen render --scene NAME`")
    return "\n".join(lines)
