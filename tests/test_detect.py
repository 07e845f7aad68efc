import numpy as np
import pytest

from surgvision.features.pyramid import feature_pyramid
from surgvision.pose.detect import detect
from surgvision.pose.model import KEYPOINTS, EndEffector, RPMModel, Shaft
from surgvision.sim.tool import render_tool

SBIN, PAD = 8, (6, 6)
ANGLE = np.radians(-35.0)  # shaft towards the upper right


def cell(p):
    """Pixel coordinate -> padded level-0 cell coordinate (inverse of cell_to_pixel at scale 1)."""
    return np.asarray(p, float) / SBIN - 1 + np.asarray(PAD[::-1], float)


def build_model(shape=(288, 384)):
    """A model cut by hand from the features of one rendered tool (no learning)."""
    img, kp = render_tool(shape, (150, 170), ANGLE, 1.0, rng=np.random.default_rng(1))
    F = feature_pyramid(img, SBIN, n_levels=1, pad=PAD).levels[0]
    c = cell(kp["center"])
    tips = (cell(kp["left_tip"]) + cell(kp["right_tip"])) / 2
    mid = (c + tips) / 2                      # window centred between the centre and the tips
    wx, wy = int(round(mid[0] - 3)), int(round(mid[1] - 3))
    patch = F[wy:wy + 6, wx:wx + 6]
    ee_t = patch - patch.mean(axis=(0, 1))
    s = cell(np.asarray(kp["center"]) + 60 * np.array([np.cos(ANGLE), np.sin(ANGLE)]))
    sx, sy = int(round(s[0] - 1.5)), int(round(s[1] - 1.5))
    sp = F[sy:sy + 3, sx:sx + 3]
    shaft_t = sp - sp.mean(axis=(0, 1))
    # anchor: from the window's top-left cell to the shaft-table cell whose 3x3 window is centred
    # on the tool centre
    anchor = np.array([[int(round(c[1] - 1.5)) - wy, int(round(c[0] - 1.5)) - wx]])
    kps = np.full((len(KEYPOINTS), 2), np.nan)
    for name in ("center", "left_tip", "right_tip"):
        kps[KEYPOINTS.index(name)] = cell(kp[name]) - [wx, wy]
    ee = EndEffector(ee_t.astype(np.float32), anchor, kps)
    return RPMModel([ee], [Shaft(shaft_t.astype(np.float32), ANGLE)], np.zeros((1, 1)), sbin=SBIN,
                    n_levels=13, pad=PAD)


def test_hand_built_model_finds_a_larger_tool_elsewhere():
    model = build_model()
    img, kp = render_tool((432, 576), (300, 280), ANGLE, 1.5, rng=np.random.default_rng(7))
    dets, timings = detect(model, img)
    best = dets[0]
    # the tool is 1.5x larger: the level at scale 2/3 (level 7 of 13 down to 0.5); at 1.25x the
    # HOG of these thick strokes was not distinctive enough to prefer the right level over level 0
    assert abs(best.scale - 2 / 3) < 0.04
    cell_px = SBIN / best.scale
    for name in ("center", "left_tip", "right_tip"):
        err = np.linalg.norm(best.keypoints[KEYPOINTS.index(name)] - kp[name])
        assert err < cell_px, (name, err)
    assert abs(np.angle(np.exp(1j * (best.angle - ANGLE)))) < np.radians(15)
    assert np.linalg.norm(best.shaft_begin - kp["shaft_begin"]) < 2 * cell_px
    assert set(timings) == {"features", "convolution", "pooling", "dp", "nms"}


def test_end_effector_only_baseline_runs():
    model = build_model()
    img, kp = render_tool((288, 384), (150, 170), ANGLE, 1.0, rng=np.random.default_rng(1))
    dets, _ = detect(model, img, mode="end_effector")
    best = dets[0]
    assert best.level == 0 and best.shaft_end is None
    assert np.linalg.norm(best.keypoints[KEYPOINTS.index("center")] - kp["center"]) < SBIN


def test_bad_input():
    from surgvision.errors import InputError

    model = build_model()
    with pytest.raises(InputError, match="alpha"):
        detect(model, np.zeros((100, 100, 4), np.uint8))
    assert detect(model, np.zeros((20, 20, 3), np.uint8))[0] == []  # smaller than any template
    with pytest.raises(InputError, match="mode"):
        detect(model, np.zeros((100, 100, 3), np.uint8), mode="fast")
