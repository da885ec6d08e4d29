"""User-facing errors of `datagen`: one line that names the path, the cause and the command that continues.

Every fault a long run meets (a full disk, a folder that turned read-only or vanished, a manifest
replaced under it, a sample that hangs or crashes twice, a SIGTERM) ends as one `DatagenError`
subclass; the CLI prints its message (no traceback unless `--debug`) and exits non-zero. The
message text is the contract tested by tests/datagen/test_faults_datagen.py.
"""

from __future__ import annotations

import errno
import os
import shlex


def one_line(e: BaseException) -> str:
    """An exception as one line of a message: its text with whitespace collapsed, at most 300 characters
    (its type's name when it has no text)."""
    text = " ".join(str(e).split())
    return text[:300] if text else type(e).__name__


# errno -> what a user should read (and do) instead of a raw strerror
_CAUSES = {
    errno.ENOSPC: ("no space left on device", "free space"),
    errno.EDQUOT: ("disk quota exceeded", "free space or raise the quota"),
    errno.EFBIG: ("file too large for this filesystem or the process file-size limit",
                  "use a filesystem that takes larger files (or raise `ulimit -f`)"),
    errno.EROFS: ("the filesystem is read-only", "make it writable"),
    errno.EACCES: ("permission denied", "make it writable"),
    errno.EPERM: ("operation not permitted", "make it writable"),
    errno.ENOENT: ("the folder vanished while the run was writing", "restore it (or pick a new --out)"),
    errno.ESTALE: ("the folder vanished while the run was writing (stale file handle)", "remount it"),
    errno.EIO: ("input/output error on the device", "check the disk"),
    errno.EMFILE: ("too many open files for this process", "raise `ulimit -n`"),
    errno.ENFILE: ("too many open files on this system", "close other programs"),
    errno.ELOOP: ("too many levels of symbolic links", "point it at a real folder"),
    errno.ENOTDIR: ("a path component is not a folder", "point it at a folder"),
}


class DatagenError(Exception):
    """A one-line user error (bad argument, bad config, occupied output directory, a fault)."""


class FaultError(DatagenError):
    """A fault of the environment during a run (disk, filesystem); finished shards are kept."""


class StaleRunError(DatagenError):
    """The dataset in DIR was replaced (`--overwrite` by another run) while this run was writing."""


class InterruptedRun(DatagenError):
    """SIGTERM / SIGINT stopped the run cleanly."""

    def __init__(self, message: str, signum: int):
        super().__init__(message)
        self.signum = signum


def resume_command(argv: list[str]) -> str:
    """The command line that continues a run: the same arguments with --resume instead of --overwrite."""
    args = [a for a in argv if a not in ("--overwrite", "--resume")]
    if not args:
        args = ["datagen", "render"]
    return shlex.join([*args, "--resume"])


def describe_os_error(e: OSError, path: str | os.PathLike | None = None) -> str:
    """'<path>: <cause> (<ERRNO>)' for an OSError from any layer (pyarrow, json, os)."""
    where = path or getattr(e, "filename", None) or "?"
    code = e.errno
    cause = _CAUSES.get(code, (e.strerror or str(e).splitlines()[0], ""))[0] if code else str(e).splitlines()[0]
    name = errno.errorcode.get(code, "") if code else ""
    return f"{where}: {cause}" + (f" ({name})" if name else "")


def fault_from_os_error(e: OSError, path, kept: int, argv: list[str]) -> FaultError:
    """The FaultError a run raises for an OSError while writing `path`."""
    remedy = _CAUSES.get(e.errno, ("", "fix the cause"))[1] if e.errno else "fix the cause"
    return FaultError(f"{describe_os_error(e, path)}; {kept} finished shard(s) are kept and valid; "
                      f"{remedy}, then continue with: {resume_command(argv)}")


class WriteFailed(Exception):
    """An OSError while writing `path` (the service turns it into a FaultError with the resume command)."""

    def __init__(self, path, error: OSError):
        super().__init__(f"{path}: {error}")
        self.path = path
        self.error = error
