"""Which device renders a dataset: `datagen render --device auto|cpu|cuda` and `--layout`.

- "cpu": Mitsuba's `llvm_ad_rgb` (today's default; the `scalar_rgb` fallback when libLLVM is missing,
  `datagen.mitsuba.select_variant`); OIDN denoises on the CPU.
- "cuda": Mitsuba's `cuda_ad_rgb`, the same Dr.Jit JIT with the CUDA backend: path tracing, the G-buffer's
  rays, the sensor passes and the sensors' ray casts run on the GPU through the same code; the OptiX
  denoiser of the CUDA variants denoises (`datagen.mitsuba.denoise.make_denoiser`).
- "auto": "cuda" when a GPU is visible and `cuda_ad_rgb` starts, else "cpu".

Checked at planning time, before anything is written (`datagen.render_plan.plan`): `cuda_problem()` first asks
the NVIDIA driver (libcuda, `cuInit` / `cuDeviceGetCount`: no Mitsuba import on a machine without one), then
sets Mitsuba's `cuda_ad_rgb`, whose `ImportError` without a usable GPU is caught and reported in one line.

The device is settled when a dataset is created and recorded in its manifest (`manifest["device"]`, outside
the dataset identity, so datasets made before it still resume; those were all rendered on the CPU); every later
run uses it unless `--device` is given, and each shard entry records the device that wrote it.

Layouts (`LAYOUTS`, one option of the local engine):
- "shared": N worker processes each render and run the sensors (today's layout; on CUDA each worker holds its
  own CUDA context);
- "render-process": one render process per device feeds N CPU worker processes
  (`datagen.render_process`).
"""

from __future__ import annotations

import ctypes
import functools
import os

from datagen.errors import one_line

DEVICES = ("auto", "cpu", "cuda")
LAYOUTS = ("shared", "render-process")
CUDA_VARIANT = "cuda_ad_rgb"
CPU_VARIANT = "llvm_ad_rgb"
RECORDED_DEFAULT = "cpu"  # manifests written before --device: every one of them was rendered on the CPU
SHARED_WORKERS_PER_GPU = 4  # default --workers on CUDA in the shared layout: one CUDA context each
RAY_TASKS_PER_GPU = 4  # Ray render tasks sharing one GPU (num_gpus = 1 / this), as the local default


def variant_of(device: str) -> str | None:
    """The Mitsuba variant a device renders with; None for "cpu": `select_variant`'s default (llvm_ad_rgb,
    or scalar_rgb with a warning when libLLVM is missing), exactly what `datagen render` used before --device."""
    if device == "cuda":
        return CUDA_VARIANT
    if device == "cpu":
        return None
    raise ValueError(f"device must be cpu or cuda, got {device!r}")


def cuda_driver_problem() -> str | None:
    """None when the NVIDIA driver sees at least one GPU, else what is missing (one line)."""
    try:
        lib = ctypes.CDLL("libcuda.so.1")
    except OSError:
        return "no NVIDIA driver (libcuda.so.1 is not installed)"
    visible = os.environ.get("CUDA_VISIBLE_DEVICES")
    note = f"; CUDA_VISIBLE_DEVICES={visible!r}" if visible is not None else ""
    try:
        rc = lib.cuInit(0)
        if rc == 100:  # CUDA_ERROR_NO_DEVICE
            return f"no CUDA GPU visible (the NVIDIA driver found none{note})"
        if rc != 0:
            return f"the NVIDIA driver does not start (cuInit error {rc}{note})"
        n = ctypes.c_int(0)
        rc = lib.cuDeviceGetCount(ctypes.byref(n))
    except (AttributeError, OSError) as e:
        return f"the NVIDIA driver does not answer ({one_line(e)})"
    if rc != 0 or n.value < 1:
        return f"no CUDA GPU visible (cuDeviceGetCount: {n.value} device(s), error {rc}{note})"
    return None


@functools.lru_cache(maxsize=1)
def cuda_problem() -> str | None:
    """None when this process can render on CUDA, else what is missing (one line); cached per process."""
    problem = cuda_driver_problem()
    if problem:
        return problem
    from datagen.mitsuba import cuda_variant_problem  # the backend: the only package that imports Mitsuba

    return cuda_variant_problem(CUDA_VARIANT)


def resolve(requested: str) -> tuple[str, str]:
    """(device, note) for a requested device ("auto", "cpu", "cuda"): note says why auto chose it. Raises
    ValueError naming what is missing when "cuda" cannot run here."""
    if requested not in DEVICES:
        raise ValueError(f"--device must be one of {', '.join(DEVICES)}, got {requested!r}")
    if requested == "cpu":
        return "cpu", "asked for"
    problem = cuda_problem()
    if requested == "cuda":
        if problem:
            raise ValueError(f"--device cuda: {problem}; render with --device cpu (or auto) on this machine")
        return "cuda", "asked for"
    if problem:
        return "cpu", f"auto: no CUDA here, {problem}"
    return "cuda", "auto: a CUDA GPU is visible and cuda_ad_rgb starts"


def default_workers(device: str, layout: str, cores: int) -> int:
    """--workers when not given: the cores on the CPU (today); on CUDA at most SHARED_WORKERS_PER_GPU workers
    sharing the GPU (each holds a CUDA context), or, with the render process, a CPU worker per remaining core."""
    if device != "cuda":
        return cores
    if layout == "render-process":
        return max(1, cores - 1)
    return max(1, min(cores, SHARED_WORKERS_PER_GPU))
