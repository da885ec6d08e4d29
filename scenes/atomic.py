"""Atomic file writes: the project's one home for "write to a temporary name, then rename".

A reader (or a run resumed after a kill) sees either the old file or the complete new one, never
half of one: the content goes to `<name>.tmp-<pid>-<n><suffix>` in the same folder (for example
`a.png.tmp-812-0.png`: it starts with `<name>.tmp-`, the mark of a datagen temporary), is flushed
and fsynced, renamed over the final name with `os.replace` (atomic on POSIX within a file system),
and the folder is fsynced so the rename itself survives a power loss. The temporary keeps the
final suffix (".png", ".npy", ".exr") because some writers (OpenCV, OpenEXR, numpy) choose the
format from it. Temporaries of killed writers are recognisable by `TMP_MARK` and removed by
`remove_stale`.
"""

from __future__ import annotations

import contextlib
import itertools
import os
from collections.abc import Iterator
from pathlib import Path

TMP_MARK = ".tmp-"
_counter = itertools.count()


def temp_path(path: str | os.PathLike) -> Path:
    """A fresh temporary name beside `path` (unique per process and call), keeping its suffix."""
    p = Path(path)
    return p.with_name(f"{p.name}{TMP_MARK}{os.getpid()}-{next(_counter)}{p.suffix}")


def fsync_dir(folder: str | os.PathLike) -> None:
    """fsync a directory so a rename or unlink in it is durable (a no-op where unsupported)."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _fsync_file(path: Path) -> None:
    with open(path, "rb+") as f:
        os.fsync(f.fileno())


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, durable: bool = True) -> Iterator[Path]:
    """Yield a temporary path to write `path`'s content to (with any library); on a clean exit it is
    fsynced (when `durable`) and renamed into place, on an exception it is removed."""
    final = Path(path)
    final.parent.mkdir(parents=True, exist_ok=True)
    tmp = temp_path(final)
    try:
        yield tmp
        if not tmp.exists():
            raise OSError(f"{final}: the writer produced no file")
        if durable:
            _fsync_file(tmp)
        os.replace(tmp, final)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    if durable:
        fsync_dir(final.parent)


def atomic_write_bytes(path: str | os.PathLike, data: bytes, durable: bool = True) -> Path:
    """Write `data` to `path` atomically (module docstring)."""
    with atomic_path(path, durable) as tmp:
        with open(tmp, "wb") as f:
            f.write(data)
    return Path(path)


def atomic_write_text(path: str | os.PathLike, text: str, durable: bool = True) -> Path:
    """Write UTF-8 `text` to `path` atomically."""
    return atomic_write_bytes(path, text.encode("utf-8"), durable)


def remove_stale(folder: str | os.PathLike, pattern: str = "*") -> list[Path]:
    """Delete temporaries of killed writers (names holding `TMP_MARK`) matching `pattern` in `folder`."""
    out = []
    for p in Path(folder).glob(pattern):
        if TMP_MARK in p.name and p.is_file():
            with contextlib.suppress(FileNotFoundError):
                p.unlink()
                out.append(p)
    return out
