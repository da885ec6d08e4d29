#!/usr/bin/env bash
# bench/gpu.sh: the GPU proof of issue 34 in <= 5 minutes on one GPU, set-up included. One table:
# per scene GPU render frames/s and depth against CPU frames of the same samples, `datagen render --n 500`
# frames/s and the GPU's idle share, `trainer fit` ViT-S (518 crop, batch 8, 200 steps on random DA-v2
# weights made there), `trainer predict` latency at 480x640.
#
#   python scripts/fetch_gpu_wheels.py --refs    # where pip works: .gpu/wheels (cp312) + .gpu/ref (CPU frames)
#   bash bench/gpu.sh                            # on the GPU machine, with .gpu carried along (README)
#   bash bench/gpu.sh --dry-run                  # here, on the CPU: the cp311 set, llvm_ad_rgb, tiny trainer
#
# It is meant for an offline machine with Python 3.12, torch, numpy, pyarrow, opencv, onnxruntime, PyYAML,
# scipy, safetensors and tqdm: mitsuba, drjit, trimesh, OpenEXR and qoi come from .gpu/wheels, installed
# into a temporary prefix (first on PYTHONPATH, the repository second; nothing is installed system-wide).
# pyoidn does not travel: on CUDA datagen denoises with Mitsuba's OptiX, and where that falls back to OIDN the
# step runs again with --no-denoise (said in the table). Without a GPU (and without --dry-run) it prints one
# line and exits 0: it fakes nothing. Every step prints its time; the table says which numbers were not measured.
# Where the GPU machine has libLLVM and time is left, the scenes are also rendered on its CPU (step "cpu").
#
# Environment: PYTHON (interpreter; default python3, .venv's in a dry run), GPU_BENCH_WHEELS (.gpu/wheels),
# GPU_BENCH_REF (.gpu/ref), GPU_BENCH_WORK (a temporary folder, removed unless given), GPU_BENCH_ONLY
# (steps: install,check,scenes,datagen,fit,predict,cpu), GPU_BENCH_SCENES, GPU_BENCH_SCENE_N (frames per
# scene, 24), GPU_BENCH_N (500), GPU_BENCH_STEPS (200), GPU_BENCH_BUDGET_S (285: later steps are skipped,
# and said so, when it runs out), GPU_BENCH_SCENES_S / _DATAGEN_S / _FIT_S (caps: 110, 75, 110 s).
set -uo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
dry=0
case "${1:-}" in
  --dry-run) dry=1 ;;
  "") ;;
  -h|--help) sed -n '2,23p' "${BASH_SOURCE[0]}" | sed 's/^# \{0,1\}//'; exit 0 ;;
  *) echo "bench/gpu.sh: unknown argument ${1} (only --dry-run)" >&2; exit 2 ;;
esac
if [ "$dry" = 0 ] && ! { command -v nvidia-smi >/dev/null 2>&1 && nvidia-smi -L 2>/dev/null | grep -q '^GPU'; }; then
  echo "bench/gpu.sh: needs a CUDA GPU (nvidia-smi finds none); nothing measured (bash bench/gpu.sh --dry-run runs its CPU twin)"
  exit 0
fi
if [ -n "${PYTHON:-}" ]; then py="$PYTHON"
elif [ "$dry" = 1 ] && [ -x "$root/.venv/bin/python" ]; then py="$root/.venv/bin/python"
else py=python3
fi
cd "$root" || exit 1
export GPU_BENCH_DRY="$dry" PYTHONUNBUFFERED=1
exec "$py" "$root/bench/gpu_bench.py" "$@"
