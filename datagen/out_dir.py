"""The output directory of a `datagen render`: checks before anything is written, then its preparation
(a new dataset, `--resume`, `--overwrite`) and the choice of the shards still to render.

Every check runs at planning time (`datagen.render_plan.plan`), so a bad command leaves no trace;
`prepare_dir` is the first step that writes.
"""

from __future__ import annotations

import os
import resource
import shutil
import stat
from pathlib import Path
from typing import TYPE_CHECKING

from datagen import manifest
from datagen.engine import SHARDS_DIR, shard_is_valid
from datagen.errors import DatagenError, describe_os_error
from datagen.manifest import ManifestError
from datagen.writer import ShardLock, shard_name

if TYPE_CHECKING:
    from datagen.render_plan import Plan
    from datagen.service import Summary


def check_writable(out: Path) -> None:
    """--out, or its nearest existing ancestor, must be a writable folder (symlinks followed; a loop or
    a dangling link is refused here, before anything is written)."""
    p = out
    while True:
        try:
            st = os.stat(p)
        except (FileNotFoundError, NotADirectoryError):  # walk up to the component that exists
            if os.path.islink(p) and os.path.lexists(p) and p.parent.is_dir():
                raise DatagenError(f"--out {out}: {p} is a symbolic link to nothing") from None
            if p.parent == p:
                return
            p = p.parent
            continue
        except OSError as e:
            raise DatagenError(f"--out {out}: {describe_os_error(e, p)}") from None
        if not stat.S_ISDIR(st.st_mode):
            raise DatagenError(f"--out {out}: {p} is not a directory")
        if not os.access(p, os.W_OK | os.X_OK):
            try:
                ro = bool(os.statvfs(p).f_flag & os.ST_RDONLY)
            except OSError:
                ro = False
            raise DatagenError(f"--out {out}: directory {p} is not writable"
                               + (" (read-only filesystem)" if ro else ""))
        return


def foreign_content(out: Path) -> bool:
    """True when `out` holds anything besides (a previous attempt at) a datagen dataset. A README.md
    counts as datagen's only when it is its dataset card (the `datagen` key in its front matter,
    `datagen.card.is_card`): a user's folder with a README of its own is refused."""
    from datagen import card

    allowed = {SHARDS_DIR, manifest.MANIFEST_NAME, manifest.MANIFEST_NAME + ".lock", "preview.png"}
    temporaries = (manifest.MANIFEST_NAME + ".tmp-", card.CARD_NAME + ".tmp-")
    for p in out.iterdir():
        if p.name == card.CARD_NAME and card.is_card(p):
            continue
        if p.name not in allowed and not p.name.startswith(temporaries):
            return True
    return False


def _raise_nofile_limit(need: int) -> int:
    """Raise the soft open-file limit towards the hard one when `need` descriptors are wanted."""
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    want = need + 64
    if soft != resource.RLIM_INFINITY and soft < want:
        new = want if hard == resource.RLIM_INFINITY else min(hard, want)
        try:
            resource.setrlimit(resource.RLIMIT_NOFILE, (new, hard))
            soft = new
        except (ValueError, OSError):
            pass
    return soft


def _overwrite(p: Plan, run: dict) -> None:
    """--overwrite: hold the lock of every shard (present or planned, old dataset or new) at once, so
    no other run is writing any of them, then replace the manifest in one rename and delete the old
    shards. A run of the old dataset that takes a shard later cannot publish it: its identity no
    longer matches the manifest (engine.publish_shard)."""
    names = {shard_name(j) for j in range(p.total_shards)}
    if p.existing is not None:
        names |= {shard_name(j) for j in range(int(p.existing["num_shards"]))}
    for f in p.shards_dir.iterdir():
        if f.name.startswith("part-") and ".parquet" in f.name:
            names.add(f.name[:f.name.index(".parquet") + len(".parquet")])
    limit = _raise_nofile_limit(len(names))
    if limit != resource.RLIM_INFINITY and len(names) + 32 > limit:
        raise DatagenError(f"--overwrite {p.out}: needs to lock {len(names)} shards at once but the open-file "
                           f"limit is {limit}; raise it (ulimit -n {len(names) + 64}) or delete the folder "
                           f"(rm -r {p.out}) and render again")
    held: list[ShardLock] = []
    try:
        for name in sorted(names):
            lock = ShardLock(p.shards_dir / name)
            if not lock.acquire():
                raise DatagenError(f"--overwrite {p.out}: {name} is being written by another run ({lock.holder()}); "
                                   "nothing was deleted; stop that run or wait for it to finish, then retry")
            held.append(lock)
        # The new manifest (no shards) replaces the old one in one rename, so from this instant the
        # directory claims nothing about the old shards; they are deleted afterwards.
        manifest.start_run(p.out, p.dataset, p.total_shards, run, replace=True, device=p.device)
        for f in p.shards_dir.iterdir():
            if f.name.startswith("part-") and not f.name.endswith(".lock"):
                f.unlink()
            elif f.is_dir():
                shutil.rmtree(f)
    finally:
        for lock in held:
            lock.release()


def _warn_versions(p: Plan, run: dict, err) -> None:
    """--resume: say when earlier runs of this dataset recorded other package versions."""
    if p.existing is None:
        return
    now = run["versions"]
    seen: dict[str, set[str]] = {}
    for r in p.existing.get("runs", []):
        for k, v in (r.get("versions") or {}).items():
            if k in now and v != now[k]:
                seen.setdefault(k, set()).add(str(v))
    if seen:
        diff = ", ".join(f"{k} {'/'.join(sorted(v))} (now {now[k]})" for k, v in sorted(seen.items()))
        print(f"datagen render: warning: {p.out} holds shards of earlier runs with other package versions: {diff}; "
              "kept shards may differ in bytes from ones rendered now (use --overwrite for a uniform dataset)",
              file=err)


def prepare_dir(p: Plan, err) -> None:
    p.shards_dir.mkdir(parents=True, exist_ok=True)
    run = manifest.run_record(p.req.argv or manifest.argv_now(), p.req.engine, p.workers, p.device, p.layout)
    if p.req.overwrite:
        _overwrite(p, run)
        return
    if p.req.resume:
        _warn_versions(p, run, err)
    try:
        m = manifest.start_run(p.out, p.dataset, p.total_shards, run, device=p.device)
    except ManifestError as e:  # another run created a different dataset since plan()
        raise DatagenError(f"{e}; use another --out") from None
    settled = manifest.recorded_device(m)
    if p.existing is None and p.req.device is None and settled != p.device:
        # another run (a Slurm slice on another kind of node) created the dataset since plan() and settled it
        raise DatagenError(f"--out {p.out}: another run created this dataset meanwhile and settled it on {settled}, "
                           f"but this run would render on {p.device}; run this slice again (it then renders on "
                           f"{settled}), or pass --device {p.device} to mix devices on purpose")


def shards_to_do(p: Plan, summary: Summary) -> list[int]:
    """My shards that need (re)doing; a valid recorded shard is kept on --resume. Takes no locks: the
    engine claims each shard when it starts it (engine.claim_shard)."""
    m = manifest.read(p.out) or {"shards": {}}
    todo = []
    for j in p.mine:
        name = shard_name(j)
        entry = m["shards"].get(name)
        if p.req.resume and shard_is_valid(p.shards_dir, entry):
            summary.shards_kept += 1
            summary.samples_kept += entry["rows"]
            lock = ShardLock(p.shards_dir / name)
            if lock.acquire():  # tidy the lock file a killed writer left after publishing the shard
                lock.release()
            continue
        todo.append(j)
    return todo


def finished_shards(out: Path) -> int:
    try:
        m = manifest.read(out)
    except ManifestError:
        return 0
    return len(m["shards"]) if m else 0
