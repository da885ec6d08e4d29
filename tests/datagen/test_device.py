"""`datagen render --device auto|cpu|cuda` and `--layout shared|render-process` (issue 34, section 1).

On this CPU machine `llvm_ad_rgb` stands in for CUDA: the render-process layout runs for real and must give
the shared layout's shards byte for byte; `--device cuda` without a GPU is one clear error before anything is
written. Where the code branches on CUDA being there (auto's choice, the workers' default, Ray's num_gpus), the
CUDA probe is replaced (`datagen.device.cuda_problem`, or the driver check with Mitsuba's real ImportError)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from datagen import device, manifest
from datagen.errors import DatagenError
from datagen.render_plan import RenderRequest, plan

REPO = Path(__file__).resolve().parents[2]
SCENE = "warehouse_black"
COMMON = ["--n", "4", "--shard-size", "2", "--spp", "2", "--seed", "5", "--workers", "2", "--threads", "1",
          "--no-progress"]


def datagen(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.run([sys.executable, "-m", "datagen.cli", *args], cwd=REPO, env=env, capture_output=True,
                          text=True, timeout=timeout)


def ok(res: subprocess.CompletedProcess) -> subprocess.CompletedProcess:
    assert res.returncode == 0, f"{res.returncode}\n{res.stdout}\n{res.stderr}"
    return res


@pytest.fixture(scope="module")
def small(tmp_path_factory) -> Path:
    p = tmp_path_factory.mktemp("cfg") / "small.yaml"
    p.write_text("width: 64\nheight: 48\n")
    return p


@pytest.fixture(scope="module")
def shared_ds(tmp_path_factory, small) -> Path:
    out = tmp_path_factory.mktemp("shared") / "ds"
    res = ok(datagen("render", "--scene", SCENE, "--out", str(out), "--config", str(small), *COMMON))
    assert "device cpu" in res.stdout and "layout shared" in res.stdout
    return out


@pytest.fixture
def no_cuda_probe():
    """A fresh CUDA probe (it is cached per process), and none left behind for later tests."""
    probe = device.cuda_problem
    probe.cache_clear()
    yield
    probe.cache_clear()


def _req(out: Path, small: Path, **kw) -> RenderRequest:
    from datagen.render_plan import load_scene_config

    return RenderRequest(scene=SCENE, n=4, out=str(out), config=load_scene_config(small), config_path=str(small),
                         shard_size=2, spp=2, seed=5, **kw)


def _sha(out: Path) -> dict:
    return {k: v["sha256"] for k, v in manifest.read(out)["shards"].items()}


# -- the layouts ------------------------------------------------------------------------------------------------
def test_render_process_layout_gives_the_shared_layouts_shards_byte_for_byte(shared_ds, small, tmp_path):
    out = tmp_path / "rp"
    res = ok(datagen("render", "--scene", SCENE, "--out", str(out), "--config", str(small), *COMMON,
                     "--layout", "render-process"))
    assert "layout render-process" in res.stdout
    a, b = manifest.read(shared_ds), manifest.read(out)
    assert b["complete"] and b["dataset"] == a["dataset"]
    assert _sha(out) == _sha(shared_ds) and len(_sha(out)) == 2
    for m, layout in ((a, "shared"), (b, "render-process")):
        assert m["device"] == "cpu" and {e["device"] for e in m["shards"].values()} == {"cpu"}
        assert m["runs"][-1]["device"] == "cpu" and m["runs"][-1]["layout"] == layout
    for name in _sha(out):  # the files themselves, not only what the manifests say
        assert (out / "shards" / name).read_bytes() == (shared_ds / "shards" / name).read_bytes()


def _shard_sha(folder: Path, spec, rows: list[dict]) -> str:
    """The SHA-256 of the shard these rows make (written as the engine writes it: one row per row group)."""
    from datagen.writer import ShardWriter

    folder.mkdir()
    start = rows[0]["index"]
    w = ShardWriter(folder / "part.parquet", spec.sensor_models(), start, start + len(rows), 1)
    for r in rows:
        w.add(r)
    return w.seal().sha256


def test_what_crosses_the_process_boundary_is_counted_and_a_killed_render_process_is_restarted(shared_ds,
                                                                                               tmp_path):
    from datagen.render_process import RemoteRenderer
    from datagen.sample import SampleMaker, SampleSpec
    from datagen.worker_pool import WorkerPool

    m = manifest.read(shared_ds)
    d = m["dataset"]
    spec = SampleSpec(scene=d["scene"], seed=d["seed"], config=d["config"],
                      sensors=tuple(s["name"] for s in d["sensors"]), spp=d["spp"], denoise=d["denoise"])
    want = _sha(shared_ds)
    stats: dict = {}
    pool = WorkerPool(spec, workers=2, threads=1, stats=stats, layout="render-process")
    got = {}
    try:
        for row in pool.rows(range(4)):
            got[row["index"]] = row
            if len(got) == 1:  # kill the render process under the running workers
                os.kill(pool._render.proc.pid, signal.SIGKILL)
                pool._render.proc.join(10)
        # one worker's own calls, counted (in this process: a RemoteRenderer on the same render process)
        pool._check_render()
        remote = RemoteRenderer(*pool._render.connect_info())
        row = SampleMaker(spec, renderer=remote).make(2)
        remote.close()
    finally:
        pool.close()
    assert stats["render_process_restarts"] >= 1
    assert _shard_sha(tmp_path / "a", spec, [got[0], got[1]]) == want["part-00000.parquet"]
    assert _shard_sha(tmp_path / "b", spec, [got[2], got[3]]) == want["part-00001.parquet"]
    assert _shard_sha(tmp_path / "c", spec, [row, got[3]]) == want["part-00001.parquet"]
    calls = {k: v["calls"] for k, v in remote.stats.items()}
    # tof_ds77c and mixed_ds77c: one frame, the ToF's ambient pass, and their casts, each one call (never per ray)
    assert calls["render"] == 1 and calls["passes"] == 1 and 1 <= calls["cast"] <= 4, remote.stats
    frame_bytes = 64 * 48 * (3 + 4 * (1 + 3 + 1 + 1 + 1))  # rgb, depth, normal, instance, semantic, nir
    assert frame_bytes < remote.stats["render"]["received"] < frame_bytes + 16384


# -- the device -------------------------------------------------------------------------------------------------
def test_device_cuda_without_a_gpu_is_one_clear_error_and_writes_nothing(small, tmp_path, no_cuda_probe):
    problem = device.cuda_problem()
    if problem is None:
        pytest.skip("this machine renders on CUDA")
    out = tmp_path / "ds"
    res = datagen("render", "--scene", SCENE, "--out", str(out), "--config", str(small), *COMMON, "--device", "cuda")
    lines = res.stderr.strip().splitlines()
    assert res.returncode == 2 and len(lines) == 1, res.stderr
    assert lines[0].startswith("datagen render: error: --device cuda: ") and problem in lines[0]
    assert "--device cpu" in lines[0] and not out.exists()


def test_the_import_error_of_cuda_ad_rgb_is_caught_in_planning(small, tmp_path, monkeypatch, no_cuda_probe):
    """A driver that sees a GPU, and Mitsuba's cuda_ad_rgb that does not start (the ImportError it raises here)."""
    import mitsuba as mi

    real = mi.set_variant

    def set_variant(*names):
        if names[0] == "cuda_ad_rgb":
            raise ImportError("jit_init_thread_state(): the CUDA backend hasn't been initialized.")
        return real(*names)

    monkeypatch.setattr(device, "cuda_driver_problem", lambda: None)
    monkeypatch.setattr(mi, "set_variant", set_variant)
    with pytest.raises(DatagenError, match=r"--device cuda: Mitsuba's cuda_ad_rgb does not start \(jit_init"):
        plan(_req(tmp_path / "ds", small, device="cuda"))
    p = plan(_req(tmp_path / "ds", small))  # auto
    assert p.device == "cpu" and "no CUDA here, Mitsuba's cuda_ad_rgb does not start" in p.device_note
    assert p.job().variant is None and not (tmp_path / "ds").exists()


def test_auto_takes_cuda_when_it_starts_with_its_variant_workers_and_ray_gpus(small, tmp_path, monkeypatch):
    from datagen import engine_ray

    monkeypatch.setattr(device, "cuda_problem", lambda: None)
    monkeypatch.setattr("datagen.render_plan.available_cores", lambda: 16)
    p = plan(_req(tmp_path / "ds", small))
    job = p.job()
    assert (p.device, job.variant, p.workers, p.threads) == ("cuda", "cuda_ad_rgb", 4, 4)
    p = plan(_req(tmp_path / "ds", small, layout="render-process"))
    assert (p.workers, p.threads, p.job().layout) == (15, 16, "render-process")
    assert plan(_req(tmp_path / "ds", small, device="cpu")).workers == 16  # today's default on the CPU
    assert engine_ray.task_options(job) == {"num_cpus": 4, "max_retries": 1, "num_gpus": 0.25}
    assert engine_ray.task_slots(job, {"CPU": 64, "GPU": 2}) == 8
    with pytest.raises(DatagenError, match="the Ray cluster has no GPU"):
        engine_ray.task_slots(job, {"CPU": 64})
    cpu_job = plan(_req(tmp_path / "ds", small, device="cpu")).job()
    assert "num_gpus" not in engine_ray.task_options(cpu_job) and engine_ray.task_slots(cpu_job, {"CPU": 8}) == 8
    with pytest.raises(DatagenError, match="--layout render-process is a layout of --engine local"):
        plan(_req(tmp_path / "ds", small, layout="render-process", engine="ray"))


def test_the_device_is_settled_at_creation_and_later_runs_keep_it(shared_ds, small, tmp_path, monkeypatch,
                                                                   no_cuda_probe):
    import shutil

    out = tmp_path / "ds"
    shutil.copytree(shared_ds, out)
    mpath = out / "manifest.json"
    m = json.loads(mpath.read_text())
    # a dataset made before --device: no device anywhere; it resumes (the device is not in its identity)
    del m["device"]
    for e in m["shards"].values():
        del e["device"]
    mpath.write_text(json.dumps(m))
    monkeypatch.setattr(device, "cuda_problem", lambda: None)  # even where CUDA would be auto's choice
    p = plan(_req(out, small, resume=True))
    assert (p.device, p.device_note) == ("cpu", "settled in the dataset's manifest")
    # a dataset settled on cuda, resumed where CUDA does not start: one line, unless --device is given
    m["device"] = "cuda"
    mpath.write_text(json.dumps(m))
    monkeypatch.setattr(device, "cuda_problem", lambda: "no CUDA GPU visible")
    before = {f: f.read_bytes() for f in out.rglob("*") if f.is_file()}
    with pytest.raises(DatagenError) as e:
        plan(_req(out, small, resume=True))
    msg = str(e.value)
    assert "\n" not in msg and "renders on cuda (settled in its manifest), but no CUDA GPU visible" in msg
    assert "--device cpu" in msg
    p = plan(_req(out, small, resume=True, device="cpu"))
    assert p.device == "cpu" and "settled on cuda, this run's shards record cpu" in p.device_note
    assert {f: f.read_bytes() for f in out.rglob("*") if f.is_file()} == before
    # explicitly on the CPU: the missing shard is rendered, its entry names its device, the dataset stays cuda's
    (out / "shards" / "part-00001.parquet").unlink()
    res = ok(datagen("render", "--scene", SCENE, "--out", str(out), "--config", str(small), *COMMON, "--resume",
                     "--device", "cpu"))
    assert "this run's shards record cpu" in res.stdout
    m2 = manifest.read(out)
    assert m2["device"] == "cuda" and m2["complete"] and _sha(out) == _sha(shared_ds)
    assert "device" not in m2["shards"]["part-00000.parquet"] and m2["shards"]["part-00001.parquet"]["device"] == "cpu"


def test_a_slice_that_finds_the_dataset_settled_elsewhere_refuses(small, tmp_path, monkeypatch):
    """Two Slurm slices start on an empty --out; the other one (on a GPU node) created the manifest first."""
    from datagen.out_dir import prepare_dir

    monkeypatch.setattr(device, "cuda_problem", lambda: "no CUDA GPU visible")
    out = tmp_path / "ds"
    p = plan(_req(out, small, num_shards=2, shard_index=1))
    assert p.device == "cpu"
    out.mkdir()
    (out / "shards").mkdir()
    manifest.start_run(out, p.dataset, p.total_shards, manifest.run_record([], "local", 1, "cuda"), device="cuda")
    with pytest.raises(DatagenError, match="another run created this dataset meanwhile and settled it on cuda"):
        prepare_dir(p, sys.stderr)
    assert list((out / "shards").iterdir()) == []
