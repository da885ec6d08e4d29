"""Find the training datasets under a folder: what `datagen render` wrote (data/<scene>/ with
shards/part-*.parquet and a manifest) and a Hypersim-layout tree (ai_VVV_NNN scene folders)."""

from __future__ import annotations

from pathlib import Path


def is_datagen_dataset(p: Path) -> bool:
    return (p / "shards").is_dir() and any((p / "shards").glob("part-*.parquet"))


def is_hypersim_tree(p: Path) -> bool:
    return p.is_dir() and any(c.is_dir() and c.name.startswith("ai_") for c in p.iterdir())


def find_datasets(root: str | Path) -> list[tuple[str, str, Path]]:
    """(name, kind, path) for every dataset directly under `root`, sorted by name; kind is "shards"
    (path = the dataset's shards/ folder) or "hypersim"."""
    root = Path(root)
    out = []
    for p in sorted(root.iterdir()) if root.is_dir() else []:
        if not p.is_dir():
            continue
        if is_datagen_dataset(p):
            out.append((p.name, "shards", p / "shards"))
        elif is_hypersim_tree(p):
            out.append((p.name, "hypersim", p))
    return out
