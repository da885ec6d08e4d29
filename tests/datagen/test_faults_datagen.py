"""Fault suite of `datagen render` with the real renderer at 8x6 pixels, 1 spp, no denoiser: each test
injects one fault a long run meets (a full disk, a hung or killed worker, a SIGKILL or SIGTERM of the
parent, concurrent slices and an --overwrite, a flipped byte, a low open-file limit), then asserts
the data afterwards: every shard valid, no temporaries or locks left, and the rows equal to an
uninterrupted run's."""

from __future__ import annotations

import os
import random
import resource
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest
from shard_fixtures import same_row

from datagen import manifest, schema
from datagen.validate import validate_dataset

REPO = Path(__file__).resolve().parents[2]
SCENE = "warehouse_black"
SEED = 5
N = 6


def _env() -> dict:
    return dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))


@pytest.fixture(scope="module")
def cfg(tmp_path_factory) -> Path:
    p = tmp_path_factory.mktemp("cfg") / "tiny.yaml"
    p.write_text("width: 8\nheight: 6\n")
    return p


def args_for(out: Path, cfg: Path, n: int = N, shard_size: int = 1, *extra: str) -> list[str]:
    return ["render", "--scene", SCENE, "--n", str(n), "--out", str(out), "--config", str(cfg),
            "--shard-size", str(shard_size), "--workers", "1", "--threads", "1", "--spp", "1", "--no-denoise",
            "--seed", str(SEED), "--row-group-size", "1", "--no-progress", *extra]


def datagen(*args: str, timeout: float = 180, preexec=None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "datagen", *args], cwd=REPO, env=_env(), capture_output=True,
                          text=True, timeout=timeout, preexec_fn=preexec)


def popen(*args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "datagen", *args], cwd=REPO, env=_env(), text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)


def rows(out: Path) -> dict[int, dict]:
    return {r["index"]: r for r in schema.iter_dataset_rows(out)}


def assert_clean_and_equal(out: Path, ref: dict[int, dict], n: int = N) -> None:
    """The dataset in `out` is complete and valid, holds no leftovers, and equals the reference rows."""
    assert validate_dataset(out) == []
    shards = out / "shards"
    assert not list(shards.glob("*.tmp-*")) and not list(shards.glob("*.lock"))
    assert not list(out.glob("manifest.json.tmp-*"))
    got = rows(out)
    assert sorted(got) == list(range(n))
    for i in range(n):
        assert same_row(got[i], ref[i]), f"sample {i} differs from an uninterrupted run"


def wait_for(pred, timeout: float = 120, proc: subprocess.Popen | None = None) -> None:
    end = time.monotonic() + timeout
    while not pred():
        if proc is not None and proc.poll() is not None:
            raise AssertionError(f"process ended early ({proc.returncode}): {proc.communicate()}")
        assert time.monotonic() < end, "timed out"
        time.sleep(0.01)


def workers_of(pid: int) -> list[psutil.Process]:
    try:
        return [c for c in psutil.Process(pid).children() if "spawn_main" in " ".join(c.cmdline())]
    except psutil.NoSuchProcess:
        return []


def _alive(pid: int) -> bool:
    try:
        return psutil.Process(pid).status() != psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return False


def recorded(out: Path) -> int:
    try:
        m = manifest.read(out)
    except manifest.ManifestError:
        return 0
    return len(m["shards"]) if m else 0


@pytest.fixture(scope="module")
def ref_dir(tmp_path_factory, cfg) -> Path:
    """The uninterrupted run every faulted run is compared with."""
    out = tmp_path_factory.mktemp("ref") / "ds"
    res = datagen(*args_for(out, cfg))
    assert res.returncode == 0, res.stderr
    return out


@pytest.fixture(scope="module")
def ref(ref_dir) -> dict[int, dict]:
    return rows(ref_dir)


def copy_of(ref_dir: Path, dest: Path) -> Path:
    shutil.copytree(ref_dir, dest)
    return dest


def _one_line_error(stderr: str) -> str:
    lines = [x for x in stderr.strip().splitlines() if x.strip()]
    assert len(lines) == 1 and "Traceback" not in stderr, stderr
    return lines[0]


# -- disk full -----------------------------------------------------------------------------------------
def _tmpfs(path: Path, size: str) -> bool:
    if os.geteuid() != 0 or shutil.which("mount") is None:
        return False
    path.mkdir(parents=True, exist_ok=True)
    return subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)],
                          capture_output=True).returncode == 0


def test_disk_full_gives_one_clear_error_then_resume_equals_an_uninterrupted_run(tmp_path, cfg, ref):
    mnt = tmp_path / "small"
    if not _tmpfs(mnt, "96k"):  # 24 pages: manifest and card (each twice while replaced) and 1-2 of the 6 shards
        pytest.skip("needs root and tmpfs for a small filesystem (the EFBIG test covers the rest)")
    try:
        out = mnt / "ds"
        res = datagen(*args_for(out, cfg))
        assert res.returncode == 1
        line = _one_line_error(res.stderr)
        assert "no space left on device (ENOSPC)" in line and "free space, then continue with:" in line, line
        assert line.endswith("--resume") and str(out) in line
        m = manifest.read(out)  # still a valid manifest, vouching only for complete shards
        assert 0 < len(m["shards"]) < N and not m["complete"]
        assert not list((out / "shards").glob("*.tmp-*"))
        subprocess.run(["mount", "-o", "remount,size=4m", str(mnt)], check=True)  # "free space"
        res = datagen(*args_for(out, cfg, N, 1, "--resume"))
        assert res.returncode == 0, res.stderr
        assert f"{len(m['shards'])} kept" in res.stdout
        assert_clean_and_equal(out, ref)
    finally:
        subprocess.run(["umount", "-l", str(mnt)], capture_output=True)


def test_file_size_limit_efbig_then_resume(tmp_path, cfg, ref):
    out = tmp_path / "ds"

    def limit():  # RLIMIT_FSIZE: a shard file may not grow past 20 KB (Python ignores SIGXFSZ: EFBIG)
        resource.setrlimit(resource.RLIMIT_FSIZE, (20_000, resource.getrlimit(resource.RLIMIT_FSIZE)[1]))

    res = datagen(*args_for(out, cfg, 4, 4), preexec=limit)
    assert res.returncode == 1
    line = _one_line_error(res.stderr)
    assert "file too large" in line and "(EFBIG)" in line and "--resume" in line, line
    assert not list((out / "shards").glob("*.tmp-*")) and manifest.read(out)["shards"] == {}
    res = datagen(*args_for(out, cfg, 4, 4, "--resume"))
    assert res.returncode == 0, res.stderr
    assert_clean_and_equal(out, ref, 4)


def test_read_only_folder_is_refused_before_anything_is_written(tmp_path, cfg, ref_dir):
    mnt = tmp_path / "ro"
    if not _tmpfs(mnt, "1m"):
        pytest.skip("needs root and tmpfs")
    try:
        shutil.copytree(ref_dir, mnt / "ds")
        subprocess.run(["mount", "-o", "remount,ro", str(mnt)], check=True)
        for extra in ((), ("--resume",)):
            res = datagen(*args_for(mnt / "ds2" if not extra else mnt / "ds", cfg, N, 1, *extra))
            assert res.returncode == 2
            line = _one_line_error(res.stderr)
            assert "is not writable (read-only filesystem)" in line, line
        assert validate_dataset(mnt / "ds") == []
    finally:
        subprocess.run(["umount", "-l", str(mnt)], capture_output=True)


def test_output_folder_vanishing_mid_run_gives_one_clear_error_then_resume(tmp_path, cfg, ref):
    out = tmp_path / "ds"
    proc = popen(*args_for(out, cfg))
    wait_for(lambda: recorded(out) >= 2, proc=proc)
    for _ in range(50):  # the run keeps creating files while the folder is removed
        shutil.rmtree(out, ignore_errors=True)
        if not out.exists():
            break
    _, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 1
    line = _one_line_error(stderr)
    assert "vanished while the run was writing (ENOENT)" in line and line.endswith("--resume"), line
    res = datagen(*args_for(out, cfg, N, 1, "--resume"))
    assert res.returncode == 0, res.stderr
    assert_clean_and_equal(out, ref)


# -- hung and killed workers ---------------------------------------------------------------------------
def test_hung_worker_is_killed_at_the_deadline_and_its_sample_retried(tmp_path, cfg, ref):
    out = tmp_path / "ds"
    proc = popen(*args_for(out, cfg, N, 1, "--sample-timeout", "3"))
    wait_for(lambda: recorded(out) >= 1, proc=proc)
    (w,) = workers_of(proc.pid)
    w.send_signal(signal.SIGSTOP)  # a hang: alive, holding its sample, never answering
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 0, stderr
    assert "1 samples past their deadline" in stdout and "1 retried samples" in stdout, stdout
    assert not w.is_running() or w.status() == psutil.STATUS_ZOMBIE
    assert_clean_and_equal(out, ref)


def test_a_sample_that_hangs_every_time_stops_the_run_naming_index_and_seed():
    """Every worker is stopped (SIGSTOP) once it is ready, so sample 1 passes its deadline on both
    attempts: SampleError names the index and the seeds, and no worker is left behind."""
    import threading

    from datagen.engine import Deadline
    from datagen.sample import SampleError, SampleSpec
    from datagen.worker_pool import WorkerPool

    spec = SampleSpec(SCENE, SEED, {"width": 8, "height": 6}, ("tof_ds77c",), spp=1, denoise=False)
    pool = WorkerPool(spec, workers=1, threads=1, prefetch=1, deadline=Deadline(fixed=2.0, startup=2.0))
    got, stopped, done = [], [], threading.Event()

    def stopper():  # fault injector: stop each ready worker after the first row
        while not done.wait(0.02):
            for w in list(pool._pool.values()):
                if got and w.ready and w.proc.pid not in stopped:
                    os.kill(w.proc.pid, signal.SIGSTOP)
                    stopped.append(w.proc.pid)

    t = threading.Thread(target=stopper, daemon=True)
    t.start()
    try:
        with pytest.raises(SampleError) as e:
            for r in pool.rows(range(3)):
                got.append(r["index"])
    finally:
        done.set()
        t.join()
        pool.close(0.5)
    assert got == [0] and e.value.index == 1 and len(stopped) == 2
    msg = str(e.value)
    assert "sample 1 failed: no result within the 2 s per-sample deadline" in msg and "2 attempts" in msg
    from datagen import seeding

    assert f"global seed {SEED}, scene seed {seeding.derive(SEED, 1).scene}" in msg
    assert pool.st["timeouts"] == 2 and not [p for p in stopped if _alive(p)]


def test_worker_killed_while_sending_does_not_block_the_others():
    """Rows of 96x72 (~140 KB, over the 64 KiB pipe buffer) take several pipe writes; a worker
    SIGKILLed while it sends (when caught in the act: kernel wait channel `pipe_write`) breaks only
    its own pipe; the run completes and the retried sample equals a clean render of it."""
    from datagen.engine_local import render_samples
    from datagen.sample import SampleSpec

    spec = SampleSpec(SCENE, SEED, {"width": 96, "height": 72}, ("tof_ds77c",), spp=1, denoise=False)
    stats: dict = {}
    got: dict[int, dict] = {}
    victim = None
    for r in render_samples(spec, range(5), workers=2, threads=1, stats=stats):
        got[r["index"]] = r
        if victim is None:
            end = time.monotonic() + 5
            while victim is None and time.monotonic() < end:
                for w in workers_of(os.getpid()):
                    try:
                        if Path(f"/proc/{w.pid}/wchan").read_text() == "pipe_write":
                            w.kill()
                            victim = "mid-send"
                            break
                    except OSError:
                        continue
            if victim is None:  # not caught in 5 s of polling: kill one anyway (still a crash)
                workers_of(os.getpid())[0].kill()
                victim = "elsewhere"
    print(f"worker killed {victim}")
    assert sorted(got) == list(range(5)) and stats["crashes"] == 1 and stats["retries"] <= 1
    clean = {r["index"]: r for r in render_samples(spec, [4, 2], workers=1, threads=1)}
    assert got[4] == clean[4] and got[2] == clean[2]


def test_a_message_cut_off_mid_send_ends_as_eof_of_that_worker_only():
    """What a worker killed mid-send leaves: a length header promising 1 MB and only part of the
    body, then a closed pipe; or a whole row header whose raw arrays (datagen.row_wire) stop short.
    The worker's reader thread reports EOF for that worker; the other worker's channel is untouched
    (no lock is shared between channels) and its row arrives whole."""
    import multiprocessing as mp
    import queue
    import struct
    import threading

    from datagen import row_wire
    from datagen.worker_pool import _reader

    inbox: queue.Queue = queue.Queue()
    (r_dead, w_dead), (r_short, w_short), (r_ok, w_ok) = (mp.Pipe(duplex=False) for _ in range(3))
    threads = [threading.Thread(target=_reader, args=(wid, r, inbox), daemon=True)
               for wid, r in ((0, r_dead), (1, r_short), (2, r_ok))]
    for t in threads:
        t.start()
    os.write(w_dead.fileno(), struct.pack("!i", 1 << 20) + b"x" * 4096)  # cut off mid-body
    w_dead.close()
    row = {"index": 7, "depth": bytes(range(256)) * 1024, "rgb": {"bytes": b"q" * 70000, "path": None}}
    header, blobs = row_wire.split(row)
    w_short.send(("ok", 7, (header, 0.5)))
    os.write(w_short.fileno(), bytes(blobs[0][:1000]))  # the arrays stop after 1000 bytes
    w_short.close()
    sender = threading.Thread(target=lambda: (w_ok.send(("ok", 7, (header, 0.5))),
                                              row_wire.write_blobs(w_ok.fileno(), blobs)))
    sender.start()  # a thread: the row is larger than the pipe
    got = dict(inbox.get(timeout=10) for _ in range(3))
    assert got[0] == ("eof", None, None)
    assert got[1] == ("eof", None, "row cut off mid-send")
    assert got[2][:2] == ("ok", 7) and got[2][2][0] == row and got[2][2][1] == 0.5
    sender.join(5)
    w_ok.close()
    assert inbox.get(timeout=10) == (2, ("eof", None, None))
    for t in threads:
        t.join(5)
        assert not t.is_alive()


def test_reorder_buffer_stays_within_workers_x_prefetch_while_one_sample_hangs():
    from datagen.engine import Deadline
    from datagen.sample import SampleSpec
    from datagen.worker_pool import WorkerPool

    spec = SampleSpec(SCENE, SEED, {"width": 8, "height": 6}, ("tof_ds77c",), spp=1, denoise=False)
    pool = WorkerPool(spec, workers=2, threads=1, prefetch=2, deadline=Deadline(fixed=2.0))
    handed = []

    def source():
        for i in range(8):
            handed.append(i)
            yield i

    yielded = []
    try:
        for r in pool.rows(source()):
            yielded.append(r["index"])
            if len(yielded) == 1:
                w = next(iter(pool._pool.values()))
                os.kill(w.proc.pid, signal.SIGSTOP)
            # never more than the window handed out ahead of what was yielded
            assert len(handed) - len(yielded) <= pool.window
    finally:
        pool.close(0.5)
    assert yielded == list(range(8)) and pool.st["timeouts"] == 1


# -- the parent killed or stopped ---------------------------------------------------------------------
def test_sigkill_of_the_parent_at_random_points_then_resume_is_bit_exact(tmp_path, cfg, ref, ref_dir):
    rnd = random.Random(14)
    for trial in range(3):
        out = tmp_path / f"k{trial}"
        proc = popen(*args_for(out, cfg))
        wait_for(lambda out=out: (out / manifest.MANIFEST_NAME).exists(), proc=proc)
        time.sleep(rnd.uniform(0.0, 2.0))
        proc.send_signal(signal.SIGKILL)
        proc.communicate()
        wait_for(lambda pid=proc.pid: not workers_of(pid), timeout=10)  # PR_SET_PDEATHSIG: no orphans
        res = datagen(*args_for(out, cfg, N, 1, "--resume"))
        assert res.returncode == 0, res.stderr
        m = manifest.read(out)
        assert_clean_and_equal(out, ref)
        assert {k: v["sha256"] for k, v in m["shards"].items()} == \
            {k: v["sha256"] for k, v in manifest.read(ref_dir)["shards"].items()}


def test_sigterm_stops_cleanly_and_says_how_to_resume(tmp_path, cfg, ref):
    out = tmp_path / "ds"
    proc = popen(*args_for(out, cfg))
    wait_for(lambda: recorded(out) >= 2, proc=proc)
    pids = [w.pid for w in workers_of(proc.pid)]
    proc.send_signal(signal.SIGTERM)
    _, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 128 + signal.SIGTERM
    line = _one_line_error(stderr)
    assert "stopped by SIGTERM" in line and "finished shard(s)" in line and line.endswith("--resume"), line
    # the parent joined or killed every worker before exiting; a killed one may still be in the kernel's
    # teardown of its address space for a moment (once, under load, it was), so give that 10 s
    wait_for(lambda: not [p for p in pids if _alive(p)], timeout=10)
    assert not list((out / "shards").glob("*.tmp-*")) and not list((out / "shards").glob("*.lock"))
    kept = recorded(out)
    res = datagen(*args_for(out, cfg, N, 1, "--resume"))
    assert res.returncode == 0 and f"{kept} kept" in res.stdout
    assert_clean_and_equal(out, ref)


# -- concurrency and --overwrite ------------------------------------------------------------------------
def test_three_concurrent_slices_and_an_overwrite_attempt_lose_nothing(tmp_path, cfg, ref):
    out = tmp_path / "ds"
    slices = [popen(*args_for(out, cfg, N, 1, "--num-shards", "3", "--shard-index", str(i))) for i in range(3)]
    wait_for(lambda: list((out / "shards").glob("*.lock")) if (out / "shards").is_dir() else False)
    other = args_for(out, cfg)
    other[other.index("--seed") + 1] = "9"
    res = datagen(*other, "--overwrite")  # a new seed: it would replace the dataset
    outs = [p.communicate(timeout=180) for p in slices]
    assert all(p.returncode == 0 for p in slices), outs
    assert res.returncode == 2, res.stderr
    line = _one_line_error(res.stderr)
    assert "is being written by another run" in line and "nothing was deleted" in line, line
    assert manifest.read(out)["complete"] and manifest.read(out)["dataset"]["seed"] == SEED
    assert_clean_and_equal(out, ref)


def test_record_shard_refuses_a_shard_of_another_dataset(tmp_path):
    from datagen.writer import ShardInfo

    manifest.start_run(tmp_path, {"seed": 2}, 1, manifest.run_record([], "local", 1))
    info = ShardInfo("part-00000.parquet", 1, 0, 1, "0" * 64, 10)
    with pytest.raises(manifest.ForeignShardError, match="rendered for another dataset"):
        manifest.record_shard(tmp_path, info, dataset={"seed": 1})
    assert manifest.read(tmp_path)["shards"] == {}


def test_a_late_shard_of_a_replaced_dataset_is_discarded_not_recorded(tmp_path, cfg):
    """Publishing checks the identity under the manifest lock: a run whose dataset was replaced
    stops with StaleRunError and leaves neither its file nor a manifest entry."""
    import pyarrow.parquet as pq
    from shard_fixtures import write_shards

    from datagen.engine import RunJob, publish_shard
    from datagen.errors import StaleRunError
    from datagen.sample import SampleSpec
    from datagen.writer import ShardWriter

    src = write_shards(tmp_path / "src", 2, h=6, w=8, per_shard=2, sensors=("tof_ds77c",)) / "part-00000.parquet"
    out = tmp_path / "ds"
    (out / "shards").mkdir(parents=True)
    job = RunJob(SampleSpec("synthetic", 0, {}, ("tof_ds77c",)), out, {"seed": 3}, 2, 2, 1, 1, 1)
    manifest.start_run(out, {"seed": 4}, 1, manifest.run_record([], "local", 1))  # replaced meanwhile
    w = ShardWriter(out / "shards" / "part-00000.parquet", {"tof_ds77c": "tof"}, 0, 2)
    for r in pq.read_table(src).to_pylist():
        w.add(r)
    with pytest.raises(StaleRunError, match="replaced"):
        publish_shard(job, w)
    assert list((out / "shards").iterdir()) == [] and manifest.read(out)["shards"] == {}


# -- damaged data -------------------------------------------------------------------------------------
def test_a_flipped_byte_is_named_by_validate_and_only_that_shard_is_rerendered(tmp_path, cfg, ref, ref_dir):
    out = copy_of(ref_dir, tmp_path / "ds")
    victim = out / "shards" / "part-00003.parquet"
    data = bytearray(victim.read_bytes())
    data[len(data) // 2] ^= 0x40
    victim.write_bytes(bytes(data))
    # (inode, mtime): a rewritten file has a new mtime (copytree kept the reference run's), even
    # where the filesystem hands the freed inode number to the new file
    before = {p.name: (p.stat().st_ino, p.stat().st_mtime_ns) for p in (out / "shards").glob("*.parquet")}
    res = datagen("validate", str(out))
    assert res.returncode == 1 and "part-00003.parquet: SHA-256 does not match the manifest" in res.stdout
    assert "--resume re-renders the 1 damaged or missing shard(s)" in res.stderr
    res = datagen(*args_for(out, cfg, N, 1, "--resume"))
    assert res.returncode == 0 and "1 written, 5 kept" in res.stdout, res.stdout
    after = {p.name: (p.stat().st_ino, p.stat().st_mtime_ns) for p in (out / "shards").glob("*.parquet")}
    assert [k for k in before if before[k] != after[k]] == ["part-00003.parquet"]
    assert_clean_and_equal(out, ref)


def test_resume_warns_when_recorded_package_versions_differ(tmp_path, cfg, ref_dir):
    out = copy_of(ref_dir, tmp_path / "ds")
    m = manifest.read(out)
    m["runs"][0]["versions"]["numpy"] = "0.0.1"
    (out / manifest.MANIFEST_NAME).write_text(__import__("json").dumps(m))
    res = datagen(*args_for(out, cfg, N, 1, "--resume"))
    assert res.returncode == 0 and f"{N} kept" in res.stdout
    assert "warning" in res.stderr and "numpy 0.0.1 (now " in res.stderr and "--overwrite" in res.stderr


# -- open-file limit ----------------------------------------------------------------------------------
def test_many_shards_under_a_low_open_file_limit(tmp_path, cfg):
    """Locks are held only for shards in flight: 40 shards under a 32-descriptor limit. The engine
    before this change held one lock per shard of the run: it failed at shard 1019 under 1024, and
    at shard 28 under this limit. (1,100 shards under 1024 would take ~6 min on 2 cores; the fd
    count is independent of the shard count now, so 40 under 32 shows the same property.)"""
    out = tmp_path / "ds"

    def limit():
        resource.setrlimit(resource.RLIMIT_NOFILE, (32, resource.getrlimit(resource.RLIMIT_NOFILE)[1]))

    a = args_for(out, cfg, 40, 1)
    a[a.index("--workers") + 1] = "2"
    res = datagen(*a, preexec=limit, timeout=300)
    assert res.returncode == 0, res.stderr
    m = manifest.read(out)
    assert m["complete"] and len(m["shards"]) == 40 and validate_dataset(out) == []
