"""Table-driven bad input for the `datagen` CLI: one row per input, each asserting the exit code, the
one-line message and that nothing was written. Runs in-process (cli.main), so no renderer starts:
every row fails in planning, before a worker or a file exists."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from shard_fixtures import write_shards

from datagen import cli, manifest, schema

SCENE = "warehouse_black"


def snapshot(root: Path) -> dict:
    """Every path under root with its bytes (or None for folders / links), to assert 'nothing written'."""
    if not root.exists() and not root.is_symlink():
        return {}
    out = {}
    for p in sorted(root.rglob("*")):
        out[str(p.relative_to(root))] = p.read_bytes() if p.is_file() and not p.is_symlink() else None
    return out


def _tiny(tmp: Path) -> Path:
    p = tmp / "tiny.yaml"
    p.write_text("width: 8\nheight: 6\n")
    return p


def _setup(case: str, tmp: Path) -> tuple[list[str], Path]:
    """(extra render arguments, the --out folder) for one row of the table."""
    out = tmp / "ds"
    extra: list[str] = []
    if case == "out is a file":
        out = tmp / "file"
        out.write_text("x")
    elif case == "out under a file":
        (tmp / "file").write_text("x")
        out = tmp / "file" / "ds"
    elif case == "out is a symlink loop":
        (tmp / "a").symlink_to(tmp / "b")
        (tmp / "b").symlink_to(tmp / "a")
        out = tmp / "a"
    elif case == "out is a dangling symlink":
        (tmp / "link").symlink_to(tmp / "nowhere")
        out = tmp / "link"
    elif case.startswith("manifest"):
        out.mkdir()
        body = {"manifest corrupt": b"\x00\xff{not json", "manifest foreign": b'{"format": "other-tool"}',
                "manifest is a list": b"[1, 2]",
                "manifest lacks shards": json.dumps({"format": manifest.FORMAT, "dataset": {},
                                                     "num_shards": 1}).encode()}[case]
        (out / manifest.MANIFEST_NAME).write_bytes(body)
    elif case.startswith("config"):
        cfg = tmp / "bad.yaml"
        cfg.write_text({"config python tag": "width: !!python/object/apply:os.system ['touch /tmp/pwned']\n",
                        "config not a mapping": "- 1\n- 2\n",
                        "config seed key": "seed: 3\n",
                        "config name key": "name: other\n",
                        "config non-string key": "1: 2\n",
                        "config unknown key": "no_such_key: 1\n"}[case])
        extra = ["--config", str(cfg)]
    return extra, out


RENDER_CASES = [
    # (case, arguments replacing the defaults, expected exit code, expected text in the message)
    ("--n 0", {"--n": "0"}, 2, "--n must be >= 1, got 0"),
    ("--n negative", {"--n": "-3"}, 2, "--n must be >= 1, got -3"),
    ("--shard-size 0", {"--shard-size": "0"}, 2, "--shard-size must be >= 1, got 0"),
    ("--workers 0", {"--workers": "0"}, 2, "--workers must be >= 1"),
    ("--spp 0", {"--spp": "0"}, 2, "--spp must be >= 1"),
    ("--seed negative", {"--seed": "-1"}, 2, "--seed must be >= 0"),
    ("--sample-timeout 0", {"--sample-timeout": "0"}, 2, "--sample-timeout must be a positive number"),
    ("--sample-timeout nan", {"--sample-timeout": "nan"}, 2, "--sample-timeout must be a positive number"),
    ("--shard-index out of range", {"--shard-index": "3", "--num-shards": "2"}, 2, "--shard-index must be in [0, 2)"),
    ("--overwrite with --num-shards 2", {"--overwrite": None, "--num-shards": "2"}, 2,
     "--overwrite cannot be used with --num-shards > 1"),
    ("--resume with --overwrite", {"--overwrite": None, "--resume": None}, 2, "exclude each other"),
    ("unknown scene", {"--scene": "no_such_scene"}, 2, "unknown scene 'no_such_scene'"),
    ("out is a file", {}, 2, "is not a directory"),
    ("out under a file", {}, 2, "is not a directory"),
    ("out is a symlink loop", {}, 2, "too many levels of symbolic links (ELOOP)"),
    ("out is a dangling symlink", {}, 2, "is a symbolic link to nothing"),
    ("manifest corrupt", {}, 2, "unreadable manifest"),
    ("manifest foreign", {}, 2, "not an any2full datagen manifest (format='other-tool')"),
    ("manifest is a list", {}, 2, "not an any2full datagen manifest (format='list')"),
    ("manifest lacks shards", {}, 2, "manifest lacks 'shards'"),
    ("config python tag", {}, 2, "cannot read YAML"),
    ("config not a mapping", {}, 2, "must be a mapping"),
    ("config seed key", {}, 2, "'seed' is not a scene-config key"),
    ("config name key", {}, 2, "'name' is not a scene-config key"),
    ("config non-string key", {}, 2, "keys must be strings"),
    ("config unknown key", {}, 2, "no_such_key"),
]


@pytest.mark.parametrize("case,over,code,expect", RENDER_CASES, ids=[c[0] for c in RENDER_CASES])
def test_bad_render_input(case, over, code, expect, tmp_path, capsys):
    extra, out = _setup(case, tmp_path)
    args = {"--scene": SCENE, "--n": "2", "--out": str(out), "--config": str(_tiny(tmp_path)), "--spp": "1",
            "--workers": "1"}
    for k, v in over.items():
        args[k] = v
    argv = ["render"] + [x for k, v in args.items() for x in ((k,) if v is None else (k, v))] + extra
    before = snapshot(tmp_path)
    rc = cli.main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == code, err
    assert len(err) == 1 and err[0].startswith("datagen render: error: ") and expect in err[0], err
    assert "Traceback" not in err[0]
    assert snapshot(tmp_path) == before  # nothing written, nothing deleted
    assert not Path("/tmp/pwned").exists()


def _rewrite(shard: Path, change) -> None:
    t = pq.read_table(shard)
    rows = t.to_pylist()
    change(rows)
    pq.write_table(pa.Table.from_pylist(rows, schema=t.schema), shard)


EXPORT_CASES = [
    ("path traversal column", "not a safe folder name"),
    ("height x width disagrees with the maps", "depth: array is 6x8, expected 7x8"),
    ("huge height x width", "exceeds the 67108864 pixel limit"),
    ("png header disagrees", "rgb QOI header says 8x6, expected 6x8"),  # the fixture writes schema version 3
    ("out is a file", "is a file, not a folder"),
    ("--n 0", "--n must be >= 1"),
]


@pytest.mark.parametrize("case,expect", EXPORT_CASES, ids=[c[0] for c in EXPORT_CASES])
def test_bad_export_input(case, expect, tmp_path, capsys):
    ds = tmp_path / "ds"
    sensors = ("../../../evil",) if case == "path traversal column" else ("tof_ds77c",)
    shard = write_shards(ds, 2, h=6, w=8, per_shard=2, sensors=sensors) / "part-00000.parquet"
    out = tmp_path / "export"
    argv = ["export", str(ds), "--format", "png16", "--out", str(out)]
    if case == "height x width disagrees with the maps":
        _rewrite(shard, lambda rows: rows[0].update(height=7))
    elif case == "huge height x width":
        _rewrite(shard, lambda rows: rows[0].update(height=1 << 16, width=1 << 16))
    elif case == "png header disagrees":
        def swap(rows):
            rows[0].update(height=8, width=6)
            for c in rows[0]:  # every map 8x6 (x3): only the image disagrees
                if schema.is_map_column(c):
                    rows[0][c] = np.zeros((8, 6, 3) if c == "normal" else (8, 6)).tolist()
        _rewrite(shard, swap)
    elif case == "out is a file":
        out.write_text("x")
    elif case == "--n 0":
        argv += ["--n", "0"]
    before = snapshot(tmp_path)
    rc = cli.main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and expect in err[0], err
    after = snapshot(tmp_path)
    # nothing written anywhere, least of all outside --out (the crafted column points at tmp_path/..)
    assert after == before
    assert not (tmp_path.parent / "evil").exists() and not (tmp_path / "evil").exists()


def test_validate_on_a_file_and_a_missing_folder(tmp_path, capsys):
    f = tmp_path / "f"
    f.write_text("x")
    assert cli.main(["validate", str(f)]) == 1
    assert "not a datagen dataset directory" in capsys.readouterr().out
    assert cli.main(["validate", str(tmp_path / "nope")]) == 1
    assert "no such directory" in capsys.readouterr().out


def test_unexpected_errors_are_one_line_unless_debug(tmp_path, capsys, monkeypatch):
    """Any other exception (a bug) prints one line naming it and --debug; --debug shows the traceback."""
    import datagen.validate as v

    def boom(_):
        raise RuntimeError("simulated bug")

    monkeypatch.setattr(v, "validate_dataset", boom)
    assert cli.main(["validate", str(tmp_path)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["datagen validate: error: RuntimeError: simulated bug (run again with --debug for the traceback)"]
    with pytest.raises(RuntimeError, match="simulated bug"):
        cli.main(["--debug", "validate", str(tmp_path)])
