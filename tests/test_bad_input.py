"""Bad input: one line naming file and field, exit 2, nothing half-written, no traceback."""

import json
import shutil

import numpy as np
import pytest

from surgvision.cli import main
from surgvision.io.coco import encode_mask


@pytest.fixture
def capture(sim_dataset, tmp_path):
    dst = tmp_path / "cap"
    shutil.copytree(sim_dataset / "arr_00", dst)
    return dst


def run(capsys, *argv):
    rc = main(list(argv))
    err = capsys.readouterr().err
    return rc, err


def edit_json(path, fn):
    d = json.loads(path.read_text())
    d = fn(d) or d
    path.write_text(json.dumps(d))


def assert_one_line_error(rc, err, *needles):
    assert rc == 2
    lines = [l for l in err.strip().splitlines() if l]
    assert len(lines) == 1, err
    assert lines[0].startswith("surgvision: error: ")
    assert "Traceback" not in err
    for n in needles:
        assert n in lines[0], (n, lines[0])


def test_corrupt_predictions(capture, tmp_path, capsys):
    (capture / "predictions.json").write_text("{this is not json")
    rc, err = run(capsys, "table", "map", str(capture), "--out", str(tmp_path / "o"))
    assert_one_line_error(rc, err, "predictions.json", "corrupt")


def test_truncated_predictions(capture, tmp_path, capsys):
    p = capture / "predictions.json"
    p.write_bytes(p.read_bytes()[: len(p.read_bytes()) // 2])
    rc, err = run(capsys, "table", "map", str(capture), "--out", str(tmp_path / "o"))
    assert_one_line_error(rc, err, "predictions.json", "truncated")


def test_zero_area_mask(capture, tmp_path, capsys):
    def zero(d):
        d[3]["segmentation"] = encode_mask(np.zeros((480, 640), np.uint8))

    edit_json(capture / "predictions.json", zero)
    rc, err = run(capsys, "table", "map", str(capture), "--out", str(tmp_path / "o"))
    assert_one_line_error(rc, err, "predictions.json", "[3].segmentation", "zero area")


def test_corrupt_rle(capture, tmp_path, capsys):
    def bad(d):
        d[2]["segmentation"]["counts"] = [1, 2, 3]

    edit_json(capture / "predictions.json", bad)
    rc, err = run(capsys, "table", "map", str(capture), "--out", str(tmp_path / "o"))
    assert_one_line_error(rc, err, "[2].segmentation.counts")


def test_mask_of_other_size(capture, tmp_path, capsys):
    def small(d):
        d[1]["segmentation"] = encode_mask(np.ones((240, 320), np.uint8))

    edit_json(capture / "predictions.json", small)
    rc, err = run(capsys, "table", "map", str(capture), "--out", str(tmp_path / "o"))
    assert_one_line_error(rc, err, "[1].segmentation.size", "320x240")


def test_unknown_category(capture, tmp_path, capsys):
    edit_json(capture / "predictions.json", lambda d: d[0].update(category_id=99))
    rc, err = run(capsys, "table", "map", str(capture), "--out", str(tmp_path / "o"))
    assert_one_line_error(rc, err, "[0].category_id", "unknown category id 99")


def test_view_not_in_capture(capture, tmp_path, capsys):
    edit_json(capture / "predictions.json", lambda d: d[4].update(image_id=42))
    rc, err = run(capsys, "table", "map", str(capture), "--out", str(tmp_path / "o"))
    assert_one_line_error(rc, err, "[4].image_id", "view id 42 is not in the capture")


def test_duplicate_view_ids(capture, tmp_path, capsys):
    edit_json(capture / "capture.json", lambda d: d["views"][1].update(id=d["views"][0]["id"]))
    rc, err = run(capsys, "table", "map", str(capture), "--out", str(tmp_path / "o"))
    assert_one_line_error(rc, err, "capture.json", "views[1].id", "duplicate view id")


def test_pose_not_a_rotation(capture, tmp_path, capsys):
    def shear(d):
        T = np.eye(4)
        T[0, 1] = 0.1
        d["views"][2]["ee2base"] = T.tolist()

    edit_json(capture / "capture.json", shear)
    rc, err = run(capsys, "table", "map", str(capture), "--out", str(tmp_path / "o"))
    assert_one_line_error(rc, err, "capture.json", "views[2].ee2base", "not a rotation")


def test_nan_pose(capture, tmp_path, capsys):
    text = (capture / "capture.json").read_text()
    d = json.loads(text)
    d["views"][0]["pose"][2] = "NaN"
    (capture / "capture.json").write_text(json.dumps(d))
    rc, err = run(capsys, "table", "map", str(capture), "--out", str(tmp_path / "o"))
    assert_one_line_error(rc, err, "capture.json", "views[0].pose")


def test_point_cloud_of_wrong_shape(capture, tmp_path, capsys):
    np.save(capture / "xyz1.npy", np.zeros((240, 320, 3), np.float32))

    def use_xyz(d):
        v = d["views"][0]
        del v["depth"]
        v["xyz"] = "xyz1.npy"

    edit_json(capture / "capture.json", use_xyz)
    rc, err = run(capsys, "table", "map", str(capture), "--out", str(tmp_path / "o"))
    assert_one_line_error(rc, err, "xyz1.npy", "point cloud is 320x240 but the image is 640x480")


def test_nan_and_inf_depth_fall_back_instead_of_failing(capture, tmp_path, capsys):
    # invalid depth is not an error: corners take a valid neighbour or the table plane
    cloud = np.full((480, 640, 3), np.nan, np.float32)
    cloud[::2] = np.inf
    np.save(capture / "bad.npy", cloud)
    plane = {"normal": [0, 0, 1], "offset": 350.0}

    def use_xyz(d):
        v = d["views"][0]
        del v["depth"]
        v["xyz"] = "bad.npy"
        d["table_plane"] = plane

    edit_json(capture / "capture.json", use_xyz)
    rc = main(["table", "map", str(capture), "--out", str(tmp_path / "o"), "--no-plot"])
    assert rc == 0
    geo = json.loads((tmp_path / "o" / "location_map.geojson").read_text())
    assert sum(f["properties"]["kind"] == "instrument" for f in geo["features"]) >= 15


def test_failed_run_leaves_previous_outputs_intact(capture, tmp_path, capsys):
    out = tmp_path / "o"
    assert main(["table", "map", str(capture), "--out", str(out), "--no-plot"]) == 0
    before = (out / "location_map.geojson").read_bytes()
    edit_json(capture / "predictions.json", lambda d: d[0].update(category_id=99))
    rc, err = run(capsys, "table", "map", str(capture), "--out", str(out), "--no-plot")
    assert rc == 2
    assert (out / "location_map.geojson").read_bytes() == before
    assert not [p for p in out.iterdir() if p.name.startswith(".")]  # no temp files left behind


def test_missing_capture_and_bad_threshold(tmp_path, capsys):
    rc, err = run(capsys, "table", "map", str(tmp_path / "nope"))
    assert_one_line_error(rc, err, "nope", "no such capture")
    with pytest.raises(SystemExit) as e:
        main(["table", "map", str(tmp_path), "--match-iou", "1.5"])
    assert e.value.code == 2


def test_unliftable_instance_is_listed_not_dropped():
    from surgvision.geometry.camera import PinholeCamera
    from surgvision.geometry.plane import Plane
    from surgvision.geometry.poses import matrix_from_xyzabc
    from surgvision.mapping.locmap import view_map

    cam = PinholeCamera(614.0, 614.0, 317.0, 249.0, 640, 480)
    m = np.zeros((480, 640), np.uint8)
    m[100:120, 100:300] = 1
    ee2base = matrix_from_xyzabc([0, 0, 600, 0, 0, 0])  # camera looks up, away from the table
    vm = view_map(1, [m], [3], [0.9], cam, ee2base, np.eye(4), Plane.horizontal(0.0))
    assert len(vm.corners) == 0
    assert vm.rejected[0]["class_id"] == 3 and "not liftable" in vm.rejected[0]["reason"]


def test_atomic_write_keeps_old_file_on_failure(tmp_path):
    from surgvision.io.atomic import atomic_path

    target = tmp_path / "x.json"
    target.write_text("old")
    with pytest.raises(RuntimeError):
        with atomic_path(target) as tmp:
            tmp.write_text("half")
            raise RuntimeError("interrupted")
    assert target.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["x.json"]


def test_evaluate_keep_going_lists_the_bad_capture(sim_dataset, tmp_path, capsys):
    ds = tmp_path / "ds"
    shutil.copytree(sim_dataset, ds)
    (ds / "arr_01" / "predictions.json").write_text("[{")
    rc, err = run(capsys, "table", "evaluate", str(ds))
    assert_one_line_error(rc, err, "arr_01", "predictions.json")
    rc = main(["table", "evaluate", str(ds), "--keep-going", "--json"])
    captured = capsys.readouterr()
    doc = json.loads(captured.out)
    assert rc == 2
    assert [a["id"] for a in doc["arrangements"]] == ["arr_00", "arr_02"]
    assert len(doc["failures"]) == 1 and "arr_01" in doc["failures"][0]["capture"]
    assert "predictions.json" in captured.err and "Traceback" not in captured.err
