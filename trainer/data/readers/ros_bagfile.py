"""Opening a bag: its address (`rosbag:PATH?options`), its storage, the errors a bad one raises, and
the `raw_to_rgb` file (trainer/data/readers/rosbag.py has the reader, docs/rosbag.md the conventions)."""

from __future__ import annotations

import json
import re
from pathlib import Path
from urllib.parse import unquote

import numpy as np

from trainer.data.errors import DataError

OPTIONS = ("rgb", "depth", "gt", "tol_ms", "raw_to_rgb")
DEFAULT_TOL_MS = 20.0


def split_address(path: str) -> tuple[str, dict[str, str]]:
    """'PATH?k=v&k=v' -> (PATH, {k: v}); keys must be among OPTIONS."""
    base, sep, query = str(path).partition("?")
    opts: dict[str, str] = {}
    for part in query.split("&") if sep else ():
        if not part:
            continue
        k, eq, v = part.partition("=")
        if k not in OPTIONS:
            raise DataError(f"{base}: unknown rosbag option {k!r} (valid: {', '.join(OPTIONS)})")
        if not eq or not v:
            raise DataError(f"{base}: rosbag option {k!r} needs a value ({k}=...)")
        if k in opts:
            raise DataError(f"{base}: rosbag option {k!r} given twice")
        opts[k] = unquote(v)
    return base, opts


def storage_of(path: Path) -> str:
    """'ros1', 'sqlite3' or 'mcap': the storage a bag at `path` uses (the output bag uses the same)."""
    if path.suffix == ".bag":
        return "ros1"
    files = [path] if path.is_file() else list(path.iterdir())
    if any(f.name.endswith((".mcap", ".mcap.zstd")) for f in files):
        return "mcap"
    return "sqlite3"


def bag_errors() -> tuple[type[BaseException], ...]:
    """What reading a missing, truncated or corrupt bag raises inside rosbags and its storage libraries."""
    import struct

    import apsw
    from rosbags.highlevel import AnyReaderError
    from rosbags.rosbag1 import ReaderError as Reader1Error
    from rosbags.rosbag2 import ReaderError as Reader2Error
    from rosbags.serde import SerdeError

    return (AnyReaderError, Reader1Error, Reader2Error, SerdeError, apsw.Error, struct.error, OSError, EOFError,
            UnicodeDecodeError, KeyError, IndexError, ValueError, RuntimeError)


def one_line(e: BaseException) -> str:
    """An exception's text on one line (YAML and storage errors span several), as a sentence: rosbags
    formats a wrapped error's `args` into its own ("Bag index looks damaged: ('Header could not be read
    from file.',)"), so a tuple's repr is replaced by its text."""
    text = " ".join(str(e).split())
    text = re.sub(r"\(((?:'[^']*'|\"[^\"]*\")(?:, (?:'[^']*'|\"[^\"]*\"))*),?\)",
                  lambda m: "; ".join(x[1:-1] for x in re.findall(r"'[^']*'|\"[^\"]*\"", m.group(1))), text)
    return text.rstrip(".")


def not_readable(path, e: BaseException) -> str:
    """The one line for a bag rosbags cannot open or scan (truncated, damaged, or not a bag)."""
    hint = ""
    if str(path).endswith(".bag") and "index" in str(e).lower():
        hint = " (a ROS 1 bag cut short, or still being recorded, has no index: `rosbag reindex` rebuilds it)"
    return f"{path}: not a readable bag: {one_line(e)}{hint}"


def open_bag(path: Path):
    """An open `rosbags` AnyReader; a bag without message definitions (rosbag2 of Humble or earlier)
    is read with Humble's types (sensor_msgs and tf2_msgs are unchanged since)."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    if not path.exists():
        raise DataError(f"{path}: no such bag (a rosbag2 folder with metadata.yaml, its .db3 / .mcap file, or a "
                        "ROS 1 .bag)")
    if path.is_dir() and not (path / "metadata.yaml").is_file():
        raise DataError(f"{path}: no metadata.yaml, so not a rosbag2 folder (it holds metadata.yaml and its .db3 / "
                        ".mcap files; a lone .db3 or .mcap file can be given as the path itself)")
    try:
        reader = AnyReader([path], default_typestore=get_typestore(Stores.ROS2_HUMBLE))
        reader.open()
    except bag_errors() as e:
        raise DataError(not_readable(path, e)) from None
    return reader


def load_transform(text: str, where: str) -> np.ndarray:
    """raw_to_rgb=FILE: a 4x4 rigid T_rgb_raw from .json, .npy or whitespace text."""
    from trainer.data.readers.folder import parse_T

    p = Path(text)
    if not p.is_file():
        raise DataError(f"{where}: raw_to_rgb={text}: no such file")
    try:
        if p.suffix == ".npy":
            v = np.load(p, allow_pickle=False)
        elif p.suffix == ".json":
            v = json.loads(p.read_text())
        else:
            v = np.loadtxt(p)
    except (OSError, ValueError) as e:
        raise DataError(f"{p}: not a readable 4x4 matrix: {e}") from None
    return parse_T(v, str(p))
