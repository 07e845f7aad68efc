"""A small singles folder (the ``rsn-instruments-2022/singles`` layout) drawn from scratch, for
tests and offline demos of the per-view detector: up to three instrument shapes (a long thin
probe, a ring-handled clamp, a broad elevator) in grey metal on a teal cloth with a lighting
gradient and noise, plus empty-cloth images, and a label-image folder with several instruments."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

SIZE = (240, 320)  # H, W


def _cloth(rng):
    H, W = SIZE
    yy, xx = np.mgrid[:H, :W]
    g = 0.85 + 0.15 * np.cos((xx - rng.uniform(0, W)) / W * np.pi) * np.cos((yy - rng.uniform(0, H)) / H * np.pi)
    base = np.array([90, 150, 150]) * rng.uniform(0.9, 1.1)
    img = base[None, None] * g[..., None] + rng.normal(0, 3, (H, W, 3))
    return img


def _shape_mask(kind, centre, angle, rng):
    H, W = SIZE
    m = np.zeros((H, W), np.uint8)
    c, s = np.cos(angle), np.sin(angle)

    def pt(u, v):
        return (int(round(centre[0] + u * c - v * s)), int(round(centre[1] + u * s + v * c)))

    if kind == 0:  # thin probe
        cv2.line(m, pt(-70, 0), pt(70, 0), 1, 5)
    elif kind == 1:  # clamp: two rings and jaws
        cv2.line(m, pt(-10, 0), pt(60, 0), 1, 6)
        cv2.circle(m, pt(-30, -12), 12, 1, 4)
        cv2.circle(m, pt(-30, 12), 12, 1, 4)
    else:  # elevator: broad blade on a handle
        cv2.line(m, pt(-60, 0), pt(10, 0), 1, 12)
        cv2.ellipse(m, pt(35, 0), (28, 14), np.degrees(angle), 0, 360, 1, -1)
    return m.astype(bool)


def _paint(img, mask, rng):
    metal = rng.uniform(150, 200)
    img[mask] = metal + rng.normal(0, 8, (mask.sum(), 1))
    return img


def _write(path, img):
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), cv2.cvtColor(np.clip(img, 0, 255).astype(np.uint8), cv2.COLOR_RGB2BGR))


def write_singles(folder, n_classes: int = 3, views: int = 4, backgrounds: int = 3, seed: int = 0) -> Path:
    """Write ``folder/inst_XX/inst_XX_K.png`` + ``masks/``, and ``folder/BG/bg_K.png``."""
    rng = np.random.default_rng(seed)
    root = Path(folder)
    H, W = SIZE
    for k in range(n_classes):
        for v in range(1, views + 1):
            m = _shape_mask(k, (rng.uniform(110, W - 110), rng.uniform(90, H - 90)), rng.uniform(0, np.pi), rng)
            img = _paint(_cloth(rng), m, rng)
            _write(root / f"inst_{k:02d}" / f"inst_{k:02d}_{v}.png", img)
            (root / f"inst_{k:02d}" / "masks").mkdir(exist_ok=True)
            cv2.imwrite(str(root / f"inst_{k:02d}" / "masks" / f"inst_{k:02d}_{v}.png"), m.astype(np.uint8) * 255)
    for b in range(1, backgrounds + 1):
        _write(root / "BG" / f"bg_{b}.png", _cloth(rng))
    return root


def write_labelled(folder, n_classes: int = 3, images: int = 3, seed: int = 1) -> Path:
    """Write ``folder/im_N.png`` with ``folder/masks/im_N.png`` (pixel = class id), every class
    once per image, placed apart."""
    rng = np.random.default_rng(seed)
    root = Path(folder)
    H, W = SIZE
    for n in range(1, images + 1):
        img = _cloth(rng)
        lab = np.zeros((H, W), np.uint8)
        for k in range(n_classes):
            cy = H * (k + 0.5) / n_classes
            m = _shape_mask(k, (W / 2 + rng.uniform(-20, 20), cy), rng.uniform(-0.2, 0.2), rng) & (lab == 0)
            img = _paint(img, m, rng)
            lab[m] = k + 1
        _write(root / f"im_{n}.png", img)
        (root / "masks").mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(root / "masks" / f"im_{n}.png"), lab)
    return root
