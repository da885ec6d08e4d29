"""The per-package table of one `trainer eval` run, four methods side by side (issue 32's acceptance table):
raw + OpenCV inpainting, MDE + LS (the frozen relative model aligned by least squares), the model with the
paper's global alignment, and the model with completion (docs/completion.md), for black and other packages.

    trainer eval                                   # writes runs/<recipe>/eval/eval.json
    python bench/package_table.py                  # the newest run's eval.json, pattern raw_tof_ds77c
    python bench/package_table.py --eval runs/tiny_cpu/eval_o3r/eval.json --pattern tof_o3r

It prints what `trainer eval` measured, nothing recomputed: the class figures of `eval.json`'s "packages"
section (medians over packages for mm and degrees, means for coverage and grasp-ready; module docstring of
`trainer.scoring.package_metrics`), plus the image-wide AbsREL of the same pattern from its "results".
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROWS = (("inpaint", "raw + inpaint"), ("baseline", "MDE + LS"), ("model", "Any2Full, global alignment"),
        ("completed", "Any2Full completed"))
FIGS = (("median_abs_mm", "median mm", "{:.1f}"), ("hole_median_abs_mm", "hole median mm", "{:.1f}"),
        ("top_normal_deg", "tilt °", "{:.1f}"), ("top_offset_mm", "offset mm", "{:.1f}"),
        ("grasp_ready", "grasp-ready", "{:.1%}"))


def newest_eval(root: Path) -> Path | None:
    found = sorted(root.glob("*/eval/eval.json"), key=lambda p: p.stat().st_mtime)
    return found[-1] if found else None


def pattern_key(patterns: dict, name: str) -> str:
    """The eval.json key of a pattern given as its key, its label or a column name without `raw_`."""
    for key, entry in patterns.items():
        if name in (key, entry.get("label"), f"raw_{name}", key.removeprefix("raw_")):
            return key
    raise SystemExit(f"package_table: pattern {name!r} is not in eval.json (it has {', '.join(patterns)})")


def absrel(results: dict, key: str, method: str) -> str:
    row = (results.get(key) or {}).get(method)
    if isinstance(row, dict) and row.get("absrel") is not None:
        return f"{row['absrel']:.4f}"
    return "–"


def table(ev: dict, name: str) -> str:
    pk = ev.get("packages") or {}
    pats = pk.get("patterns") or {}
    if not pats:
        raise SystemExit("package_table: eval.json has no per-package report (warehouse shards, without --no-packages)")
    key = pattern_key(pats, name)
    entry = pats[key]
    t = pk.get("thresholds", {})
    lines = [f"{ev.get('n_samples', '?')} frames of {ev.get('data', '?')} ({ev.get('split', '?')}), pattern "
             f"{entry.get('label', key)}; grasp-ready: tilt <= {t.get('normal_deg', 5):g} deg and offset <= "
             f"{t.get('offset_mm', 5):g} mm", ""]
    classes = entry.get("classes", {})
    head = ["method", "AbsREL"]
    for cls in ("black", "other"):
        c = classes.get(cls, {})
        head += [f"{cls} {h}" for _, h, _ in FIGS]
        lines.append(f"{cls}: {c.get('n', 0)} packages, camera coverage {c.get('coverage', float('nan')):.1%}")
    lines += ["", "| " + " | ".join(head) + " |", "|" + "|".join(["---"] + ["---:"] * (len(head) - 1)) + "|"]
    for method, label in ROWS:
        cells = [label, absrel(ev.get("results", {}), key, method)]
        for cls in ("black", "other"):
            f = (classes.get(cls, {}).get("methods") or {}).get(method)
            # a method not run on this pattern (inpainting under 5 % coverage) has no figures, or NaN ones
            cells += ["–"] * len(FIGS) if not f else [
                "–" if f.get(k) is None or f[k] != f[k] else fmt.format(f[k]) for k, _, fmt in FIGS]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--eval", type=Path, default=None, help="an eval.json (default: the newest runs/*/eval/eval.json)")
    ap.add_argument("--pattern", default="raw_tof_ds77c", help="the pattern's key, label or column name")
    args = ap.parse_args()
    path = args.eval or newest_eval(Path("runs"))
    if path is None or not path.is_file():
        print(f"package_table: no eval.json at {path or 'runs/*/eval/'}; run `trainer eval` first", file=sys.stderr)
        return 2
    try:
        ev = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as e:
        print(f"package_table: {path}: not a readable eval.json ({e})", file=sys.stderr)
        return 2
    print(f"{path}:")
    print(table(ev, args.pattern))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
