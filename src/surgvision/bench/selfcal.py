"""``surgvision bench selfcal``: calibration from the scene against the board calibration, one run.

Cases (each over ``--repeats`` seeds, 15 views, default 10 seeds as issue 19 asks):

* ``board_calibrate_15``: ``table calibrate``'s work (chessboard detection, PnP, Park & Martin) on
  rendered chessboard views (``table simulate --boards``): the baseline, a board and its time.
* ``selfcal_rendered_15``: :func:`~surgvision.mapping.selfcal.self_calibrate` (features included)
  on rendered captures (``table simulate --render``), known intrinsics.
* ``selfcal_rendered_15_focal5``: the same with the focal length guessed 5 % too long, refined.
* ``selfcal_board_15``: self-calibration on the board views themselves (the board is the scene).

Each case gives the errors against the simulator's truth: ``cam2ee`` translation (mm) and rotation
(deg), table plane offset (mm) and tilt (deg), worst and median over seeds, and how many seeds meet
the issue's targets (2 mm, 0.3 deg, plane 1 mm). Target: 60 s per 15-view self-calibration on the
2-core machine (issue 19).
"""

from __future__ import annotations

import resource
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from surgvision.geometry.board import Board
from surgvision.geometry.camera import PinholeCamera
from surgvision.geometry.handeye import calibrate_from_images, read_poses
from surgvision.geometry.matching import detect_features
from surgvision.geometry.poses import invert, rotation_angle
from surgvision.io.images import is_black, read_rgb
from surgvision.mapping.capture import read_capture
from surgvision.mapping.selfcal import self_calibrate
from surgvision.sim.boards import simulate_calibration
from surgvision.sim.rendered_capture import cutout_set, render_capture
from surgvision.sim.scene import Rig

TARGET_S = 60.0  # issue 19: 14-15 views in at most 60 s
TARGET_MM, TARGET_DEG, TARGET_PLANE_MM = 2.0, 0.3, 1.0


def _errors(true_cam2ee, cam2ee, plane=None, true_plane=None, res=None) -> dict:
    D = invert(true_cam2ee) @ cam2ee
    e = {"t_mm": float(np.linalg.norm(D[:3, 3])), "r_deg": float(np.degrees(rotation_angle(D[:3, :3])))}
    if plane is not None:
        e["plane_mm"] = abs(plane.offset - true_plane.offset)
        e["tilt_deg"] = float(np.degrees(np.arccos(np.clip(np.dot(plane.normal, true_plane.normal), -1, 1))))
    if res is not None:
        e["cpu_s"], e["residual_px"] = res.stats["cpu_s"], res.residual_px
    return e


def _selfcal(images, ee2base, camera, refine, black_is_invalid=True):
    """``black_is_invalid``: black pixels are invalid depth (rendered captures, as a RealSense's
    registered colour); not for board views, whose black squares are the scene."""
    t0, c0 = time.perf_counter(), time.process_time()
    grey = [cv2.cvtColor(im, cv2.COLOR_RGB2GRAY) for im in images]
    masks = [cv2.erode((~is_black(im)).astype(np.uint8), np.ones((5, 5), np.uint8)) > 0 if black_is_invalid
             else None for im in images]
    feats = [detect_features(g, mask=m) for g, m in zip(grey, masks)]
    res = self_calibrate(feats, ee2base, camera, refine, images=grey, masks=masks if black_is_invalid else None)
    res.stats["cpu_s"] = time.process_time() - c0  # the machine is shared: CPU time says what wall time cannot
    return res, time.perf_counter() - t0


def _case(name, times, errs, baseline=None, extra=None) -> dict:
    c = {"case": name, "median_s": float(np.median(times)), "baseline": baseline["case"] if baseline else None,
         "baseline_median_s": baseline["median_s"] if baseline else None, "target_s": TARGET_S if baseline else None,
         "paper_s": None, "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
         "seeds": len(times), "max_s": float(np.max(times))}
    if baseline:
        c["ratio_to_baseline"] = c["median_s"] / baseline["median_s"]
    for k in errs[0]:
        vals = [e[k] for e in errs]
        c[f"{k}_median"], c[f"{k}_max"] = float(np.median(vals)), float(np.max(vals))
    c["within_targets"] = sum(e["t_mm"] <= TARGET_MM and e["r_deg"] <= TARGET_DEG
                              and e.get("plane_mm", 0.0) <= TARGET_PLANE_MM for e in errs)
    c.update(extra or {})
    return c


def run_selfcal_bench(repeats: int = 10, quick: bool = False) -> dict:
    """The cases of the module docstring; ``quick``: 2 seeds of 8 views (a smoke test).

    Parameters
    ----------
    repeats : int
        Seeds per case.
    quick : bool
        Two seeds of 8 views.

    Returns
    -------
    dict
        ``{"cases": [...]}``.
    """
    seeds = range(2 if quick else repeats)
    n_views = 8 if quick else 15
    rig = Rig.default()
    board = Board("chessboard", 9, 6, 25.0)
    out = {k: ([], []) for k in ("board", "rendered", "focal5", "selfcal_board")}
    with tempfile.TemporaryDirectory() as tmp:
        for s in seeds:
            folder = Path(tmp) / f"b{s}"
            simulate_calibration(folder, board, n_views, seed=s)
            ims = sorted((folder / "images").glob("view_*.png"))
            poses = read_poses(folder / "poses.json")
            t0, c0 = time.perf_counter(), time.process_time()
            he, _ = calibrate_from_images(ims, poses, board, rig.camera)
            out["board"][0].append(time.perf_counter() - t0)
            out["board"][1].append({**_errors(rig.cam2ee, he.cam2ee), "cpu_s": time.process_time() - c0})
            res, dt = _selfcal([read_rgb(p) for p in ims], poses, rig.camera, False, black_is_invalid=False)
            out["selfcal_board"][0].append(dt)
            out["selfcal_board"][1].append(_errors(rig.cam2ee, res.cam2ee, res.plane, rig.plane, res))

            cap = read_capture(render_capture(Path(tmp) / f"r{s}", cutout_set(None), n_views,
                                              np.random.default_rng(1000 + s)))
            images = [read_rgb(v.image) for v in cap.views]
            E = [v.ee2base for v in cap.views]
            res, dt = _selfcal(images, E, cap.camera, False)
            out["rendered"][0].append(dt)
            out["rendered"][1].append(_errors(cap.cam2ee, res.cam2ee, res.plane, rig.plane, res))
            c = cap.camera
            guess = PinholeCamera(1.05 * c.fx, 1.05 * c.fy, c.cx, c.cy, c.width, c.height)
            res, dt = _selfcal(images, E, guess, True)
            out["focal5"][0].append(dt)
            e = _errors(cap.cam2ee, res.cam2ee, res.plane, rig.plane, res)
            e["focal_pct"] = float(100 * abs(res.camera.fx - c.fx) / c.fx)
            out["focal5"][1].append(e)
    base = _case(f"board_calibrate_{n_views}", *out["board"])
    return {"cases": [base, _case(f"selfcal_rendered_{n_views}", *out["rendered"], baseline=base),
                      _case(f"selfcal_rendered_{n_views}_focal5", *out["focal5"], baseline=base),
                      _case(f"selfcal_board_{n_views}", *out["selfcal_board"], baseline=base)]}


def format_case(c: dict) -> str:
    """One line of ``surgvision bench selfcal``."""
    line = (f"{c['case']:<30} median {c['median_s']:6.2f} s (max {c['max_s']:.2f}) over {c['seeds']} seeds; "
            f"cam2ee error median {c['t_mm_median']:.2f} mm / {c['r_deg_median']:.3f} deg, "
            f"max {c['t_mm_max']:.2f} mm / {c['r_deg_max']:.3f} deg; CPU median {c['cpu_s_median']:.1f} s")
    if "plane_mm_median" in c:
        line += f"; plane median {c['plane_mm_median']:.2f} mm, max {c['plane_mm_max']:.2f} mm"
    if "focal_pct_max" in c:
        line += f"; focal error max {c['focal_pct_max']:.2f} %"
    line += f"; {c['within_targets']}/{c['seeds']} within targets"
    if c.get("baseline"):
        line += f"; x{c['ratio_to_baseline']:.1f} the baseline's time (target {c['target_s']:.0f} s)"
    return line
