"""Stored reference values for the legacy-path tests, compared within a tolerance, never by a hash of floats.

The legacy tests check that datasets recorded before a change still give the parent commit's samples:
scenes generated from the defaults a manifest recorded (tests/scenes/test_legacy_defaults.py) and ToF
sensors rebuilt from their recorded dicts (tests/sensors/test_tof_legacy.py). A sha256 over float results
is a test of the machine: the same code on another CPU type differs in the last bits (numpy dispatches its
transcendental functions to SIMD kernels by CPU feature, AVX2 vs AVX-512 on x86; BLAS picks its kernels the
same way). So the references keep what must stay exact and what may wobble apart:

- every key, string, integer, bool and array shape exactly (a `skeleton`: the value with each float replaced
  by a marker, or an integer map);
- every float as a stored float64 / float32 array, compared within `SCENE_RTOL` / `SCENE_ATOL` (scene JSON:
  metres, radians, linear radiance) and `TOF_RTOL` / `TOF_ATOL_M` (ToF depth in metres, amplitude).

The tolerances are what docs/reliability.md ("Sample i on any machine") states and why.

Regenerate (after a deliberate change of the parent commit recorded in the JSON files' `commit`):

    .venv/bin/python tests/legacy_refs.py

runs that commit's `scenes/`, `sensors/`, `configs/` and `tests/analytic_raycaster.py` (`git archive` into a
temporary folder, in a fresh interpreter), checks its output against the sha256 recorded with it in
tests/scenes/data/legacy_scenes.json and tests/sensors/data/tof_legacy.json (true on the machine that
recorded them; elsewhere it warns, and the arrays are still the parent's on this machine), and writes
tests/scenes/data/legacy_scenes_ref.npz and tests/sensors/data/tof_legacy_ref.npz.
"""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

TESTS = Path(__file__).resolve().parent
REPO = TESTS.parent
SCENES_JSON = TESTS / "scenes" / "data" / "legacy_scenes.json"
SCENES_REF = TESTS / "scenes" / "data" / "legacy_scenes_ref.npz"
TOF_JSON = TESTS / "sensors" / "data" / "tof_legacy.json"
TOF_REF = TESTS / "sensors" / "data" / "tof_legacy_ref.npz"

# Scene JSON floats are poses, sizes, radiances drawn in float64. Across dispatch targets they move by
# < 1e-15 relative (measured, docs/reliability.md); 1e-9 relative + 1e-9 absolute is a nanometre on a
# scene of metres: far above the last-bit noise, far below any real change (a different draw or default
# moves them by millimetres or more).
SCENE_RTOL = 1e-9
SCENE_ATOL = 1e-9
# ToF maps are float32 (depth in metres, amplitude in the model's units) after float32 transcendental
# functions (exp, log, sin/cos of the phase) that numpy dispatches by CPU: a few float32 ulps apart.
# 1e-5 relative (~80 ulps) + 1 um absolute covers that; a changed noise draw moves depth by millimetres.
TOF_RTOL = 1e-5
TOF_ATOL_M = 1e-6

FLOAT = "\x00float"  # the skeleton's stand-in for a float (no scene string holds a NUL)


def split_floats(obj) -> tuple[str, np.ndarray]:
    """(skeleton, floats): `obj` (decoded JSON) with every float replaced by a marker, as canonical JSON,
    and the floats in the order the walk met them (float64)."""
    floats: list[float] = []

    def walk(o):
        if isinstance(o, bool) or o is None or isinstance(o, (int, str)):
            return o
        if isinstance(o, float):
            floats.append(o)
            return FLOAT
        if isinstance(o, list):
            return [walk(v) for v in o]
        if isinstance(o, dict):
            return {k: walk(o[k]) for k in sorted(o)}
        raise TypeError(f"unexpected {type(o).__name__} in scene JSON")

    skel = walk(obj)
    return json.dumps(skel, sort_keys=True, separators=(",", ":")), np.asarray(floats, np.float64)


def scene_values(name: str, seed: int, defaults: dict | None) -> tuple[str, np.ndarray]:
    """Skeleton and floats of the scene `name`/`seed` at 64x48: from recorded `defaults` (today's code,
    `scenes.generate_from`) or, with None, from the YAML defaults of the code on the path (the parent's)."""
    import scenes

    if defaults is None:
        s = scenes.generate(name, seed, width=64, height=48)
    else:
        s = scenes.generate_from(name, seed, defaults, {"width": 64, "height": 48})
    return split_floats(json.loads(s.to_json()))


def tof_frame():
    from analytic_raycaster import make_frame, warehouse_scene

    objs, K, T = warehouse_scene(160, 120)
    return make_frame(objs, K, 160, 120, T)


def tof_values(sensor, frame) -> dict[str, np.ndarray]:
    """A ToF sensor's (depth m, amplitude, reason bits) on the analytic frame, sensor rng default_rng(7)."""
    raw = sensor(frame, np.random.default_rng(7))
    return {"depth": np.asarray(raw.depth), "amplitude": np.asarray(raw.extras["amplitude"]),
            "reasons": np.asarray(raw.extras["invalid_reasons"])}


def assert_close(got: np.ndarray, ref: np.ndarray, rtol: float, atol: float, what: str) -> None:
    """|got - ref| <= atol + rtol |ref| elementwise, same shape and dtype; says where it is worst."""
    assert got.shape == ref.shape and got.dtype == ref.dtype, (what, got.shape, ref.shape, got.dtype, ref.dtype)
    g, r = got.astype(np.float64), ref.astype(np.float64)
    err = np.abs(g - r) - (atol + rtol * np.abs(r))
    if err.size and not np.all(err <= 0):
        k = int(np.nanargmax(np.where(np.isnan(err), np.inf, err)))
        raise AssertionError(f"{what}: {int(np.sum(~(err <= 0)))} of {err.size} values outside "
                             f"{rtol:g} rel + {atol:g} abs; worst at {k}: {float(g.flat[k])!r} vs {float(r.flat[k])!r}")


def _emit(out: str) -> None:
    """In the parent's tree: write its values to `out` (.npz), with the sha256 each gave."""
    import scenes
    import sensors

    arrays: dict[str, np.ndarray] = {}
    for name, rec in json.loads(SCENES_JSON.read_text())["scenes"].items():
        for seed in rec["scene_json_sha256"]:
            js = scenes.generate(name, int(seed), width=64, height=48).to_json()
            skel, floats = split_floats(json.loads(js))
            arrays[f"scene/{name}/{seed}/skeleton"] = np.array(skel)
            arrays[f"scene/{name}/{seed}/floats"] = floats
            arrays[f"scene/{name}/{seed}/sha256"] = np.array(hashlib.sha256(js.encode()).hexdigest())
    frame = tof_frame()
    for name, rec in json.loads(TOF_JSON.read_text())["sensors"].items():
        vals = tof_values(sensors.from_dict(rec["sensor"], name.split("@")[0]), frame)
        h = hashlib.sha256()
        for k in ("depth", "amplitude", "reasons"):
            arrays[f"tof/{name}/{k}"] = vals[k]
            h.update(np.ascontiguousarray(vals[k]).tobytes())
        arrays[f"tof/{name}/sha256"] = np.array(h.hexdigest())
    np.savez(out, **arrays)


def regenerate() -> None:
    commit = json.loads(SCENES_JSON.read_text())["commit"]
    assert commit == json.loads(TOF_JSON.read_text())["commit"], "the two records name different commits"
    with tempfile.TemporaryDirectory() as tmp:
        tree = Path(tmp) / "parent"
        tree.mkdir()
        arch = subprocess.run(["git", "-C", str(REPO), "archive", commit, "scenes", "sensors", "configs",
                               "tests/analytic_raycaster.py"], check=True, capture_output=True).stdout
        subprocess.run(["tar", "-x", "-C", str(tree)], input=arch, check=True)
        out = Path(tmp) / "parent.npz"
        env = {**os.environ, "PYTHONPATH": f"{tree}{os.pathsep}{tree / 'tests'}"}
        # -P: no script folder on sys.path, so `scenes`, `sensors` and the ray caster are the parent's
        code = (f"import sys; sys.path.append({str(TESTS)!r}); import legacy_refs; "
                f"assert legacy_refs.__file__ and 'scenes' not in sys.modules; legacy_refs._emit({str(out)!r})")
        subprocess.run([sys.executable, "-P", "-c", code], check=True, env=env, cwd=tmp)
        got = dict(np.load(out))
    scenes_rec = json.loads(SCENES_JSON.read_text())["scenes"]
    tof_rec = json.loads(TOF_JSON.read_text())["sensors"]
    mism = [f"{n}/{s}" for n, r in scenes_rec.items() for s, sha in r["scene_json_sha256"].items()
            if str(got[f"scene/{n}/{s}/sha256"]) != sha]
    mism += [n for n, r in tof_rec.items() if str(got[f"tof/{n}/sha256"]) != r["sha256"]]
    if mism:
        print(f"warning: on this machine the parent's bytes differ from the recorded sha256 for {mism} "
              "(another CPU type); the stored values are this machine's run of the parent", file=sys.stderr)
    drop = [k for k in got if k.endswith("/sha256")]
    scene_arrays = {k[len("scene/"):]: v for k, v in got.items() if k.startswith("scene/") and k not in drop}
    tof_arrays = {k[len("tof/"):]: v for k, v in got.items() if k.startswith("tof/") and k not in drop}
    np.savez_compressed(SCENES_REF, commit=np.array(commit), **scene_arrays)
    np.savez_compressed(TOF_REF, commit=np.array(commit), **tof_arrays)
    for p in (SCENES_REF, TOF_REF):
        print(f"wrote {p.relative_to(REPO)} ({p.stat().st_size / 1024:.0f} KiB)")


if __name__ == "__main__":
    regenerate()
