"""End-to-end `datagen` runs with the real scene generator, Mitsuba renderer and sensor models at
tiny resolution (32x24, 1 spp): sharding, validation, Hugging Face loading, equality with a direct
render_frame + sensor call, SIGKILL + --resume, local vs Ray, bad arguments, --overwrite, export,
worker recycling and the retry rule."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from shard_fixtures import same_row, same_rows

from datagen import manifest, schema, seeding
from datagen.writer import ShardWriter

REPO = Path(__file__).resolve().parents[2]
SCENE = "warehouse_black"
SEED = 11
TINY = {"width": 32, "height": 24}
COMMON = ["--spp", "1", "--no-denoise", "--seed", str(SEED), "--row-group-size", "2"]


def _env() -> dict:
    return dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))


def datagen(*args: str, timeout: float = 240, check: bool = False) -> subprocess.CompletedProcess:
    res = subprocess.run([sys.executable, "-m", "datagen.cli", *args], cwd=REPO, env=_env(), capture_output=True,
                         text=True, timeout=timeout)
    if check and res.returncode != 0:
        raise AssertionError(f"datagen {' '.join(args)} -> {res.returncode}\n{res.stdout}\n{res.stderr}")
    return res


def rows_by_index(out_dir: Path) -> dict[int, dict]:
    return {r["index"]: r for r in schema.iter_dataset_rows(out_dir)}


@pytest.fixture(scope="module")
def tiny_config(tmp_path_factory) -> Path:
    p = tmp_path_factory.mktemp("cfg") / "tiny.yaml"
    p.write_text("width: 32\nheight: 24\n")
    return p


@pytest.fixture(scope="module")
def dataset_a(tmp_path_factory, tiny_config) -> Path:
    """The acceptance run: 2 workers, 6 tiny frames, shard size 4."""
    out = tmp_path_factory.mktemp("a") / "ds"
    datagen("render", "--scene", SCENE, "--n", "6", "--out", str(out), "--config", str(tiny_config),
            "--shard-size", "4", "--workers", "2", *COMMON, check=True)
    return out


def test_two_worker_run_gives_two_valid_shards_that_hf_datasets_reads(dataset_a):
    shards = sorted((dataset_a / "shards").iterdir())
    assert [p.name for p in shards] == ["part-00000.parquet", "part-00001.parquet"]
    m = manifest.read(dataset_a)
    assert m["complete"] and [m["shards"][p.name]["rows"] for p in shards] == [4, 2]
    assert [s["name"] for s in m["dataset"]["sensors"]] == ["tof_ds77c", "mixed_ds77c"]  # warehouse default
    res = datagen("validate", str(dataset_a))
    assert res.returncode == 0, res.stdout + res.stderr
    assert "OK (2 shards, 6 samples, schema version 4)" in res.stdout

    datasets = pytest.importorskip("datasets")
    ds = datasets.load_dataset("parquet", data_files=[str(p) for p in shards], split="train",
                               cache_dir=str(dataset_a.parent / "hf-cache"))
    assert len(ds) == 6 and isinstance(ds.features["rgb"], datasets.Image)
    r = ds[5]
    assert r["index"] == 5 and r["rgb"].size == (32, 24) and r["rgb"].mode == "RGB"
    ref = schema.decode_row(rows_by_index(dataset_a)[5])
    n = ds.with_format("numpy")[5]  # the maps as arrays, with no project code
    assert n["depth"].shape == (24, 32) and n["depth"].dtype == np.float32 and np.array_equal(n["depth"], ref["depth"])
    assert n["normal"].shape == (24, 32, 3) and np.array_equal(n["normal"], ref["normal"])
    assert np.array_equal(n["raw_tof_ds77c"], ref["raw"]["tof_ds77c"])
    assert pq.read_table(shards[0]).num_rows == 4  # plain pyarrow reads it too


def test_rows_equal_a_direct_render_frame_and_sensor_call(dataset_a):
    import datagen as dg
    import scenes
    import sensors

    rows = rows_by_index(dataset_a)
    for i in (0, 5):
        seeds = seeding.derive(SEED, i)
        scene = scenes.generate(SCENE, seed=seeds.scene, **TINY)
        frame = dg.render_frame(scene, camera=0, spp=1, denoise=False, seed=seeds.render)
        row = schema.decode_row(rows[i])
        assert rows[i]["scene_json"] == scene.to_json()
        assert np.array_equal(row["depth"], frame.depth) and row["depth"].dtype == np.float32
        assert np.array_equal(row["rgb"], frame.rgb)
        assert np.array_equal(row["instance"], frame.instance) and np.array_equal(row["semantic"], frame.semantic)
        assert np.allclose(row["K"], frame.K, rtol=0, atol=0)
        assert (frame.depth > 0).mean() > 0.5  # the camera sees the warehouse
        assert np.array_equal(row["normal"], frame.normal) and np.array_equal(row["nir"], frame.nir_reflectance)
        # the light-transport passes the ToFs ask for (their ambient light), rendered with the frame
        requests = [req for name in ("tof_ds77c", "mixed_ds77c") for req in sensors.get(name).passes(frame)]
        assert requests
        from datagen.mitsuba.renderer import default_renderer

        frame.passes.update(default_renderer().render_passes(frame, requests, seed=seeds.render))
        for name in ("tof_ds77c", "mixed_ds77c"):
            raw = sensors.get(name)(frame, seeds.sensor_rng(name))
            assert np.array_equal(row["raw"][name], raw.depth), name
            # what a user re-filters with, without rendering again (schema 2)
            # (the amplitude as stored: 11 significant bits, datagen.arrow_layout.STORE_CODECS)
            assert np.array_equal(row["aux"][f"amp_{name}"], schema.round_significand(raw.extras["amplitude"], 11))
            assert np.array_equal(row["aux"][f"reasons_{name}"], raw.extras["invalid_reasons"]), name
        assert {k: v.tolist() for k, v in row["rig"].items()} == {
            k: (np.linalg.inv(frame.T_world_cam) @ v).tolist() for k, v in frame.rig.items()}
        assert json.loads(rows[i]["sensors_json"])["raw_tof_ds77c"] == sensors.get("tof_ds77c").to_dict()


def test_validate_names_truncated_nan_and_missing_shards(dataset_a, tmp_path):
    bad = tmp_path / "bad"
    shutil.copytree(dataset_a, bad)
    p0, p1 = bad / "shards" / "part-00000.parquet", bad / "shards" / "part-00001.parquet"
    os.truncate(p0, p0.stat().st_size - 100)
    rows = schema.table_rows(pq.read_table(p1))
    d = rows[1]["depth"].copy()
    d[3, 4] = np.nan
    rows[1]["depth"] = schema.encode_array(d, "<f4")
    writer = ShardWriter(p1, {"tof_ds77c": "tof", "mixed_ds77c": "mixed"}, 4, 6, 2)
    for r in rows:
        writer.add(r)
    writer.commit()
    res = datagen("validate", str(bad))
    assert res.returncode == 1
    out = res.stdout
    assert "part-00000.parquet: file has" in out and "truncated" in out
    assert "part-00001.parquet row 1: depth has 1 NaN/inf pixels" in out
    p1.unlink()
    out = datagen("validate", str(bad)).stdout
    assert "part-00001.parquet: missing shard (samples 4..5" in out


def test_sigkill_then_resume_equals_an_uninterrupted_run(dataset_a, tiny_config, tmp_path):
    out = tmp_path / "killed"
    args = ["render", "--scene", SCENE, "--n", "4", "--out", str(out), "--config", str(tiny_config),
            "--shard-size", "1", "--workers", "1", *COMMON]
    proc = subprocess.Popen([sys.executable, "-m", "datagen.cli", *args], cwd=REPO, env=_env(),
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 200
    while not (out / "shards" / "part-00000.parquet").exists():
        assert proc.poll() is None, "datagen render ended before writing a shard"
        assert time.monotonic() < deadline
        time.sleep(0.005)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    m = manifest.read(out)
    assert not m["complete"], "the run finished before it could be killed"
    assert "part-00003.parquet" not in m["shards"]
    res = datagen("render", *args[1:], "--resume", check=True)
    assert "kept from earlier runs" in res.stdout
    assert datagen("validate", str(out)).returncode == 0
    assert not list((out / "shards").glob("*.tmp-*")) and not list((out / "shards").glob("*.lock"))
    got, ref = rows_by_index(out), rows_by_index(dataset_a)
    assert sorted(got) == list(range(4))
    for i in range(4):
        assert same_row(got[i], ref[i]), f"sample {i} differs after kill + resume"


def test_local_and_ray_engines_write_identical_shards(dataset_a, tiny_config, tmp_path):
    pytest.importorskip("ray")
    out = tmp_path / "ray"
    datagen("render", "--scene", SCENE, "--n", "6", "--out", str(out), "--config", str(tiny_config),
            "--shard-size", "4", "--workers", "2", "--engine", "ray", *COMMON, check=True, timeout=400)
    ma, mr = manifest.read(dataset_a), manifest.read(out)
    assert mr["complete"] and mr["dataset"] == ma["dataset"]
    assert {k: v["sha256"] for k, v in mr["shards"].items()} == {k: v["sha256"] for k, v in ma["shards"].items()}
    assert same_rows(rows_by_index(out), rows_by_index(dataset_a))


def test_shard_slices_for_slurm_arrays_are_disjoint_and_complete(dataset_a, tiny_config, tmp_path):
    out = tmp_path / "slices"
    base = ["render", "--scene", SCENE, "--n", "6", "--out", str(out), "--config", str(tiny_config),
            "--shard-size", "4", "--workers", "1", "--num-shards", "2", *COMMON]
    datagen(*base, "--shard-index", "1", check=True)
    assert [p.name for p in (out / "shards").glob("*.parquet")] == ["part-00001.parquet"]
    assert not manifest.read(out)["complete"]
    datagen(*base, "--shard-index", "0", check=True)
    assert manifest.read(out)["complete"] and same_rows(rows_by_index(out), rows_by_index(dataset_a))


@pytest.mark.parametrize("case", ["unknown scene", "n <= 0", "unwritable out", "other dataset", "bad config key",
                                  "foreign files"])
def test_bad_arguments_give_one_clear_error_and_write_nothing(case, dataset_a, tiny_config, tmp_path):
    out = tmp_path / "out"
    args = ["render", "--scene", SCENE, "--n", "2", "--out", str(out), "--config", str(tiny_config), *COMMON]
    before = None
    if case == "unknown scene":
        args[2], expect = "no_such_scene", "unknown scene 'no_such_scene'"
    elif case == "n <= 0":
        args[4], expect = "0", "--n must be >= 1"
    elif case == "unwritable out":
        (tmp_path / "file").write_text("x")
        out = tmp_path / "file" / "ds"
        args[6], expect = str(out), "is not a directory"
    elif case == "bad config key":
        bad = tmp_path / "bad.yaml"
        bad.write_text("width: 32\nno_such_key: 1\n")
        args[8], expect = str(bad), "no_such_key"
    elif case == "foreign files":
        out.mkdir()
        (out / "notes.txt").write_text("not a dataset")
        expect = "not a datagen dataset"
        before = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    else:
        out = tmp_path / "copy"
        shutil.copytree(dataset_a, out)
        args[6], expect = str(out), "holds another dataset"
        before = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    res = datagen(*args)
    assert res.returncode != 0
    err = res.stderr.strip().splitlines()
    assert len(err) == 1 and "error" in err[0] and expect in err[0], res.stderr
    if before is None:
        assert not out.exists()
    else:
        assert {p: p.read_bytes() for p in out.rglob("*") if p.is_file()} == before
        assert sorted(p.name for p in out.iterdir()) == sorted({p.relative_to(out).parts[0] for p in before})


def test_overwrite_preview_and_export(tiny_config, tmp_path):
    out = tmp_path / "demo"
    base = ["render", "--scene", SCENE, "--n", "2", "--out", str(out), "--config", str(tiny_config),
            "--shard-size", "1", "--workers", "1", "--spp", "1", "--overwrite"]  # denoised, as `make demo`
    datagen(*base, "--seed", "1", check=True)
    first = rows_by_index(out)
    datagen(*base, "--seed", "2", check=True)
    m = manifest.read(out)
    assert m["dataset"]["seed"] == 2 and m["complete"] and len(m["runs"]) == 1
    second = rows_by_index(out)
    assert [r["seed"] for r in second.values()] == [2, 2] and not np.array_equal(second[0]["depth"], first[0]["depth"])
    assert datagen("validate", str(out)).returncode == 0

    res = datagen("preview", str(out), "--n", "2", "--out", str(out / "preview.png"), check=True)
    assert "wrote" in res.stdout
    res = datagen("preview", "--scene", SCENE, "--seed", "3", "--spp", "1", "--config", str(tiny_config),
                  "--out", str(tmp_path / "scene.png"), check=True)
    assert (tmp_path / "scene.png").stat().st_size > 0
    import cv2

    sheet = cv2.imread(str(out / "preview.png"))
    assert sheet is not None and sheet.shape[0] > 2 * 150 and sheet.shape[1] > 4 * 256  # 2 rows x (rgb, gt, 2 raw)

    res = datagen("export", str(out), "--format", "png16", "--out", str(tmp_path / "png"), check=True)
    assert "2 samples (schema version 4)" in res.stdout
    datagen("export", str(out), "--format", "exr", "--out", str(tmp_path / "exr"), check=True)
    s = schema.decode_row(second[1])
    mm = cv2.imread(str(tmp_path / "png" / "depth" / "000001.png"), cv2.IMREAD_UNCHANGED)
    assert mm.dtype == np.uint16 and np.abs(mm / 1000.0 - s["depth"]).max() <= 0.0005 + 1e-6
    import OpenEXR

    with OpenEXR.File(str(tmp_path / "exr" / "raw_tof_ds77c" / "000001.exr")) as f:
        assert np.array_equal(f.channels()["Z"].pixels, s["raw"]["tof_ds77c"])
    meta = json.loads((tmp_path / "exr" / "intrinsics" / "000001.json").read_text())
    assert np.allclose(meta["K"], s["K"]) and meta["width"] == 32
    assert cv2.imread(str(tmp_path / "png" / "rgb" / "000000.png")).shape == (24, 32, 3)


def test_worker_recycling_crash_and_retry_keep_rows_identical(dataset_a):
    from datagen.engine_local import render_samples
    from datagen.sample import SampleError, SampleMaker, SampleSpec

    spec = SampleSpec(SCENE, SEED, dict(TINY), ("tof_ds77c", "mixed_ds77c"), spp=1, denoise=False)
    stats: dict = {}
    rows = list(render_samples(spec, [3, 4, 5], workers=1, threads=1, max_samples=2, stats=stats))
    ref = rows_by_index(dataset_a)
    assert stats["workers_recycled"] == 1 and stats["workers_started"] == 2
    assert [r["index"] for r in rows] == [3, 4, 5]
    for r in rows:
        got = schema.table_rows(pq.read_table(_one_row_shard(r, dataset_a)))[0]
        assert same_row(got, ref[r["index"]])

    # a worker killed mid-run (SIGKILL, as the OOM killer would) is replaced and its samples redone
    import psutil

    stats = {}
    rows = []
    for r in render_samples(spec, [0, 1, 2, 3, 4, 5], workers=1, threads=1, stats=stats):
        rows.append(r)
        if len(rows) == 1:
            workers = [c for c in psutil.Process().children() if "spawn_main" in " ".join(c.cmdline())]
            assert len(workers) == 1
            workers[0].kill()
    assert stats["crashes"] == 1 and stats["workers_started"] == 2
    assert [r["index"] for r in rows] == list(range(6))
    for r in rows[1:3]:
        assert same_row(schema.table_rows(pq.read_table(_one_row_shard(r, dataset_a)))[0], ref[r["index"]])

    maker = SampleMaker(spec)
    real = maker.renderer

    class FailsFirst:  # fault injection around the real renderer: first call raises
        calls = 0

        def render(self, *a, **k):
            FailsFirst.calls += 1
            if FailsFirst.calls == 1:
                raise RuntimeError("injected render fault")
            return real.render(*a, **k)

    maker.renderer = FailsFirst()
    row = maker.make_with_retry(2)
    assert FailsFirst.calls == 2 and bytes(row["depth"]) == ref[2]["depth"].tobytes()

    class AlwaysFails:
        def render(self, *a, **k):
            raise RuntimeError("injected render fault")

    maker.renderer = AlwaysFails()
    with pytest.raises(SampleError, match="sample 4 failed: RuntimeError: injected render fault"):
        maker.make_with_retry(4)


def _one_row_shard(row: dict, like: Path) -> Path:
    """Round-trip a row through the writer (rows from the pool compare equal after Parquet)."""
    sensors = {s["name"]: s["model"] for s in manifest.read(like)["dataset"]["sensors"]}
    path = like.parent / f"one-{row['index']}.parquet"
    w = ShardWriter(path, sensors, row["index"], row["index"] + 1)
    w.add(row)
    w.commit()
    return path


def test_two_concurrent_runs_never_write_the_same_shard(dataset_a, tiny_config, tmp_path):
    out = tmp_path / "concurrent"
    args = ["render", "--scene", SCENE, "--n", "6", "--out", str(out), "--config", str(tiny_config),
            "--shard-size", "1", "--workers", "1", "--resume", *COMMON]
    procs = [subprocess.Popen([sys.executable, "-m", "datagen.cli", *args], cwd=REPO, env=_env(), text=True,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE) for _ in range(2)]
    outs = [p.communicate(timeout=240) for p in procs]
    assert all(p.returncode == 0 for p in procs), outs
    written = []
    for stdout, _ in outs:
        line = next(x for x in stdout.splitlines() if x.strip().startswith("shards"))
        written.append(int(line.split()[1]))
    assert sum(written) == 6, outs  # every shard written exactly once, by one of the two runs
    assert manifest.read(out)["complete"] and len(manifest.read(out)["runs"]) == 2
    assert same_rows(rows_by_index(out), rows_by_index(dataset_a))


def test_default_out_dir_is_data_scene_in_the_working_folder(dataset_a, tiny_config, tmp_path):
    """`datagen render --scene warehouse_black --n N` (the main job, no --out) writes data/<scene>."""
    res = subprocess.run([sys.executable, "-m", "datagen.cli", "render", "--scene", SCENE, "--n", "6",
                          "--config", str(tiny_config), "--shard-size", "4", "--workers", "1", *COMMON],
                         cwd=tmp_path, env=_env(), capture_output=True, text=True, timeout=240)
    assert res.returncode == 0, res.stdout + res.stderr
    out = tmp_path / "data" / SCENE
    assert manifest.read(out)["complete"]
    a, b = rows_by_index(out), rows_by_index(dataset_a)
    assert sorted(a) == sorted(b) == list(range(6))
    assert all(np.array_equal(a[i]["depth"], b[i]["depth"]) and a[i]["rgb"] == b[i]["rgb"] for i in a)


def test_the_summary_gives_the_warm_rate_after_each_workers_first_sample():
    from datagen.service import Summary
    from datagen.worker_pool import warm_rate

    arrivals = [12.5, 10.0, 11.0, 10.5, 11.5, 12.0]  # 2 workers; their first samples arrive at 10.0 and 10.5
    assert warm_rate(arrivals, 2) == pytest.approx(4 / 2.0)
    assert warm_rate(arrivals, 1) == pytest.approx(5 / 2.5)
    assert warm_rate([10.5, 10.0], 8) == pytest.approx(1 / 0.5)  # more workers than samples: from the first
    assert warm_rate([3.0], 2) is None and warm_rate([], 1) is None
    s = Summary(out=Path("/x"), samples_rendered=6, seconds=12.5, workers=2, warm_fps=warm_rate(arrivals, 2))
    assert "0.48 frames/s" in s.text() and "; 2.00 frames/s warm" in s.text()
    assert "warm" not in Summary(out=Path("/x"), samples_rendered=1, seconds=1.0).text()  # e.g. the Ray engine


def test_the_summary_prints_a_warm_rate_only_when_enough_rows_back_it():
    """The demo's 4 frames on 2 workers printed 82081.59 frames/s warm: 2 rows over the 24 us between
    arrivals 2 and 4. Such a rate is left out; a run with 4 warm rows per worker over >= 2 s keeps it."""
    from datagen.service import WARM_MIN_ROWS_PER_WORKER, WARM_MIN_SPAN_S, summary_warm_rate
    from datagen.worker_pool import warm_rate

    demo = [5.0, 5.000012, 5.000024, 3.1]
    assert warm_rate(demo, 2) > 8e4  # the absurd figure itself
    assert summary_warm_rate(demo, 2) is None
    n = 2 + WARM_MIN_ROWS_PER_WORKER * 2  # 2 workers: first rows at 3.0 and 3.4, then one row every 0.4 s
    steady = [3.0] + [3.4 + 0.4 * i for i in range(n - 1)]
    assert steady[-1] - steady[1] >= WARM_MIN_SPAN_S
    assert summary_warm_rate(steady, 2) == pytest.approx(2.5) == warm_rate(steady, 2)
    assert summary_warm_rate(steady[:-1], 2) is None  # one warm row short
    fast = [3.0] + [3.4 + 0.01 * i for i in range(n - 1)]  # enough rows but 0.08 s apart: too short to time
    assert summary_warm_rate(fast, 2) is None
    assert summary_warm_rate([], 2) is None and summary_warm_rate([1.0], 1) is None
