"""Rendered calibration-board views from known robot poses, for hand-eye calibration tests/demos.

The board lies flat on the table at a known ``board2base``; each view is the exact plane homography
``K [r1 r2 t]`` of the printed board (with a white margin) seen from ``ee2base @ cam2ee``, then
blurred and given sensor noise.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from surgvision.geometry.board import Board
from surgvision.geometry.poses import invert, matrix_from_xyzabc, xyzabc_from_matrix
from surgvision.geometry.viewpoints import PoseSampler
from surgvision.io.atomic import atomic_path, ensure_dir, write_json
from surgvision.sim.scene import Rig

PX_PER_MM = 4.0
MARGIN_MM = 15.0


def render_board_view(board: Board, board2base, ee2base, rig: Rig, rng=None, noise: float = 2.0) -> np.ndarray:
    """RGB ``H x W x 3`` uint8 image of the board seen from robot pose ``ee2base``."""
    printed = board.render(PX_PER_MM)
    m = int(round(MARGIN_MM * PX_PER_MM))
    printed = cv2.copyMakeBorder(printed, m, m, m, m, cv2.BORDER_CONSTANT, value=255)
    # anti-alias: the camera sees about 1 px per mm, the print has PX_PER_MM; low-pass before warping
    printed = cv2.GaussianBlur(printed.astype(np.float32), (0, 0), 0.45 * PX_PER_MM)
    board2cam = invert(rig.cam2base(ee2base)) @ np.asarray(board2base)
    H_mm = rig.camera.K @ board2cam[:3, [0, 1, 3]]
    off = board.origin_offset_mm() + MARGIN_MM
    s = PX_PER_MM
    A = np.array([[1 / s, 0, 0.5 / s - off[0]], [0, 1 / s, 0.5 / s - off[1]], [0, 0, 1]])
    Hm = H_mm @ A
    c = rig.camera
    img = cv2.warpPerspective(printed, Hm, (c.width, c.height), flags=cv2.INTER_LINEAR,
                              borderMode=cv2.BORDER_CONSTANT, borderValue=110)
    img = img.astype(np.float32)
    if rng is not None and noise > 0:
        img += rng.normal(0, noise, img.shape).astype(np.float32)
    img = np.clip(img, 0, 255).astype(np.uint8)
    return np.repeat(img[..., None], 3, axis=2)


def look_at_pose(rig: Rig, target, rng, distance=(450.0, 650.0), max_tilt_deg: float = 30.0,
                 max_roll_deg: float = 60.0) -> np.ndarray:
    """A robot pose (``ee2base``) whose camera looks at ``target`` from a random direction above it.

    Hand-eye calibration needs rotations about several axes; Eq. 3's poses keep the camera nearly
    parallel and often lose the board, so calibration views are sampled this way instead.
    """
    tilt = np.radians(rng.uniform(5.0, max_tilt_deg))
    az = rng.uniform(-np.pi, np.pi)
    d = rng.uniform(*distance)
    up = np.asarray(rig.plane.normal)
    e1, e2, _ = rig.plane.basis
    direction = np.cos(tilt) * up + np.sin(tilt) * (np.cos(az) * e1 + np.sin(az) * e2)
    pos = np.asarray(target) + d * direction
    z = -direction
    x0 = np.cross(z, e1) if abs(z @ e1) < 0.9 else np.cross(z, e2)
    x0 /= np.linalg.norm(x0)
    roll = np.radians(rng.uniform(-max_roll_deg, max_roll_deg))
    y0 = np.cross(z, x0)
    x = np.cos(roll) * x0 + np.sin(roll) * y0
    y = np.cross(z, x)
    cam2base = np.eye(4)
    cam2base[:3, :3] = np.stack([x, y, z], axis=1)
    cam2base[:3, 3] = pos
    return cam2base @ invert(rig.cam2ee)


def default_board2base(rig: Rig, board: Board) -> np.ndarray:
    """The board centred under the home camera, rotated 8 degrees, printed side up.

    The board frame's z axis points into the table (``Rx(pi)``), so that the camera looking down
    sees the printed side and ChArUco markers are not mirrored.
    """
    home = matrix_from_xyzabc(PoseSampler().home) @ rig.cam2ee
    centre = rig.plane.to_2d(home[:3, 3])
    R = matrix_from_xyzabc([0, 0, 0, np.radians(8.0), 0.0, np.pi])
    w, h = board.size_mm()
    half = np.array([w / 2, h / 2, 0.0]) - np.r_[board.origin_offset_mm(), 0.0]
    T = R.copy()
    T[:3, 3] = rig.plane.to_3d(centre) - R[:3, :3] @ half
    return T


def simulate_calibration(out, board: Board, n_views: int = 15, seed: int = 0, rig: Rig | None = None) -> dict:
    """Write ``images/view_K.png``, ``poses.json`` (view plan), ``board.json``, ``intrinsics.json`` and
    ``truth.json`` (the true ``cam2ee``) into ``out``."""
    rig = rig or Rig.default()
    out = Path(out)
    rng = np.random.default_rng(seed)
    b2b = default_board2base(rig, board)
    w, h = board.size_mm()
    centre = b2b[:3, 3] + b2b[:3, :3] @ np.array([w / 2 - board.origin_offset_mm()[0], h / 2 - board.origin_offset_mm()[1], 0.0])
    poses = [xyzabc_from_matrix(look_at_pose(rig, centre, rng)) for _ in range(n_views)]
    names = []
    for i, p in enumerate(poses):
        img = render_board_view(board, b2b, matrix_from_xyzabc(p), rig, rng)
        name = f"images/view_{i + 1:02d}.png"
        ensure_dir(out / "images")
        with atomic_path(out / name) as tmp:
            cv2.imwrite(str(tmp), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
        names.append(name)
    write_json(out / "poses.json", {"format": "surgvision.poses", "version": 1, "pose_convention": "xyzabc_zyx_mm_rad",
                                    "poses": [[float(v) for v in p] for p in poses], "images": names})
    write_json(out / "board.json", board.to_dict())
    write_json(out / "intrinsics.json", rig.camera.to_dict())
    truth = {"cam2ee": rig.cam2ee.tolist(), "board2base": b2b.tolist()}
    write_json(out / "truth.json", truth)
    return truth
