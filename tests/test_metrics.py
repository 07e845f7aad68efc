import numpy as np
import pytest

from surgvision.pose.metrics import angle_difference, apk, ee_box_size, k_plus, kbb, kt, match_image, strict_pcp


def test_kt_by_definition():
    gt = np.array([[10.0, 10.0], [50.0, 50.0], [np.nan, np.nan]])
    pred = np.array([[13.0, 14.0], [50.0, 70.0], [0.0, 0.0]])  # distances 5, 20, (gt missing)
    r = kt(pred, gt, 20)
    assert r[0] == 1 and r[1] == 0 and np.isnan(r[2])  # strict: 20 is not < 20
    assert kt([[np.nan, np.nan]], [[1.0, 1.0]], 5)[0] == 0  # a missing detection is wrong


def test_strict_pcp_normalises_by_the_ground_truth_stick():
    g1, g2 = np.array([0.0, 0.0]), np.array([100.0, 0.0])  # D = 100
    assert strict_pcp([10.0, 0.0], [100.0, 15.0], g1, g2, 0.2) == 1
    assert strict_pcp([10.0, 0.0], [100.0, 25.0], g1, g2, 0.2) == 0  # second endpoint 25 > 20


def test_kbb_size_and_scale_invariance(rng):
    ee = np.array([[10.0, 10.0], [30.0, 14.0], [26.0, 40.0]])  # w = 20, h = 30 -> D = 30
    assert ee_box_size(ee) == 30
    pred = ee + rng.normal(0, 4, ee.shape)
    for s in (0.5, 2.0, 3.7):  # scaling the image scales D and the errors alike
        np.testing.assert_array_equal(kbb(pred * s, ee * s, ee_box_size(ee * s), 0.2),
                                      kbb(pred, ee, ee_box_size(ee), 0.2))
    assert kbb([[10.0, 15.9]], [[10.0, 10.0]], 30, 0.2)[0] == 1  # 5.9 / 30 < 0.2
    assert kbb([[10.0, 16.1]], [[10.0, 10.0]], 30, 0.2)[0] == 0


def test_k_plus_wraps_angles():
    assert angle_difference(np.radians(359), np.radians(1)) == pytest.approx(np.radians(2))
    assert angle_difference(0.0, np.pi) == pytest.approx(np.pi)
    # ending 10 px off with D = 25 (0.4) and 2 degrees off with D_phi = 3 degrees (0.67): 1.07
    v = k_plus([110.0, 0.0], np.radians(359), [100.0, 0.0], np.radians(1), 25, np.radians(3), 1.1)
    assert v == 1
    assert k_plus([110.0, 0.0], np.radians(359), [100.0, 0.0], np.radians(1), 25, np.radians(3), 1.0) == 0


def test_apk_two_candidates_for_one_tool():
    # the higher score claims the tool although the other candidate is closer
    tp, n = match_image([[11.0, 10.0], [10.0, 10.0]], [0.9, 0.5], [[10.0, 10.0]], [20.0], 0.2)
    assert tp.tolist() == [True, False] and n == 1


def test_apk_one_candidate_between_two_tools_goes_to_the_longer_radius():
    # candidate at x = 10 is inside both circles (radius 0.5 * 30 = 15 and 0.5 * 40 = 20)
    tp, n = match_image([[10.0, 0.0]], [0.8], [[0.0, 0.0], [22.0, 0.0]], [30.0, 40.0], 0.5)
    assert tp.tolist() == [True] and n == 2
    # with a second candidate near tool 0 only, both tools are found
    tp, _ = match_image([[10.0, 0.0], [1.0, 0.0]], [0.8, 0.7], [[0.0, 0.0], [22.0, 0.0]], [30.0, 40.0], 0.5)
    assert tp.tolist() == [True, True]


def test_apk_absent_tools_and_misses():
    images = [
        ([[10.0, 10.0]], [0.9], [[10.0, 10.0]], [20.0]),          # TP
        ([[50.0, 50.0]], [0.8], np.zeros((0, 2)), np.zeros(0)),   # tool absent: FP
        (np.zeros((0, 2)), np.zeros(0), [[5.0, 5.0]], [20.0]),    # missed tool: FN
    ]
    r = apk(images, 0.2)
    assert (r.n_gt, r.n_tp, r.n_fp) == (2, 1, 1)
    # ranked: TP (p 1, r 0.5), FP (p 0.5, r 0.5): AP = 0.5 * 1.0
    assert r.ap == pytest.approx(0.5)
    assert apk([([[0.0, 0.0]], [1.0], [[0.0, 0.0]], [10.0])], 0.1).ap == pytest.approx(1.0)


def _write(tmp_path, gt_tools, dets):
    import json

    from surgvision.pose.model import KEYPOINTS

    def kps(d):
        out = []
        for name in KEYPOINTS:
            out += list(d[name]) + [2] if name in d else [0, 0, 0]
        return out

    gt = {"images": [{"id": i, "file_name": f"{i}.png", "width": 100, "height": 100} for i in gt_tools],
          "annotations": [dict(id=k, image_id=i, category_id=1, keypoints=kps(t), scale=20.0, shaft_angle=0.0)
                          for k, (i, ts) in enumerate(gt_tools.items()) for t in ts],
          "categories": [{"id": 1, "name": "tool", "keypoints": list(KEYPOINTS)}]}
    res = [dict(image_id=i, category_id=1, keypoints=kps(d), score=s, shaft_angle=a) for i, d, s, a in dets]
    (tmp_path / "gt.json").write_text(json.dumps(gt))
    (tmp_path / "res.json").write_text(json.dumps(res))
    return tmp_path / "gt.json", tmp_path / "res.json"


def test_pose_evaluate_by_hand(tmp_path):
    from surgvision.pose.evaluate import evaluate

    gt, res = _write(tmp_path, {1: [{"center": (50, 50)}], 2: [{"center": (20, 20)}], 3: [{"center": (70, 70)}]},
                     [(1, {"center": (60, 50)}, 0.9, 0.01),    # 10 px, 0.6 deg: KT@20 yes
                      (2, {"center": (50, 20)}, 0.8, 0.5),     # 30 px: no
                      (2, {"center": (21, 20)}, 0.1, 0.0)])    # second candidate: Hungarian takes it
    doc = evaluate(gt, res)
    c = doc["keypoints"]["center"]
    assert doc["n_tools"] == 3 and c["labelled"] == 3
    assert c["kt"]["20"] == pytest.approx(2 / 3)  # image 3 has no detection
    assert c["kt"]["5"] == pytest.approx(1 / 3)
    # KBB with D = scale = 20 (centre only): 10 / 20 = 0.5 not < 0.2, 1 / 20 = 0.05 < 0.2
    assert c["kbb"]["0.2"] == pytest.approx(1 / 3)
    assert doc["summary"]["center_kt20"] == pytest.approx(2 / 3)
    # K+ at 2.0: image 1: 10/25 + 0.57/3 = 0.59 yes; image 2 (21, 20): 1/25 + 0 yes; image 3 missed
    assert doc["k_plus"]["2.0"] == pytest.approx(2 / 3)


def test_pose_evaluate_per_tool(tmp_path):
    from surgvision.pose.evaluate import evaluate

    # two tools per frame; the detections find tool 0 in both frames and tool 1 in one
    gt, res = _write(tmp_path, {1: [{"center": (20, 20)}, {"center": (80, 80)}],
                                2: [{"center": (30, 30)}, {"center": (70, 20)}]},
                     [(1, {"center": (21, 20)}, 0.9, 0.0), (1, {"center": (50, 90)}, 0.5, 0.0),
                      (2, {"center": (30, 31)}, 0.9, 0.0), (2, {"center": (70, 25)}, 0.4, 0.0)])
    doc = evaluate(gt, res)
    assert doc["center_kt20_by_tool"] == {"0": 1.0, "1": 0.5}
    assert doc["summary"]["center_kt20"] == pytest.approx(0.75)


def test_pose_evaluate_bad_results(tmp_path):
    import json

    from surgvision.errors import InputError
    from surgvision.pose.evaluate import evaluate

    gt, res = _write(tmp_path, {1: [{"center": (50, 50)}]}, [(1, {"center": (60, 50)}, 0.9, 0.0)])
    r = json.loads(res.read_text())
    r[0]["image_id"] = 5
    res.write_text(json.dumps(r))
    with pytest.raises(InputError, match=r"\[0\].image_id"):
        evaluate(gt, res)
    r[0]["image_id"] = 1
    r[0]["keypoints"] = r[0]["keypoints"][:-3]
    res.write_text(json.dumps(r))
    with pytest.raises(InputError, match="keypoint numbers"):
        evaluate(gt, res)
    r[0]["keypoints"] = [0.0] * 15
    r[0]["score"] = float("nan")
    res.write_text(json.dumps(r).replace("NaN", "NaN"))
    with pytest.raises(InputError, match="score"):
        evaluate(gt, res)
    res.write_text("[]")
    assert evaluate(gt, res)["keypoints"]["center"]["kt"]["20"] == 0.0  # empty results: all missed


def test_pose_evaluate_strict_pcp_tables_and_pr(tmp_path):
    from surgvision.pose.evaluate import evaluate

    t = {"center": (50, 50), "left_tip": (30, 60), "right_tip": (30, 40)}  # jaw sticks of length 22.4
    gt, res = _write(tmp_path, {1: [t], 2: [t]},
                     [(1, {"center": (52, 50), "left_tip": (31, 61), "right_tip": (30, 40)}, 0.9, 0.0),
                      # image 2: the left tip 15 px off (> 0.5 * 22.4 = 11.2): its stick fails at 0.5
                      (2, {"center": (50, 50), "left_tip": (30, 75), "right_tip": (30, 41)}, 0.8, 0.0)])
    doc = evaluate(gt, res)
    assert doc["strict_pcp"]["center-left_tip"]["0.5"] == pytest.approx(0.5)
    assert doc["strict_pcp"]["center-right_tip"]["0.5"] == pytest.approx(1.0)
    assert doc["tables"]["table2"]["center"] == doc["keypoints"]["center"]["kt"]["20"] == 1.0
    assert doc["tables"]["table3"]["left_tip"] == doc["keypoints"]["left_tip"]["kbb"]["0.2"]
    pr = doc["keypoints"]["center"]["pr_0.2"]
    assert len(pr["recall"]) == len(pr["precision"]) == 2 and pr["recall"][-1] == 1.0
