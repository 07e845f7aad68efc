import numpy as np

from surgvision.mapping.evaluate import iou_matrix, match_errors, summarize


def box(x0, y0, x1, y1):
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], float)


GT = [box(0, 0, 100, 10), box(0, 50, 100, 60), box(0, 100, 100, 110)]


def test_taxonomy_by_hand():
    pred_cls = [0, 0, 2, 5, 1]
    pred = [box(0, 0, 100, 10),      # correct instrument 0
            box(0, 0, 60, 10),       # second prediction on instrument 0: redundancy
            box(0, 50, 100, 60),     # instrument 1 labelled as class 2: misclassification
            box(300, 300, 340, 310),  # background: false detection
            box(0, 100, 20, 110)]    # class 1 on instrument 2 with IoU 0.2 < 0.3: not a match
    rep = match_errors(pred_cls, pred, [0, 1, 2], GT, 0.3)
    assert [(g, p) for g, p, _ in rep.correct] == [(0, 0)]
    assert [(g, p) for g, p, _ in rep.misclassified] == [(1, 2)]
    assert rep.omitted == [2]
    assert rep.redundant == [(1, 0)]
    assert sorted(rep.false) == [3, 4]
    # per instrument (the paper's count): instruments 1 and 2 are not correctly identified;
    # the redundancy and the false detections are reported but are no instrument's error
    assert rep.n_errors == 2 and rep.n_detection_errors == 5
    assert rep.counts() == {"correct": 1, "misclassification": 1, "omission": 1, "redundancy": 1,
                            "false_detection": 2, "errors": 2, "detection_errors": 5}
    assert rep.ious == [1.0]


def test_threshold_is_inclusive():
    # IoU exactly 0.3: [0,30]x[0,10] against [0,100]x[0,10]
    rep = match_errors([0], [box(0, 0, 30, 10)], [0], [GT[0]], 0.3)
    assert rep.n_correct == 1


def test_iou_matrix_shapes():
    assert iou_matrix([], GT).shape == (0, 3)
    np.testing.assert_allclose(iou_matrix(GT, GT), np.eye(3))


def test_summary_error_reduction():
    class R:
        def __init__(self, esv, emv, mnvc):
            self.esv, self.emv, self.mnvc = esv, emv, mnvc
            self.multi = type("M", (), {"ious": [0.8]})()

    s = summarize([R(4, 0, 3), R(6, 1, None)])
    assert s["sum"] == {"esv": 10, "emv": 1, "mnvc": 3}
    assert s["error_reduction"] == 0.9 and s["not_converged"] == 1
