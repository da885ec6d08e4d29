"""Loading the released weights and saving / loading our own checkpoints.

- Official Depth Anything v2 (`depth_anything_v2_vit{s,b,l}.pth`): a plain state_dict of `pretrained.*` and
  `depth_head.*`; `load_dav2` fills the DA-v2 part of an Any2Full (or a bare `DepthAnythingV2`) and requires
  every DA key to match by name and shape; the SAPE keys stay as they are. In "fixed" mode it then copies the
  loaded Q/K into the prompt blocks (`copy_prompt_qk_from_backbone`).
- Official Any2Full (`Any2Full_vit{s,l}.pth.tar` or `.pth`): a state_dict, plain or under "state_dict", keys
  with or without a DataParallel `module.` prefix; `load_any2full` requires every key to match.
- Ours: safetensors (`save_checkpoint` / `load_checkpoint`) with the model's configuration in the metadata,
  written atomically and durably (temporary name, fsync, rename, fsync of the folder).

Pickled files are read with `torch.load(..., weights_only=True)`: only tensors and plain containers are
accepted, no pickled code runs. Every mismatch raises one `CheckpointError` listing the offending keys.
"""

from __future__ import annotations

from pathlib import Path

import torch
import torch.nn as nn

from scenes.atomic import atomic_path
from trainer.model.any2full import Any2Full, is_sape_key
from trainer.model.dinov2 import ENCODERS

FORMAT = "any2full-trainer/1"
_LIST_LIMIT = 20  # keys shown per category in an error message


class CheckpointError(ValueError):
    """A checkpoint that cannot be read or does not match the model (message lists the keys)."""


def _fmt(keys: list[str]) -> str:
    keys = sorted(keys)
    more = f" ... (+{len(keys) - _LIST_LIMIT} more)" if len(keys) > _LIST_LIMIT else ""
    return ", ".join(keys[:_LIST_LIMIT]) + more


def read_state_dict(path) -> dict[str, torch.Tensor]:
    """Tensors of a .pth / .pth.tar / .ckpt (weights_only) or .safetensors file, unwrapped from
    {"state_dict": ...} or {"model": ...} and with a leading `module.` stripped."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: checkpoint file not found")
    if path.suffix == ".safetensors":
        from safetensors import SafetensorError
        from safetensors.torch import load_file

        try:
            sd = load_file(str(path), device="cpu")
        except (SafetensorError, OSError, ValueError) as e:
            raise CheckpointError(f"{path}: not a readable safetensors file ({e})") from e
    else:
        try:
            obj = torch.load(str(path), map_location="cpu", weights_only=True)
        except Exception as e:  # torch raises UnpicklingError / RuntimeError / EOFError variously
            raise CheckpointError(f"{path}: cannot be read as a weights-only PyTorch checkpoint "
                                  f"(refusing to execute pickled code): {str(e).splitlines()[0]}") from e
        for wrapper in ("state_dict", "model"):
            if isinstance(obj, dict) and isinstance(obj.get(wrapper), dict):
                obj = obj[wrapper]
                break
        if not isinstance(obj, dict):
            raise CheckpointError(f"{path}: expected a state_dict (dict of tensors), got {type(obj).__name__}")
        sd = obj
    bad = [k for k, v in sd.items() if not isinstance(v, torch.Tensor)]
    if bad:
        raise CheckpointError(f"{path}: non-tensor entries in the state_dict: {_fmt([str(k) for k in bad])}")
    if sd and all(k.startswith("module.") for k in sd):
        sd = {k[len("module."):]: v for k, v in sd.items()}
    return sd


def _compare(path, expected: dict[str, torch.Tensor], got: dict[str, torch.Tensor], what: str) -> None:
    missing = [k for k in expected if k not in got]
    unexpected = [k for k in got if k not in expected]
    shapes = [f"{k} {tuple(got[k].shape)} != {tuple(expected[k].shape)}"
              for k in expected if k in got and tuple(got[k].shape) != tuple(expected[k].shape)]
    if missing or unexpected or shapes:
        parts = []
        if missing:
            parts.append(f"missing {len(missing)}: {_fmt(missing)}")
        if unexpected:
            parts.append(f"unexpected {len(unexpected)}: {_fmt(unexpected)}")
        if shapes:
            parts.append(f"shape mismatch {len(shapes)}: {_fmt(shapes)}")
        raise CheckpointError(f"{path}: does not match the {what}; " + "; ".join(parts))


def _load(model: nn.Module, sd: dict[str, torch.Tensor], keys: list[str]) -> None:
    own = model.state_dict()
    with torch.no_grad():
        for k in keys:
            own[k].copy_(sd[k].to(own[k].dtype))


def load_dav2(model: nn.Module, path) -> None:
    """Official DA-v2 weights into the DA-v2 part of `model` (every DA key must match; SAPE keys untouched)."""
    sd = read_state_dict(path)
    expected = {k: v for k, v in model.state_dict().items() if not is_sape_key(k)}
    _compare(path, expected, sd, "Depth Anything v2 part of the model")
    _load(model, sd, list(expected))
    if isinstance(model, Any2Full) and model.mode == "fixed":
        model.copy_prompt_qk_from_backbone()


def load_any2full(model: nn.Module, path) -> None:
    """Official (or any full) Any2Full weights; every key of model and file must match by name and shape."""
    sd = read_state_dict(path)
    expected = model.state_dict()
    _compare(path, expected, sd, "Any2Full model")
    _load(model, sd, list(expected))


def save_checkpoint(model: nn.Module, path, metadata: dict | None = None) -> Path:
    """Full state_dict as safetensors, with the model configuration (+ `metadata`, stringified) in the header.
    Atomic: written to `<path>.tmp` then renamed."""
    from safetensors.torch import save_file

    path = Path(path)
    if path.suffix != ".safetensors":
        raise CheckpointError(f"{path}: our checkpoints are .safetensors files")
    path.parent.mkdir(parents=True, exist_ok=True)
    meta = {"format": FORMAT}
    for attr in ("encoder", "mode", "min_depth", "max_depth", "input_size"):
        if hasattr(model, attr):
            meta[attr] = str(getattr(model, attr))
    for k, v in (metadata or {}).items():
        meta[str(k)] = str(v)
    tensors = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    with atomic_path(path) as tmp:  # fsynced, renamed, folder fsynced
        save_file(tensors, str(tmp), metadata=meta)
    return path


def read_metadata(path) -> dict[str, str]:
    """The safetensors header metadata of one of our checkpoints."""
    from safetensors import safe_open

    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: checkpoint file not found")
    try:
        with safe_open(str(path), framework="pt") as f:
            return dict(f.metadata() or {})
    except Exception as e:
        raise CheckpointError(f"{path}: not a readable safetensors file ({e})") from e


def load_checkpoint(model: nn.Module, path) -> dict[str, str]:
    """Our safetensors checkpoint into `model` (all keys must match); returns its metadata."""
    meta = read_metadata(path)
    load_any2full(model, path)
    return meta


def infer_encoder(sd: dict[str, torch.Tensor]) -> str:
    """Encoder name from a state_dict's shapes (embed width and block count)."""
    pe = sd.get("pretrained.pos_embed")
    if pe is None:
        raise CheckpointError("cannot infer the encoder: no 'pretrained.pos_embed' in the checkpoint")
    width = pe.shape[-1]
    depth = len({k.split(".")[2] for k in sd if k.startswith("pretrained.blocks.")})
    for name, cfg in ENCODERS.items():
        if cfg["embed_dim"] == width and cfg["depth"] == depth:
            return name
    raise CheckpointError(f"no known encoder has width {width} and {depth} blocks")


def model_from_checkpoint(path, encoder: str | None = None, mode: str | None = None, **kwargs) -> Any2Full:
    """Build an Any2Full for the checkpoint (encoder inferred unless given) and load it strictly.

    For our safetensors files mode / depth range / input_size default to the values stored in the metadata;
    official files default to reference mode."""
    path = Path(path)
    sd = read_state_dict(path)
    found = infer_encoder(sd)
    if encoder is not None and encoder != found:
        raise CheckpointError(f"{path}: holds a {found} model, but encoder {encoder!r} was requested")
    meta = read_metadata(path) if path.suffix == ".safetensors" else {}
    cfg = {"mode": mode or meta.get("mode", "reference")}
    for k, cast in (("min_depth", float), ("max_depth", float), ("input_size", int)):
        if k in meta:
            cfg[k] = cast(meta[k])
    cfg.update(kwargs)
    # Built on the meta device (no random init of hundreds of millions of weights), then the file's
    # tensors are assigned in; float32 like a freshly built model.
    with torch.device("meta"):
        model = Any2Full(found, **cfg)
    _compare(path, model.state_dict(), sd, "Any2Full model")
    model.load_state_dict({k: v.float() if v.is_floating_point() else v for k, v in sd.items()},
                          strict=True, assign=True)
    model.freeze_backbone()
    return model
