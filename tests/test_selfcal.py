"""Calibration from the scene (issue 19): recovery on rendered captures, degeneracies, overlays."""

from __future__ import annotations

import numpy as np
import pytest

from surgvision.data import dataset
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


def test_patch_alignment_refines_observations_to_a_fraction_of_a_pixel(rendered):
    """With the grey views given, each track's observations are re-located by aligning its first
    view's patch under the plane homography (step 3b): on a rendered capture (exact plane, its true
    rig known) this takes the hand-eye from the detector's error level to a fraction of it."""
    import cv2

    grey = [cv2.cvtColor(read_rgb(v.image), cv2.COLOR_RGB2GRAY) for v in rendered.views]
    E = [v.ee2base for v in rendered.views]
    plain = self_calibrate(_features(rendered), E, rendered.camera)
    refined = self_calibrate(_features(rendered), E, rendered.camera, images=grey)
    assert refined.stats["observations_refined"] > 0.25 * refined.stats["observations_matched"]
    assert refined.residual_px < 0.5 * plain.residual_px
    dt, da, dd, _ = _errors(rendered, refined)
    assert dt < 0.5 and da < 0.05 and dd < 0.4, (dt, da, dd)  # measured 0.10 mm, 0.006 deg, 0.26 mm


def test_align_patches_finds_a_point_under_a_homography_that_is_off_by_a_shift():
    """A textured image warped by a known homography (and brightened: views differ in lighting);
    aligned with a homography off by (0.7, -0.4) px, the points land where the true one sends them."""
    import cv2

    from surgvision.geometry.matching import align_patches

    rng = np.random.default_rng(3)
    ref = cv2.GaussianBlur((rng.random((240, 320)) * 255).astype(np.uint8), (0, 0), 2.0)
    H = np.array([[0.95, 0.08, 12.0], [-0.05, 1.02, 7.0], [1e-4, -5e-5, 1.0]])
    img = np.clip(cv2.warpPerspective(ref, H, (320, 240), flags=cv2.INTER_CUBIC) * 1.3 + 10, 0, 255).astype(np.uint8)
    pts = rng.uniform([60, 60], [260, 180], (20, 2))
    ph = np.c_[pts, np.ones(len(pts))] @ H.T
    truth = ph[:, :2] / ph[:, 2:]
    H_off = np.array([[1, 0, 0.7], [0, 1, -0.4], [0, 0, 1.0]]) @ H
    xy, ok = align_patches(ref, img, H_off, pts, truth + 1.0)
    assert ok.all()
    assert np.abs(xy - truth).max() < 0.05
    # a patch that touches invalid pixels is left as matched
    mask = np.ones(img.shape, bool)
    mask[:, :160] = False
    xy2, ok2 = align_patches(ref, img, H_off, pts, truth + 1.0, mask=mask)
    assert not ok2[truth[:, 0] < 140].any() and np.allclose(xy2[~ok2], truth[~ok2] + 1.0)
    # and one whose template would sample invalid pixels of the reference view
    ref_mask = np.ones(ref.shape, bool)
    ref_mask[:120] = False
    _, ok3 = align_patches(ref, img, H_off, pts, truth + 1.0, ref_mask=ref_mask)
    assert not ok3[pts[:, 1] < 100].any() and ok3[pts[:, 1] > 140].all()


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


# --- overlays: the map projected back into the views ---------------------------------------------------------


def test_a_lifted_polygon_projected_back_lands_on_its_mask(rendered):
    """Lift the minimal rectangle of a true instrument mask onto the plane, project it back: the same
    pixels; and the true footprint rectangle of the simulator, projected, covers the rendered mask."""
    import json

    import cv2

    from surgvision.geometry.plane import Plane
    from surgvision.io.coco import decode_mask
    from surgvision.io.geojson import read_instruments
    from surgvision.mapping.locmap import lift_pixels, mask_rectangle
    from surgvision.mapping.overlays import project_polygon

    cap = rendered
    plane = Plane.horizontal(350.0)  # sim.scene.Rig.default()'s table
    coco = json.loads((cap.root / "gt_views_coco.json").read_text())
    view = cap.views[3]
    anns = [a for a in coco["annotations"] if a["image_id"] == view.id]
    mask = decode_mask(anns[0]["segmentation"]).astype(bool)
    rect = mask_rectangle(mask)
    pts, how = lift_pixels(rect, cap.camera, view.ee2base, cap.cam2ee, plane)
    assert (how == "plane").all()
    back = project_polygon(plane.to_2d(pts), plane, cap.camera, view.ee2base, cap.cam2ee)
    np.testing.assert_allclose(back, rect, atol=1e-6)
    # independent of the lifting: the simulator's own footprint rectangles (plane, mm) seen in the view
    classes, polys = read_instruments(cap.ground_truth["location_map"], cap.classes)
    for a in anns:
        m = decode_mask(a["segmentation"]).astype(bool)
        k = classes.index(a["category_id"] - 1)
        px = project_polygon(polys[k], plane, cap.camera, view.ee2base, cap.cam2ee)
        drawn = np.zeros(m.shape, np.uint8)
        cv2.fillPoly(drawn, [np.round(px).astype(np.int32)], 1)
        inside = (drawn.astype(bool) & m).sum() / m.sum()
        assert inside > 0.97, (a["category_id"], inside)


# --- the verb: a calibrated capture folder, and bad input as one line naming the field -------------------------


def _variant(rendered, tmp_path, views=None, edit=None):
    """A capture.json in its own folder that references the rendered capture's images."""
    import json

    d = json.loads(rendered.source.read_text())
    d["images_root"] = str(rendered.root)
    d["views"] = [{k: v[k] for k in ("id", "pose", "image")} for v in d["views"]][:views]
    d.pop("ground_truth", None)
    if edit:
        edit(d)
    folder = tmp_path / "variant"
    folder.mkdir()
    (folder / "capture.json").write_text(json.dumps(d))
    return folder


def test_selfcal_writes_a_capture_that_table_map_reads(rendered, tmp_path, capsys):
    import json

    from surgvision.cli import main

    src = _variant(rendered, tmp_path, views=8)
    out = tmp_path / "cal"
    assert main(["table", "selfcal", str(src), "--out", str(out), "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    cap = read_capture(out)
    D = invert(rendered.cam2ee) @ cap.cam2ee
    assert np.linalg.norm(D[:3, 3]) < 3.0 and abs(cap.table_plane.offset - 350.0) < 1.5
    assert [v.image.resolve() for v in cap.views] == [v.image.resolve() for v in rendered.views[:8]]  # referenced
    assert not (out / "rgb").exists()
    doc = json.loads((out / "capture.json").read_text())
    assert doc["selfcal"]["residual_px"] == s["residual_px"] and set(doc["selfcal"]["std"]) >= {
        "cam2ee_translation_mm", "cam2ee_rotation_deg", "plane_normal_deg", "plane_offset_mm"}


def _drop_hand_eye(d):
    d.pop("cam2ee", None)
    d.pop("ee2cam", None)


def _drop_calibration(d):
    _drop_hand_eye(d)
    d.pop("intrinsics")


def test_a_capture_whose_calibration_was_lost_is_calibrated(rendered, tmp_path, capsys):
    """The user story of the issue: a recorded capture without its hand-eye (and without intrinsics:
    then a guess is needed). ``table map`` refuses it; ``table selfcal`` calibrates it."""
    import json

    from surgvision.cli import main

    src = _variant(rendered, tmp_path, views=8, edit=_drop_hand_eye)
    assert main(["table", "map", str(src), "--out", str(tmp_path / "m")]) == 2
    assert "cam2ee" in capsys.readouterr().err
    assert main(["table", "selfcal", str(src), "--out", str(tmp_path / "cal"), "--json"]) == 0
    capsys.readouterr()
    D = invert(rendered.cam2ee) @ read_capture(tmp_path / "cal").cam2ee
    assert np.linalg.norm(D[:3, 3]) < 2.0 and np.degrees(rotation_angle(D[:3, :3])) < 0.3

    (tmp_path / "variant").rename(tmp_path / "with-intrinsics")
    src = _variant(rendered, tmp_path, views=8, edit=_drop_calibration)
    assert main(["table", "selfcal", str(src), "--out", str(tmp_path / "cal2")]) == 2
    assert "intrinsics" in capsys.readouterr().err
    c = rendered.camera
    guess = f"{1.03 * c.fx},{1.03 * c.fy},{c.cx},{c.cy}"
    assert main(["table", "selfcal", str(src), "--intrinsics-guess", guess, "--out", str(tmp_path / "cal2"),
                 "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert abs(s["intrinsics"]["fx"] - c.fx) < 0.01 * c.fx


def _same_pose(d):
    """Every view keeps its position but takes the home view's orientation: pure translations."""
    for v in d["views"]:
        v["pose"] = v["pose"][:3] + d["views"][0]["pose"][3:]


@pytest.mark.parametrize("views, edit, args, field", [
    (2, None, [], "views"),
    (6, _same_pose, [], "views[].pose"),
    (6, None, ["--intrinsics-guess=-614,614,317,249"], "--intrinsics-guess"),
    (6, None, ["--intrinsics-guess", "614,614,700,249"], "--intrinsics-guess"),
    (6, None, ["--intrinsics-guess", "614,614,317"], "--intrinsics-guess"),
])
def test_bad_input_is_one_line_naming_the_field(rendered, tmp_path, capsys, views, edit, args, field):
    from surgvision.cli import main

    src = _variant(rendered, tmp_path, views, edit)
    assert main(["table", "selfcal", str(src), "--out", str(tmp_path / "o"), *args]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and err.startswith("surgvision: error: ") and f"{field}:" in err, err
    assert not (tmp_path / "o" / "capture.json").exists()


def test_images_of_different_sizes_are_refused(rendered, tmp_path, capsys):
    import json
    import shutil

    import cv2

    from surgvision.cli import main

    def own_images(d):  # this capture holds copies of its images, one of them smaller
        d.pop("images_root")
        for v in d["views"]:
            (tmp_path / "variant" / "rgb").mkdir(parents=True, exist_ok=True)
            shutil.copy(rendered.root / v["image"], tmp_path / "variant" / v["image"])

    src = _variant(rendered, tmp_path, 6)
    d = json.loads((src / "capture.json").read_text())
    own_images(d)
    (src / "capture.json").write_text(json.dumps(d))
    cv2.imwrite(str(src / d["views"][2]["image"]), np.zeros((240, 320, 3), np.uint8))
    assert main(["table", "selfcal", str(src), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert "views[2].image" in err and "320x240" in err and err.count("\n") == 0, err


# --- the real A0 capture, end to end ----------------------------------------------------------------------------

A0 = dataset("rsn-mvvs-A0")
SINGLES = dataset("rsn-instruments-2022")


@pytest.mark.skipif(A0 is None or SINGLES is None,
                    reason="real data rsn-mvvs-A0 and rsn-instruments-2022 not found (set SURGVISION_DATA)")
def test_a0_selfcal_detect_map_overlays(tmp_path, capsys, real_detector):
    """A0 has no intrinsics and no hand-eye. Started 5 % off the public D435 focal length (614 px),
    the self-calibration must come back to it (an independent check of the estimate) with a small
    residual; the calibrated capture then goes through detect, map and overlays, with the detector
    trained on singles photos 1-8 (shared with the validation-image test)."""
    import json

    from surgvision.cli import main

    cal = tmp_path / "a0cal"
    assert main(["table", "selfcal", str(A0), "--intrinsics-guess", "583,583,317,249", "--out", str(cal),
                 "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["residual_px"] <= 2.0 and s["stats"]["tracks"] >= 200
    assert abs(s["intrinsics"]["fx"] - 614.0) < 0.02 * 614.0
    assert max(s["std"]["cam2ee_translation_mm"]) < 5.0
    _, model = real_detector
    assert main(["table", "detect", str(cal), "--model", str(model)]) == 0
    assert read_capture(cal).classes  # the model's classes, written by detect
    assert main(["table", "map", str(cal), "--out", str(tmp_path / "map"), "--overlays", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["instruments"] >= 14 and summary["cross_view_iou"] >= 0.6  # seed 0: 17 of 18 and 0.74
    geo = json.loads((tmp_path / "map" / "location_map.geojson").read_text())
    named = [f["properties"]["class"] for f in geo["features"] if f["properties"]["kind"] == "instrument"]
    assert len(named) == len(set(named))
    assert len(list((tmp_path / "map" / "overlays").glob("view_*.png"))) == 14
    # A0 has no depth: each view's scale comes from its principal ray on the self-calibrated table
    # plane (home view about 0.96 px/mm, so about x1.8 to the photos' 1.7)
    assert main(["table", "detect", str(cal), "--model", str(model), "--px-per-mm", "1.7"]) == 0
    factor = float(capsys.readouterr().out.split("views resampled x")[1].split()[0])
    assert 1.6 < factor < 2.1
    assert main(["table", "map", str(cal), "--out", str(tmp_path / "map17"), "--no-plot", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["instruments"] >= 14 and summary["cross_view_iou"] >= 0.6  # seed 0: 18 of 18 and 0.73
