"""Calibration from the scene (issue 19): recovery on rendered captures, degeneracies, overlays."""

from __future__ import annotations

import numpy as np
import pytest

from surgvision.errors import InputError
from surgvision.geometry.camera import PinholeCamera
from surgvision.geometry.matching import detect_features
from surgvision.geometry.poses import invert, matrix_from_xyzabc, rotation_angle
from surgvision.io.images import read_rgb
from surgvision.mapping.capture import read_capture
from surgvision.mapping.selfcal import check_rotations, self_calibrate
from surgvision.sim.rendered_capture import cutout_set, render_capture


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    """A rendered capture of 10 views (procedural instruments on a cloth), with its true rig."""
    out = tmp_path_factory.mktemp("selfcal") / "arr"
    render_capture(out, cutout_set(None), 10, np.random.default_rng(5))
    return read_capture(out)


def _features(cap):
    import cv2

    return [detect_features(cv2.cvtColor(read_rgb(v.image), cv2.COLOR_RGB2GRAY)) for v in cap.views]


def _errors(cap, res):
    D = invert(cap.cam2ee) @ res.cam2ee
    true_plane_z = 350.0  # sim.scene.Rig.default(): the table at z = 350 mm in the base frame
    tilt = np.degrees(np.arccos(np.clip(res.plane.normal[2], -1, 1)))
    return float(np.linalg.norm(D[:3, 3])), float(np.degrees(rotation_angle(D[:3, :3]))), \
        abs(res.plane.offset - true_plane_z), tilt


@pytest.mark.parametrize("focal_error", [1.0, 1.05])
def test_recovers_hand_eye_and_plane_on_a_rendered_capture(rendered, focal_error):
    c = rendered.camera
    guess = PinholeCamera(c.fx * focal_error, c.fy * focal_error, c.cx, c.cy, c.width, c.height)
    res = self_calibrate(_features(rendered), [v.ee2base for v in rendered.views], guess,
                         refine_intrinsics=focal_error != 1.0)
    dt, da, dd, tilt = _errors(rendered, res)
    assert dt < 2.0 and da < 0.3, (dt, da)     # the targets: 2 mm, 0.3 deg
    assert dd < 1.0 and tilt < 0.3, (dd, tilt)  # plane within 1 mm
    assert abs(res.camera.fx - c.fx) < 0.01 * c.fx
    assert res.residual_px < 2.0
    # the standard deviations are finite and small but not zero
    assert 0 < max(res.std["cam2ee_translation_mm"]) < 2.0


def _poses(rotations_deg, translations=None):
    rng = np.random.default_rng(0)
    out = []
    for k, (a, b, c) in enumerate(rotations_deg):
        t = translations[k] if translations is not None else [500 + rng.uniform(-50, 50), rng.uniform(-50, 50), 650]
        out.append(matrix_from_xyzabc([*t, np.pi + np.radians(a), np.radians(b), np.pi + np.radians(c)]))
    return out


def test_poses_without_rotation_are_refused():
    poses = _poses([(0, 0, 0)] * 5)
    with pytest.raises(InputError, match="without rotation") as e:
        check_rotations(poses, "cap.json")
    assert e.value.field == "views[].pose" and "cap.json" in str(e.value)


def test_rotations_about_one_axis_are_refused():
    poses = _poses([(0, 0, 0), (10, 0, 0), (-8, 0, 0), (15, 0, 0)])  # all about the tool axis
    with pytest.raises(InputError, match="about one axis"):
        check_rotations(poses)
    check_rotations(_poses([(0, 0, 0), (10, 0, 0), (0, 8, 0), (0, 0, 9)]))  # three axes: accepted


def test_fewer_than_three_views_are_refused():
    with pytest.raises(InputError, match="at least 3 views") as e:
        check_rotations(_poses([(0, 0, 0), (10, 5, 0)]))
    assert e.value.field == "views"
