"""Defects reviewers found in the readers and the code behind them (issue 22): each case as it was
reported, with what it should do instead."""

import json
import shutil
import warnings
import zipfile

import cv2
import numpy as np
import pytest
import shapely

from surgvision.errors import InputError


def test_read_npz_refuses_a_lone_npy_and_members_that_are_not_arrays(tmp_path):
    from surgvision.io.modelfile import read_npz

    np.save(tmp_path / "a.npy", np.zeros(3))
    (tmp_path / "a.npy").rename(tmp_path / "a.npz")
    with pytest.raises(InputError, match="a.npz.*not an .npz"):
        read_npz(tmp_path / "a.npz")
    with zipfile.ZipFile(tmp_path / "b.npz", "w") as z:
        z.writestr("x.npy", "hello")
    with pytest.raises(InputError, match="b.npz"):
        read_npz(tmp_path / "b.npz")


def test_geojson_feature_whose_properties_is_a_list(tmp_path):
    from surgvision.io.geojson import read_instruments

    p = tmp_path / "g.geojson"
    p.write_text(json.dumps({"type": "FeatureCollection", "features": [{"type": "Feature", "properties": [1]}]}))
    with pytest.raises(InputError, match=r"features\[0\]\.properties"):
        read_instruments(p, ["a"])


def test_predictions_with_no_known_category(tmp_path):
    from surgvision.io.coco import read_results

    p = tmp_path / "p.json"
    p.write_text(json.dumps([{"image_id": 1, "category_id": 3, "score": 1.0,
                              "segmentation": {"size": [1, 1], "counts": "1"}}]))
    with pytest.raises(InputError, match=r"\[0\]\.category_id.*no categories"):
        read_results(p, [])


def test_read_json_refuses_nan_and_infinity_naming_the_field(tmp_path):
    from surgvision.io.jsonfile import read_json

    p = tmp_path / "n.json"
    p.write_text('{"views": [{"pose": [1, NaN]}], "ok": 1}')
    with pytest.raises(InputError, match=r"views\[0\]\.pose\[1\]: NaN"):
        read_json(p)
    p.write_text('[-Infinity]')
    with pytest.raises(InputError, match=r"\[0\]: -Infinity"):
        read_json(p)


def test_16_bit_label_image_is_not_wrapped(tmp_path):
    from surgvision.io.images import read_mask

    m = np.zeros((4, 5), np.uint16)
    m[0, 0] = 300
    cv2.imwrite(str(tmp_path / "m.png"), m)
    with pytest.raises(InputError, match="m.png"):
        read_mask(tmp_path / "m.png", binary=False)
    assert read_mask(tmp_path / "m.png").sum() == 1  # binary: any non-zero is foreground
    m[0, 0] = 17
    cv2.imwrite(str(tmp_path / "m.png"), m)
    assert read_mask(tmp_path / "m.png", binary=False)[0, 0] == 17


@pytest.mark.parametrize("key,value", [("cols", 7.9), ("rows", True), ("cols", "9"), ("square_mm", "25")])
def test_board_fields_are_not_truncated_or_coerced(key, value):
    from surgvision.geometry.board import Board

    d = {"type": "chessboard", "cols": 9, "rows": 6, "square_mm": 25.0}
    assert Board.from_dict(d).cols == 9
    d[key] = value
    with pytest.raises(InputError, match=f"board.{key}"):
        Board.from_dict(d, "board.json")


def test_lookup_of_a_nan_pixel_is_no_warning():
    from surgvision.geometry.camera import lookup_points

    cloud = np.arange(4 * 4 * 3, dtype=float).reshape(4, 4, 3) + 1
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        pts, how = lookup_points(cloud, np.ones((4, 4), bool), [[np.nan, 1.0], [1.0, 2.0], [np.inf, 0.0]])
    assert list(how) == ["none", "cloud", "none"]
    np.testing.assert_array_equal(pts[1], cloud[2, 1])


@pytest.mark.parametrize("k", [4, 9, 12, 40])
def test_clip_area_of_polygons_with_many_vertices_matches_shapely(k):
    from surgvision.geometry.polygons import clip_area

    a = np.linspace(0, 2 * np.pi, k, endpoint=False)
    P = np.stack([np.cos(a), np.sin(a)], axis=1) * 10
    Q = np.stack([np.cos(a + 0.1), np.sin(a + 0.1)], axis=1) * 9 + [1.5, -0.5]
    expect = shapely.Polygon(P).intersection(shapely.Polygon(Q)).area
    assert clip_area(P, Q) == pytest.approx(expect, rel=1e-9)


def test_evaluate_with_gt_coco_on_a_capture_with_only_a_location_map(sim_dataset, tmp_path):
    from surgvision.mapping.capture import read_capture
    from surgvision.mapping.groundtruth import ground_truth
    from surgvision.mapping.jobs import evaluate_dataset

    cap = tmp_path / "c"
    shutil.copytree(sim_dataset / "arr_00", cap)
    assert set(read_capture(cap).ground_truth) == {"location_map"}
    with pytest.raises(InputError, match="no coco ground truth"):
        ground_truth(read_capture(cap), None, "coco")
    with pytest.raises(InputError, match="no coco ground truth"):
        evaluate_dataset(cap, gt_kind="coco")
    d = json.loads((cap / "capture.json").read_text())
    d["ground_truth"]["coco"] = "gt_home_coco.json"
    (cap / "capture.json").write_text(json.dumps(d))
    _, doc = evaluate_dataset(cap, gt_kind="coco")  # now there is one: it is the one used
    assert doc["arrangements"][0]["esv"] >= 0


def test_format_table_without_results_and_sweep_of_captures_of_different_view_counts(sim_dataset, tmp_path):
    from surgvision.mapping.jobs import evaluate_dataset, format_table, sweep_dataset

    ds = tmp_path / "ds"
    shutil.copytree(sim_dataset, ds)
    results, doc = evaluate_dataset(ds)
    assert format_table([], dict(doc, arrangements=[])).startswith("Arr")
    d = json.loads((ds / "arr_01" / "capture.json").read_text())
    d["views"] = d["views"][:5]  # 5 views here, 8 in the others
    (ds / "arr_01" / "capture.json").write_text(json.dumps(d))
    keep = {v["id"] for v in d["views"]}
    preds = json.loads((ds / "arr_01" / "predictions.json").read_text())
    (ds / "arr_01" / "predictions.json").write_text(json.dumps([r for r in preds if r["image_id"] in keep]))
    sw = sweep_dataset(ds, [0.3])
    rows = sw["correct"]["0.3"]
    assert [len(r) for r in rows] == [8, 5, 8]
    carried = [rows[0][7], rows[1][4], rows[2][7]]
    assert sw["mean"]["0.3"][7] == pytest.approx(np.mean(carried), abs=1e-4)
    assert sw["_raw"][0.3].shape == (3, 8)


def test_read_a0_validates_classes(tmp_path):
    from surgvision.mapping.capture import read_a0

    (tmp_path / "rgb").mkdir()
    (tmp_path / "pose").mkdir()
    cv2.imwrite(str(tmp_path / "rgb" / "view_0.png"), np.zeros((4, 4, 3), np.uint8))
    np.save(tmp_path / "pose" / "pose.npy", np.array([[500, 0, 650, np.pi, 0, np.pi]]))
    cfg = {"intrinsics": {"fx": 614, "fy": 614, "cx": 317, "cy": 249, "width": 640, "height": 480},
           "cam2ee": np.eye(4).tolist(), "table_plane": {"normal": [0, 0, 1], "offset": 0}}
    assert len(read_a0(tmp_path, cfg).classes) == 18
    for bad in (["a", "a"], ["a", 3], "abc", [""]):
        with pytest.raises(InputError, match="classes"):
            read_a0(tmp_path, dict(cfg, classes=bad), {"classes": "cfg.json"})


def _pose_gt(tmp_path, gt):
    p = tmp_path / "gt.json"
    p.write_text(json.dumps(gt))
    q = tmp_path / "pred.json"
    q.write_text("[]")
    return p, q


@pytest.mark.parametrize("edit,field", [
    (lambda g: g["annotations"].__setitem__(0, [1, 2]), "annotations[0]"),
    (lambda g: g["categories"].__setitem__(0, "tool"), "categories[0]"),
    (lambda g: g["categories"][0].update(keypoints=["a", "b"]), "categories[0].keypoints"),
    (lambda g: g["images"][0].update(id=True), "images[0].id"),
    (lambda g: g["annotations"][0].update(scale="big"), "annotations[0].scale"),
])
def test_pose_evaluate_refuses_malformed_ground_truth(tmp_path, edit, field):
    from surgvision.pose.evaluate import evaluate

    gt = {"images": [{"id": 1, "file_name": "f.png"}],
          "annotations": [{"id": 1, "image_id": 1, "category_id": 1, "keypoints": [0, 0, 0, 5, 5, 2] + [0] * 9}],
          "categories": [{"id": 1, "name": "tool",
                          "keypoints": ["shaft_begin", "center", "left_tip", "right_tip", "head"]}]}
    edit(gt)
    p, q = _pose_gt(tmp_path, gt)
    with pytest.raises(InputError) as e:
        evaluate(p, q)
    assert e.value.field == field and e.value.source == str(p)


def test_train_config_check_covers_every_field_and_names_it():
    from surgvision.pose.train import TrainConfig

    for field, value in (("mask_share", -5.0), ("max_negative_side", -1), ("mine_per_level", -3),
                         ("template_cells", 1), ("random_negatives", 0), ("max_negatives", 0),
                         ("rotation_step_deg", 1e-300), ("seed", -1)):
        cfg = TrainConfig()
        setattr(cfg, field, value)
        with pytest.raises(InputError) as e:
            cfg.check("c.yaml")
        assert e.value.field == field
        with pytest.raises(InputError) as e:
            TrainConfig.from_mapping({field: value}, "c.yaml")
        assert e.value.field == field


def test_kbb_and_k_plus_of_a_tool_without_size_are_not_scored():
    from surgvision.pose.metrics import k_plus, kbb

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        r = kbb(np.array([[1.0, 1.0], [2.0, 2.0]]), np.array([[1.0, 1.0], [2.0, 2.5]]), np.array([0.0, 10.0]), 0.2)
        k = k_plus(np.array([[1.0, 1.0]]), 0.0, np.array([[1.0, 1.0]]), 0.0, np.array([0.0]), 0.05, 1.0)
    assert np.isnan(r[0]) and r[1] == 1.0 and np.isnan(k[0])


def test_a_model_named_with_a_dot_keeps_its_name(tmp_path):
    from surgvision.pose.model import load_model
    from surgvision.sim.tool import hand_built_model

    npz, js = hand_built_model().save(tmp_path / "m.v2")
    assert (npz.name, js.name) == ("m.v2.npz", "m.v2.json")
    assert not (tmp_path / "m.npz").exists()
    assert len(load_model(tmp_path / "m.v2").end_effectors) == len(load_model(tmp_path / "m.v2.json").end_effectors)
