import numpy as np
import pytest

from surgvision.pose.detect import detect
from surgvision.pose.model import KEYPOINTS
from surgvision.sim.tool import ANGLE, SBIN, render_tool
from surgvision.sim.tool import hand_built_model as build_model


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
