"""Path arguments checked before a command's first long step (scanning a bag, loading a model, reading
data): a missing `--checkpoint`, data path or `raw_to_rgb=` file stops with one line at once, not after
minutes of work (`trainer predict`, `eval`, `import`)."""

from __future__ import annotations

from pathlib import Path

from trainer.errors import CLIError


def check_checkpoint(path) -> None:
    """`--checkpoint PATH` names something the model loader will find (None, not given: the loader looks
    for the newest run under runs/ itself)."""
    from trainer.run.resolve import CheckpointNotFound, resolve_checkpoint

    if path is None:
        return
    if Path(path).suffix == ".onnx":
        if not Path(path).is_file():
            raise CLIError(f"--checkpoint {path}: no such ONNX file")
        return
    try:
        resolve_checkpoint(path)
    except CheckpointNotFound as e:
        raise CLIError(str(e)) from None


def check_source(spec, flag: str = "") -> None:
    """A data address (`KIND:PATH`, a rosbag's `?options`, or a bare path) names a path that exists, and a
    rosbag's `raw_to_rgb=FILE` a file."""
    from trainer.data.errors import DataError
    from trainer.data.readers import READERS, address_path, split_source

    try:
        kind, path = split_source(str(spec))
    except DataError as e:
        raise CLIError(str(e)) from None
    given = f"{flag} {spec}" if flag else str(spec)
    base = Path(address_path(path))
    if not base.exists():
        if kind in READERS:  # the reader's own words: what a KIND:PATH should hold
            from trainer.data.readers import reader_class

            raise CLIError(f"{base}: {kind} data not found (expected {reader_class(kind).layout})")
        raise CLIError(f"{given}: {base}: no such file or folder")
    if kind == "rosbag":
        from trainer.data.readers.ros_bagfile import split_address

        try:
            _, opts = split_address(path)
        except DataError as e:
            raise CLIError(str(e)) from None
        if "raw_to_rgb" in opts and not Path(opts["raw_to_rgb"]).is_file():
            raise CLIError(f"{given}: raw_to_rgb={opts['raw_to_rgb']}: no such file")


def check_files(**files) -> None:
    """Each given `--flag=path` is an existing file (None: not given)."""
    for flag, path in files.items():
        if path is not None and not Path(path).is_file():
            raise CLIError(f"--{flag.replace('_', '-')} {path}: no such file")
