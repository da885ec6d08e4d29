"""ToF presets on a flat target: unambiguous range, measured range noise and bias against distance.

For each preset, a fronto-parallel matte wall (NIR reflectance --rho) at each distance, seen by the preset
on its own grid (analytic ray caster, tests/analytic_raycaster.py: no renderer, no ambient light, B = 0),
the preset's full model (phase, unwrapping, noise law, chain) run with --draws noise seeds. In the central
patch of camera 0 (11 x 11 pixels around the optical axis) the table gives sigma (the standard deviation of
depth minus truth over the draws, per pixel, then the median over the patch), the mean error (systematic)
and the share of pixels with a return; beside it the law's prediction at the patch's amplitude
(sensors.tof_filters.noise_sigma), sigma of the preset as it was before the phase and the shot-noise law
(its parent-commit dict, tests/sensors/data/tof_legacy.json) and the published figure where one exists
(docs/tof.md).

    python bench/tof_noise.py [--presets tof_ds77c,...] [--rho 0.5] [--draws 24]
"""

from __future__ import annotations

import argparse
import json
import sys
import warnings
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(1, str(REPO / "tests"))

DISTANCES = (0.5, 1.0, 1.5, 2.0, 2.5, 3.0, 3.5)
PUBLISHED = {
    "tof_kinect_nfov": "Azure Kinect NFOV: sigma <= 17 mm, systematic < 11 mm up to 3.5 m (spec, confirmed by "
                       "Toelgyessy et al. 2021)",
    "tof_femto": "Femto Bolt reproduces the Azure Kinect modes (as tof_kinect_nfov; unverified)",
}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--presets", default="tof_ds77c,mixed_ds77c,tof_kinect_nfov,tof_femto,tof_o3r")
    ap.add_argument("--rho", type=float, default=0.5)
    ap.add_argument("--draws", type=int, default=24)
    args = ap.parse_args(argv)

    from analytic_raycaster import Plane, look_at, make_frame, make_K

    import sensors
    from sensors.geometry import intrinsics_from_fov
    from sensors.tof_filters import noise_sigma
    from sensors.tof_phase import combined_range, unambiguous_range

    print(f"flat wall, NIR reflectance {args.rho}, {args.draws} noise draws, centre 11x11 px of camera 0 (the ToF's "
          "own grid for a native one, else 320x240 at 70 deg), no ambient light")
    legacy = json.loads((REPO / "tests" / "sensors" / "data" / "tof_legacy.json").read_text())["sensors"]
    print("| preset | modulation (MHz) | unambiguous range, m (highest f; combined) | distance, m | sigma, mm "
          "| law at A, mm | sigma before, mm | mean error, mm | returns | published |")
    print("|---|---|---|---:|---:|---:|---:|---:|---:|---|")
    for name in [p for p in args.presets.split(",") if p]:
        s = sensors.get(name)
        old = sensors.from_dict(legacy[name]["sensor"], name) if name in legacy else None
        p = s.params
        f_set = tuple(p.modulation_mhz)
        rng_txt = (f"{unambiguous_range(max(f_set)):.2f}; {combined_range(f_set):.2f}" if f_set else "-")
        # camera 0 on the ToF's own grid where it has one: one ToF sample per camera pixel, so the z-buffer
        # into camera 0 picks no minimum among several noisy samples (which would bias and narrow the noise)
        if p.grid == "native":
            W, H = p.width, p.height
            K = intrinsics_from_fov(W, H, p.hfov_deg, p.vfov_deg)
        else:
            W, H = 320, 240
            K = make_K(W, H, 228.5)
        c = (slice(H // 2 - 5, H // 2 + 6), slice(W // 2 - 5, W // 2 + 6))
        for k, dist in enumerate(DISTANCES):
            f = make_frame([Plane((dist, 0, 0), (-1, 0, 0), nir=args.rho, instance=1, semantic=1)], K, W, H,
                           look_at((0, 0, 0), (1, 0, 0)))

            def measure(sensor, f=f, k=k, c=c):
                errs, valid = [], []
                for d in range(args.draws):
                    z = sensor(f, np.random.default_rng(1000 * k + d)).depth[c]
                    errs.append(np.where(z > 0, z - f.depth[c], np.nan))
                    valid.append(z > 0)
                e = np.stack(errs)
                with warnings.catch_warnings():  # a pixel valid in fewer than two draws has no spread
                    warnings.simplefilter("ignore", RuntimeWarning)
                    sig = np.nanmedian(np.nanstd(e, axis=0, ddof=1)) if np.isfinite(e).any() else np.nan
                return e, np.mean(valid), sig

            e, ok, sig = measure(s)
            sig_old = measure(old)[2] if old is not None else np.nan
            # on axis, normal incidence; the analytic frame has no material roughness, so the model runs its
            # diffuse term alone (sensors.tof_radiometry): A = exposure rho / R^2
            A = p.exposure * args.rho / dist ** 2
            law = float(noise_sigma(np.array([A], np.float32), p)[0])
            pub = PUBLISHED.get(name, "-") if k == 0 else ""
            head = (name, ",".join(f"{x:g}" for x in f_set) or "-", rng_txt) if k == 0 else ("", "", "")
            print(f"| {head[0]} | {head[1]} | {head[2]} | {dist:.1f} | {1e3 * sig:.2f} | {1e3 * law:.2f} | "
                  f"{1e3 * sig_old:.2f} | {1e3 * np.nanmean(e):+.2f} | {100 * ok:.0f} % | {pub} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
