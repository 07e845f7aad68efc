import numpy as np
import pytest

from surgvision.errors import InputError
from surgvision.pose.nms import nms_oriented


def obox(cx, cy, length, width, angle):
    d = np.array([np.cos(angle), np.sin(angle)])
    n = np.array([-d[1], d[0]])
    c = np.array([cx, cy])
    return np.array([c - length / 2 * d - width / 2 * n, c + length / 2 * d - width / 2 * n,
                     c + length / 2 * d + width / 2 * n, c - length / 2 * d + width / 2 * n])


def test_keeps_the_best_and_separated_tools():
    boxes = [obox(50, 50, 80, 10, 0.3), obox(52, 51, 80, 10, 0.32), obox(200, 80, 60, 8, -1.0),
             obox(201, 80, 60, 8, -1.02)]
    keep = nms_oriented(boxes, [0.5, 0.9, 0.4, 0.3])
    assert keep.tolist() == [1, 2]


def test_threshold_is_on_iou():
    a = obox(0, 0, 100, 10, 0.0)
    b = obox(80, 0, 100, 10, 0.0)  # overlap 20 x 10: IoU = 200 / 1800 = 0.111
    assert nms_oriented([a, b], [1.0, 0.9], overlap=0.1).tolist() == [0]
    assert nms_oriented([a, b], [1.0, 0.9], overlap=0.12).tolist() == [0, 1]


def test_crossing_shafts_are_both_kept():
    # two thin tools crossing at right angles overlap by a tiny area
    keep = nms_oriented([obox(0, 0, 200, 8, 0.0), obox(0, 0, 200, 8, np.pi / 2)], [1.0, 0.8])
    assert keep.tolist() == [0, 1]


def test_suppressed_boxes_do_not_suppress():
    # b overlaps a (suppressed by a); c overlaps only b: c survives
    # IoU(a, b) = 0.54, IoU(b, c) = 0.54, IoU(a, c) = 0.25
    a, b, c = obox(0, 0, 100, 10, 0), obox(30, 0, 100, 10, 0), obox(60, 0, 100, 10, 0)
    assert nms_oriented([a, b, c], [0.9, 0.8, 0.7], overlap=0.3).tolist() == [0, 2]


def test_bad_input():
    assert nms_oriented(np.zeros((0, 4, 2)), []).tolist() == []
    with pytest.raises(InputError, match="finite"):
        nms_oriented([obox(0, 0, 10, 2, 0)], [np.nan])
    with pytest.raises(InputError, match=r"\(n, 4, 2\)"):
        nms_oriented(np.zeros((2, 3, 2)), [1, 2])
