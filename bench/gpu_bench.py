"""The body of bench/gpu.sh (read its header): run through the script, which picks the interpreter,
checks for a GPU and sets GPU_BENCH_DRY."""

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

T_START = time.perf_counter()
ROOT = Path.cwd()
DRY = os.environ["GPU_BENCH_DRY"] == "1"
ENV = os.environ.get
STAGES = ("install", "check", "scenes", "datagen", "fit", "predict", "cpu")
ONLY = [s for s in ENV("GPU_BENCH_ONLY", ",".join(STAGES)).split(",") if s]
BUDGET = float(ENV("GPU_BENCH_BUDGET_S", "285"))
PY = sys.executable
PYV = f"{sys.version_info.major}.{sys.version_info.minor}"
DEVICE = "cpu" if DRY else "cuda"
SCENES = ENV("GPU_BENCH_SCENES", "warehouse_black" if DRY else "warehouse_black,warehouse,indoor_room,street")
SCENES = [s for s in SCENES.split(",") if s]
SCENE_N = int(ENV("GPU_BENCH_SCENE_N", "2" if DRY else "24"))  # datagen's warm rate needs 4 frames a worker
N_BIG = int(ENV("GPU_BENCH_N", "4" if DRY else "500"))
STEPS = int(ENV("GPU_BENCH_STEPS", "3" if DRY else "200"))
REF = Path(ENV("GPU_BENCH_REF", str(ROOT / ".gpu" / "ref")))
keep_work = bool(ENV("GPU_BENCH_WORK"))
WORK = Path(ENV("GPU_BENCH_WORK") or tempfile.mkdtemp(prefix="gpu_bench_"))
WORK.mkdir(parents=True, exist_ok=True)
SITE = WORK / "site"
rows: list[tuple[str, str, str]] = []   # the table: (what, value, note)
notes: list[str] = []


def say(msg: str) -> None:
    print(f"[{time.perf_counter() - T_START:6.1f} s] {msg}", flush=True)


def fail(msg: str) -> None:
    print(f"bench/gpu.sh: {msg}", flush=True)
    sys.exit(1)


def left() -> float:
    return BUDGET - (time.perf_counter() - T_START)


def env_site() -> dict:
    e = dict(os.environ)
    e["PYTHONPATH"] = os.pathsep.join([str(SITE), str(ROOT), *([e["PYTHONPATH"]] if e.get("PYTHONPATH") else [])])
    e["PYTHONUNBUFFERED"] = "1"
    return e


def run(cmd: list[str], timeout: float, stamps: list | None = None) -> tuple[int | None, str, float]:
    """(exit code or None on timeout, output, wall s) of `cmd` with the prefix first on PYTHONPATH; with
    `stamps`, each output line's arrival time is appended to it."""
    t0 = time.perf_counter()
    p = subprocess.Popen(cmd, cwd=ROOT, env=env_site(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                         start_new_session=True)  # its own process group: a timeout ends its workers too
    lines: list[str] = []

    def pump():
        for ln in p.stdout:
            lines.append(ln)
            if stamps is not None:
                stamps.append((time.perf_counter(), ln))

    th = threading.Thread(target=pump, daemon=True)
    th.start()
    try:
        rc = p.wait(timeout=max(timeout, 1.0))
    except subprocess.TimeoutExpired:
        try:
            os.killpg(p.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        p.wait()
        rc = None
    th.join(5)
    return rc, "".join(lines), time.perf_counter() - t0


def tail(out: str, n: int = 3) -> str:
    return " | ".join(ln.strip() for ln in out.strip().splitlines()[-n:])


def stage(name: str, need_s: float) -> bool:
    if name not in ONLY:
        return False
    if left() < need_s:
        rows.append((name, "not run", f"budget: {left():.0f} s left of {BUDGET:.0f} s, needs ~{need_s:.0f} s"))
        say(f"{name}: skipped, {left():.0f} s of the budget left")
        return False
    say(f"{name}: start")
    return True


class Sampler:
    """nvidia-smi utilization.gpu / memory.used every 200 ms while a step runs (None in the dry run)."""

    def __init__(self):
        self.p = None
        self.samples: list[tuple[float, float, float]] = []
        if DRY or not shutil.which("nvidia-smi"):
            return
        self.p = subprocess.Popen(["nvidia-smi", "--query-gpu=utilization.gpu,memory.used",
                                   "--format=csv,noheader,nounits", "-lms", "200"],
                                  stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        self.th = threading.Thread(target=self._read, daemon=True)
        self.th.start()

    def _read(self):
        for ln in self.p.stdout:
            try:
                u, m = (float(x) for x in ln.split(",")[:2])
            except ValueError:
                continue
            self.samples.append((time.perf_counter(), u, m))

    def stop(self):
        if self.p:
            self.p.terminate()
            self.p.wait(5)
        return self.samples


# ---- install ----------------------------------------------------------------------------------------
wheels = Path(ENV("GPU_BENCH_WHEELS", str(ROOT / ".gpu" / "wheels")))
if DRY and not ENV("GPU_BENCH_WHEELS"):
    wheels = WORK / "wheels"
    say(f"dry run on the CPU: building the cp{PYV.replace('.', '')} set with scripts/fetch_gpu_wheels.py")
    r = subprocess.run([PY, "scripts/fetch_gpu_wheels.py", "--python", PYV, "--out", str(wheels), "--no-limit"],
                       capture_output=True, text=True)
    print(r.stdout, end="")
    if r.returncode != 0:
        fail(f"could not build the cp{PYV.replace('.', '')} wheel set: {tail(r.stderr, 1)}")
if "install" in ONLY or not SITE.is_dir():
    t0 = time.perf_counter()
    tag = f"cp{PYV.replace('.', '')}"
    have = sorted(wheels.glob("*.whl")) if wheels.is_dir() else []
    miss = [n for n in ("mitsuba", "drjit", "trimesh", "openexr", "qoi")
            if not any(w.name.lower().startswith(n + "-") and (n in ("trimesh", "qoi") or f"-{tag}-" in w.name)
                       for w in have)]
    if miss:
        fail(f"no {tag} wheels for {', '.join(miss)} in {wheels}: run `python scripts/fetch_gpu_wheels.py --refs` "
             f"where pip works and carry .gpu (README, On a GPU)")
    r = subprocess.run([PY, "-m", "pip", "install", "-q", "--no-index", "--no-deps", "--no-compile", "--no-cache-dir",
                        "--disable-pip-version-check", "--upgrade", "--target", str(SITE), *map(str, have)],
                       capture_output=True, text=True)
    if r.returncode != 0:
        fail(f"pip could not install {wheels}/*.whl into {SITE}: {tail(r.stderr, 1)}")
    mib = sum(w.stat().st_size for w in have) / 2**20
    rows.append(("install", f"{time.perf_counter() - t0:.1f} s", f"{len(have)} wheels, {mib:.1f} MiB, into {SITE}"))
    say(f"install: {len(have)} wheels ({mib:.1f} MiB) into {SITE} in {time.perf_counter() - t0:.1f} s")

# ---- check: the variant starts, OptiX is found, what is missing -------------------------------------
CHECK = r'''
import ctypes, ctypes.util, glob, importlib, json, os, sys, time
site, variant = sys.argv[1], sys.argv[2]
res = {"missing": []}
try:
    import datagen.mitsuba  # noqa: F401  (sets DRJIT_LIBLLVM_PATH when a libLLVM >= 16 is there)
except Exception as e:
    res["missing"].append(f"datagen.mitsuba does not import: {type(e).__name__}: {e}")
import drjit as dr
import mitsuba as mi
res["mitsuba"] = f"{mi.__version__} from {os.path.dirname(mi.__file__)}"
res["drjit"] = f"{dr.__version__} from {os.path.dirname(dr.__file__)}"
for m, name in ((mi, "mitsuba"), (dr, "drjit")):
    if not os.path.abspath(m.__file__).startswith(os.path.abspath(site)):
        res["missing"].append(f"{name} imported from {m.__file__}, not the prefix")
for mod in ("trimesh", "OpenEXR", "qoi", "torch", "pyarrow", "cv2", "yaml", "scipy", "safetensors", "tqdm"):
    try:
        importlib.import_module(mod)
    except Exception as e:
        res["missing"].append(f"python module {mod} ({type(e).__name__})")
try:
    import pyoidn  # noqa: F401
    res["pyoidn"] = True
except ImportError:
    res["pyoidn"] = False
gone = []
for v in ("llvm_ad_spectral", "scalar_mono", "cuda_ad_spectral_polarized"):
    try:
        importlib.import_module("mitsuba." + v)
    except ModuleNotFoundError:
        gone.append(v)
    except ImportError:
        pass
res["slimmed"] = len(gone) == 3
libllvm = os.environ.get("DRJIT_LIBLLVM_PATH")
res["libllvm"] = libllvm if libllvm and os.path.exists(libllvm) else None
optix = None
dirs = ("/usr/lib/x86_64-linux-gnu", "/usr/lib64", "/usr/lib", "/usr/local/nvidia/lib64", "/usr/local/nvidia/lib",
        *os.environ.get("LD_LIBRARY_PATH", "").split(":"))
for cand in ["libnvoptix.so.1", *[f for d in dirs if d for f in sorted(glob.glob(f"{d}/libnvoptix.so*"))]]:
    try:
        ctypes.CDLL(cand)
        optix = cand
        break
    except OSError:
        pass
res["optix"] = optix
if variant == "cuda_ad_rgb" and not optix:
    res["missing"].append("OptiX: libnvoptix.so.1 (the NVIDIA driver's) not found; cuda_ad_rgb traces rays with it")
t0 = time.perf_counter()
try:
    importlib.import_module("mitsuba." + variant)
    mi.set_variant(variant)
    img = mi.render(mi.load_dict(mi.cornell_box()), spp=4)
    import numpy as np
    a = np.array(img)
    res["render"] = (f"{variant}: cornell box {a.shape[1]}x{a.shape[0]} spp 4, mean {a.mean():.4f}, "
                     f"{time.perf_counter() - t0:.1f} s")
    res["variant_ok"] = bool(np.isfinite(a).all() and a.mean() > 0)
except Exception as e:
    res["variant_ok"] = False
    why = str(e).strip().splitlines()[0][:200] if str(e).strip() else ""
    res["missing"].append(f"{variant} does not start: {type(e).__name__}: {why}")
try:
    import torch
    res["torch"] = torch.__version__ + (f", CUDA {torch.version.cuda}, {torch.cuda.get_device_name(0)}"
                                        if torch.cuda.is_available() else ", no CUDA device")
    if variant == "cuda_ad_rgb" and not torch.cuda.is_available():
        res["missing"].append("torch sees no CUDA device")
except Exception as e:
    res["torch"] = f"not importable ({e})"
print("CHECK " + json.dumps(res))
'''
variant = "llvm_ad_rgb" if DRY else "cuda_ad_rgb"
check: dict = {}
if stage("check", 10):
    rc, out, dt = run([PY, "-c", CHECK, str(SITE), variant], timeout=min(120, left()))
    line = next((ln for ln in out.splitlines() if ln.startswith("CHECK ")), None)
    if line is None:
        fail(f"check: the prefix does not import ({'timed out' if rc is None else f'rc {rc}'}): {tail(out, 2)}")
    check = json.loads(line[6:])
    for w in (ln for ln in out.splitlines() if "warn" in ln.lower() and not ln.startswith("CHECK")):
        notes.append(f"check: {w.strip()[:160]}")
    say(f"check: {check.get('render', 'no render')}; OptiX {check.get('optix') or 'not found'}; "
        f"libLLVM {check.get('libllvm') or 'not found'}; torch {check.get('torch')}")
    for m in check["missing"]:
        print(f"  missing: {m}")
    rows.append(("check", f"{dt:.1f} s", f"{check.get('render', variant + ' failed')}; mitsuba {check['mitsuba']}; "
                 f"slimmed variants absent: {check['slimmed']}; "
                 f"OptiX: {check.get('optix') or ('not found (not needed on the CPU)' if DRY else 'MISSING')}; "
                 f"libLLVM: {check.get('libllvm') or 'missing'}; torch {check.get('torch')}"
                 + (f"; MISSING: {'; '.join(check['missing'])}" if check["missing"] else "")))
variant_ok = check.get("variant_ok", True)

# ---- datagen flags ----------------------------------------------------------------------------------
help_out = ""
if any(s in ONLY for s in ("scenes", "datagen")):
    _, help_out, _ = run([PY, "-m", "datagen", "render", "--help"], timeout=60)
has_device = "--device" in help_out
dev_flags = ["--device", DEVICE] if has_device else []
denoise_flags: list[str] = []  # on CUDA datagen denoises with Mitsuba's OptiX; its OIDN fallback needs pyoidn
denoise_note = "OIDN denoise" if DRY else "OptiX denoise (datagen's CUDA default)"
if not check.get("pyoidn", True) and not has_device:
    denoise_flags, denoise_note = ["--no-denoise"], "no denoise (pyoidn does not travel)"
gpu_render_ok = DRY or (has_device and variant_ok)
if not DRY and not has_device:
    notes.append("datagen render has no --device yet: the GPU render rows are not measured")
elif not DRY and not variant_ok:
    notes.append("cuda_ad_rgb did not start: the GPU render rows are not measured")


def rates(out: str) -> tuple[str, str]:
    m = re.search(r"([\d.]+) frames/s \(", out)
    w = re.search(r"([\d.]+) frames/s warm", out)
    return (m.group(1) if m else "?"), (w.group(1) if w else "?")


def render(scene: str, n: int, out_dir: Path, extra=(), timeout=120.0, stamps=None):
    global denoise_flags, denoise_note
    t0 = time.perf_counter()
    while True:
        cmd = [PY, "-m", "datagen", "render", "--scene", scene, "--n", str(n), "--out", str(out_dir), "--no-progress",
               "--overwrite", *dev_flags, *denoise_flags, *extra]
        rc, out, dt = run(cmd, timeout=timeout - (time.perf_counter() - t0), stamps=stamps)
        if rc in (0, None) or denoise_flags or "pyoidn" not in out:
            return rc, out, dt
        denoise_flags, denoise_note = ["--no-denoise"], "no denoise (OptiX's did not start and pyoidn does not travel)"
        say(f"{scene}: the denoiser fell back to OIDN, which is not here: again with --no-denoise")


def depth_diff(scene: str, data: Path) -> str:
    import numpy as np
    sys.path.insert(0, str(ROOT / "scripts"))
    from fetch_gpu_wheels import load_ref, read_maps

    f = REF / f"{scene}.npz"
    if not f.is_file():
        return f"no CPU reference ({f}; scripts/fetch_gpu_wheels.py --refs)"
    ref = load_ref(f)
    got = read_maps(data)
    worst, bad, tot, flips, used = 0.0, 0, 0, 0, []
    for i in sorted(ref):
        if i not in got:
            continue
        d0, d1, ins = ref[i]["depth"], got[i]["depth"], ref[i]["instance"]
        if d0.shape != d1.shape:
            return f"shape {d1.shape} vs reference {d0.shape}"
        edge = np.zeros(d0.shape, bool)  # a pixel next to another instance or a depth step > 2 %
        pad_d = np.pad(d0, 1, mode="edge")
        pad_i = np.pad(ins, 1, mode="edge") if ins is not None else None
        for dy in (-1, 0, 1):
            for dx in (-1, 0, 1):
                nd = pad_d[1 + dy:1 + dy + d0.shape[0], 1 + dx:1 + dx + d0.shape[1]]
                edge |= np.abs(nd - d0) > 0.02 * np.maximum(d0, 1e-3)
                if pad_i is not None:
                    edge |= pad_i[1 + dy:1 + dy + d0.shape[0], 1 + dx:1 + dx + d0.shape[1]] != ins
        m = ~edge
        flips += int(((d0 > 0) != (d1 > 0))[m].sum())
        both = m & (d0 > 0) & (d1 > 0)
        e = np.abs(d0 - d1)[both]
        worst = max(worst, float(e.max()) if e.size else 0.0)
        bad += int((e > 1e-4).sum())
        tot += int(both.sum())
        used.append(i)
    if not used:
        return "no common sample index with the reference"
    return (f"max {worst:.2e} m, {100 * bad / max(tot, 1):.3f} % > 1e-4 m, {flips} hit/miss flips, "
            f"non-edge pixels of samples {used}")


ref_meta = json.loads((REF / "meta.json").read_text()) if (REF / "meta.json").is_file() else {"scenes": {}}

# ---- per scene: GPU rate and depth against the CPU's ------------------------------------------------
SCENE_CAP = float(ENV("GPU_BENCH_SCENES_S", "110"))  # the whole scene step; later steps keep their share
scene_rows: dict[str, int] = {}


def partial_rate(data: Path, per_shard: int, dt: float) -> str:
    done = len(list((data / "shards").glob("part-*.parquet"))) * per_shard
    return f">= {done / dt:.2f}" if done else "0 frames"


if gpu_render_ok and stage("scenes", 20 * len(SCENES)):
    t_scenes = time.perf_counter()
    for k, s in enumerate(SCENES):
        share = (SCENE_CAP - (time.perf_counter() - t_scenes)) / (len(SCENES) - k)
        if share < 15 or left() < 20:
            rows.append((f"scene {s}", "not run", f"the scene step's {SCENE_CAP:.0f} s were used up"))
            continue
        per = max(1, SCENE_N // 3)
        rc, out, dt = render(s, SCENE_N, WORK / "scenes" / s, extra=("--shard-size", str(per)),
                             timeout=min(share, left() - 10))
        if rc is None:
            out = f"timed out after {dt:.0f} s"
            rate, warm = partial_rate(WORK / "scenes" / s, per, dt), "?"
        elif rc != 0:
            rows.append((f"scene {s}", "FAILED", f"rc {rc} after {dt:.0f} s: {tail(out, 2)}"))
            say(f"scenes: {s} failed: {tail(out, 2)}")
            continue
        else:
            rate, warm = rates(out)
        diff = depth_diff(s, WORK / "scenes" / s)
        ref = ref_meta["scenes"].get(s, {})
        cpu = (f"CPU {'reference run' if DRY else 'of another machine'} ({ref_meta.get('host_cores')} cores, "
               f"{ref.get('variant')}, "
               f"{ref_meta.get('rate_of', '')}): {ref.get('frames_per_s')} frames/s, "
               f"{ref.get('warm_frames_per_s')} warm") if ref else "CPU: no reference"
        label = "CPU (llvm_ad_rgb)" if DRY else "GPU"
        scene_rows[s] = len(rows)
        rows.append((f"scene {s}: {label} frames/s", f"{rate} ({warm} warm)",
                     f"{SCENE_N} frames in {dt:.0f} s{' (timed out)' if rc is None else ''}, {denoise_note}; "
                     f"depth vs CPU: {diff}; {cpu}"))
        say(f"scenes: {s} {rate} frames/s ({warm} warm) in {dt:.1f} s; depth vs CPU: {diff}")

# ---- datagen render --n 500: rate, layout, GPU idle share -------------------------------------------
big = WORK / "big"
if gpu_render_ok and stage("datagen", 40 if not DRY else 10):
    smp = Sampler()
    rc, out, dt = render("warehouse_black", N_BIG, big, extra=("--shard-size", str(max(1, min(50, N_BIG)))),
                         timeout=min(float(ENV("GPU_BENCH_DATAGEN_S", "75")), left() - 90) if not DRY else left())
    samples = smp.stop()
    rate, warm = rates(out)
    if rc is None:  # timed out: the rate of the shards (50 frames each) that were complete by then
        done = len(list((big / "shards").glob("part-*.parquet"))) * min(50, N_BIG)
        rate, warm, out = f">= {done / dt:.2f}", "?", f"timed out after {dt:.0f} s with {done} frames in shards"
    said = [ln.strip() for ln in out.splitlines() if re.search(r"\b(layout|device)\b", ln) and str(WORK) not in ln]
    layout = "; ".join(said[:2]) or "as datagen chose (it printed no device / layout line)"
    if samples:
        u = [x[1] for x in samples]
        busy = [x for x in samples if x[1] > 0]
        win = [x[1] for x in samples if busy and busy[0][0] <= x[0] <= busy[-1][0]]
        idle = (f"GPU idle {100 - sum(u) / len(u):.0f} % of the run, {100 - sum(win) / max(len(win), 1):.0f} % "
                f"between the first and last busy sample ({len(u)} nvidia-smi samples)")
    else:
        idle = "GPU idle share: not measured (no GPU)" if DRY else "GPU idle share: nvidia-smi gave no samples"
    if rc == 0 or (rc is None and not rate.endswith(" 0.00")):
        rows.append((f"datagen render --n {N_BIG}", f"{rate} frames/s ({warm} warm)",
                     f"warehouse_black in {dt:.0f} s; {idle}; {layout}; {denoise_note}"))
    else:
        rows.append((f"datagen render --n {N_BIG}", "FAILED" if rc is not None else "timed out",
                     f"after {dt:.0f} s: {tail(out, 2)}"))
    say(f"datagen: {rate} frames/s ({warm} warm) in {dt:.1f} s; {idle}")

# ---- trainer fit: ViT-S, 518 crop, batch 8, 200 steps on random DA-v2 weights made here ---------------
WEIGHTS = r'''
import importlib, pkgutil, sys, torch, trainer
enc, size, path = sys.argv[1], int(sys.argv[2]), sys.argv[3]
cls = None
for m in pkgutil.walk_packages(trainer.__path__, "trainer."):
    if "model" in m.name:
        try:
            cls = getattr(importlib.import_module(m.name), "DepthAnythingV2", None)
        except Exception:
            cls = None
        if cls is not None:
            break
if cls is None:
    print("WEIGHTS none")
    sys.exit(0)
torch.manual_seed(0)
torch.save(cls(enc, input_size=size).state_dict(), path)
print("WEIGHTS " + path)
'''
FIT = r'''
import runpy, sys, torch
sys.argv = ["trainer", *sys.argv[1:]]
code = 0
try:
    runpy.run_module("trainer", run_name="__main__", alter_sys=True)
except SystemExit as e:
    code = e.code or 0
if torch.cuda.is_available():
    print(f"PEAK {torch.cuda.max_memory_allocated() / 2**30:.2f} GiB allocated, "
          f"{torch.cuda.max_memory_reserved() / 2**30:.2f} GiB reserved", flush=True)
sys.exit(code)
'''
fit_dir = WORK / "fit"
data_dir = big if (big / "manifest.json").is_file() else next(
    (WORK / "scenes" / s for s in SCENES if (WORK / "scenes" / s / "manifest.json").is_file()), None)
if stage("fit", 30 if DRY else 60):
    if data_dir is None:
        rows.append(("trainer fit", "not run", "no rendered dataset to train on (the render steps did not run)"))
    else:
        enc, size, crop, bs = ("vitt", 126, "[126,168]", 2) if DRY else ("vits", 518, "[518,518]", 8)
        t0 = time.perf_counter()
        wpath = WORK / f"depth_anything_v2_{enc}.pth"
        rc, out, _ = run([PY, "-c", WEIGHTS, enc, str(size), str(wpath)], timeout=120)
        made = wpath.is_file() and f"WEIGHTS {wpath}" in out
        w_note = (f"random DA-v2 {enc} weights written in {time.perf_counter() - t0:.1f} s" if made else
                  "random init inside trainer fit (no DepthAnythingV2 class found to write a .pth)")
        say(f"fit: {w_note}")
        sets = [f"model.encoder={enc}", f"model.input_size={size}", f"data.crop={crop}", f"optim.batch_size={bs}",
                f"optim.steps={STEPS}", f"optim.warmup_steps={max(1, STEPS // 10)}", "optim.grad_accum=1",
                f"data.sources=[{{path: {data_dir}, kind: shards, name: bench, weight: 1.0}}]",
                "data.val_fraction=0.0", f"data.num_workers={2 if DRY else 8}", "log.every=10", "log.image_every=0",
                "log.tensorboard=false", "log.progress=false", "val.every=0", "checkpoint.every=100000",
                f"model.backbone_weights={wpath if made else 'null'}"]
        if DRY:
            sets += ["device=cpu", "amp=none"]
        cmd = [PY, "-c", FIT, "fit", "--config", "configs/train/paper_vits.yaml", "--out-dir", str(fit_dir),
               "--overwrite", *[a for s in sets for a in ("--set", s)]]
        smp = Sampler()
        rc, out, dt = run(cmd, timeout=min(float(ENV("GPU_BENCH_FIT_S", "110")), left() - 30) if not DRY else left())
        samples = smp.stop()
        recs = []
        if (fit_dir / "metrics.jsonl").is_file():
            for ln in (fit_dir / "metrics.jsonl").read_text().splitlines():
                try:
                    r = json.loads(ln)
                except ValueError:
                    continue
                if "loss" in r:
                    recs.append(r)
        if rc == 0 and recs:
            steady = [r["step_s"] for r in recs[1:]] or [recs[0]["step_s"]]
            sps = 1.0 / (sum(steady) / len(steady))
            peak = next((ln[5:].strip() for ln in out.splitlines() if ln.startswith("PEAK ")), "not measured (CPU)")
            smi = f", nvidia-smi max {max(x[2] for x in samples) / 1024:.1f} GiB used" if samples else ""
            first, last = recs[0], recs[-1]
            rows.append((f"trainer fit {enc} {crop} batch {bs}", f"{sps:.2f} steps/s",
                         f"{STEPS} steps in {dt:.0f} s (start-up, data and first compile included); peak GPU memory "
                         f"{peak}{smi}; loss {first['loss']:.4f} at step {first['step']} -> {last['loss']:.4f} at "
                         f"step {last['step']}; {w_note}; steps/s from metrics.jsonl after the first log interval"))
            say(f"fit: {sps:.2f} steps/s, loss {first['loss']:.4f} -> {last['loss']:.4f}, {dt:.1f} s")
        else:
            rows.append((f"trainer fit {enc}", "FAILED" if rc is not None else "timed out",
                         f"after {dt:.0f} s: {tail(out, 3)}"))
            say(f"fit: failed: {tail(out, 3)}")

# ---- trainer predict latency at 480x640 ---------------------------------------------------------------
if stage("predict", 20):
    ckpt = fit_dir if any(fit_dir.glob("**/*.safetensors")) else None
    if ckpt is None or data_dir is None:
        rows.append(("trainer predict 480x640", "not run", "needs the fit step's run and a rendered dataset"))
    else:
        nfr = 3 if DRY else 12
        exp = WORK / "export"
        rc, out, _ = run([PY, "-m", "datagen", "export", str(data_dir), "--format", "png16", "--out", str(exp),
                          "--n", str(nfr)], timeout=60)
        raw = next((d for d in sorted(exp.glob("raw_*")) if d.is_dir()), None) if rc == 0 else None
        if raw is None:
            rows.append(("trainer predict 480x640", "not run", f"datagen export failed: {tail(out, 2)}"))
        else:
            stamps: list = []
            rc, out, dt = run([PY, "-m", "trainer", "predict", "--rgb-dir", str(exp / "rgb"), "--depth-dir", str(raw),
                               "--depth-scale", "1000", "--checkpoint", str(ckpt), "--out", str(WORK / "pred"),
                               "--device", DEVICE], timeout=min(120, left()), stamps=stamps)
            pat = re.compile(r": (\d+x\d+), \d+ input points, .*?, ([\d.]+) s")
            hits = [(t, m) for t, ln in stamps if (m := pat.search(ln))]
            per = [(t, float(m.group(2))) for t, m in hits]
            shape = hits[0][1].group(1) if hits else "?"
            if rc == 0 and len(per) >= 2:
                model_ms = sorted(x[1] for x in per[1:])[len(per[1:]) // 2] * 1000
                gaps = sorted(b[0] - a[0] for a, b in zip(per[1:], per[2:])) or [0.0]
                rows.append((f"trainer predict {shape}", f"{model_ms:.0f} ms",
                             f"median model time of frames 2-{len(per)} (printed in 10 ms steps); "
                             f"{gaps[len(gaps) // 2] * 1000:.0f} ms a frame end to end with file I/O; "
                             f"{dt:.0f} s for {len(per)} frames with model load"))
                say(f"predict: {model_ms:.0f} ms a frame (model), {dt:.1f} s in all")
            else:
                rows.append(("trainer predict", "FAILED", f"rc {rc}: {tail(out, 2)}"))

# ---- CPU rate on this machine, when it has libLLVM and time is left ---------------------------------
if scene_rows and not DRY and has_device and check.get("libllvm") and "cpu" in ONLY:
    for s, j in scene_rows.items():
        if left() < 40:
            notes.append(f"no time left to render {s} on this machine's CPU (libLLVM is here)")
            continue
        rc, out, dt = run([PY, "-m", "datagen", "render", "--scene", s, "--n", "8", "--out", str(WORK / "cpu" / s),
                           "--no-progress", "--overwrite", "--device", "cpu", *denoise_flags],
                          timeout=min(60, left() - 25))
        got = (f"CPU here (llvm_ad_rgb, {os.cpu_count()} cores): {'/'.join(rates(out))} frames/s (all/warm), "
               f"8 frames in {dt:.0f} s" if rc == 0 else f"CPU here: {'timed out' if rc is None else 'failed'}")
        a_, b_, c_ = rows[j]
        rows[j] = (a_, b_, f"{c_}; {got}")
        say(f"cpu: {s} {got}")

# ---- the table ----------------------------------------------------------------------------------------
total = time.perf_counter() - T_START
print()
print(f"bench/gpu.sh{' --dry-run (CPU, ' + variant + ', tiny trainer: not GPU numbers)' if DRY else ''}: "
      f"{total:.0f} s in all, python {sys.version.split()[0]}, work {WORK}")
w = max(len(r[0]) for r in rows) if rows else 10
v = max(len(r[1]) for r in rows) if rows else 10
print(f"| {'step'.ljust(w)} | {'result'.ljust(v)} | notes |")
print(f"|{'-' * (w + 2)}|{'-' * (v + 2)}|-------|")
for a, b, c in rows:
    print(f"| {a.ljust(w)} | {b.ljust(v)} | {c} |")
for n in notes:
    print(f"note: {n}")
if not keep_work:
    shutil.rmtree(WORK, ignore_errors=True)
