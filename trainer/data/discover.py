"""Find the training datasets under a folder: what `datagen render` wrote (data/<scene>/ with
shards/part-*.parquet and a manifest) and a Hypersim-layout tree (ai_VVV_NNN scene folders).

A datagen dataset whose manifest is not complete (a render still running, one slice of a Slurm
array, a killed run) is left out of discovery, with the reason: training on every folder under
data/ must not stop at one that is still being made. Named explicitly as a source it is refused
(`trainer.run.guard.dataset_fingerprint`)."""

from __future__ import annotations

from pathlib import Path


def is_datagen_dataset(p: Path) -> bool:
    return (p / "shards").is_dir() and any((p / "shards").glob("part-*.parquet"))


def is_hypersim_tree(p: Path) -> bool:
    return p.is_dir() and any(c.is_dir() and c.name.startswith("ai_") for c in p.iterdir())


def incomplete_reason(p: Path) -> str | None:
    """Why the datagen dataset in `p` is not ready to train on (None when its manifest says complete)."""
    from datagen import manifest

    try:
        m = manifest.read(p)
    except manifest.ManifestError as e:
        return f"unreadable manifest ({e})"
    if m is None:
        return None  # shards without a manifest (copied by hand, `trainer import`-like): trained as they are
    if m.get("complete"):
        return None
    missing = [n for n in manifest.expected_shard_names(m) if n not in m["shards"]]
    return (f"incomplete ({len(missing)} of {m['num_shards']} shards missing; "
            "finish it with datagen render ... --resume)")


def find_datasets(root: str | Path) -> tuple[list[tuple[str, str, Path]], list[str]]:
    """([(name, kind, path)] for every dataset directly under `root`, sorted by name; [a note per
    datagen dataset left out because it is not complete]). kind is "shards" (path = the dataset's
    shards/ folder) or "hypersim"."""
    root = Path(root)
    out, skipped = [], []
    for p in sorted(root.iterdir()) if root.is_dir() else []:
        if not p.is_dir():
            continue
        if is_datagen_dataset(p):
            why = incomplete_reason(p)
            if why is None:
                out.append((p.name, "shards", p / "shards"))
            else:
                skipped.append(f"{p}: {why}: left out of the datasets found under {root}/")
        elif is_hypersim_tree(p):
            out.append((p.name, "hypersim", p))
    return out, skipped


def baked_columns(shards: str | Path) -> set[str]:
    """The baked sensor columns (raw_*) every Parquet file under `shards` has, read from the footers."""
    import pyarrow.parquet as pq

    from datagen import schema
    from trainer.data.shards import find_shards

    cols = None
    for f in find_shards(shards):
        names = {n for n in pq.read_schema(f).names if n.startswith(schema.RAW_PREFIX)}
        cols = names if cols is None else cols & names
    return cols or set()
