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


def test_tool_nms_keeps_two_tools_whose_shafts_cross_and_drops_a_false_head_on_a_shaft():
    # two tools whose long boxes (head + shaft to the border) overlap: heads 51 px apart, shafts at
    # -40 and -80 degrees; a third candidate is a false head 40 px up the first tool's shaft
    def tool(c, deg, length=200, half=25):
        u = np.array([np.cos(np.radians(deg)), np.sin(np.radians(deg))])
        n = np.array([-u[1], u[0]])
        c = np.asarray(c, float)
        box = np.array([c - half * n - 15 * u, c + length * u - half * n, c + length * u + half * n,
                        c + half * n - 15 * u])
        head = np.array([c - 12 * n - 15 * u, c - 12 * n + 15 * u, c + 12 * n + 15 * u, c + 12 * n - 15 * u])
        return box, head

    u = np.array([np.cos(np.radians(-40)), np.sin(np.radians(-40))])
    (b1, h1), (b2, h2), (b3, h3) = tool((150, 200), -40), tool((200, 210), -80), tool(np.array([150, 200]) + 40 * u, -40)
    boxes, parts, scores = [b1, b2, b3], [h1, h2, h3], [1.0, 0.9, 0.8]
    angles = np.radians([-40, -80, -40])
    assert nms_oriented(boxes, scores, 0.2).tolist() == [0]  # the paper's NMS: one tool
    # the tool NMS: the second tool is kept (its head is elsewhere, its shaft runs another way); the
    # false head lies on the first tool's shaft line and goes
    assert nms_oriented(boxes, scores, 0.2, parts=parts, angles=angles).tolist() == [0, 1]
    # without orientations the false head, whose window is apart, stays
    assert nms_oriented(boxes, scores, 0.2, parts=parts).tolist() == [0, 1, 2]
    with pytest.raises(InputError):
        nms_oriented(boxes, scores, 0.2, parts=parts[:2])
    with pytest.raises(InputError):
        nms_oriented(boxes, scores, 0.2, angles=angles)
