"""Any2Full as one ONNX graph: preprocessing, network and least-squares alignment, run by onnxruntime.

Graph contract (`FORMAT`):
  inputs   rgb    (1, H, W, 3) uint8, sRGB, RGB channel order (not OpenCV's BGR)
           depth  (1, H, W) float32 metres, 0 = no measurement (NaN, inf and negatives are treated as missing)
  outputs  pred   (1, H, W) float32 metric depth [m], clamped to [min_depth, max_depth]
           scale, shift  (1,) float32: the disparity fit  disp = scale * relative + shift
H and W are fixed when the graph is exported (`--height/--width`, the camera's resolution) and recorded in the
model's metadata with the model's configuration. The model's own size rule (`trainer.model.preprocess.any2full_size`)
depends on H and W through min/ceil, and the position-embedding resize through a data-dependent scale factor;
with a fixed size both become constants and the graph holds no shape arithmetic.

Inside the graph everything is the eager model's code (`Any2Full.forward` on the wrapped module): ImageNet
normalization, bicubic resize of RGB, nearest ("reference") or scatter ("fixed") resize of depth, disparity
standardization, the SAPE and DA-v2, bilinear resize back. Three parts take static forms while
`torch.compiler.is_exporting()`: the in-patch fill (all dilations, no early exit;
`trainer.model.sape.fill_within_patches_static`), the first prompt block's key mask (additive -inf mask instead of
gathering the valid keys) and the alignment (masked float64 normal equations,
`trainer.model.alignment.fit_scale_shift_masked`; for "reference" checkpoints this replaces the jittered float32
pinverse). A frame with no valid depth point gives max_depth everywhere (a graph cannot raise);
`OnnxModel.predict` rejects such input first.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import torch
import torch.nn as nn

from trainer.model.any2full import Any2Full
from trainer.model.preprocess import IMAGENET_MEAN, IMAGENET_STD, any2full_size

FORMAT = "any2full-onnx/1"
OPSET = 18  # ScatterElements with reduction="min" (the scatter resize) needs opset >= 18
INPUTS = ("rgb", "depth")
OUTPUTS = ("pred", "scale", "shift")


class OnnxExportError(ValueError):
    """An ONNX file that cannot be written, read or run (message names the file)."""


class Any2FullGraph(nn.Module):
    """uint8 RGB + raw depth at a fixed (H, W) -> metric depth, scale, shift; the module that is exported."""

    def __init__(self, model: Any2Full, height: int, width: int):
        super().__init__()
        if height < 1 or width < 1:
            raise ValueError(f"export size must be positive, got {height}x{width}")
        self.model = model
        self.height, self.width = int(height), int(width)
        self.register_buffer("imagenet_mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("imagenet_std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1), persistent=False)

    def forward(self, rgb: torch.Tensor, depth: torch.Tensor):
        x = (rgb.permute(0, 3, 1, 2).to(torch.float32) / 255.0 - self.imagenet_mean) / self.imagenet_std
        d = depth[:, None].to(torch.float32)
        d = torch.where(torch.isfinite(d) & (d > 0), d, torch.zeros_like(d))
        out = self.model(x, d)
        return out["pred"][:, 0], out["scale"], out["shift"]


def example_inputs(height: int, width: int, seed: int = 0, density: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
    """A random uint8 RGB image and sparse depth (zeros included, so the traced graph is the sparse one)."""
    rng = np.random.default_rng(seed)
    rgb = rng.integers(0, 256, (1, height, width, 3), dtype=np.uint8)
    depth = (rng.uniform(0.5, 8.0, (1, height, width)) * (rng.random((1, height, width)) < density))
    return rgb, depth.astype(np.float32)


def torch_reference(model: Any2Full, rgb: np.ndarray, depth: np.ndarray) -> np.ndarray:
    """The eager model on the graph's input format (what the graph must reproduce), (1, H, W) float32."""
    from trainer.model.preprocess import normalize_rgb

    x = normalize_rgb(torch.from_numpy(rgb).permute(0, 3, 1, 2).float() / 255.0)
    d = torch.from_numpy(depth)[:, None]
    gen = torch.Generator().manual_seed(0)
    with torch.no_grad():
        return model(x, d, generator=gen)["pred"][:, 0].numpy()


def max_relative_error(a: np.ndarray, b: np.ndarray) -> float:
    """max |a - b| / |b| over all pixels (b > 0 everywhere: outputs are clamped to min_depth > 0)."""
    return float(np.max(np.abs(a.astype(np.float64) - b) / np.abs(b.astype(np.float64))))


def export_onnx(model: Any2Full, path, height: int, width: int, source: str = "") -> dict:
    """Export `model` (eval mode, CPU float32) to `path` for (height, width) inputs; atomic (temporary name,
    then rename). Returns the metadata written, plus the check of onnxruntime against torch on a random
    input (`check_max_rel`)."""
    import onnx

    path = Path(path)
    if path.suffix != ".onnx":
        raise OnnxExportError(f"{path}: an ONNX export is written to a .onnx file")
    model = model.float().cpu().eval()
    graph = Any2FullGraph(model, height, width).eval()
    rgb, depth = example_inputs(height, width)
    import logging
    import warnings

    log = logging.getLogger("torch.onnx")
    level = log.level
    log.setLevel(logging.ERROR)  # the exporter's chatter (e.g. "torchvision is not installed")
    with warnings.catch_warnings(), torch.no_grad():
        warnings.simplefilter("ignore")  # deprecations inside the exporter's dependencies
        program = torch.onnx.export(graph, (torch.from_numpy(rgb), torch.from_numpy(depth)), dynamo=True,
                                    input_names=list(INPUTS), output_names=list(OUTPUTS), opset_version=OPSET,
                                    external_data=False, verbose=False)
    log.setLevel(level)
    proto = program.model_proto
    model_size = any2full_size(height, width, model.input_size)
    meta = {
        "format": FORMAT, "opset": str(OPSET), "encoder": model.encoder, "mode": model.mode,
        "min_depth": repr(model.min_depth), "max_depth": repr(model.max_depth),
        "input_size": str(model.input_size), "height": str(height), "width": str(width),
        "model_size": f"{model_size[0]}x{model_size[1]}", "source": str(source),
        "inputs": "rgb (1,H,W,3) uint8 RGB; depth (1,H,W) float32 m, 0 = missing",
        "outputs": "pred (1,H,W) float32 m; scale, shift (1,) disparity fit",
    }
    del proto.metadata_props[:]
    for k, v in meta.items():
        proto.metadata_props.add(key=k, value=v)
    proto.producer_name = "any2full trainer export"
    from scenes.atomic import atomic_path

    with atomic_path(path) as tmp:  # checked and run under the temporary name: a bad graph never lands
        onnx.save_model(proto, str(tmp))
        onnx.checker.check_model(str(tmp))
        got = OnnxModel(tmp).run(rgb, depth)[0]
    meta["check_max_rel"] = max_relative_error(got, torch_reference(model, rgb, depth))
    return meta


class OnnxModel:
    """An exported graph under onnxruntime on CPU (`trainer predict --checkpoint model.onnx`)."""

    def __init__(self, path, threads: int | None = None):
        import onnxruntime as ort

        self.path = Path(path)
        if not self.path.is_file():
            raise OnnxExportError(f"{self.path}: ONNX file not found")
        opts = ort.SessionOptions()
        if threads:
            opts.intra_op_num_threads = int(threads)
        opts.log_severity_level = 3
        try:
            self.session = ort.InferenceSession(str(self.path), opts, providers=["CPUExecutionProvider"])
        except Exception as e:  # onnxruntime raises its own Fail / InvalidGraph / InvalidProtobuf types
            raise OnnxExportError(f"{self.path}: not a loadable ONNX model ({str(e).splitlines()[0]})") from e
        self.metadata = dict(self.session.get_modelmeta().custom_metadata_map)
        names = [i.name for i in self.session.get_inputs()]
        if self.metadata.get("format") != FORMAT or names != list(INPUTS):
            raise OnnxExportError(f"{self.path}: not an Any2Full export of this trainer (format "
                                  f"{self.metadata.get('format')!r}, inputs {names}); export with `trainer export "
                                  f"--format onnx`")
        self.height, self.width = int(self.metadata["height"]), int(self.metadata["width"])
        self.min_depth, self.max_depth = float(self.metadata["min_depth"]), float(self.metadata["max_depth"])

    def run(self, rgb: np.ndarray, depth: np.ndarray) -> list[np.ndarray]:
        """Raw session call: rgb (1, H, W, 3) uint8, depth (1, H, W) float32 -> [pred, scale, shift]."""
        return self.session.run(list(OUTPUTS), {"rgb": rgb, "depth": depth})

    def predict(self, rgb: np.ndarray, depth: np.ndarray) -> np.ndarray:
        """rgb (H, W, 3) uint8 or float in [0, 1]; depth (H, W) float32 metres -> (H, W) float32 metric depth."""
        if rgb.shape[:2] != (self.height, self.width) or depth.shape != (self.height, self.width):
            raise OnnxExportError(f"{self.path}: exported for {self.height}x{self.width} input, got RGB "
                                  f"{rgb.shape[0]}x{rgb.shape[1]} and depth {depth.shape[0]}x{depth.shape[1]}; "
                                  f"export again with --height {rgb.shape[0]} --width {rgb.shape[1]}")
        if rgb.dtype != np.uint8:
            rgb = np.clip(np.rint(np.asarray(rgb, np.float64) * 255.0), 0, 255).astype(np.uint8)
        d = np.asarray(depth, np.float32)
        if not (np.isfinite(d) & (d > 0)).any():
            raise OnnxExportError("depth has no valid point (all zero)")
        return self.run(np.ascontiguousarray(rgb)[None], np.ascontiguousarray(d)[None])[0][0]


def time_onnx_vs_torch(model: Any2Full, onnx_path, height: int, width: int, repeats: int = 3,
                       threads: int = 2) -> dict[str, list[float]]:
    """Interleaved wall times [s] of the eager model and onnxruntime on the same input (bench helper)."""
    rgb, depth = example_inputs(height, width)
    sess = OnnxModel(onnx_path, threads=threads)
    torch_reference(model, rgb, depth), sess.run(rgb, depth)  # warm-up
    t_torch, t_ort = [], []
    for _ in range(repeats):
        t0 = time.perf_counter()
        torch_reference(model, rgb, depth)
        t1 = time.perf_counter()
        sess.run(rgb, depth)
        t2 = time.perf_counter()
        t_torch.append(t1 - t0)
        t_ort.append(t2 - t1)
    return {"torch": t_torch, "onnxruntime": t_ort}
