"""The loop a user runs, on default paths only, in an empty folder: `datagen render` -> bare
`trainer fit` -> bare `trainer eval` -> `trainer predict`; and the README's sequence of it, walked."""

from __future__ import annotations

import json
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
# tiny frames and a few steps: the same commands, sized for a test (each substitution is listed here)
TINY_SCENE = "width: 64\nheight: 48\n"
TINY_FIT = ["--set", "optim.steps=3", "--set", "optim.warmup_steps=1", "--set", "checkpoint.every=3",
            "--set", "val.every=0", "--set", "val.max_samples=2", "--set", "data.val_fraction=0.5",
            "--set", "data.num_workers=0", "--set", "log.tensorboard=false", "--set", "log.progress=false"]


def cli(tool: str, *args: str, cwd: Path, timeout: int = 600) -> subprocess.CompletedProcess:
    """Run the `datagen` / `trainer` console script as `python -m` in `cwd` (no path arguments added)."""
    env = dict(os.environ, PYTHONPATH=str(REPO), OMP_NUM_THREADS="1")
    return subprocess.run([sys.executable, "-m", tool, *args], cwd=cwd, env=env, capture_output=True, text=True,
                          timeout=timeout)


def ok(r: subprocess.CompletedProcess) -> subprocess.CompletedProcess:
    assert r.returncode == 0, f"{r.args}\nstdout:\n{r.stdout[-3000:]}\nstderr:\n{r.stderr[-3000:]}"
    return r


@pytest.fixture(scope="module")
def rendered(tmp_path_factory) -> Path:
    """An empty folder in which `datagen render --scene warehouse_black --n 8` wrote data/warehouse_black."""
    root = tmp_path_factory.mktemp("loop")
    (root / "tiny.yaml").write_text(TINY_SCENE)
    ok(cli("datagen", "render", "--scene", "warehouse_black", "--n", "8", "--config", "tiny.yaml", "--spp", "1",
           "--no-progress", cwd=root))
    assert sorted(p.name for p in (root / "data" / "warehouse_black" / "shards").glob("*.parquet"))
    return root


def test_bare_fit_then_eval_on_default_paths(rendered):
    r = ok(cli("trainer", "fit", *TINY_FIT, cwd=rendered))
    # it says which config it chose, which datasets it found, and how to override both
    assert "no --config given: CPU default" in r.stdout and "tiny_cpu.yaml" in r.stdout
    assert re.search(r"warehouse_black\s+shards\s+weight 1", r.stdout)
    # it trains on the sensors that were rendered, mixed with the paper recipe, and says so
    assert "raw input 0.25*column(raw_mixed_ds77c) + 0.25*column(raw_tof_ds77c) + 0.5*paper" in r.stdout
    assert "override with --config" in r.stdout
    run = rendered / "runs" / "tiny_cpu"
    assert (run / "model.safetensors").is_file()
    r = ok(cli("trainer", "eval", "--max-samples", "2", "--patterns", "holes,column:raw_tof_ds77c", cwd=rendered))
    assert "the newest run" in r.stdout and "held-out split (val, fraction 0.5)" in r.stdout
    res = json.loads((run / "eval" / "eval.json").read_text())
    assert res["split"] == "val" and res["n_samples"] == 2
    assert {"holes", "column:raw_tof_ds77c"} == set(res["results"])
    assert all(res["results"][p]["n"] > 0 for p in res["results"])


def test_bare_fit_leaves_out_a_dataset_still_being_rendered(rendered, tmp_path):
    """One slice of a Slurm array (or a render still running) under data/ is left out with a note,
    not a reason to stop: the complete datasets train."""
    import shutil

    shutil.copytree(rendered / "data", tmp_path / "data")
    (tmp_path / "tiny.yaml").write_text(TINY_SCENE)
    ok(cli("datagen", "render", "--scene", "warehouse", "--n", "4", "--shard-size", "2", "--shard-index", "0",
           "--num-shards", "2", "--config", "tiny.yaml", "--spp", "1", "--no-progress", cwd=tmp_path))
    r = ok(cli("trainer", "fit", *TINY_FIT, cwd=tmp_path))
    assert re.search(r"warehouse_black\s+shards", r.stdout) and not re.search(r"\n\s+warehouse\s+shards", r.stdout)
    assert "data/warehouse: incomplete (1 of 2 shards missing" in r.stderr and "--resume" in r.stderr


def test_bare_fit_without_datasets_says_what_to_render(tmp_path):
    r = cli("trainer", "fit", cwd=tmp_path)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert "no datasets under" in r.stderr and "datagen render --scene warehouse_black --n 5000" in r.stderr
    assert not (tmp_path / "runs").exists()


def readme_loop() -> list[str]:
    """The commands of the README's "The user's loop" block, in order."""
    text = (REPO / "README.md").read_text()
    m = re.search(r"## The user's loop.*?```bash\n(.*?)```", text, re.S)
    assert m, "README has no '## The user's loop' section with a bash block"
    cmds = [line.split("#", 1)[0].strip() for line in m.group(1).splitlines()]
    return [c for c in cmds if c]


def test_readme_loop_runs_in_order(tmp_path):
    """Walk the README's loop as written, with only the size substitutions named above (fewer frames,
    tiny images, fewer steps): every command must exit 0, each on what the previous ones wrote."""
    cmds = readme_loop()
    assert cmds[0] == "source .venv/bin/activate"  # this interpreter is that venv's: nothing to run
    cmds = cmds[1:]
    tools = [c.split()[0] for c in cmds]
    assert tools[:3] == ["datagen", "trainer", "trainer"] and "predict" in cmds[-1]
    (tmp_path / "tiny.yaml").write_text(TINY_SCENE)
    for c in cmds:
        argv = shlex.split(c)
        tool, args = argv[0], argv[1:]
        assert tool in ("datagen", "trainer"), c
        if args[:1] == ["render"]:
            i = args.index("--n")
            args[i + 1] = "8"
            args += ["--config", "tiny.yaml", "--spp", "1", "--no-progress"]
        elif args[:1] == ["fit"]:
            args += TINY_FIT
        elif args[:1] == ["eval"]:
            args += ["--max-samples", "2"]
        ok(cli(tool, *args, cwd=tmp_path))
    preds = sorted((tmp_path / "pred").glob("*.npy")) if (tmp_path / "pred").is_dir() else []
    assert preds, "the README's predict wrote no depth into pred/"
