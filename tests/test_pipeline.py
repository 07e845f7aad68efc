import json

import numpy as np
import pytest

from surgvision.mapping.capture import find_captures, read_capture
from surgvision.mapping.evaluate import evaluate_run, iou_matrix, match_errors
from surgvision.mapping.groundtruth import ground_truth
from surgvision.mapping.jobs import evaluate_dataset, sweep_dataset
from surgvision.mapping.pipeline import lift_capture, map_capture
from surgvision.mapping.voting import fuse


def test_simulate_map_evaluate(sim_dataset):
    results, doc = evaluate_dataset(sim_dataset, show_progress=False)
    assert len(results) == 3
    for r in results:
        assert r.n_views == 8
        assert 0 <= r.emv <= r.esv + 2
        assert r.multi.n_correct >= 15  # voting recovers nearly all 18 instruments
        assert r.mnvc is None or 1 <= r.mnvc <= 5
    assert doc["sum"]["esv"] == sum(r.esv for r in results)
    assert doc["mean"]["miou"] > 0.6


def test_lifted_home_view_matches_ground_truth(sim_dataset):
    # correct detections of the home view, lifted through the depth maps and Eq. 1, must land on
    # the true footprints: an independent check of the whole geometry chain
    cap = read_capture(find_captures(sim_dataset)[0])
    run = map_capture(cap)
    gcls, gpolys = ground_truth(cap)
    home = run.view_maps[0]
    M = iou_matrix(gpolys, list(home.corners))
    best = M.max(axis=0)
    assert np.median(best) > 0.7
    plane = cap.plane()
    assert plane.offset == pytest.approx(350.0, abs=3.5)  # RANSAC on the clouds (instruments 3 mm high)


def test_coco_ground_truth_agrees_with_location_map(sim_dataset):
    cap = read_capture(find_captures(sim_dataset)[1])
    run = map_capture(cap)
    a = evaluate_run("x", run.view_maps, run.maps, *ground_truth(cap))
    b = evaluate_run("x", run.view_maps, run.maps, *ground_truth(cap, cap.root / "gt_home_coco.json"))
    assert abs(a.multi.n_correct - b.multi.n_correct) <= 1
    assert a.mnvc == b.mnvc


def test_sweep_counts_equal_fusing_the_first_n_views_at_once(sim_dataset):
    """The sweep votes incrementally (union-find, one view at a time); fusing the first n views in
    one go must place the same instruments after every n, for every threshold."""
    thresholds = [0.1, 0.3, 0.7]
    doc = sweep_dataset(sim_dataset, thresholds, show_progress=False)
    caps = [read_capture(p) for p in find_captures(sim_dataset)]
    assert doc["arrangements"] == [c.name for c in caps]
    for a, cap in enumerate(caps):
        gcls, gpolys = ground_truth(cap)
        vms = lift_capture(cap)
        for t in thresholds:
            batch = [match_errors(*fuse(vms[:n], len(cap.classes), t).instruments(), gcls, gpolys).n_correct
                     for n in range(1, len(vms) + 1)]
            assert doc["correct"][f"{t:g}"][a] == batch, (cap.name, t)
    assert doc["mean"]["0.3"] == np.mean(doc["correct"]["0.3"], axis=0).round(4).tolist()


def test_simulation_is_deterministic(tmp_path):
    from surgvision.sim.detector import get_profile
    from surgvision.sim.table_capture import simulate_dataset

    for d in ("a", "b"):
        simulate_dataset(tmp_path / d, 1, 3, get_profile("M2"), seed=5, show_progress=False)
    for name in ("capture.json", "predictions.json", "ground_truth.geojson", "depth/view_2.png"):
        assert (tmp_path / "a/arr_00" / name).read_bytes() == (tmp_path / "b/arr_00" / name).read_bytes()


def test_later_view_rate_scales_the_errors_of_the_views_after_the_home_view(tmp_path):
    from surgvision.sim.detector import get_profile
    from surgvision.sim.scene import CLASSES
    from surgvision.sim.table_capture import simulate_dataset

    def later_errors(rate, d):
        # a bad detector with weak classes 6 and 11, no persistent sites (cloth, not the detector)
        prof = get_profile("M2", miss=0.4, confusion=0.4, false_rate=2.0, persistent_sites=0, later_view_rate=rate)
        simulate_dataset(tmp_path / d, 1, 6, prof, seed=3, show_progress=False)
        doc = json.loads((tmp_path / d / "arr_00" / "sim.json").read_text())
        cls = [CLASSES.index(i["class"]) for i in doc["instruments"]]
        home = [e for e in doc["injected"] if e["view"] == 1]
        return home, [cls[e["instrument"]] if "instrument" in e else "false" for e in doc["injected"] if e["view"] > 1]

    home_off, off = later_errors(0.0, "off")
    home_on, on = later_errors(1.0, "on")
    assert home_off == home_on and home_off  # the home view keeps its base rates
    assert off and set(off) <= {6, 11}  # after it only the weak classes err (they are hard from anywhere)
    assert len([c for c in on if c not in (6, 11)]) > 10


def test_depth_holes_like_real_captures(sim_dataset):
    import cv2

    cap = read_capture(find_captures(sim_dataset)[0])
    d = cv2.imread(str(cap.views[0].depth), cv2.IMREAD_UNCHANGED)
    frac = (d == 0).mean()
    assert 0.01 <= frac <= 0.08  # the A0 BG_view images have 1-6 % of invalid-depth pixels


def test_predictions_are_coco_results(sim_dataset):
    recs = json.loads((find_captures(sim_dataset)[0] / "predictions.json").read_text())
    r = recs[0]
    # COCO results plus the documented class_scores extension (docs/formats.md), a distribution over the classes
    assert set(r) == {"image_id", "category_id", "segmentation", "score", "class_scores"}
    assert np.argmax(r["class_scores"]) == r["category_id"] - 1 and abs(sum(r["class_scores"]) - 1) < 0.01
    assert set(r["segmentation"]) == {"size", "counts"} and r["segmentation"]["size"] == [480, 640]
