"""A simple synthetic laparoscopic tool: a shaft entering from the image border and two jaws,
drawn on a tissue-like background. Used by the pose tests; the richer synthetic video (roll,
highlights, blur, smoke, two tools) is :mod:`surgvision.sim.video`."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from surgvision.features.pyramid import feature_pyramid
from surgvision.geometry.rays import frame_box, ray_exit
from surgvision.io.atomic import atomic_path, write_json
from surgvision.pose.model import KEYPOINTS, EndEffector, RPMModel, Shaft


def tissue(shape, rng) -> np.ndarray:
    """A smooth reddish ``H x W x 3`` uint8 background with blotches."""
    H, W = shape
    base = rng.normal(0, 1, (H, W, 3)).astype(np.float32)
    base = cv2.GaussianBlur(base, (0, 0), 6.0) * 60
    img = base + np.array([170, 80, 70], np.float32)
    return np.clip(img, 0, 255).astype(np.uint8)


def render_tool(shape, centre, angle, scale: float = 1.0, opening: float = 0.6, rng=None):
    """Draw one tool; returns the RGB image and its keypoints ``{name: (x, y)}``.

    ``angle`` points from the tool centre along the shaft towards where it enters the image (image
    axes, y down); the jaws open symmetrically by ``opening`` rad on the other side.
    """
    rng = rng or np.random.default_rng(0)
    img = tissue(shape, rng)
    c = np.asarray(centre, float)
    d = np.array([np.cos(angle), np.sin(angle)])
    far = c + d * 4 * max(shape)
    cv2.line(img, tuple(np.rint(c).astype(int)), tuple(np.rint(far).astype(int)), (60, 60, 65),
             int(round(14 * scale)), lineType=cv2.LINE_AA)
    tips = []
    for s in (-1, 1):
        a = angle + np.pi + s * opening / 2
        tip = c + 38 * scale * np.array([np.cos(a), np.sin(a)])
        cv2.line(img, tuple(np.rint(c).astype(int)), tuple(np.rint(tip).astype(int)), (215, 215, 220),
                 max(2, int(round(5 * scale))), lineType=cv2.LINE_AA)
        tips.append(tip)
    begin = ray_exit(c, angle, frame_box(shape))
    kp = {"shaft_begin": tuple(begin), "center": tuple(c), "left_tip": tuple(tips[0]), "right_tip": tuple(tips[1])}
    return img, kp


SBIN, PAD = 8, (6, 6)  # of the hand-built model
ANGLE = np.radians(-35.0)  # its shaft orientation: towards the upper right


def _cell(p):
    """Pixel coordinate -> padded level-0 cell coordinate (inverse of cell_to_pixel at scale 1)."""
    return np.asarray(p, float) / SBIN - 1 + np.asarray(PAD[::-1], float)


def hand_built_model(shape=(288, 384)):
    """A one-component model cut by hand from the features of one rendered tool (no learning):
    a zero-mean 6 x 6 end-effector patch, a zero-mean 3 x 3 shaft patch, the anchor at the tool
    centre and the keypoints measured on the rendering. For tests and demos of the detector."""
    img, kp = render_tool(shape, (150, 170), ANGLE, 1.0, rng=np.random.default_rng(1))
    F = feature_pyramid(img, SBIN, n_levels=1, pad=PAD).levels[0]
    c = _cell(kp["center"])
    tips = (_cell(kp["left_tip"]) + _cell(kp["right_tip"])) / 2
    mid = (c + tips) / 2                      # window centred between the centre and the tips
    wx, wy = int(round(mid[0] - 3)), int(round(mid[1] - 3))
    patch = F[wy:wy + 6, wx:wx + 6]
    ee_t = patch - patch.mean(axis=(0, 1))
    s = _cell(np.asarray(kp["center"]) + 60 * np.array([np.cos(ANGLE), np.sin(ANGLE)]))
    sx, sy = int(round(s[0] - 1.5)), int(round(s[1] - 1.5))
    sp = F[sy:sy + 3, sx:sx + 3]
    shaft_t = sp - sp.mean(axis=(0, 1))
    # anchor: from the window's top-left cell to the shaft-table cell whose 3x3 window is centred
    # on the tool centre
    anchor = np.array([[int(round(c[1] - 1.5)) - wy, int(round(c[0] - 1.5)) - wx]])
    kps = np.full((len(KEYPOINTS), 2), np.nan)
    for name in ("center", "left_tip", "right_tip"):
        kps[KEYPOINTS.index(name)] = _cell(kp[name]) - [wx, wy]
    ee = EndEffector(ee_t.astype(np.float32), anchor, kps)
    return RPMModel([ee], [Shaft(shaft_t.astype(np.float32), ANGLE)], np.zeros((1, 1)), sbin=SBIN,
                    n_levels=13, pad=PAD)


def distractor(img, p, angle) -> None:
    """Draw three short bright parallel bars at ``p`` along ``angle`` (a background structure)."""
    u = np.array([np.cos(angle), np.sin(angle)])
    v = np.array([-u[1], u[0]])
    for k in (-6, 0, 6):
        a, b = p + v * k - u * 9, p + v * k + u * 9
        cv2.line(img, tuple(np.rint(a).astype(int)), tuple(np.rint(b).astype(int)), (250, 250, 250), 2, cv2.LINE_AA)


def simulate_tool_frames(out_dir, n: int = 40, shape=(288, 384), seed: int = 0, angles_deg=(-60.0, -10.0),
                         scales=(0.8, 1.3), openings=(0.3, 0.9), background_bias: str | None = None):
    """``n`` frames of one tool each, written as ``frame_NNNN.png`` with ``annotations.json``
    (COCO keypoints in :data:`surgvision.pose.model.KEYPOINTS` order; the head unlabelled).

    Centres are drawn so that the shaft runs into the image border; the shaft direction, scale and
    jaw opening are uniform in the given ranges. A fixture for learning and detection tests.

    ``background_bias``: ``"near"`` draws a :func:`distractor` beside every tool (26 px across the
    shaft, inside the end-effector window but off the tool): a training set whose background is
    biased, as video frames are (paper sec. 5.4.1); ``"away"`` draws it far from the tool (a test
    set that punishes a model that learned it).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    H, W = shape
    images, anns = [], []
    for k in range(n):
        angle = np.radians(rng.uniform(*angles_deg))
        scale = rng.uniform(*scales)
        centre = (rng.uniform(0.3, 0.6) * W, rng.uniform(0.4, 0.7) * H)
        img, kp = render_tool(shape, centre, angle, scale, rng.uniform(*openings), rng=rng)
        if background_bias == "near":
            distractor(img, np.asarray(centre) + 26 * scale * np.array([-np.sin(angle), np.cos(angle)]), angle)
        elif background_bias == "away":
            far = np.array([0.18 * W, 0.78 * H]) if centre[0] > 0.4 * W else np.array([0.86 * W, 0.83 * H])
            distractor(img, far, angle)
        name = f"frame_{k:04d}.png"
        with atomic_path(out / name) as tmp:
            cv2.imwrite(str(tmp), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
        flat = []
        for nm in KEYPOINTS:
            if nm in kp:
                flat += [round(float(kp[nm][0]), 2), round(float(kp[nm][1]), 2), 2]
            else:
                flat += [0.0, 0.0, 0]
        images.append({"id": k + 1, "file_name": name, "width": W, "height": H})
        anns.append({"id": k + 1, "image_id": k + 1, "category_id": 1, "keypoints": flat, "num_keypoints": 4,
                     "iscrowd": 0, "shaft_angle": float(angle), "scale": float(38 * scale)})
    write_json(out / "annotations.json", {
        "images": images, "annotations": anns,
        "categories": [{"id": 1, "name": "tool", "keypoints": list(KEYPOINTS), "skeleton": [[1, 2], [2, 3], [2, 4]]}]})
    return out / "annotations.json"
