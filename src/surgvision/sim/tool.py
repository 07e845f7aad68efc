"""A simple synthetic laparoscopic tool: a shaft entering from the image border and two jaws,
drawn on a tissue-like background. Used by the pose tests; the richer synthetic video of the
evaluation issue is still to come."""

from __future__ import annotations

import numpy as np


def tissue(shape, rng) -> np.ndarray:
    """A smooth reddish ``H x W x 3`` uint8 background with blotches."""
    import cv2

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
    import cv2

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
    # where the shaft leaves the image: the first crossing of the border along d
    H, W = shape
    ts = [t for t in ((0 - c[0]) / d[0] if d[0] else np.inf, (W - 1 - c[0]) / d[0] if d[0] else np.inf,
                      (0 - c[1]) / d[1] if d[1] else np.inf, (H - 1 - c[1]) / d[1] if d[1] else np.inf) if t > 0]
    begin = c + d * min(ts)
    kp = {"shaft_begin": tuple(begin), "center": tuple(c), "left_tip": tuple(tips[0]), "right_tip": tuple(tips[1])}
    return img, kp
