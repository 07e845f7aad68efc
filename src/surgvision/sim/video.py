"""Synthetic laparoscopic tool video with COCO keypoints (evaluation issue; the demo's video half).

Each tool has a shaft entering from the image border and a two-jaw end-effector; along the video
its centre, shaft direction, scale, jaw opening and roll drift smoothly (sums of slow sinusoids
with seeded phases). Roll turns the jaw plane about the shaft: the apparent opening shrinks with
``|cos roll|`` and the jaws thicken as they turn edge-on. The background is tissue-like with
specular highlights that flicker; frames are blurred (Gaussian or along a motion direction) and
smoke drifts in now and then. One or two tools (the second enters from the opposite side).

Annotations: ``shaft_begin`` (where the shaft crosses the border), ``center``, ``left_tip``,
``right_tip`` (the head unlabelled), plus ``shaft_angle``, ``scale`` (jaw length) and
``track_id``; images carry ``sequence`` so that training smooths radii along each track.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from surgvision.errors import InputError
from surgvision.geometry.rays import frame_box, ray_exit
from surgvision.io.atomic import atomic_path, ensure_dir, write_json
from surgvision.log import progress
from surgvision.pose.model import KEYPOINTS
from surgvision.sim.tool import tissue

JAW_PX = 38.0       # jaw length at scale 1
SHAFT_PX = 14.0     # shaft width at scale 1


@dataclass
class ToolPath:
    """Smooth per-frame trajectories of one tool (arrays over frames)."""

    centre: np.ndarray   # (n, 2)
    angle: np.ndarray    # (n,)
    scale: np.ndarray
    opening: np.ndarray
    roll: np.ndarray


def _wave(rng, n, lo, hi, periods=(60, 140)):
    t = np.arange(n)
    v = np.zeros(n)
    for _ in range(3):
        v += np.sin(2 * np.pi * t / rng.uniform(*periods) + rng.uniform(0, 2 * np.pi))
    return lo + (hi - lo) * (v / 6 + 0.5)


def tool_path(rng, n, shape, side: int = 0, crossing: bool = False) -> ToolPath:
    """A trajectory: tool 0 enters from the right half (shaft towards the upper right), tool 1
    from the left (shaft towards the upper left). ``crossing``: the tools' centres sweep across the
    frame towards each other's side instead (tool 0 from right to left, tool 1 from left to right,
    meeting mid-video at nearly the same height), so that the tools cross."""
    H, W = shape
    if side == 0:
        cx, ang = _wave(rng, n, 0.45 * W, 0.7 * W), _wave(rng, n, np.radians(-80), np.radians(-10))
    else:
        cx, ang = _wave(rng, n, 0.25 * W, 0.5 * W), _wave(rng, n, np.radians(-170), np.radians(-100))
    cy = _wave(rng, n, 0.4 * H, 0.75 * H)
    if crossing:
        sweep = np.linspace(0.78, 0.22, n) if side == 0 else np.linspace(0.22, 0.78, n)
        cx = W * sweep + _wave(rng, n, -0.03 * W, 0.03 * W)
        cy = _wave(rng, n, 0.52 * H, 0.62 * H)
    return ToolPath(np.stack([cx, cy], axis=1), ang, _wave(rng, n, 0.8, 1.3), _wave(rng, n, 0.15, 0.9, (20, 50)),
                    _wave(rng, n, -1.0, 1.0, (40, 90)))


def draw_tool(img, centre, angle, scale, opening, roll) -> dict:
    """Draw a shaft with a specular stripe and two jaws; returns the keypoints ``{name: (x, y)}``."""
    c = np.asarray(centre, float)
    d = np.array([np.cos(angle), np.sin(angle)])
    n = np.array([-d[1], d[0]])
    far = c + d * 4 * max(img.shape[:2])
    w = int(round(SHAFT_PX * scale))

    def pt(p):
        return tuple(int(v) for v in np.rint(p))

    cv2.line(img, pt(c), pt(far), (55, 58, 62), w, cv2.LINE_AA)
    cv2.line(img, pt(c + n * w * 0.22), pt(far + n * w * 0.22), (150, 150, 155), max(1, w // 5), cv2.LINE_AA)
    cv2.circle(img, pt(c), max(2, w // 2), (80, 82, 88), -1, cv2.LINE_AA)
    eff = opening * abs(np.cos(roll)) + 0.04
    thick = max(2, int(round((4 + 3 * abs(np.sin(roll))) * scale)))
    tips = []
    for s in (-1, 1):
        a = angle + np.pi + s * eff / 2
        tip = c + JAW_PX * scale * np.array([np.cos(a), np.sin(a)])
        cv2.line(img, pt(c), pt(tip), (205, 205, 212), thick, cv2.LINE_AA)
        cv2.line(img, pt(c), pt(tip), (240, 240, 245), max(1, thick // 3), cv2.LINE_AA)
        tips.append(tip)
    begin = ray_exit(c, angle, frame_box(img.shape))
    return {"shaft_begin": begin, "center": c, "left_tip": tips[0], "right_tip": tips[1]}


def _highlights(img, rng, k):
    H, W = img.shape[:2]
    over = np.zeros((H, W), np.float32)
    for _ in range(k):
        cv2.ellipse(over, (int(rng.uniform(0, W)), int(rng.uniform(0, H))),
                    (int(rng.uniform(2, 7)), int(rng.uniform(1, 4))), rng.uniform(0, 180), 0, 360, 1.0, -1)
    over = cv2.GaussianBlur(over, (0, 0), 1.2)[..., None]
    return np.clip(img * (1 - over) + 255 * over, 0, 255)


def _smoke(shape, rng):
    H, W = shape
    f = cv2.GaussianBlur(rng.normal(0, 1, (H, W)).astype(np.float32), (0, 0), 25)
    f = (f - f.min()) / (np.ptp(f) + 1e-9)
    return f[..., None]


def render_frame(bg, paths, k, rng):
    """Frame ``k``: background, tools, highlights, blur, smoke; returns (RGB uint8, keypoints per tool)."""
    img = bg.copy()
    kps = []
    for p in paths:
        kps.append(draw_tool(img, p.centre[k], p.angle[k], p.scale[k], p.opening[k], p.roll[k]))
    out = _highlights(img.astype(np.float32), rng, int(rng.integers(3, 9)))
    if rng.random() < 0.3:
        ksize = int(rng.integers(3, 8))
        kern = np.zeros((ksize, ksize), np.float32)
        a = rng.uniform(0, np.pi)
        c = (ksize - 1) / 2
        cv2.line(kern, (int(round(c - c * np.cos(a))), int(round(c - c * np.sin(a)))),
                 (int(round(c + c * np.cos(a))), int(round(c + c * np.sin(a)))), 1.0, 1)
        out = cv2.filter2D(out, -1, kern / kern.sum())
    else:
        out = cv2.GaussianBlur(out, (0, 0), rng.uniform(0.3, 1.0))
    return out, kps


def simulate_video(out_dir, frames: int = 120, seed: int = 0, tools: int = 1, shape=(288, 384),
                   smoke_every: int = 90, show_progress=None, crossing: bool = False, hidden=()) -> Path:
    """Write ``frame_NNNNNN.png`` and ``annotations.json`` (COCO keypoints) into ``out_dir``.

    Smoke: an episode of about 20 frames starts every ``smoke_every`` frames on average (0: none),
    fading in and out to at most 60 % opacity. ``crossing`` (two tools): the tools cross
    (:func:`tool_path`). ``hidden``: frame numbers where the tools are not drawn (an occlusion;
    those frames have no annotations).
    """
    if tools not in (1, 2):
        raise InputError(f"must be 1 or 2, got {tools!r}", field="tools")
    if crossing and tools != 2:
        raise InputError("crossing needs two tools", field="crossing")
    hidden = {int(k) for k in hidden}
    out = Path(out_dir)
    ensure_dir(out)
    rng = np.random.default_rng(seed)
    bg = tissue(shape, rng)
    paths = [tool_path(rng, frames, shape, side, crossing) for side in range(tools)]
    smoke = np.zeros(frames)
    if smoke_every:
        for start in np.flatnonzero(rng.random(frames) < 1.0 / smoke_every):
            ramp = np.sin(np.linspace(0, np.pi, 20)) * 0.6
            seg = smoke[start:start + 20]
            smoke[start:start + 20] = np.maximum(seg, ramp[:len(seg)])
    haze = _smoke(shape, rng)
    images, anns = [], []
    for k in progress(range(frames), "simulate", enabled=show_progress):
        img, kps = render_frame(bg, [] if k in hidden else paths, k, rng)
        if smoke[k] > 0:
            img = img * (1 - smoke[k] * haze) + 225 * smoke[k] * haze
        name = f"frame_{k:06d}.png"
        with atomic_path(out / name) as tmp:
            cv2.imwrite(str(tmp), cv2.cvtColor(np.clip(img, 0, 255).astype(np.uint8), cv2.COLOR_RGB2BGR))
        images.append({"id": k + 1, "file_name": name, "width": shape[1], "height": shape[0],
                       "sequence": f"synthetic-{seed}", "smoke": round(float(smoke[k]), 3)})
        for t, (p, kp) in enumerate(zip(paths, kps)):
            flat = []
            for nm in KEYPOINTS:
                flat += [round(float(kp[nm][0]), 2), round(float(kp[nm][1]), 2), 2] if nm in kp else [0.0, 0.0, 0]
            anns.append({"id": len(anns) + 1, "image_id": k + 1, "category_id": 1, "keypoints": flat,
                         "num_keypoints": 4, "iscrowd": 0, "track_id": t, "shaft_angle": float(p.angle[k]),
                         "scale": float(JAW_PX * p.scale[k])})
    write_json(out / "annotations.json", {
        "images": images, "annotations": anns,
        "categories": [{"id": 1, "name": "tool", "supercategory": "instrument", "keypoints": list(KEYPOINTS),
                        "skeleton": [[1, 2], [2, 3], [2, 4]]}],
        "info": {"description": f"surgvision synthetic tool video, seed {seed}, {tools} tool(s)"
                                + (", crossing" if crossing else "")}}, indent=None)
    return out / "annotations.json"
