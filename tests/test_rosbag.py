"""ROS messages and the tf tree at the edge (surgvision.io.ros_messages, tf_tree, rosbag) and the resampling of recorded streams
(surgvision.geometry.registration): hand-worked cases, scipy as a second implementation, and
OpenCV's forward distortion model."""

import struct
from types import SimpleNamespace as NS

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

from surgvision.errors import InputError
from surgvision.geometry.camera import PinholeCamera
from surgvision.geometry.registration import align_depth, remap, undistort_maps
from surgvision.io.ros_messages import decode_depth, decode_image, decode_transform
from surgvision.io.rosbag import camera_info_topic_for, format_stamp, parse_stamp
from surgvision.io.tf_tree import TfBuffer, matrices_from_quaternions, slerp
from surgvision.sim.bags import plane_depth

S = 1_000_000_000


def q_yaw(deg):
    return Rotation.from_euler("z", deg, degrees=True).as_quat()  # scipy is (x, y, z, w), as ROS


def test_quaternions_to_matrices_agree_with_scipy(rng):
    q = Rotation.random(50, random_state=1).as_quat()
    np.testing.assert_allclose(matrices_from_quaternions(q), Rotation.from_quat(q).as_matrix(), atol=1e-12)


def test_slerp_agrees_with_scipy_and_takes_the_short_way(rng):
    r = Rotation.random(40, random_state=2)
    q0, q1 = r[:20].as_quat(), r[20:].as_quat()
    f = rng.uniform(0, 1, 20)
    ours = Rotation.from_quat(slerp(q0, q1, f))
    theirs = Rotation.from_quat([Slerp([0, 1], Rotation.from_quat([a, b]))([t]).as_quat()[0]
                                 for a, b, t in zip(q0, q1, f)])
    assert np.degrees((ours * theirs.inv()).magnitude()).max() < 1e-9
    # q and -q are one rotation: halfway from 0 to -(10 deg) is 5 deg, not 185
    half = Rotation.from_quat(slerp(q_yaw(0), -q_yaw(10), 0.5))
    assert half.as_euler("zyx", degrees=True)[0] == pytest.approx(5.0)


def test_tf_interpolates_linearly_and_by_slerp_between_samples():
    tf = TfBuffer("rec")
    tf.add("base_link", "tool0", 10 * S, [0, 0, 0], q_yaw(0))
    tf.add("base_link", "tool0", 11 * S, [100, 0, 0], q_yaw(90))
    tf.add("world", "base_link", 0, [0, 0, 500], q_yaw(0), static=True)
    tf.add("tool0", "cam", 0, [0, 10, 0], q_yaw(0), static=True)
    T = tf.lookup("base_link", "tool0", [10 * S + S // 4])[0]  # a quarter of the way
    np.testing.assert_allclose(T[:3, 3], [25, 0, 0], atol=1e-9)
    assert Rotation.from_matrix(T[:3, :3]).as_euler("zyx", degrees=True)[0] == pytest.approx(22.5)
    # a chain through the static hand-eye, up to the root and back: cam in base at the end stamp
    T = tf.lookup("base_link", "cam", [11 * S])[0]
    np.testing.assert_allclose(T[:3, 3], [100 - 10, 0, 0], atol=1e-9)  # (0, 10, 0) turned by 90 deg
    np.testing.assert_allclose(tf.lookup("cam", "world", [11 * S])[0], np.linalg.inv(tf.lookup("world", "cam", [11 * S])[0]),
                               atol=1e-9)
    assert tf.is_static("tool0", "cam") and not tf.is_static("base_link", "cam")
    assert tf.covered("base_link", "tool0", [9 * S, 10 * S, 11 * S, 12 * S]).tolist() == [False, True, True, False]
    with pytest.raises(InputError, match="outside the tf samples of base_link -> tool0"):
        tf.lookup("base_link", "tool0", [12 * S])


def test_tf_errors_name_the_frames():
    tf = TfBuffer("rec.bag")
    tf.add("base_link", "tool0", 0, [0, 0, 0], q_yaw(0), static=True)
    tf.add("map", "odom", 0, [0, 0, 0], q_yaw(0), static=True)
    with pytest.raises(InputError, match="from 'tool0' to 'odom' does not connect") as e:
        tf.lookup("odom", "tool0", [0])
    assert str(e.value).startswith("rec.bag: tf: ")
    with pytest.raises(InputError, match="frame 'flange' is not in tf"):
        tf.lookup("base_link", "flange", [0])
    with pytest.raises(InputError, match="two parents"):
        tf.add("world", "tool0", 0, [0, 0, 0], q_yaw(0))


def test_transforms_are_converted_from_metres_and_checked():
    msg = NS(translation=NS(x=0.5, y=-0.25, z=1.0), rotation=NS(x=0.0, y=0.0, z=0.0, w=1.0))
    t, q = decode_transform(msg)
    np.testing.assert_allclose(t, [500, -250, 1000])
    msg.rotation.w = 0.5
    with pytest.raises(InputError, match="not a unit quaternion"):
        decode_transform(msg, "x.bag", "tf a -> b")


def _image(arr, encoding, pad=0, big=False):
    a = np.asarray(arr)
    H, W = a.shape[:2]
    a = a.astype(a.dtype.newbyteorder(">" if big else "<"))
    rows = a.reshape(H, -1).view(np.uint8)
    data = np.hstack([rows, np.zeros((H, pad), np.uint8)]).reshape(-1)
    return NS(height=H, width=W, encoding=encoding, is_bigendian=int(big), step=rows.shape[1] + pad, data=data)


def test_colour_encodings(rng):
    rgb = rng.integers(0, 256, (5, 7, 3), dtype=np.uint8)
    assert (decode_image(_image(rgb, "rgb8", pad=3)) == rgb).all()  # rows padded to the step
    assert (decode_image(_image(rgb[..., ::-1], "bgr8")) == rgb).all()
    rgba = np.concatenate([rgb, np.full((5, 7, 1), 9, np.uint8)], axis=2)
    assert (decode_image(_image(rgba, "rgba8")) == rgb).all()
    grey = rgb[..., 0]
    assert (decode_image(_image(grey, "mono8")) == grey[..., None]).all()
    uyvy = rng.integers(0, 256, (4, 6, 2), dtype=np.uint8)
    assert (decode_image(_image(uyvy, "yuv422")) == cv2.cvtColor(uyvy, cv2.COLOR_YUV2RGB_UYVY)).all()
    ok, png = cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    assert (decode_image(NS(format="png", data=png.reshape(-1))) == rgb).all()
    with pytest.raises(InputError, match="unknown colour encoding 'bayer_rggb8'") as e:
        decode_image(_image(grey, "bayer_rggb8"), "r.bag", "/cam/image_raw")
    assert "\n" not in str(e.value) and str(e.value).startswith("r.bag: /cam/image_raw: ")
    with pytest.raises(InputError, match="does not hold 7x5"):
        decode_image(NS(height=5, width=7, encoding="rgb8", is_bigendian=0, step=21, data=np.zeros(50, np.uint8)))


def test_depth_encodings_and_compressed_depth(rng):
    mm = rng.integers(1, 5000, (4, 6)).astype(np.uint16)
    v, scale = decode_depth(_image(mm, "16UC1", big=True))
    assert (v == mm).all() and scale == 1.0  # REP 118: millimetres
    v, scale = decode_depth(_image(mm, "mono16"), units_m=0.0001)  # a RealSense recording's units
    assert (v == mm).all() and scale == pytest.approx(0.1)
    m = (mm / 1000.0).astype(np.float32)
    v, scale = decode_depth(_image(m, "32FC1"))
    np.testing.assert_allclose(v * scale, mm, rtol=1e-6)
    # image_transport's compressedDepth: a 12-byte header, then a 16-bit PNG
    ok, png = cv2.imencode(".png", mm)
    msg = NS(format="16UC1; compressedDepth png", data=np.frombuffer(struct.pack("<iff", 0, 0, 0) + png.tobytes(), np.uint8))
    v, scale = decode_depth(msg)
    assert (v == mm).all() and scale == 1.0
    # 32FC1 is quantised inverse depth: q = a / z + b with a = Q (Q + 1), b = 1 - a / z_max (Q = 100, z_max 10 m)
    a = 100.0 * 101.0
    b = 1.0 - a / 10.0
    q = np.rint(a / (mm / 1000.0) + b).astype(np.uint16)
    ok, png = cv2.imencode(".png", q)
    msg = NS(format="32FC1; compressedDepth png", data=np.frombuffer(struct.pack("<iff", 0, a, b) + png.tobytes(), np.uint8))
    v, scale = decode_depth(msg)
    np.testing.assert_allclose(v * scale, mm, rtol=1e-3)  # the quantisation's resolution
    with pytest.raises(InputError, match="unknown depth encoding 'rgb8'"):
        decode_depth(_image(rng.integers(0, 9, (2, 2, 3), dtype=np.uint8), "rgb8"))


def test_stamps_round_trip_exactly():
    assert parse_stamp("1700000000.000000001") == 1_700_000_000_000_000_001
    assert format_stamp(parse_stamp("12.5")) == "12.500000000"
    with pytest.raises(InputError, match="expected a stamp"):
        parse_stamp("soon")


def test_camera_info_beside_the_image_topic():
    topics = {"/camera/color/image_raw/compressed", "/camera/color/camera_info",
              "/device_0/sensor_1/Color_0/image/data", "/device_0/sensor_1/Color_0/info/camera_info"}
    assert camera_info_topic_for("/camera/color/image_raw/compressed", topics) == "/camera/color/camera_info"
    assert camera_info_topic_for("/device_0/sensor_1/Color_0/image/data", topics) == \
        "/device_0/sensor_1/Color_0/info/camera_info"
    assert camera_info_topic_for("/other/image", topics) is None


def test_aligned_depth_is_the_plane_seen_from_the_colour_camera():
    """A tilted table seen by a depth imager 15 mm beside the colour camera, at half its resolution:
    reprojected, it must be the table's depth computed directly in the colour camera."""
    colour = PinholeCamera(614.0, 614.0, 317.0, 249.0, 640, 480)
    depth = PinholeCamera(300.0, 300.0, 160.0, 120.0, 320, 240)
    d2c = np.eye(4)
    d2c[:3, :3] = Rotation.from_euler("y", 1.0, degrees=True).as_matrix()
    d2c[:3, 3] = [15.0, 0.5, -1.0]
    cam2base = np.eye(4)
    cam2base[:3, :3] = Rotation.from_euler("x", 170.0, degrees=True).as_matrix()
    cam2base[:3, 3] = [0, 0, 750.0]
    normal, offset = np.array([0.05, 0.0, 1.0]) / np.hypot(0.05, 1.0), 0.0
    d = plane_depth(depth, cam2base @ d2c, normal, offset)  # depth2base = color2base @ depth2color
    out = align_depth(d, depth.K, d2c, colour.K, (640, 480))
    truth = plane_depth(colour, cam2base, normal, offset)
    inner = np.zeros_like(out, bool)
    inner[20:-20, 30:-30] = True
    ok = inner & np.isfinite(out)
    assert ok.sum() > 0.97 * inner.sum()  # splatting leaves no holes when upsampling
    err = np.abs(out - truth)[ok]
    assert np.median(err) < 0.3 and np.percentile(err, 99) < 1.5  # mm; a pixel's slope at most


def test_undistortion_moves_a_point_to_its_pinhole_projection():
    K = np.array([[600.0, 0, 320], [0, 600.0, 240], [0, 0, 1]])
    D = np.array([-0.3, 0.1, 0.001, -0.002, 0.0])
    X = np.array([[0.25, -0.18, 1.0]])
    dist = cv2.projectPoints(X, np.zeros(3), np.zeros(3), K, D)[0].ravel()  # OpenCV's forward model
    img = np.zeros((480, 640), np.uint8)
    cv2.circle(img, (int(round(dist[0] * 16)), int(round(dist[1] * 16))), 3 * 16, 255, -1, cv2.LINE_AA, shift=4)
    und = remap(img, undistort_maps(K, D, "plumb_bob", (640, 480))).astype(float)
    v, u = np.mgrid[:480, :640]
    centre = np.array([(u * und).sum(), (v * und).sum()]) / und.sum()
    pinhole = (K @ X[0] / X[0, 2])[:2]
    assert np.hypot(*(centre - pinhole)) < 0.5
    assert np.hypot(*(dist - pinhole)) > 5  # the distortion was real
    with pytest.raises(InputError, match="'Inverse Brown Conrady' with non-zero"):
        undistort_maps(K, D, "Inverse Brown Conrady", (640, 480))
