"""Issue 22, one test (or a few) per defect class: each reproduces the defect as it was reported,
then checks the promise: a valid result, or exit 2 with one line naming file and field; no
traceback; earlier outputs unchanged."""

import json
import os
import shutil
import stat

import cv2
import numpy as np
import pytest

from surgvision.cli import main


@pytest.fixture
def capture(sim_dataset, tmp_path):
    dst = tmp_path / "cap"
    shutil.copytree(sim_dataset / "arr_00", dst)
    return dst


def edit_json(path, fn):
    d = json.loads(path.read_text())
    d = fn(d) or d
    path.write_text(json.dumps(d))


def one_line(rc, err, *needles):
    assert rc == 2, err
    lines = [ln for ln in err.strip().splitlines() if ln]
    assert len(lines) == 1, err
    assert lines[0].startswith("surgvision: error: ") and "Traceback" not in err
    for n in needles:
        assert n in lines[0], (n, lines[0])
    return lines[0]


def run(capsys, *argv):
    rc = main(list(argv))
    return rc, capsys.readouterr().err


# 1. capture paths are confined to their folder ------------------------------------------------

@pytest.mark.parametrize("path", ["../../../../etc/passwd", "/etc/passwd", "depth/../../outside.png"])
def test_capture_paths_outside_the_folder_are_refused(capture, tmp_path, capsys, path):
    (tmp_path / "outside.png").write_bytes((capture / "depth" / "view_1.png").read_bytes())
    edit_json(capture / "capture.json", lambda d: d["views"][0].update(depth=path))
    rc, err = run(capsys, "table", "map", str(capture), "--out", str(tmp_path / "o"))
    one_line(rc, err, "capture.json", "views[0].depth")
    assert "outside" in err or "absolute" in err
    assert not (tmp_path / "o").exists()


def test_symlinks_inside_the_folder_are_followed_and_out_of_it_refused(capture, tmp_path, capsys):
    os.symlink("view_1.png", capture / "depth" / "alias.png")  # inside, pointing inside: fine
    edit_json(capture / "capture.json", lambda d: d["views"][0].update(depth="depth/alias.png"))
    assert main(["table", "map", str(capture), "--out", str(tmp_path / "o"), "--no-plot"]) == 0
    shutil.copy(capture / "depth" / "view_1.png", tmp_path / "elsewhere.png")
    os.symlink(tmp_path / "elsewhere.png", capture / "depth" / "escape.png")  # inside, pointing out
    edit_json(capture / "capture.json", lambda d: d["views"][0].update(depth="depth/escape.png"))
    capsys.readouterr()
    rc, err = run(capsys, "table", "map", str(capture), "--out", str(tmp_path / "o2"))
    one_line(rc, err, "views[0].depth", "outside")


def test_a_capture_name_is_not_a_path(capture, tmp_path, capsys):
    # the name names output files (table evaluate --plots writes NAME_map.png)
    edit_json(capture / "capture.json", lambda d: d.update(name="../../evil"))
    rc, err = run(capsys, "table", "evaluate", str(capture), "--out", str(tmp_path / "o"), "--plots")
    one_line(rc, err, "capture.json", "name")


# 2. tracebacks ------------------------------------------------------------------------------

def test_out_that_is_a_file_or_cannot_exist(capture, tmp_path, capsys):
    f = tmp_path / "a_file"
    f.write_text("keep me")
    for out in (f, f / "below", tmp_path / ("x" * 300)):
        rc, err = run(capsys, "table", "map", str(capture), "--out", str(out), "--no-plot")
        one_line(rc, err, str(out)[:40])
        rc, err = run(capsys, "table", "simulate", str(out), "--arrangements", "1", "--views", "2")
        one_line(rc, err)
    assert f.read_text() == "keep me"


def test_pose_detect_out_that_is_a_folder_or_under_a_file(tmp_path, capsys):
    from surgvision.sim.tool import hand_built_model
    from surgvision.sim.video import simulate_video

    simulate_video(tmp_path / "v", 2, seed=1, smoke_every=0)
    hand_built_model().save(tmp_path / "m")
    (tmp_path / "dir").mkdir()
    (tmp_path / "file").write_text("x")
    for out in (tmp_path / "dir", tmp_path / "file" / "r.json"):
        rc, err = run(capsys, "pose", "detect", str(tmp_path / "m"), str(tmp_path / "v"), "--out", str(out))
        one_line(rc, err, str(out))
    assert (tmp_path / "file").read_text() == "x"


def test_point_cloud_of_strings(capture, tmp_path, capsys):
    np.save(capture / "s.npy", np.full((480, 640, 3), "x"))

    def use(d):
        del d["views"][0]["depth"]
        d["views"][0]["xyz"] = "s.npy"

    edit_json(capture / "capture.json", use)
    rc, err = run(capsys, "table", "map", str(capture), "--out", str(tmp_path / "o"))
    one_line(rc, err, "s.npy", "xyz", "dtype")


@pytest.mark.parametrize("step", ["1.0e-300", "0", "-5", "true"])
def test_tiny_rotation_step(tmp_path, capsys, step):
    cfg = tmp_path / "c.yaml"
    cfg.write_text(f"rotation_range_deg: [0, 360]\nrotation_step_deg: {step}\n")
    rc, err = run(capsys, "pose", "train", "--coco", str(tmp_path / "none.json"), "--images", str(tmp_path),
                  "--config", str(cfg), "--out", str(tmp_path / "m"))
    one_line(rc, err, "c.yaml", "rotation_step_deg")


# 3. silent wrong results ----------------------------------------------------------------------

def test_eight_bit_depth_png_is_refused(capture, tmp_path, capsys):
    d = cv2.imread(str(capture / "depth" / "view_2.png"), cv2.IMREAD_UNCHANGED)
    cv2.imwrite(str(capture / "depth" / "view_2.png"), (d // 256).astype(np.uint8))
    rc, err = run(capsys, "table", "map", str(capture), "--out", str(tmp_path / "o"))
    one_line(rc, err, "view_2.png", "8-bit")


@pytest.mark.parametrize("field,value,needle", [
    ("depth_scale_mm", True, "depth_scale_mm"),
    ("depth_scale_mm", 1e9, "depth_scale_mm"),
    ("table_plane", {"normal": [0, 0, 1], "offset": "350"}, "table_plane.offset"),
    ("table_plane", {"normal": ["0", 0, 1], "offset": 350}, "table_plane.normal[0]"),
    ("intrinsics.fx", 1e308, "intrinsics.fx"),
    ("intrinsics.cx", 1e9, "intrinsics.cx"),
    ("intrinsics.width", True, "intrinsics.width"),
    ("views.0.pose.0", 1e300, "views[0].pose"),
    ("views.1.pose.3", 180.0, "views[1].pose"),
    ("views.0.id", True, "views[0].id"),
    ("cam2ee.0.3", 1e12, "cam2ee"),
])
def test_implausible_or_mistyped_capture_fields_are_refused(capture, tmp_path, capsys, field, value, needle):
    def put(d):
        keys = field.split(".")
        obj = d
        for k in keys[:-1]:
            obj = obj[int(k)] if isinstance(obj, list) else obj[k]
        last = keys[-1]
        obj[int(last) if isinstance(obj, list) else last] = value

    edit_json(capture / "capture.json", put)
    rc, err = run(capsys, "table", "map", str(capture), "--out", str(tmp_path / "o"), "--no-plot")
    one_line(rc, err, "capture.json", needle)


def _pose_files(tmp_path):
    from surgvision.sim.video import simulate_video

    ann = simulate_video(tmp_path / "v", 3, seed=2, smoke_every=0)
    gt = json.loads(ann.read_text())
    pred = [{"image_id": a["image_id"], "category_id": 1, "keypoints": a["keypoints"], "score": 1.0}
            for a in gt["annotations"]]
    return ann, gt, pred


def test_pose_evaluate_refuses_unknown_category_and_duplicate_image_ids(tmp_path, capsys):
    ann, gt, pred = _pose_files(tmp_path)
    p = tmp_path / "pred.json"
    p.write_text(json.dumps(pred))
    assert main(["pose", "evaluate", "--gt", str(ann), "--pred", str(p), "--json"]) == 0
    capsys.readouterr()
    pred[1]["category_id"] = 7
    p.write_text(json.dumps(pred))
    rc, err = run(capsys, "pose", "evaluate", "--gt", str(ann), "--pred", str(p))
    one_line(rc, err, "pred.json", "[1].category_id")
    gt["images"].append(dict(gt["images"][0]))
    g = tmp_path / "gt.json"
    g.write_text(json.dumps(gt))
    rc, err = run(capsys, "pose", "evaluate", "--gt", str(g), "--pred", str(p))
    one_line(rc, err, "gt.json", f"images[{len(gt['images']) - 1}].id", "duplicate")


@pytest.mark.parametrize("resolution", [-1, 100, 0.5, True])
def test_model_fields_out_of_range_are_refused(tmp_path, capsys, resolution):
    from surgvision.sim.tool import hand_built_model

    hand_built_model().save(tmp_path / "m")
    edit_json(tmp_path / "m.json", lambda d: d["end_effectors"][0].update(resolution=resolution))
    (tmp_path / "f.png").write_bytes(b"")
    rc, err = run(capsys, "pose", "detect", str(tmp_path / "m"), str(tmp_path / "f.png"), "--out",
                  str(tmp_path / "r.json"))
    one_line(rc, err, "m.json", "end_effectors[0].resolution")


# 4. resumes that trust stale state ---------------------------------------------------------------

def test_simulate_rerun_with_other_settings_is_refused(tmp_path, capsys):
    out = tmp_path / "ds"
    assert main(["table", "simulate", str(out), "--arrangements", "1", "--views", "3", "--seed", "1"]) == 0
    before = (out / "arr_00" / "capture.json").read_bytes()
    for extra in (["--seed", "2"], ["--views", "4"], ["--profile", "M3"]):
        rc, err = run(capsys, "table", "simulate", str(out), "--arrangements", "1", *(["--views", "3", "--seed", "1"]
                      if "--views" not in extra and "--seed" not in extra else
                      (["--seed", "1"] if "--views" in extra else ["--views", "3"])), *extra)
        line = one_line(rc, err, "simulate.json", "remove")
        assert extra[0].lstrip("-").rstrip("s") in line
    assert (out / "arr_00" / "capture.json").read_bytes() == before
    # the same settings resume and extend
    assert main(["table", "simulate", str(out), "--arrangements", "2", "--views", "3", "--seed", "1"]) == 0
    assert (out / "arr_00" / "capture.json").read_bytes() == before and (out / "arr_01" / "capture.json").is_file()


def test_pose_detect_resume_notices_replaced_frames(tmp_path, monkeypatch):
    import surgvision.pose.jobs as jobs
    from surgvision.sim.tool import hand_built_model
    from surgvision.sim.video import simulate_video

    monkeypatch.setattr(jobs, "CHUNK", 2)
    model = hand_built_model()
    a = tmp_path / "a"
    simulate_video(a, 6, seed=3, smoke_every=0)
    b = tmp_path / "b"
    simulate_video(b, 6, seed=9, smoke_every=0)
    frames = sorted(a.glob("frame_*.png"))
    real, calls = jobs._detect_task, []

    def interrupted(task, shared):
        calls.append(task.index)
        if len(calls) == 3:
            raise KeyboardInterrupt
        return real(task, shared)

    monkeypatch.setattr(jobs, "_detect_task", interrupted)
    with pytest.raises(KeyboardInterrupt):
        jobs.detect_job(model, [a], tmp_path / "r.json")
    for p in frames[:2]:  # the first task's frames replaced under the same names
        shutil.copy(b / p.name, p)
    calls.clear()
    monkeypatch.setattr(jobs, "_detect_task", lambda t, s: (calls.append(t.index), real(t, s))[1])
    jobs.detect_job(model, [a], tmp_path / "r.json")
    assert calls == [0, 2]  # task 0 again (new frames), task 1 reused, task 2 never finished
    jobs.detect_job(model, [a], tmp_path / "fresh.json")
    assert (tmp_path / "r.json").read_bytes() == (tmp_path / "fresh.json").read_bytes()


def test_table_detect_predicts_again_after_images_change_or_another_out_name(tmp_path):
    from surgvision.mapping.detect_views import detect_capture

    class Fake:
        class_names = ["a", "b"]
        calls = 0

        def predict(self, img, top=1):
            from surgvision.detection.instances import Instances

            Fake.calls += 1
            return Instances.empty(*img.shape[:2])

    cap = tmp_path / "c"
    (cap / "rgb").mkdir(parents=True)
    cv2.imwrite(str(cap / "rgb" / "v1.png"), np.zeros((48, 64, 3), np.uint8))
    (cap / "capture.json").write_text(json.dumps({
        "format": "surgvision.capture", "version": 1, "classes": ["a", "b"],
        "intrinsics": {"fx": 60, "fy": 60, "cx": 32, "cy": 24, "width": 64, "height": 48},
        "cam2ee": np.eye(4).tolist(), "views": [{"id": 1, "pose": [0, 0, 500, 0, 0, 0], "image": "rgb/v1.png"}]}))
    det = Fake()
    assert not detect_capture(cap, det, "stamp").get("skipped")
    assert detect_capture(cap, det, "stamp").get("skipped")
    assert not detect_capture(cap, det, "stamp", out_name="other.json").get("skipped")
    assert detect_capture(cap, det, "stamp", out_name="other.json").get("skipped")
    cv2.imwrite(str(cap / "rgb" / "v1.png"), np.full((48, 64, 3), 9, np.uint8))
    assert not detect_capture(cap, det, "stamp", out_name="other.json").get("skipped")
    assert Fake.calls == 3


# 5. a view given as ee2base --------------------------------------------------------------------------

def test_views_given_as_ee2base_map_as_with_pose(capture, tmp_path):
    from surgvision.geometry.poses import matrix_from_xyzabc

    assert main(["table", "map", str(capture), "--out", str(tmp_path / "a"), "--no-plot"]) == 0

    def as_matrix(d):
        for v in d["views"]:
            v["ee2base"] = matrix_from_xyzabc(v.pop("pose")).tolist()

    edit_json(capture / "capture.json", as_matrix)
    assert main(["table", "map", str(capture), "--out", str(tmp_path / "b"), "--no-plot"]) == 0
    a = json.loads((tmp_path / "a" / "location_map.geojson").read_text())
    b = json.loads((tmp_path / "b" / "location_map.geojson").read_text())
    assert [f["properties"] for f in a["features"]] == [f["properties"] for f in b["features"]]
    ga = np.array([f["geometry"]["coordinates"] for f in a["features"] if f["geometry"]], float)
    gb = np.array([f["geometry"]["coordinates"] for f in b["features"] if f["geometry"]], float)
    np.testing.assert_allclose(ga, gb, atol=2e-3)


def test_pose_and_ee2base_or_cam2ee_and_ee2cam_that_disagree_are_refused(capture, tmp_path, capsys):
    from surgvision.geometry.poses import invert, matrix_from_xyzabc

    def both(d):
        T = matrix_from_xyzabc(d["views"][1]["pose"])
        T[0, 3] += 5.0
        d["views"][1]["ee2base"] = T.tolist()

    edit_json(capture / "capture.json", both)
    rc, err = run(capsys, "table", "map", str(capture), "--out", str(tmp_path / "o"))
    one_line(rc, err, "views[1].pose, views[1].ee2base", "5 mm")

    def hand_eye(d):
        d["views"][1].pop("ee2base")
        d["ee2cam"] = invert(np.array(d["cam2ee"])).tolist()

    edit_json(capture / "capture.json", hand_eye)  # both, agreeing: fine
    assert main(["table", "map", str(capture), "--out", str(tmp_path / "o"), "--no-plot"]) == 0
    edit_json(capture / "capture.json", lambda d: d["ee2cam"][2].__setitem__(3, d["ee2cam"][2][3] + 1.0))
    rc, err = run(capsys, "table", "map", str(capture), "--out", str(tmp_path / "o"))
    one_line(rc, err, "cam2ee, ee2cam")


# 6. native libraries print their own lines ---------------------------------------------------------

def test_corrupt_png_gives_our_line_only(capture, tmp_path, capfd):
    b = (capture / "depth" / "view_3.png").read_bytes()
    (capture / "depth" / "view_3.png").write_bytes(b[:40] + bytes([b[40] ^ 0xFF]) + b[41:])  # libpng complains
    rc = main(["table", "map", str(capture), "--out", str(tmp_path / "o")])
    err = capfd.readouterr().err
    line = one_line(rc, err, "view_3.png", "corrupt")
    assert "libpng" in line  # its complaint is in our message, not a line of its own


def test_infinite_depth_scale_names_the_file_and_field(capture, tmp_path, capfd):
    text = (capture / "capture.json").read_text().replace('"depth_scale_mm": 0.1', '"depth_scale_mm": Infinity')
    (capture / "capture.json").write_text(text)
    rc = main(["table", "map", str(capture), "--out", str(tmp_path / "o")])
    one_line(rc, capfd.readouterr().err, "capture.json", "depth_scale_mm")


def _corrupt_videos(tmp_path):
    """An AVI with damaged headers (OpenCV's own reader prints "Unexpected element") and an MP4 of
    zeros (ffmpeg prints "moov atom not found"), both straight to descriptor 2."""
    avi = tmp_path / "clip.avi"
    w = cv2.VideoWriter(str(avi), cv2.VideoWriter_fourcc(*"MJPG"), 5, (64, 48))
    for k in range(6):
        w.write(np.random.default_rng(k).integers(0, 255, (48, 64, 3), dtype=np.uint8))
    w.release()
    data = bytearray(avi.read_bytes())
    for i in range(600, len(data) - 400, 7):
        data[i] ^= 0x55
    avi.write_bytes(bytes(data))
    mp4 = tmp_path / "zeros.mp4"
    mp4.write_bytes(b"\x00" * 100)
    return avi, mp4


@pytest.mark.parametrize("verb", ["detect", "track"])
def test_corrupt_video_gives_our_line_only(tmp_path, capfd, verb):
    from surgvision.sim.tool import hand_built_model

    hand_built_model().save(tmp_path / "m")
    for video in _corrupt_videos(tmp_path):
        capfd.readouterr()
        rc = main(["pose", verb, str(tmp_path / "m"), str(video), "--out", str(tmp_path / f"{video.stem}.json")])
        one_line(rc, capfd.readouterr().err, video.name, "cannot open video")


def test_missing_image_gives_no_opencv_warning(tmp_path, capfd):
    from surgvision.errors import InputError
    from surgvision.io.images import read_rgb

    with pytest.raises(InputError, match="not found"):
        read_rgb(tmp_path / "nope.png")
    (tmp_path / "junk.png").write_bytes(b"\x89PNG\r\n\x1a\n" + b"\x00" * 30)
    with pytest.raises(InputError, match="corrupt"):
        read_rgb(tmp_path / "junk.png")
    assert capfd.readouterr().err == ""


# 7. outputs respect the umask -------------------------------------------------------------------------

def test_outputs_get_the_umask_mode_and_replaced_files_keep_theirs(capture, tmp_path):
    from surgvision.io.atomic import write_json

    old = os.umask(0o022)
    try:
        assert main(["table", "map", str(capture), "--out", str(tmp_path / "o")]) == 0
        for f in ("location_map.geojson", "location_map.png", "views.json", "config.json"):
            assert stat.S_IMODE((tmp_path / "o" / f).stat().st_mode) == 0o644, f
        os.umask(0o077)
        write_json(tmp_path / "private.json", {})
        assert stat.S_IMODE((tmp_path / "private.json").stat().st_mode) == 0o600
        os.chmod(tmp_path / "o" / "views.json", 0o640)
        write_json(tmp_path / "o" / "views.json", [])
        assert stat.S_IMODE((tmp_path / "o" / "views.json").stat().st_mode) == 0o640
    finally:
        os.umask(old)


# 8. misspelt keys -------------------------------------------------------------------------------------

def test_misspelt_keys_are_warned_about_and_refused_under_strict(capture, tmp_path, capsys):
    def misspell(d):
        d["table_plnae"] = {"normal": [0, 0, 1], "offset": 350.0}
        d["views"][0]["dpeth"] = d["views"][0]["depth"]

    edit_json(capture / "capture.json", misspell)
    rc, err = run(capsys, "table", "map", str(capture), "--out", str(tmp_path / "o"), "--no-plot")
    assert rc == 0
    assert "table_plnae" in err and "did you mean 'table_plane'" in err
    assert "views[0].dpeth" in err and "did you mean 'depth'" in err
    rc, err = run(capsys, "--strict", "table", "map", str(capture), "--out", str(tmp_path / "o2"))
    one_line(rc, err, "capture.json", "table_plnae", "did you mean 'table_plane'")
    assert "SURGVISION_STRICT" not in os.environ  # the flag does not outlive the command


def test_misspelt_training_setting_names_the_nearest(tmp_path, capsys):
    cfg = tmp_path / "c.yaml"
    cfg.write_text("rotation_step: 5\n")
    rc, err = run(capsys, "pose", "train", "--coco", "x", "--images", "y", "--config", str(cfg), "--out", "m")
    one_line(rc, err, "c.yaml", "rotation_step", "did you mean 'rotation_step_deg'")
