"""scenes.atomic: the one write-to-temporary-then-rename helper."""

from __future__ import annotations

import numpy as np
import pytest

from scenes.atomic import TMP_MARK, atomic_path, atomic_write_text, remove_stale, temp_path


def test_write_replaces_whole_file_and_leaves_no_temporary(tmp_path):
    p = tmp_path / "sub" / "a.json"
    atomic_write_text(p, "old")
    atomic_write_text(p, "new")
    assert p.read_text() == "new"
    assert [q.name for q in p.parent.iterdir()] == ["a.json"]


def test_a_failed_write_keeps_the_old_file(tmp_path):
    p = tmp_path / "a.npy"
    with atomic_path(p) as tmp:
        np.save(tmp, np.arange(3))
    with pytest.raises(RuntimeError):
        with atomic_path(p) as tmp:
            tmp.write_bytes(b"half")
            raise RuntimeError("killed mid-write")
    np.testing.assert_array_equal(np.load(p), np.arange(3))
    assert [q.name for q in tmp_path.iterdir()] == ["a.npy"]


def test_temporaries_keep_the_suffix_and_the_datagen_mark(tmp_path):
    t = temp_path(tmp_path / "manifest.json")
    assert t.suffix == ".json" and t.name.startswith("manifest.json" + TMP_MARK) and t != temp_path(tmp_path / "x")
    t.write_text("stale")
    (tmp_path / "keep.json").write_text("x")
    assert remove_stale(tmp_path) == [t] and (tmp_path / "keep.json").exists()
