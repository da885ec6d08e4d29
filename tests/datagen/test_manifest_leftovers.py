"""A writer killed between writing `manifest.json.tmp-<pid>` and renaming it leaves that temporary; the
next manifest write (under the manifest lock) removes it, so a resumed run ends with a clean folder."""

from __future__ import annotations

from datagen import manifest


def test_next_manifest_write_removes_a_killed_writers_temporary(tmp_path):
    stale = tmp_path / f"{manifest.MANIFEST_NAME}.tmp-999999"
    stale.write_text("{half a manifest")
    m = manifest.start_run(tmp_path, {"scene": "t"}, 2, {"argv": ["render"]})
    assert not stale.exists()
    assert not list(tmp_path.glob(f"{manifest.MANIFEST_NAME}.tmp-*"))
    assert manifest.read(tmp_path)["num_shards"] == m["num_shards"] == 2
