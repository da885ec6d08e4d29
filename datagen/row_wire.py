"""Moving one shard row from a render worker to the parent over its result pipe, arrays unpickled.

A row is mostly large binary values: at 640x480 the float32 depth, NIR and raw-depth maps are 1.2 MB
each and the normal map 3.7 MB, about 12 MB in all. Sent as one pickle through
`multiprocessing.Connection`, the row is copied into the pickle, read back in pipe-sized slices that
each allocate a buffer of the whole remaining length, joined, and copied again into new `bytes` while
unpickling; with the shard writer's own copy, that was about 150 ms of the parent's CPU a street frame,
on cores the workers need (docs/reliability.md, "Row transport").

Here the worker sends a small header through the Connection (the row with every large binary value
replaced by a `Blob` marker holding its length), then the large values' bytes raw on the same pipe.
The parent's reader reads them with `readinto` straight into one buffer per row and puts read-only
`memoryview`s into it back into the row. `memoryview` supports the buffer protocol and compares equal
to `bytes` of the same content, so every reader of a row (numpy, QOI, Arrow, `==`) takes it as is, and
`datagen.writer.ShardWriter` wraps it into Arrow arrays without a copy.

The framing relies on only one thing: each worker's result pipe has one writer (the worker's main
thread) and one reader (its reader thread in the parent), so the raw bytes follow their header with
nothing in between. A worker that dies mid-row leaves a short read, which `read_blobs` reports as
EOFError like a cut-off message.
"""

from __future__ import annotations

import fcntl
import io
import os
from dataclasses import dataclass

MIN_BLOB = 16 * 1024  # smaller values stay in the pickled header (strings, lists, small point lists)
PIPE_BYTES = 1 << 20  # Linux's default /proc/sys/fs/pipe-max-size: 12 writes a 12 MB row, not 190
_F_SETPIPE_SZ = getattr(fcntl, "F_SETPIPE_SZ", None)  # Linux only (Python >= 3.10)


@dataclass(frozen=True)
class Blob:
    """Placeholder in a row header for a binary value sent raw after it: `nbytes` bytes."""

    nbytes: int


def _is_blob(v) -> bool:
    return isinstance(v, bytes | bytearray | memoryview) and memoryview(v).nbytes >= MIN_BLOB


# Module-level helpers, not nested recursive functions: a recursive closure is a reference cycle
# (function -> cell -> function) that would keep a row's 12 MB buffer alive until the cyclic garbage
# collector happens to run, which rows of few Python objects rarely trigger.
def _map_values(v, fn):
    """fn applied to a column value, or to each field of a struct value (a dict, e.g. `rgb`)."""
    if isinstance(v, dict):
        return {k: _map_values(x, fn) for k, x in v.items()}
    return fn(v)


def _leaves(v):
    if isinstance(v, dict):
        for x in v.values():
            yield from _leaves(x)
    else:
        yield v


def split(row: dict) -> tuple[dict, list[memoryview]]:
    """(header, blobs): the row with its large binary values (top level, or one level down in a
    struct column such as `rgb`) replaced by `Blob` markers, and those values in header order."""
    blobs: list[memoryview] = []

    def take(v):
        if not _is_blob(v):
            return v
        m = memoryview(v).cast("B")
        blobs.append(m)
        return Blob(m.nbytes)

    return {k: _map_values(v, take) for k, v in row.items()}, blobs


def write_blobs(fd: int, blobs: list[memoryview]) -> None:
    """Write the blobs' bytes to `fd` in order (blocking; partial writes continued)."""
    for m in blobs:
        while m.nbytes:
            n = os.write(fd, m)
            m = m[n:]


def read_blobs(fd: int, header: dict) -> dict:
    """The row of `header` with each `Blob` replaced by a read-only memoryview of its bytes, read
    from `fd` into one new buffer. EOFError when the pipe ends before the last byte."""
    sizes = [v.nbytes for v in _leaves(header) if isinstance(v, Blob)]
    total = sum(sizes)
    buf = bytearray(total)
    view = memoryview(buf)
    got = 0
    with io.FileIO(fd, "rb", closefd=False) as f:
        while got < total:
            n = f.readinto(view[got:])
            if not n:
                raise EOFError(f"result pipe ended after {got} of {total} row bytes")
            got += n
    ro = view.toreadonly()
    starts = [0]
    for n in sizes:
        starts.append(starts[-1] + n)
    pieces = iter([ro[a:b] for a, b in zip(starts, starts[1:])])
    return {k: _map_values(v, lambda x: next(pieces) if isinstance(x, Blob) else x) for k, v in header.items()}


def enlarge_pipe(fd: int, nbytes: int = PIPE_BYTES) -> None:
    """Best effort: give the pipe of `fd` an `nbytes` kernel buffer (Linux F_SETPIPE_SZ), so a row
    crosses in a few large writes instead of many 64 KiB ones. Elsewhere, or above the system's
    limit, the pipe keeps its size; only the number of wake-ups changes."""
    if _F_SETPIPE_SZ is None:
        return
    try:
        fcntl.fcntl(fd, _F_SETPIPE_SZ, int(nbytes))
    except OSError:
        pass
