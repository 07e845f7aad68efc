import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from surgvision.errors import GeometryError
from surgvision.geometry.poses import (
    check_transform,
    invert,
    matrix_from_xyzabc,
    rotation_angle,
    wrap_angle,
    xyzabc_from_matrix,
)


def test_home_pose_points_tool_axis_down():
    # ../shared/README.md: at the base pose R = diag(-1, 1, -1)
    T = matrix_from_xyzabc([500, 0, 650, -np.pi, 0, np.pi])
    np.testing.assert_allclose(T[:3, :3], np.diag([-1.0, 1.0, -1.0]), atol=1e-12)
    np.testing.assert_allclose(T[:3, 3], [500, 0, 650])


def test_matches_scipy_zyx(rng):
    for _ in range(50):
        abc = rng.uniform(-np.pi, np.pi, 3) * [1, 0.49, 1]
        T = matrix_from_xyzabc([1, 2, 3, *abc])
        R = Rotation.from_euler("ZYX", abc).as_matrix()
        np.testing.assert_allclose(T[:3, :3], R, atol=1e-12)


def test_round_trip(rng):
    for _ in range(200):
        p = np.r_[rng.uniform(-900, 900, 3), rng.uniform(-np.pi, np.pi), rng.uniform(-1.5, 1.5), rng.uniform(-np.pi, np.pi)]
        q = xyzabc_from_matrix(matrix_from_xyzabc(p))
        np.testing.assert_allclose(q[:3], p[:3], atol=1e-9)
        np.testing.assert_allclose(wrap_angle(q[3:] - p[3:]), 0, atol=1e-9)


def test_round_trip_gimbal_lock():
    T = matrix_from_xyzabc([0, 0, 0, 0.3, np.pi / 2, 0.1])
    np.testing.assert_allclose(matrix_from_xyzabc(xyzabc_from_matrix(T)), T, atol=1e-9)


def test_invert(rng):
    T = matrix_from_xyzabc(rng.uniform(-1, 1, 6) * [100, 100, 100, 3, 1.5, 3])
    np.testing.assert_allclose(T @ invert(T), np.eye(4), atol=1e-12)


@pytest.mark.parametrize("bad, what", [
    (np.diag([1.0, 1.0, -1.0, 1.0]), "det"),
    (np.diag([1.001, 1.0, 1.0, 1.0]), "not a rotation"),
    (np.eye(3), "4x4"),
    (np.r_[np.eye(4)[:3], [[0, 0, 1, 1]]], "last row"),
    (np.full((4, 4), np.nan), "non-finite"),
])
def test_rejects_non_rotations(bad, what):
    with pytest.raises(GeometryError, match=what):
        check_transform(bad, source="poses.json", field="views[0].ee2base")


def test_error_names_file_and_field():
    with pytest.raises(GeometryError) as e:
        matrix_from_xyzabc([0, 0, np.nan, 0, 0, 0], source="capture.json", field="views[2].pose")
    assert "capture.json: views[2].pose" in str(e.value)


def test_rotation_angle():
    assert rotation_angle(matrix_from_xyzabc([0, 0, 0, 0.4, 0, 0])[:3, :3]) == pytest.approx(0.4)
    assert rotation_angle(np.diag([-1.0, 1.0, -1.0])) == pytest.approx(np.pi)
