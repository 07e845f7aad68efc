"""``table import-bag``: simulated captures written as bags with rosbags itself (ROS 1, ROS 2 sqlite3
and mcap, a RealSense SDK recording with the robot's tf in a second bag) must import as captures
that map like the originals; the poses between tf samples must be the simulated motion's."""

import json
import sys

import cv2
import numpy as np
import pytest

pytest.importorskip("rosbags")

from surgvision.cli import main  # noqa: E402
from surgvision.errors import InputError  # noqa: E402
from surgvision.geometry.camera import PinholeCamera  # noqa: E402
from surgvision.geometry.plane import Plane  # noqa: E402
from surgvision.io.rosbag import parse_stamp  # noqa: E402
from surgvision.mapping.capture import read_capture  # noqa: E402
from surgvision.mapping.import_bag import import_bag  # noqa: E402
from surgvision.mapping.pipeline import map_capture  # noqa: E402
from surgvision.sim.bags import COLOUR_TOPIC, BagWriter, motion, plane_depth, write_capture_bag, write_realsense_bag  # noqa: E402
from surgvision.sim.detector import get_profile  # noqa: E402
from surgvision.sim.table_capture import simulate_dataset  # noqa: E402

DEPTH = "/camera/aligned_depth_to_color/image_raw"


@pytest.fixture(scope="module")
def original(tmp_path_factory):
    """One simulated capture of 6 views (depth and predictions, no pixels)."""
    out = tmp_path_factory.mktemp("orig")
    simulate_dataset(out, 1, 6, get_profile("M1"), seed=11, show_progress=False)
    return read_capture(out / "arr_00")


@pytest.fixture(scope="module")
def ros1_bag(original, tmp_path_factory):
    path = tmp_path_factory.mktemp("bags") / "rec.bag"
    return path, write_capture_bag(original, path, "ros1", extra_static=[("map", "odom", np.eye(4))])


def _final(cap):
    fm = map_capture(cap).final
    return sorted((c.class_id, tuple(np.round(fm.corners[c.final].ravel(), 6))) for c in fm.candidates
                  if c.class_id is not None)


@pytest.mark.parametrize("kind,colour", [("ros1", "png"), ("ros2-sqlite3", "raw"), ("ros2-mcap", "png")])
def test_imported_capture_maps_like_the_original(original, tmp_path, kind, colour, ros1_bag):
    if kind == "ros1":
        bag, info = ros1_bag
    else:
        bag = tmp_path / "rec"
        info = write_capture_bag(original, bag, kind, colour=colour)
    out = tmp_path / "cap"
    s = import_bag([bag], out, info["topics"][0], depth_topic=DEPTH, still_s=1.0)
    assert s["views"] == 6 and s["hand_eye"] == "tf camera_color_optical_frame -> tool0"
    assert s["depth"] == "as recorded (same camera info as colour)"
    cap = read_capture(out)
    assert cap.camera == original.camera and cap.depth_scale_mm == original.depth_scale_mm
    np.testing.assert_allclose(cap.cam2ee, original.cam2ee, atol=1e-9)
    for a, b in zip(original.views, cap.views):
        np.testing.assert_allclose(b.ee2base, a.ee2base, atol=1e-9)
        assert (cv2.imread(str(a.depth), -1) == cv2.imread(str(b.depth), -1)).all()  # 32FC1 m -> 0.1 mm: lossless
    # each view is the middle image of its stop (4 fps: within 1/8 s of the middle of the stop's images)
    for stamp, (t0, t1) in zip(s["stamps"], info["stops"]):
        inside = [t for t in info["images"] if t0 <= t <= t1]
        assert abs(parse_stamp(stamp) - (inside[0] + inside[-1]) / 2) <= 0.125e9 + 1
    cap.predictions = original.predictions
    assert _final(cap) == _final(original)
    meta = json.loads((out / "bag_import.json").read_text())
    assert meta["format"] == "surgvision.bag_import" and len(meta["views"]) == 6


def test_views_between_tf_samples_have_the_simulated_pose(original, ros1_bag, tmp_path):
    """Images taken while the arm moves fall a third of a tf period after a sample: their poses are
    interpolated (linearly, SLERP) and must equal the simulated motion (scipy's Slerp) there."""
    bag, info = ros1_bag
    moving = [t for t in info["images"] if not any(a <= t <= b for a, b in info["stops"])][:4]
    at = [moving[0], info["images"][0], *moving[1:]]  # not in time order: the order is kept
    import_bag([bag], tmp_path / "cap", COLOUR_TOPIC + "/compressed", at=at)
    cap = read_capture(tmp_path / "cap")
    truth = motion([v.ee2base for v in original.views], 1.5, 1.0)
    assert cap.views[1].depth is None and cap.depth_scale_mm == 1.0
    for v, t in zip(cap.views, at):
        np.testing.assert_allclose(v.ee2base, truth(t)[1], atol=1e-6)
    assert not np.allclose(cap.views[0].ee2base, original.views[0].ee2base, atol=1.0)  # it was moving


def test_realsense_recording_with_the_robot_tf_in_another_bag(original, tmp_path):
    """A RealSense SDK recording (its topics; depth in its own 320x240 imager, 15 mm beside the colour
    camera) read together with the robot's tf bag; the hand-eye is given."""
    plane = Plane(np.array([0.0, 0.0, 1.0]), 350.0)  # the simulated table
    depth_cam = PinholeCamera(300.0, 300.0, 160.0, 120.0, 320, 240)
    d2c = np.eye(4)
    d2c[:3, 3] = [15.0, 0.3, -0.5]
    rs = tmp_path / "camera.bag"
    info = write_realsense_bag(original, rs, depth_cam, d2c, plane)
    robot = tmp_path / "robot.mcap.d"
    write_capture_bag(original, robot, "ros2-mcap", camera=False, hand_eye_in_tf=False)
    out = tmp_path / "cap"
    s = import_bag([rs, robot], out, info["topics"][0], depth_topic=info["topics"][1], still_s=1.0,
                   cam2ee=original.cam2ee)
    assert s["views"] == 6 and s["hand_eye"] == "given" and "RealSense extrinsics" in s["depth"]
    assert json.loads((out / "bag_import.json").read_text())["layout"] == "realsense"
    cap = read_capture(out)
    assert cap.depth_scale_mm == pytest.approx(0.1)
    for a, b in zip(original.views, cap.views):
        np.testing.assert_allclose(b.ee2base, a.ee2base, atol=1e-9)
        got = cv2.imread(str(b.depth), -1).astype(float) * cap.depth_scale_mm
        truth = plane_depth(cap.camera, b.ee2base @ cap.cam2ee, plane.normal, plane.offset)
        ok = got > 0
        assert ok.mean() > 0.6  # the depth imager sees less than the colour camera
        err = np.abs(got - truth)[ok]
        # a colour pixel takes the depth of the nearest reprojected depth pixel: off by up to a pixel's slope
        assert np.median(err) < 0.4 and np.percentile(err, 99) < 1.5
    cap.predictions = original.predictions
    ref = map_capture(original).final
    new = map_capture(cap).final
    # the same instruments mapped; an unassigned candidate (a partial or false polygon) may sit at the
    # matching threshold and split or merge with the clouds' millimetres
    assert sorted(new.instruments()[0]) == sorted(ref.instruments()[0])
    at_ref = dict(zip(*ref.instruments()))
    for k, poly in zip(*new.instruments()):
        assert np.abs(poly - at_ref[k]).max() < 6.0, k
    # only the clouds differ (a bare table: no instruments 3 mm high, no holes), so the corners barely do
    d = np.abs(new.corners - ref.corners)
    assert np.median(d) < 0.5 and d.max() < 6.0


def _tiny_bag(path, encoding="rgb8", depth_size=None, hand_eye=True, fx=10.0):
    """Three 8x6 frames, camera info and tf, for the error cases."""
    cam = PinholeCamera(fx, 10.0, 3.5, 2.5, 8, 6)
    with BagWriter(path, "ros2-sqlite3") as w:
        w.write("/tf_static", w.tf([("tool0", "cam" if hand_eye else "camera_mount", np.eye(4))], 0), 1)
        for k in range(3):
            t = 10**9 * (k + 1)
            w.write("/tf", w.tf([("base_link", "tool0", np.eye(4))], t), t)
            img = np.zeros((6, 8, 3), np.uint8) if encoding == "rgb8" else np.zeros((6, 8), np.uint8)
            w.write("/cam/image_raw", w.image(t, "cam", img, encoding), t)
            w.write("/cam/camera_info", w.camera_info(t, "cam", cam), t)
            if depth_size:
                w.write("/depth/image_raw", w.image(t, "cam", np.ones(depth_size[::-1], np.uint16), "16UC1"), t)
    return path


@pytest.mark.parametrize("case,kw,match,field", [
    ("topic", {"image_topic": "/nope"}, "no topic /nope in the bag", "image_topic"),
    ("chain", {"base_frame": "odom"}, "from 'tool0' to 'odom' does not connect", "tf"),
    ("frame", {"ee_frame": "flange"}, "frame 'flange' is not in tf", "tf"),
    ("still", {"still_s": 30.0, "at": None}, "never stood still for 30 s", "still"),
    ("at", {"at": [1]}, "no image within 0.1 s of stamp 0.000000001", "at"),
])
def test_bad_recordings_give_one_line_errors(ros1_bag, tmp_path, case, kw, match, field):
    bag, _ = ros1_bag
    args = {"image_topic": COLOUR_TOPIC + "/compressed", "at": [1_700_000_000 * 10**9 + 16_666_666]} | kw
    topic = args.pop("image_topic")
    with pytest.raises(InputError, match=match) as e:
        import_bag([bag], tmp_path / "cap", topic, **args)
    assert e.value.field == field and e.value.source == str(bag) and "\n" not in str(e.value)
    assert not (tmp_path / "cap" / "capture.json").exists()


def test_depth_of_another_size_unknown_encoding_no_hand_eye(tmp_path):
    bag = _tiny_bag(tmp_path / "a", depth_size=(4, 3))
    with pytest.raises(InputError, match="depth image is 4x3 but the colour image is 8x6") as e:
        import_bag([bag], tmp_path / "c1", "/cam/image_raw", depth_topic="/depth/image_raw", at=[2 * 10**9])
    assert e.value.field == "depth_topic"
    bag = _tiny_bag(tmp_path / "b", encoding="bayer_rggb8")
    with pytest.raises(InputError, match="unknown colour encoding 'bayer_rggb8'"):
        import_bag([bag], tmp_path / "c2", "/cam/image_raw", at=[2 * 10**9])
    bag = _tiny_bag(tmp_path / "c", hand_eye=False)
    with pytest.raises(InputError, match="no hand-eye: the bag has no fixed tf chain from the camera frame 'cam' "
                                         "to 'tool0'") as e:
        import_bag([bag], tmp_path / "c3", "/cam/image_raw", at=[2 * 10**9])
    assert e.value.field == "hand_eye"
    import_bag([bag], tmp_path / "c3", "/cam/image_raw", at=[2 * 10**9], cam2ee=np.eye(4))  # given: fine
    assert read_capture(tmp_path / "c3").views[0].image.is_file()


def test_missing_rosbags_names_the_extra(tmp_path, monkeypatch):
    bag = _tiny_bag(tmp_path / "a")
    monkeypatch.setitem(sys.modules, "rosbags.highlevel", None)
    with pytest.raises(InputError, match=r"pip install 'surgvision\[ros\]'"):
        import_bag([bag], tmp_path / "c", "/cam/image_raw", at=[10**9])


def test_cli_imports_then_maps(original, ros1_bag, tmp_path, capsys):
    bag, _ = ros1_bag
    out = tmp_path / "cap"
    assert main(["table", "import-bag", str(bag), "--image-topic", COLOUR_TOPIC + "/compressed", "--depth-topic",
                 DEPTH, "--still", "1", "--out", str(out), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["views"] == 6
    assert main(["table", "map", str(out), "--predictions", str(original.predictions), "--out", str(tmp_path / "run"),
                 "--no-plot"]) == 0
    capsys.readouterr()
    # a finished capture is not overwritten; a missing topic is one line naming the flag
    assert main(["table", "import-bag", str(bag), "--image-topic", "/x", "--still", "1", "--out", str(out)]) == 2
    assert "capture.json: --out: already holds a capture" in capsys.readouterr().err
    assert main(["table", "import-bag", str(bag), "--image-topic", "/x", "--still", "1", "--out",
                 str(tmp_path / "c2")]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"surgvision: error: {bag}: --image-topic: no topic /x") and err.count("\n") == 1


def test_depth_in_its_own_frame_is_reprojected_through_tf(tmp_path):
    """A driver's unaligned depth (``/camera/depth/image_rect_raw``, its own camera info and optical
    frame, a static tf to the colour frame): reprojected, it is the table seen from the colour camera."""
    colour = PinholeCamera(60.0, 60.0, 31.5, 23.5, 64, 48)
    depth = PinholeCamera(25.0, 25.0, 15.5, 11.5, 32, 24)
    d2c = np.eye(4)
    d2c[:3, 3] = [15.0, 0.0, 0.0]
    ee2base = np.diag([-1.0, 1.0, -1.0, 1.0])  # looking straight down from 700 mm above the table
    ee2base[:3, 3] = [500.0, 0.0, 700.0]
    normal, offset = np.array([0.0, 0.0, 1.0]), 0.0
    z = plane_depth(depth, ee2base @ d2c, normal, offset)
    bag = tmp_path / "rec"
    with BagWriter(bag, "ros2-mcap") as w:
        w.write("/tf_static", w.tf([("tool0", "cam", np.eye(4)), ("cam", "depth", d2c)], 0), 1)
        for k in range(3):
            t = 10**9 * (k + 1)
            w.write("/tf", w.tf([("base_link", "tool0", ee2base)], t), t)
            w.write("/camera/color/image_raw", w.image(t, "cam", np.zeros((48, 64, 3), np.uint8), "rgb8"), t)
            w.write("/camera/color/camera_info", w.camera_info(t, "cam", colour), t)
            w.write("/camera/depth/image_rect_raw", w.image(t, "depth", np.rint(z).astype(np.uint16), "16UC1"), t)
            w.write("/camera/depth/camera_info", w.camera_info(t, "depth", depth), t)
    s = import_bag([bag], tmp_path / "cap", "/camera/color/image_raw", depth_topic="/camera/depth/image_rect_raw",
                   at=[2 * 10**9])
    assert s["depth"] == "reprojected into colour (tf depth -> cam)" and s["hand_eye"] == "tf cam -> tool0"
    cap = read_capture(tmp_path / "cap")
    got = cv2.imread(str(cap.views[0].depth), -1).astype(float)
    truth = plane_depth(colour, ee2base, normal, offset)
    ok = got > 0
    assert ok[:, 10:].mean() > 0.95  # the depth camera, 15 mm to the side, misses a strip on the left
    assert np.abs(got - truth)[ok].max() <= 1.0  # whole millimetres (16UC1)
    np.testing.assert_allclose(cap.views[0].ee2base, ee2base, atol=1e-9)


@pytest.mark.parametrize("bag_kw,argv,needles", [
    ({}, ["--image-topic", "/nope"], ["--image-topic", "no topic /nope"]),
    ({}, ["--image-topic", "/cam/image_raw", "--base-frame", "odom"], ["frame 'odom' is not in tf"]),
    ({"depth_size": (4, 3)}, ["--image-topic", "/cam/image_raw", "--depth-topic", "/depth/image_raw"],
     ["--depth-topic", "depth image is 4x3 but the colour image is 8x6"]),
    ({"encoding": "bayer_rggb8"}, ["--image-topic", "/cam/image_raw"], ["unknown colour encoding 'bayer_rggb8'"]),
    ({"hand_eye": False}, ["--image-topic", "/cam/image_raw"], ["--hand-eye", "no hand-eye"]),
    ({"fx": 2.0}, ["--image-topic", "/cam/image_raw"], ["camera_info.fx: must be in [10, 100000], got 2"]),
])
def test_cli_errors_of_a_bad_recording_are_one_line(tmp_path, capfd, bag_kw, argv, needles):
    bag = _tiny_bag(tmp_path / "rec", **bag_kw)
    capfd.readouterr()
    rc = main(["table", "import-bag", str(bag), *argv, "--at", "2", "--out", str(tmp_path / "cap")])
    err = capfd.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert rc == 2 and len(lines) == 1 and lines[0].startswith(f"surgvision: error: {bag}: "), err
    assert "Traceback" not in err and all(n in lines[0] for n in needles), lines[0]
    assert not (tmp_path / "cap" / "capture.json").exists()
