"""``surgvision table selfcal``: hand-eye, table plane and intrinsics from a capture's own views.
Parsing and calls only; the work is in :mod:`surgvision.mapping.selfcal_job`."""

from __future__ import annotations

import json

import numpy as np

from surgvision.cli._common import floats, json_arg, with_flags
from surgvision.errors import InputError

# fields of the library's errors -> the flags that set them
SELFCAL_FLAGS = {"intrinsics": "--intrinsics", "intrinsics_guess": "--intrinsics-guess"}


def cmd_selfcal(args) -> int:
    from surgvision.geometry.camera import PinholeCamera
    from surgvision.mapping.selfcal_job import selfcal_job

    camera = None
    intr, isrc = json_arg(args.intrinsics, "intrinsics")
    if intr is not None:
        camera = PinholeCamera.from_dict(intr, isrc)
    try:
        s = selfcal_job(args.capture, args.out, camera, args.intrinsics_guess, args.refine_intrinsics, args.seed)
    except InputError as e:
        raise with_flags(e, SELFCAL_FLAGS) from None
    if args.json:
        print(json.dumps(s))
        return 0
    T, sd, st = np.asarray(s["cam2ee"]), s["std"], s["stats"]
    k = s["intrinsics"]
    print(f"{s['capture']}: {s['views']} views, {st['tracks']} tracks ({st['observations']} observations, "
          f"{100 * st['inlier_fraction']:.0f}% inliers); residual {s['residual_px']:.2f} px (median over tracks); "
          f"{s['seconds']:.1f} s")
    print(f"cam2ee t = {np.round(T[:3, 3], 1).tolist()} mm (std {np.round(sd['cam2ee_translation_mm'], 2).tolist()}), "
          f"rotation std {np.round(sd['cam2ee_rotation_deg'], 3).tolist()} deg")
    pl = s["table_plane"]
    print(f"table plane n = {np.round(pl['normal'], 4).tolist()}, d = {pl['offset']:.1f} mm "
          f"(std {sd['plane_offset_mm']:.2f} mm, tilt std {np.round(sd['plane_normal_deg'], 3).tolist()} deg)")
    print(f"intrinsics fx {k['fx']:.1f} fy {k['fy']:.1f} cx {k['cx']:.1f} cy {k['cy']:.1f}")
    print(f"wrote {args.out}/capture.json; next: 'surgvision table detect {args.out} --model M'")
    return 0


def register_selfcal(ts) -> None:
    """Add ``selfcal`` to the subparsers ``ts`` of ``surgvision table``."""
    c = ts.add_parser("selfcal", help="calibrate from the scene: hand-eye (cam2ee), table plane and optionally "
                                      "focal length and principal point from a capture's images and robot poses")
    c.add_argument("capture", help="capture folder (capture.json) or the authors' A0 layout")
    g = c.add_mutually_exclusive_group()
    g.add_argument("--intrinsics", help="known intrinsics: JSON file or inline JSON {fx, fy, cx, cy, width, height}")
    g.add_argument("--intrinsics-guess", type=floats, metavar="FX,FY,CX,CY",
                   help="a guess of the intrinsics (pixels), refined (implies --refine-intrinsics)")
    c.add_argument("--refine-intrinsics", action="store_true",
                   help="also estimate the focal length (one scale of fx, fy) and the principal point")
    c.add_argument("--seed", type=int, default=0)
    c.add_argument("--out", required=True, help="folder for the calibrated capture.json (views referenced, not copied)")
    c.add_argument("--json", action="store_true", help="print a JSON summary")
    c.set_defaults(func=cmd_selfcal)
