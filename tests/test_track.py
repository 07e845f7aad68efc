"""Tracking by detection (issue 20): the window search, the tracker, ``pose track`` and its inputs."""

import numpy as np

from surgvision.pose.detect import Window, detect
from surgvision.sim.tool import ANGLE, hand_built_model, render_tool


def _same(a, b):
    return (a.score == b.score and a.level == b.level and a.component == b.component and a.angle == b.angle
            and np.array_equal(a.keypoints, b.keypoints, equal_nan=True) and np.array_equal(a.box, b.box))


def test_a_window_search_finds_the_full_frame_detection_inside_the_window():
    model = hand_built_model()
    img, kp = render_tool((288, 384), (180, 160), ANGLE, 1.2, rng=np.random.default_rng(3))
    full, _ = detect(model, img)
    best = full[0]
    c = best.keypoints[1]
    # a window around it at the levels next to its own, the shaft types and orientations near its
    # own: the same detection, bit for bit (the same scoring, on part of the search space)
    allowed = np.zeros(len(model.shafts), bool)
    allowed[best.shaft_type] = True
    levels = tuple(k for k in (best.level - 1, best.level, best.level + 1) if 0 <= k < model.n_levels)
    w = Window((c[0] - 25, c[1] - 25, c[0] + 25, c[1] + 25), levels,
               allowed, (best.angle, np.radians(20)))
    win, _ = detect(model, img, window=w)
    assert _same(win[0], best)
    # a window elsewhere does not find it: its best lies inside the window, and scores lower
    far = Window((20, 200, 60, 240), (best.level,))
    other, _ = detect(model, img, window=far)
    assert all(d.score < best.score for d in other)
    assert all(20 - 8 <= d.keypoints[1][0] <= 60 + 8 and 200 - 8 <= d.keypoints[1][1] <= 240 + 8 for d in other)
