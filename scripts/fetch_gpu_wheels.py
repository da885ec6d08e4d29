#!/usr/bin/env python3
"""Wheels (and CPU reference frames) for `bench/gpu.sh` on an offline GPU machine.

Where pip reaches PyPI, downloads the pinned (requirements.txt) wheels that such a machine lacks:
mitsuba, drjit, trimesh, openexr and qoi, for CPython 3.12 on manylinux x86_64 by default (the device's
Python; `--python 3.11` gives this machine's set for the dry run). pyoidn (45 MiB compressed) does not
travel: the device renders without OIDN. Mitsuba's wheel is slimmed: the ten spectral, polarized and
mono variant modules and data/srgb.coeff go (plugins serve every variant and stay; scalar_rgb,
llvm_ad_rgb and cuda_ad_rgb still load); its RECORD is rewritten so the result is a valid wheel.

The set goes to `.gpu/wheels/` (gitignored), and `--refs` renders a few CPU frames per scene with
this machine's `datagen render` into `.gpu/ref/` (their depth, instance ids and rate), so `bench/gpu.sh`
on the device compares GPU depth with CPU depth of the same samples. Carry `.gpu` to the device
(the device tool's `carry`); what travels (tree + carried folder) must stay under 64 MiB, checked here.
Downloads are cached under ~/.cache/any2full/wheels/cpXY (ANY2FULL_WHEEL_CACHE overrides), so a second
run needs no network.

    python scripts/fetch_gpu_wheels.py --refs            # cp312 set + CPU references, for the device
    python scripts/fetch_gpu_wheels.py --python 3.11 --out /tmp/w311 --no-limit   # this machine's set
"""

from __future__ import annotations

import argparse
import base64
import hashlib
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("mitsuba", "drjit", "trimesh", "openexr", "qoi")  # what the device lacks (issue 34 sec. 3)
PLATFORMS = ("manylinux_2_28_x86_64", "manylinux_2_27_x86_64", "manylinux_2_17_x86_64", "manylinux2014_x86_64",
             "manylinux1_x86_64")
LIMIT_MIB = 64.0  # the device tool's limit on what travels: working tree + carried paths
# Variant modules dropped from mitsuba's wheel: every spectral, polarized or mono one (ten in 3.9.1).
DROP_VARIANT = re.compile(r"^mitsuba/(scalar|llvm_ad|cuda_ad)_(mono|spectral)(_polarized)?\.[^/]*\.so$")
DROP_FILES = {"mitsuba/data/srgb.coeff"}
KEEP_VARIANTS = ("scalar_rgb", "llvm_ad_rgb", "cuda_ad_rgb")
SCENES = ("warehouse_black", "warehouse", "indoor_room", "street")


class FetchError(RuntimeError):
    pass


def pins(path: Path = ROOT / "requirements.txt") -> dict[str, str]:
    """{name: version} of the packages above, from requirements.txt's `name==version` lines."""
    out = {}
    for line in path.read_text().splitlines():
        m = re.match(r"^\s*([A-Za-z0-9_.-]+)\s*==\s*([^\s#;]+)", line)
        if m and m.group(1).lower() in PACKAGES:
            out[m.group(1).lower()] = m.group(2)
    missing = [p for p in PACKAGES if p not in out]
    if missing:
        raise FetchError(f"{path}: no pin for {', '.join(missing)}")
    return out


def cache_dir(py: str) -> Path:
    base = os.environ.get("ANY2FULL_WHEEL_CACHE") or str(Path.home() / ".cache" / "any2full" / "wheels")
    return Path(base) / f"cp{py.replace('.', '')}"


def _norm(name: str) -> str:
    return re.sub(r"[-_.]+", "_", name).lower()


def _tag_ok(wheel: Path, py: str) -> bool:
    """Whether a wheel file's tags fit CPython `py` on x86_64 Linux (pure, abi3 of an older or equal
    version, or cpXY)."""
    parts = wheel.name[:-4].split("-")
    pyt, abi, plat = parts[-3], parts[-2], parts[-1]
    if plat == "any":
        return True
    if "x86_64" not in plat or not plat.startswith("manylinux"):
        return False
    want = f"cp{py.replace('.', '')}"
    if abi == "abi3":
        return any(t.startswith("cp") and int(t[2:]) <= int(want[2:]) for t in pyt.split("."))
    return want in pyt.split(".")


def cached_wheel(name: str, version: str, folder: Path, py: str) -> Path | None:
    if not folder.is_dir():
        return None
    for f in sorted(folder.glob("*.whl")):
        parts = f.name.split("-")
        if _norm(parts[0]) == _norm(name) and parts[1] == version and _tag_ok(f, py):
            return f
    return None


def download(name: str, version: str, py: str, folder: Path) -> Path:
    """The wheel of name==version for CPython `py`, from the cache or pip download."""
    hit = cached_wheel(name, version, folder, py)
    if hit:
        return hit
    folder.mkdir(parents=True, exist_ok=True)
    cmd = [sys.executable, "-m", "pip", "download", "-q", "--no-deps", "--only-binary=:all:", "--python-version", py,
           "--implementation", "cp", *[a for p in PLATFORMS for a in ("--platform", p)], "-d", str(folder),
           f"{name}=={version}"]
    r = subprocess.run(cmd, capture_output=True, text=True)
    hit = cached_wheel(name, version, folder, py)
    if r.returncode != 0 or hit is None:
        tail = " ".join((r.stderr or r.stdout).strip().splitlines()[-1:]) or f"exit {r.returncode}"
        raise FetchError(f"pip could not download {name}=={version} for cp{py.replace('.', '')} "
                         f"manylinux x86_64 (no network or no such wheel): {tail}")
    return hit


def _record_hash(data: bytes) -> str:
    return "sha256=" + base64.urlsafe_b64encode(hashlib.sha256(data).digest()).rstrip(b"=").decode()


def dropped(member: str) -> bool:
    return bool(DROP_VARIANT.match(member)) or member in DROP_FILES


def slim_mitsuba(src: Path, dst: Path) -> list[str]:
    """Copy mitsuba's wheel `src` to `dst` without the dropped variant modules and srgb.coeff; RECORD
    keeps every other line (their hashes are unchanged) and loses the dropped files'. Returns what went."""
    gone: list[str] = []
    with zipfile.ZipFile(src) as zin:
        names = zin.namelist()
        records = [n for n in names if n.endswith(".dist-info/RECORD")]
        if len(records) != 1:
            raise FetchError(f"{src.name}: expected one .dist-info/RECORD, found {len(records)}")
        tmp = dst.with_name(dst.name + ".part")
        with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_DEFLATED, compresslevel=6) as zout:
            for info in zin.infolist():
                n = info.filename
                if dropped(n):
                    gone.append(n)
                    continue
                data = zin.read(n)
                if n == records[0]:
                    lines = data.decode().splitlines()
                    data = ("\n".join(ln for ln in lines if ln and not dropped(ln.rsplit(",", 2)[0])) + "\n").encode()
                zout.writestr(info, data, compress_type=info.compress_type)
        tmp.replace(dst)
    variants = sorted(g for g in gone if DROP_VARIANT.match(g))
    if len(variants) != 10 or not any(g in DROP_FILES for g in gone):
        dst.unlink()
        raise FetchError(f"{src.name}: expected to drop ten variant modules and data/srgb.coeff, found "
                         f"{len(variants)} modules ({', '.join(Path(v).name.split('.')[0] for v in variants)})")
    return gone


def check_wheel(path: Path) -> None:
    """A wheel's RECORD lists exactly its members, each with a matching hash and size (RECORD itself
    without)."""
    with zipfile.ZipFile(path) as z:
        names = set(z.namelist()) - {n for n in z.namelist() if n.endswith("/")}
        rec_name = next(n for n in names if n.endswith(".dist-info/RECORD"))
        listed = {}
        for line in z.read(rec_name).decode().splitlines():
            if line.strip():
                p, h, s = line.rsplit(",", 2)
                listed[p] = (h, s)
        if set(listed) != names:
            extra, missing = sorted(set(listed) - names)[:3], sorted(names - set(listed))[:3]
            raise FetchError(f"{path.name}: RECORD does not match the members (listed, absent: {extra}; "
                             f"present, unlisted: {missing})")
        for p, (h, s) in listed.items():
            if p == rec_name:
                continue
            data = z.read(p)
            if h != _record_hash(data) or int(s) != len(data):
                raise FetchError(f"{path.name}: {p} does not match its RECORD hash / size")


def travelling_bytes(extra: list[Path]) -> int:
    """Bytes the device tool would send: tracked + untracked-not-ignored files of the checkout, plus
    the carried folders `extra`."""
    r = subprocess.run(["git", "-C", str(ROOT), "ls-files", "-z", "-c", "-o", "--exclude-standard"],
                       capture_output=True)
    total = 0
    for rel in r.stdout.split(b"\0"):
        p = ROOT / os.fsdecode(rel)
        if rel and p.is_file() and not p.is_symlink():
            total += p.stat().st_size
    for folder in extra:
        total += sum(f.stat().st_size for f in folder.rglob("*") if f.is_file())
    return total


def build_set(py: str, out: Path) -> list[tuple[Path, int, int]]:
    """Download, slim and write the wheel set for CPython `py` into `out` (replacing what was there).
    Returns (wheel, original bytes, written bytes) per wheel."""
    want = pins()
    cache = cache_dir(py)
    out.mkdir(parents=True, exist_ok=True)
    for old in out.glob("*.whl"):
        old.unlink()
    rows = []
    for name in PACKAGES:
        src = download(name, want[name], py, cache)
        dst = out / src.name
        if name == "mitsuba":  # the slimmed wheel is cached beside the download (recompressing takes ~15 s)
            slim = cache / "slim" / src.name
            if not (slim.is_file() and slim.stat().st_mtime >= src.stat().st_mtime):
                slim.parent.mkdir(exist_ok=True)
                slim_mitsuba(src, slim)
                check_wheel(slim)
            shutil.copyfile(slim, dst)
        else:
            shutil.copyfile(src, dst)
        rows.append((dst, src.stat().st_size, dst.stat().st_size))
    return rows


# ---- CPU reference frames ------------------------------------------------------------------------------

def read_maps(dataset: Path, columns=("depth", "instance")) -> dict[int, dict]:
    """{sample index: {column: (H, W) array}} of every row in a datagen dataset's shards."""
    import numpy as np
    import pyarrow.parquet as pq

    out: dict[int, dict] = {}
    for shard in sorted((dataset / "shards").glob("part-*.parquet")):
        t = pq.read_table(shard, columns=["index", "height", "width", *columns])
        cols = {c: t[c].combine_chunks() for c in columns}
        for r in range(t.num_rows):
            h, w = int(t["height"][r].as_py()), int(t["width"][r].as_py())
            out[int(t["index"][r].as_py())] = {
                c: np.asarray(a[r].values.flatten().to_numpy(zero_copy_only=False)).reshape(h, w)
                for c, a in cols.items()}
    return out


def save_ref(path: Path, maps: dict[int, dict]) -> None:
    """Reference maps as one .npz; float32 depth stored as its four byte planes (half the size compressed)."""
    import numpy as np

    arrays = {}
    for i, row in sorted(maps.items()):
        d = np.ascontiguousarray(row["depth"], np.float32)
        arrays[f"depthplanes_{i}"] = np.ascontiguousarray(d.view(np.uint8).reshape(*d.shape, 4).transpose(2, 0, 1))
        arrays[f"instance_{i}"] = row["instance"]
    np.savez_compressed(path, **arrays)


def load_ref(path: Path) -> dict[int, dict]:
    """{sample index: {"depth": float32 (H, W), "instance": (H, W)}} of a file `save_ref` wrote."""
    import numpy as np

    z = np.load(path)
    out: dict[int, dict] = {}
    for k in z.files:
        if k.startswith("depthplanes_"):
            i = int(k.split("_")[1])
            planes = z[k]
            out[i] = {"depth": np.ascontiguousarray(planes.transpose(1, 2, 0)).view(np.float32)[..., 0],
                      "instance": z[f"instance_{i}"] if f"instance_{i}" in z.files else None}
    return out


def summary_rate(text: str) -> tuple[float | None, float | None]:
    """(frames/s, warm frames/s) from `datagen render`'s summary."""
    m = re.search(r"([\d.]+) frames/s \(", text)
    w = re.search(r"([\d.]+) frames/s warm", text)
    return (float(m.group(1)) if m else None, float(w.group(1)) if w else None)


def render_refs(ref: Path, scenes: tuple[str, ...], n: int) -> None:

    datagen = [sys.executable, "-m", "datagen"]
    ref.mkdir(parents=True, exist_ok=True)
    meta = {"made": time.strftime("%Y-%m-%d %H:%M:%S"), "host_cores": os.cpu_count(), "n": n, "scenes": {},
            "rate_of": f"{n + 4} frames, 1 worker x all cores (warm: after the first frame)",
            "commit": subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"], capture_output=True,
                                     text=True).stdout.strip(), "python": sys.version.split()[0]}
    with tempfile.TemporaryDirectory() as tmp:
        for s in scenes:
            t0 = time.perf_counter()
            # one worker and four frames more than are kept: the summary prints a warm rate (after the first
            # frame) only when four frames a worker back it
            cmd = [*datagen, "render", "--scene", s, "--n", str(n + 4), "--out", f"{tmp}/{s}", "--no-progress",
                   "--overwrite", "--workers", "1"]
            r = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
            if r.returncode != 0:
                raise FetchError(f"reference render of {s} failed: {(r.stderr or r.stdout).strip()[-400:]}")
            rate, warm = summary_rate(r.stdout + r.stderr)
            maps = {i: v for i, v in read_maps(Path(tmp) / s).items() if i < n}
            save_ref(ref / f"{s}.npz", maps)
            variant = re.search(r"\b(llvm_ad_rgb|scalar_rgb|cuda_ad_rgb)\b", r.stdout + r.stderr)
            meta["scenes"][s] = {"indices": sorted(maps), "frames_per_s": rate, "warm_frames_per_s": warm,
                                 "shape": list(next(iter(maps.values()))["depth"].shape),
                                 "variant": variant.group(1) if variant else "default (llvm_ad_rgb here)",
                                 "wall_s": round(time.perf_counter() - t0, 1), "command": " ".join(cmd[2:])}
            print(f"  ref {s}: {len(maps)} frames {meta['scenes'][s]['shape']}, {rate} frames/s "
                  f"({warm} warm), {(ref / f'{s}.npz').stat().st_size / 2**20:.2f} MiB", flush=True)
    (ref / "meta.json").write_text(json.dumps(meta, indent=1) + "\n")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--python", default="3.12", help="target CPython X.Y (default 3.12, the device's)")
    p.add_argument("--out", type=Path, default=ROOT / ".gpu" / "wheels", help="wheel folder (default .gpu/wheels)")
    p.add_argument("--refs", action="store_true", help="also render CPU reference frames into .gpu/ref")
    p.add_argument("--ref-n", type=int, default=2, help="reference frames per scene (default 2)")
    p.add_argument("--scenes", default=",".join(SCENES), help="scenes of the reference frames")
    p.add_argument("--limit-mib", type=float, default=LIMIT_MIB, help="fail when what travels exceeds this")
    p.add_argument("--no-limit", action="store_true", help="skip the size check (a set that does not travel)")
    a = p.parse_args(argv)
    if not re.fullmatch(r"3\.\d+", a.python):
        p.error("--python takes X.Y, e.g. 3.12")
    try:
        t0 = time.perf_counter()
        rows = build_set(a.python, a.out.resolve())
        print(f"fetch_gpu_wheels: cp{a.python.replace('.', '')} set in {a.out} ({time.perf_counter() - t0:.1f} s; "
              f"cache {cache_dir(a.python)})")
        for dst, src_b, b in rows:
            note = f" (slimmed from {src_b / 2**20:.1f} MiB)" if src_b != b else ""
            print(f"  {b / 2**20:6.1f} MiB  {dst.name}{note}")
        wheels_b = sum(b for _, _, b in rows)
        print(f"  {wheels_b / 2**20:6.1f} MiB  wheels in all")
        if a.refs:
            render_refs(a.out.resolve().parent / "ref", tuple(s for s in a.scenes.split(",") if s), a.ref_n)
        if not a.no_limit:
            carried = [d for d in {a.out.resolve(), a.out.resolve().parent / "ref"} if d.is_dir()]
            names = ", ".join(str(d.relative_to(ROOT)) if d.is_relative_to(ROOT) else str(d) for d in carried)
            total = travelling_bytes(carried)
            print(f"  {total / 2**20:6.1f} MiB  travels (tree + {names}), limit {a.limit_mib:g} MiB")
            if total > a.limit_mib * 2**20:
                raise FetchError(f"what travels is {total / 2**20:.1f} MiB, over the device tool's "
                                 f"{a.limit_mib:g} MiB: drop reference frames (--ref-n) or untracked files")
    except FetchError as e:
        print(f"fetch_gpu_wheels: error: {e}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
