"""`DIR/manifest.json`: what a dataset directory holds and how to verify it.

Layout:
    {
      "format": "any2full-datagen", "schema_version": 1,
      "dataset": {...},           # identity: scene, seed, n, shard_size, config, sensors (+params), spp, ...
      "num_shards": M,
      "shards": {"part-00000.parquet": {"rows", "start", "stop", "sha256", "bytes"}, ...},
      "complete": bool,           # every shard 0..M-1 recorded
      "device": "cpu" | "cuda",   # settled when the dataset was created (datagen.device); absent before: "cpu"
      "runs": [{"argv", "engine", "workers", "device", "layout", "host", "pid", "started_utc", "versions"}, ...]
    }

Each shard entry also names the device that wrote it ("device"; absent in shards written before --device).

Two directories hold "the same dataset" iff their `dataset` dicts are equal; worker counts, engines, the
device and resume history are deliberately not part of it (the device is recorded beside it, so datasets
made before it existed still resume).

Each rewrite also rewrites the dataset card `DIR/README.md` from the manifest (`datagen.card`).

Several processes may update one manifest (a Slurm array writing disjoint shards into one DIR, a
Ray driver, a resumed run): every update is a read-modify-write under an exclusive `flock` on
`DIR/manifest.json.lock`, written to a temporary name and moved into place with `os.replace`, so
the file on disk is always a complete JSON document.
"""

from __future__ import annotations

import errno
import fcntl
import glob
import json
import os
import platform
import socket
import sys
import time
from contextlib import contextmanager
from importlib import metadata
from pathlib import Path

from datagen import card, schema
from datagen.writer import ShardInfo
from scenes.atomic import fsync_dir

FORMAT = "any2full-datagen"
MANIFEST_NAME = "manifest.json"
MAX_RUNS_RECORDED = 100

_VERSIONED = ("any2full", "numpy", "pyarrow", "mitsuba", "drjit", "opencv-python-headless", "scipy", "trimesh",
              "pyoidn", "pyyaml", "datasets", "ray")


class ManifestError(ValueError):
    """The manifest is missing, unreadable or not a datagen manifest."""


class ForeignShardError(ManifestError):
    """A shard rendered for another dataset identity than the manifest's."""


def manifest_path(out_dir: str | os.PathLike) -> Path:
    return Path(out_dir) / MANIFEST_NAME


def package_versions() -> dict[str, str]:
    out = {"python": platform.python_version()}
    for name in _VERSIONED:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            continue
    return out


def run_record(argv: list[str], engine: str, workers: int, device: str | None = None,
               layout: str | None = None) -> dict:
    rec = {
        "argv": list(argv),
        "engine": engine,
        "workers": int(workers),
        "host": socket.gethostname(),
        "pid": os.getpid(),
        "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "versions": package_versions(),
    }
    if device is not None:
        rec["device"] = device
    if layout is not None:
        rec["layout"] = layout
    return rec


def new_manifest(dataset: dict, num_shards: int, device: str | None = None) -> dict:
    m = {
        "format": FORMAT,
        "schema_version": schema.SCHEMA_VERSION,
        "dataset": dataset,
        "num_shards": int(num_shards),
        "shards": {},
        "complete": False,
        "runs": [],
    }
    if device is not None:
        m["device"] = device
    return m


def recorded_device(m: dict) -> str:
    """The device a dataset was settled on (`datagen.device`); "cpu" for manifests written before --device."""
    from datagen.device import RECORDED_DEFAULT

    return m.get("device") or RECORDED_DEFAULT


def read(out_dir: str | os.PathLike) -> dict | None:
    """The manifest of `out_dir`, None when there is none; ManifestError when it is not valid."""
    path = manifest_path(out_dir)
    if not path.exists():
        return None
    try:
        m = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as e:  # ValueError: bad JSON or bytes that are not UTF-8
        raise ManifestError(f"{path}: unreadable manifest ({str(e).splitlines()[0][:200]})") from None
    if not isinstance(m, dict) or m.get("format") != FORMAT:
        got = m.get("format") if isinstance(m, dict) else type(m).__name__
        raise ManifestError(f"{path}: not an any2full datagen manifest (format={got!r})")
    for key, typ in (("dataset", dict), ("num_shards", int), ("shards", dict)):
        if not isinstance(m.get(key), typ):
            raise ManifestError(f"{path}: manifest lacks {key!r} (or it is not a {typ.__name__})")
    for name, entry in m["shards"].items():
        if not isinstance(entry, dict) or not all(k in entry for k in ("name", "rows", "sha256", "bytes")):
            raise ManifestError(f"{path}: shard entry {name!r} is malformed")
    return m


def _write(out_dir: Path, m: dict) -> None:
    """Atomic replace of the manifest and of the dataset card beside it (`datagen.card`); call only under
    `locked` (which also makes any other `manifest.json.tmp-*` / `README.md.tmp-*` the leftover of a
    writer killed mid-write, removed here). The card is written first under its temporary name, so a
    full disk fails before the manifest changes; it is renamed into place right after the manifest."""
    path = manifest_path(out_dir)
    tmp = path.with_name(f"{path.name}.tmp-{os.getpid()}")
    for name in (path.name, card.CARD_NAME):
        for stale in Path(out_dir).glob(glob.escape(name) + ".tmp-*"):
            try:
                stale.unlink()
            except FileNotFoundError:
                pass
    try:
        card_tmp = card.write_temporary(out_dir, m)
    except OSError as e:
        if not e.filename:
            raise OSError(e.errno, e.strerror or str(e), str(card.card_path(out_dir))) from e
        raise
    try:
        with open(tmp, "w") as f:
            json.dump(m, f, indent=1, sort_keys=True)
            f.write("\n")
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException as e:  # e.g. ENOSPC: the previous manifest stays as it was, no temporary is left
        for t in (tmp, card_tmp):
            try:
                os.unlink(t)
            except OSError:
                pass
        if isinstance(e, OSError) and not e.filename:  # name the file (json/fsync errors carry none)
            raise OSError(e.errno, e.strerror or str(e), str(path)) from e
        raise
    card.publish(card_tmp)
    fsync_dir(out_dir)


@contextmanager
def locked(out_dir: str | os.PathLike):
    """Exclusive lock for a read-modify-write of the manifest (blocks until available)."""
    lock = Path(out_dir) / (MANIFEST_NAME + ".lock")
    fd = os.open(lock, os.O_CREAT | os.O_RDWR, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)


def is_complete(m: dict) -> bool:
    return all(name in m["shards"] for name in expected_shard_names(m))


def expected_shard_names(m: dict) -> list[str]:
    from datagen.writer import shard_name

    return [shard_name(j) for j in range(int(m["num_shards"]))]


def start_run(out_dir: str | os.PathLike, dataset: dict, num_shards: int, run: dict, replace: bool = False,
              device: str | None = None) -> dict:
    """Create (or, with replace=True, atomically supersede) the manifest and record this run.

    With an existing manifest of the same dataset and replace=False the run is appended. Raises
    ManifestError when DIR holds a different dataset and replace is False. `device` settles a new
    dataset's device (and an older manifest's, which has none: it was rendered on the CPU)."""
    out_dir = Path(out_dir)
    with locked(out_dir):
        m = None if replace else read(out_dir)
        if m is not None and m["dataset"] != dataset:
            raise ManifestError(f"{manifest_path(out_dir)}: holds another dataset")
        if m is None:
            m = new_manifest(dataset, num_shards, device)
        elif device is not None and "device" not in m:
            m["device"] = recorded_device(m)
        m["runs"] = (m.get("runs", []) + [run])[-MAX_RUNS_RECORDED:]
        _write(out_dir, m)
        return m


def record_shard(out_dir: str | os.PathLike, info: ShardInfo, dataset: dict | None = None, publish=None,
                 unpublish=None, device: str | None = None) -> dict:
    """Add (or replace) one shard's entry and refresh `complete`; returns the new manifest. `device`: the
    device that wrote the shard (`datagen.device`), recorded in its entry.

    Under the manifest lock: `dataset` (the identity the shard was rendered for) must equal the
    manifest's, else ForeignShardError and nothing changes; then `publish()` (the rename of the shard
    into place) runs, and `unpublish()` undoes it when the manifest cannot be written (a full disk),
    so a shard appears under its final name only when the manifest describes its dataset."""
    out_dir = Path(out_dir)
    with locked(out_dir):
        m = read(out_dir)
        if m is None:  # an OSError, so the run reports it as a vanished folder with the resume command
            raise FileNotFoundError(errno.ENOENT, "manifest vanished while writing shards", str(manifest_path(out_dir)))
        if dataset is not None and m["dataset"] != dataset:
            diff = describe_dataset_difference(m["dataset"], dataset)
            raise ForeignShardError(f"{manifest_path(out_dir)}: refusing to record {info.name}: it was rendered "
                                    f"for another dataset (differs in {diff})")
        if publish is not None:
            publish()
        m["shards"][info.name] = info.to_dict() | ({"device": device} if device is not None else {})
        m["complete"] = is_complete(m)
        try:
            _write(out_dir, m)
        except BaseException:
            if unpublish is not None:  # the manifest could not record it: take the file back out
                unpublish()
            raise
        return m


def forget_shard(out_dir: str | os.PathLike, name: str) -> None:
    """Drop a shard's entry (before redoing it, so the manifest never vouches for a file in flux)."""
    out_dir = Path(out_dir)
    with locked(out_dir):
        m = read(out_dir)
        if m is not None and name in m["shards"]:
            del m["shards"][name]
            m["complete"] = False
            _write(out_dir, m)


def describe_dataset_difference(old: dict, new: dict) -> str:
    """Names of the identity keys that differ, for the 'another dataset' error message."""
    keys = sorted(set(old) | set(new))
    diff = [k for k in keys if old.get(k) != new.get(k)]
    return ", ".join(f"{k} ({old.get(k)!r} != {new.get(k)!r})" if len(repr(old.get(k))) < 60 else k for k in diff)


def argv_now() -> list[str]:
    return [Path(sys.argv[0]).name] + sys.argv[1:]
