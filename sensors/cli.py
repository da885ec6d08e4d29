"""`sensors` console script (also `python -m sensors`).

    sensors calibrate-tof CAPTURE.npz [CAPTURE.npz ...] --out my_tof.yaml [--base tof_ds77c]
                          [--reflectance RHO] [--opencv-k] [--seed 0] [--noise-law auto|shot|power]
    sensors list

calibrate-tof fits a ToF preset (amplitude threshold, amplitude noise, saturation, range-noise law,
isolated-pixel filter; exposure and falloff when the target's NIR reflectance is given) to a few
captures of a flat matte target and writes it as a preset YAML (sensors.tof_calibrate; optional
`ambient` image per capture for the shot-noise law's ambient term). Each
capture is an .npz with `depth` (planar metres, 0 = invalid) or `depth_mm` (uint16), `amplitude`
(the camera's amplitude / IR image), `K` (3x3) and optionally `gt` (metres; else a plane is fitted)
and `distortion` (OpenCV order). Put the YAML in configs/sensors/ (or $ANY2FULL_SENSOR_CONFIGS)
to use it by name.
"""

from __future__ import annotations

import argparse
import sys


def _calibrate(args) -> int:
    import sensors
    from sensors.tof_calibrate import CalibrationError, fit_tof, load_capture, write_preset

    base = sensors.get(args.base)
    if base.model != "tof":
        raise CalibrationError(f"--base {args.base!r} is a {base.model!r} preset; calibrate-tof needs a 'tof' preset")
    caps = [load_capture(p, opencv_k=args.opencv_k) for p in args.captures]
    fit = fit_tof(caps, base.params, reflectance=args.reflectance, seed=args.seed, noise_law=args.noise_law)
    write_preset(args.out, fit, args.base)
    p = fit.params
    law = (f"shot-noise law, noise_floor {p.noise_floor:.4g}"
           + ("" if fit.report["fitted"]["noise_floor"] else " (not determined by these captures: the base's)")
           if p.noise_law == "shot" else f"power law, noise_exponent {p.noise_exponent:.3g}")
    print(f"wrote {args.out}: amplitude_min {p.amplitude_min:.4g}, amplitude_max {p.amplitude_max:.4g}, "
          f"amplitude_noise_rel {p.amplitude_noise_rel:.3g}, sigma0_m {p.sigma0_m:.4g} at amplitude_ref "
          f"{p.amplitude_ref:.4g}, {law}, exposure {p.exposure:.4g}, "
          f"falloff_exponent {p.falloff_exponent:.3g}, isolated_min_neighbours {p.isolated_min_neighbours}")
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="sensors", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    c = sub.add_parser("calibrate-tof", help="fit a ToF preset to captures of a flat target")
    c.add_argument("captures", nargs="+", help=".npz captures (depth, amplitude, K[, gt, distortion])")
    c.add_argument("--out", required=True, help="preset YAML to write")
    c.add_argument("--base", default="tof_ds77c", help="preset whose other settings the fit starts from")
    c.add_argument("--reflectance", type=float, default=None,
                   help="NIR reflectance of the target (fits exposure and falloff; else the base's are kept)")
    c.add_argument("--opencv-k", action="store_true", help="K has OpenCV's integer pixel centres (adds 0.5 to cx, cy)")
    c.add_argument("--seed", type=int, default=0)
    c.add_argument("--noise-law", choices=("auto", "shot", "power"), default="auto",
                   help="range-noise law to fit: the shot-noise law with its floor N0 (needs captures at high "
                        "amplitude or with an ambient image), the power law, or whichever fits (docs/tof.md)")
    sub.add_parser("list", help="list the sensor presets")
    args = ap.parse_args(argv)
    from sensors.errors import CalibrationError, SensorConfigError

    try:
        if args.cmd == "calibrate-tof":
            return _calibrate(args)
        import sensors

        for n in sensors.names():
            print(n)
        return 0
    except (CalibrationError, SensorConfigError, OSError) as e:
        print(f"sensors {args.cmd}: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
