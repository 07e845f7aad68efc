"""Rendered tables: geometry against the camera model, handedness, ground truth, files and resume."""

import json

import numpy as np
import pytest

from surgvision.geometry.poses import matrix_from_xyzabc
from surgvision.geometry.viewpoints import PoseSampler
from surgvision.sim.cutouts import (
    Cutout,
    CutoutSet,
    crop_cutout,
    fill_depth_holes,
    procedural_cutouts,
    whole_photos,
)
from surgvision.sim.render import (
    _paste,
    compose_table,
    halo_alpha,
    plane_homography,
    register_photo,
    render_geometry,
    view_scene,
)
from surgvision.sim.scene import Rig

HOME = matrix_from_xyzabc(PoseSampler().home)
OBLIQUE = matrix_from_xyzabc(PoseSampler().home + np.r_[30.0, -20.0, 20.0, 0.25, 0.2, -0.15])


def _square_set(side_mm=60.0, ppm=2.0, marks=False):
    n = int(side_mm * ppm)
    rgb = np.full((n, n, 3), 230, np.uint8)
    if marks:  # red, green, blue dots at three corners: a handedness probe
        q = n // 6
        rgb[:2 * q, :2 * q] = (255, 0, 0)
        rgb[:2 * q, -2 * q:] = (0, 255, 0)
        rgb[-2 * q:, :2 * q] = (0, 0, 255)
    cut = Cutout(rgb, np.ones((n, n), bool), 1, ppm)
    cloth = np.full((100, 100, 3), 40, np.uint8)
    return CutoutSet(["sq"], [[cut]], [cloth], 1.0)


def test_plane_homography_agrees_with_projecting_3d_points():
    rig = Rig.default()
    uv = np.random.default_rng(0).uniform([-300, -300], [300, 300], (50, 2)) + rig.view_footprint(HOME).mean(0)
    for T in (HOME, OBLIQUE):
        H = plane_homography(rig, T)
        p = H @ np.c_[uv, np.ones(len(uv))].T
        px_h = (p[:2] / p[2]).T
        px, front = rig.project_table(T, uv)
        assert front.all()
        np.testing.assert_allclose(px_h, px, atol=1e-6)


@pytest.mark.parametrize("T", [HOME, OBLIQUE])
def test_rendered_square_lands_where_the_camera_projects_its_corners(T):
    import shapely

    rig = Rig.default()
    scene = compose_table(_square_set(), rig, HOME, np.random.default_rng(3), [1], margin_mm=220.0)
    _, lab = render_geometry(scene, rig, T)
    rect = scene.rectangles()[0]
    px, _ = rig.project_table(T, rect)
    mask = lab == 1
    ys, xs = np.nonzero(mask)
    # every projected corner is within 1.5 px of the rendered mask, and the areas agree to 3 %
    for c in px:
        assert np.min(np.hypot(xs - c[0], ys - c[1])) < 1.5
    area = shapely.Polygon(px).area
    assert abs(mask.sum() - area) / area < 0.03
    # the footprint rectangle is the 60 mm square itself
    sides = np.linalg.norm(np.diff(np.r_[rect, rect[:1]], axis=0), axis=1)
    np.testing.assert_allclose(sides, 60.0, atol=1.0)


def test_home_view_does_not_mirror_the_cut_out():
    rig = Rig.default()
    scene = compose_table(_square_set(marks=True), rig, HOME, np.random.default_rng(1), [1])
    rgb, _ = render_geometry(scene, rig, HOME)
    cen = []
    for ch in range(3):
        others = [c for c in range(3) if c != ch]
        ys, xs = np.nonzero((rgb[..., ch] > 200) & (rgb[..., others[0]] < 60) & (rgb[..., others[1]] < 60))
        assert len(xs) > 20
        cen.append([xs.mean(), ys.mean()])
    (r, g, b) = np.array(cen)
    # in the cut-out: red top-left, green top-right, blue bottom-left -> cross(g - r, b - r) > 0
    cross = (g - r)[0] * (b - r)[1] - (g - r)[1] * (b - r)[0]
    assert cross > 0


def test_instruments_do_not_overlap_and_stay_in_the_home_view():
    import shapely

    rig = Rig.default()
    scene = compose_table(procedural_cutouts(), rig, HOME, np.random.default_rng(5))
    assert sorted(scene.class_ids) == list(range(1, 19))
    polys = [shapely.Polygon(o) for o in scene.outlines]
    for i in range(len(polys)):
        for j in range(i + 1, len(polys)):
            assert polys[i].distance(polys[j]) > 3.9
    view = shapely.Polygon(rig.view_footprint(HOME))
    assert all(view.contains(p) for p in polys)
    _, lab = render_geometry(scene, rig, HOME)
    assert set(np.unique(lab)) == set(range(19))  # all 18 seen in the home view


def test_the_a0_geometry_keeps_its_gaps_and_shows_every_instrument_in_the_home_view():
    """Gaps drawn from 15-40 mm: no two outlines closer than 15 mm, and not all at the same gap;
    the A0 rig's home view, 640 mm above the table (its self-calibration), sees all 18."""
    import shapely

    rig = Rig.a0()
    scene = compose_table(procedural_cutouts(), rig, HOME, np.random.default_rng(5), gap_mm=(15.0, 40.0))
    polys = [shapely.Polygon(o) for o in scene.outlines]
    nearest = [min(p.distance(q) for q in polys if q is not p) for p in polys]
    assert min(nearest) > 14.9 and max(nearest) - min(nearest) > 5.0
    _, lab = render_geometry(scene, rig, HOME)
    assert set(np.unique(lab)) == set(range(19))
    cam = rig.cam2base(HOME)
    n = np.asarray(rig.plane.normal)
    assert n @ cam[:3, 3] - rig.plane.offset == pytest.approx(640.0, abs=2.0)


def test_photos_cut_by_their_frame_are_not_laid_on_the_table():
    """A photo whose mask reaches its frame shows part of an instrument: the renderer takes the
    whole ones, or all where there is none."""
    img = np.zeros((40, 60, 3), np.uint8)
    inside, edge = np.zeros((40, 60), bool), np.zeros((40, 60), bool)
    inside[10:30, 10:50] = True
    edge[10:30, 0:40] = True
    whole, cut = crop_cutout(img, inside, 1, 1.0), crop_cutout(img, edge, 1, 1.0)
    assert whole.whole and not cut.whole
    assert whole_photos([cut, whole]) == [whole]
    assert whole_photos([cut]) == [cut]


def test_a_halo_brings_the_photos_surroundings_but_not_into_the_labels():
    """Pasted with a halo, the instrument's labels are those of its mask alone, the pixels just
    outside it come from the photo (its shadow), and the cloth farther away is untouched."""
    mask = np.zeros((60, 80), bool)
    mask[25:35, 15:65] = True
    w = halo_alpha(mask, 4.0)
    assert (w[mask] == 1).all() and w[:5].max() == 0 and w[:15].max() < 0.01
    assert 0.2 < w[23, 40] < 1.0 and w[36, 40] > w[38, 40] > w[40, 40]  # falls off with distance
    photo = np.full((60, 80, 3), 200, np.uint8)
    photo[20:40, 10:70] = 60  # a dark shadow round the instrument
    photo[mask] = 250
    cut = Cutout(photo, mask, 1, 1.0, halo_px=4.0)
    bare = Cutout(photo, mask, 1, 1.0)
    out = {}
    for name, c in (("halo", cut), ("bare", bare)):
        tex, lab = np.full((100, 120, 3), 128, np.uint8), np.zeros((100, 120), np.uint8)
        _paste(tex, lab, c, 1, (60.0, 50.0), 0.0, 0.0, 100.0, 1.0)
        out[name] = tex, lab
    assert np.array_equal(out["halo"][1], out["bare"][1])
    ys, xs = np.nonzero(out["bare"][1])
    above = (ys.min() - 2, int(xs.mean()))
    assert out["halo"][0][above][0] < 110 < out["bare"][0][above][0] + 1  # the shadow came along
    assert (out["halo"][0][:5] == 128).all()


def test_cloth_depth_holes_are_filled_from_their_surroundings():
    """A smooth cloth with a row of black dots along its top edge, as in the published empty
    tables: the dots take the cloth's colour, every other pixel stays as it was."""
    yy, xx = np.mgrid[:60, :80]
    cloth = np.stack([100 + xx, 120 + yy // 2, 90 + 0 * xx], axis=-1).astype(np.uint8)
    holed = cloth.copy()
    holed[0:2, 5:75:6] = 0
    holed[30, 40] = 0
    out = fill_depth_holes(holed)
    assert out.max(axis=2).min() >= 25
    far = np.ones((60, 80), bool)
    far[0:4, :] = False
    far[28:33, 38:43] = False
    assert np.array_equal(out[far], holed[far])
    assert np.abs(out.astype(int) - cloth.astype(int))[~far].max() <= 12
    assert fill_depth_holes(cloth) is not None and np.array_equal(fill_depth_holes(cloth), cloth)


def test_too_many_instruments_is_a_clear_error():
    from surgvision.errors import InputError

    big = _square_set(side_mm=400.0, ppm=0.5)
    big.cutouts = [[big.cutouts[0][0]]] * 4
    big.names = ["a", "b", "c", "d"]
    with pytest.raises(InputError, match="instruments: could not lay"):
        compose_table(big, Rig.default(), HOME, np.random.default_rng(0), layouts=2, max_tries=50)


def test_render_capture_files_ground_truth_and_resume(tmp_path):
    from pycocotools.coco import COCO

    from surgvision.mapping.capture import read_capture
    from surgvision.sim.rendered_capture import render_dataset

    paths = render_dataset(tmp_path / "ds", 2, 3, seed=4, n_instruments=5, show_progress=False)
    cap = read_capture(paths[0])
    assert len(cap.views) == 3 and cap.predictions is None
    assert all(v.image.is_file() and v.depth.is_file() for v in cap.views)
    assert (paths[0] / "preview.png").stat().st_size > 0
    gt = COCO(str(paths[0] / "gt_views_coco.json"))
    home = [a for a in gt.dataset["annotations"] if a["image_id"] == 1]
    assert len(home) == 5
    sim = json.loads((paths[0] / "sim.json").read_text())
    assert len(sim["instruments"]) == 5
    # the depth is the table plane: lifting the home view's cloth pixels lands on the A0 rig's
    # table (the default geometry), 640 mm from the home view's camera
    cloud = cap.load_cloud(cap.home)
    from surgvision.geometry.poses import transform_points

    plane = Rig.a0().plane
    P = transform_points(cap.home.ee2base @ cap.cam2ee, cloud.reshape(-1, 3))
    P = P[np.isfinite(P).all(1)]
    assert np.median(P @ np.asarray(plane.normal) - plane.offset) == pytest.approx(0.0, abs=0.5)
    assert np.median(cloud.reshape(-1, 3)[:, 2][np.isfinite(cloud.reshape(-1, 3)[:, 2])]) == pytest.approx(640, abs=20)
    for a in home:
        assert gt.annToMask(a).sum() == a["area"]
    # resume: a finished capture is kept, an unfinished one redone identically
    first = (paths[0] / "rgb" / "view_2.png").read_bytes()
    mtime = (paths[1] / "capture.json").stat().st_mtime_ns
    (paths[0] / "capture.json").unlink()
    render_dataset(tmp_path / "ds", 2, 3, seed=4, n_instruments=5, show_progress=False)
    assert (paths[1] / "capture.json").stat().st_mtime_ns == mtime
    assert (paths[0] / "rgb" / "view_2.png").read_bytes() == first


def test_pixels_to_map_with_a_detector_trained_on_rendered_singles(tmp_path):
    """The whole chain on pixels: rendered singles -> classical detector -> rendered capture ->
    table detect -> mapping. The detector is weak (4 photos per class); the test asks that the
    chain runs, that predictions land on the instruments, and that the map finds most of them."""
    from surgvision.cli import main
    from surgvision.io.coco import decode_mask
    from surgvision.sim.rendered_capture import render_dataset, write_rendered_singles

    names = [f"inst_{k:02d}" for k in range(4)]
    full = procedural_cutouts()
    from dataclasses import replace

    cs = CutoutSet(names, [[replace(c, class_id=k + 1) for c in full.cutouts[5 + k]] for k in range(4)],
                   full.cloths, full.cloth_px_per_mm)
    write_rendered_singles(tmp_path / "singles", cs, views=4, backgrounds=2, seed=0)
    assert main(["table", "train", "--data", str(tmp_path / "singles"), "--out", str(tmp_path / "m")]) == 0
    # the compact geometry: the rendered singles were shot with its rig, at its scale
    render_dataset(tmp_path / "caps", 1, 4, seed=2, singles=cs, show_progress=False, geometry="compact")
    assert main(["table", "detect", str(tmp_path / "caps"), "--model", str(tmp_path / "m")]) == 0
    cap = tmp_path / "caps" / "arr_00"
    preds = json.loads((cap / "predictions.json").read_text())
    gt = json.loads((cap / "gt_views_coco.json").read_text())
    home_gt = [decode_mask(a["segmentation"]) for a in gt["annotations"] if a["image_id"] == 1]
    home_pred = [decode_mask(p["segmentation"]) for p in preds if p["image_id"] == 1]
    hits = sum(max(((g & p).sum() / (g | p).sum() for p in home_pred), default=0) >= 0.5 for g in home_gt)
    assert hits >= 3
    # a second run is skipped: same model, predictions already named in capture.json
    mtime = (cap / "predictions.json").stat().st_mtime_ns
    assert main(["table", "detect", str(cap), "--model", str(tmp_path / "m")]) == 0
    assert (cap / "predictions.json").stat().st_mtime_ns == mtime
    assert main(["table", "evaluate", str(tmp_path / "caps"), "--out", str(tmp_path / "ev")]) == 0


def _turned_over(cut):
    """The same instrument photographed turned by 90 degrees and turned over (a rigid change of its mask)."""
    from dataclasses import replace

    return replace(cut, rgb=np.ascontiguousarray(np.rot90(cut.rgb)[:, ::-1]),
                   mask=np.ascontiguousarray(np.rot90(cut.mask)[:, ::-1]))


def test_another_photo_is_registered_onto_the_instruments_footprint():
    cs = procedural_cutouts()
    scene = compose_table(cs, Rig.default(), HOME, np.random.default_rng(5), [3, 7, 12])
    for i, k in enumerate(scene.class_ids):
        other = _turned_over(cs.cutouts[k - 1][1])
        cut, centre, angle, iou = register_photo(other, scene.outlines[i])
        assert iou > 0.92 and cut.source.endswith("(mirrored)")  # turned over: the mirror image fits
        tex, lab = scene.cloth.copy(), np.zeros_like(scene.labels)
        _paste(tex, lab, cut, 1, centre, angle, scene.u0, scene.v1, scene.px_per_mm)
        # independent of the registration: the pasted photo covers the pixels the scene's label image gives
        a, b = lab == 1, scene.labels == i + 1
        assert (a & b).sum() / (a | b).sum() > 0.92  # thin instruments at 1 px/mm: a 0.3 px shift costs 0.05


def test_each_view_draws_its_instruments_from_their_photos_on_the_same_footprints():
    cs = procedural_cutouts()
    cs.cutouts = [[c, _turned_over(c2)] for c, c2 in ((v[0], v[1]) for v in cs.cutouts)]
    scene = compose_table(cs, Rig.default(), HOME, np.random.default_rng(2))
    seen = view_scene(scene, cs, np.random.default_rng(0))
    assert seen.outlines is scene.outlines and seen.class_ids == scene.class_ids
    changed = 0
    for i in range(len(scene.class_ids)):
        a, b = seen.labels == i + 1, scene.labels == i + 1
        assert (a & b).sum() / (a | b).sum() > 0.9
        changed += np.abs(seen.texture[b].astype(int) - scene.texture[b]).mean() > 1.0
    assert 0 < changed < len(scene.class_ids)  # some instruments drew their other photo, some the same one


def test_rendered_views_differ_in_photos_but_not_in_ground_truth(tmp_path, capsys):
    from surgvision.cli import main

    for name, extra in (("per_view", []), ("same", ["--same-photo"])):
        assert main(["table", "simulate", str(tmp_path / name), "--render", "--arrangements", "1",
                     "--views", "2", "--instruments", "4", "--seed", "3", *extra]) == 0
    a, b = tmp_path / "per_view" / "arr_00", tmp_path / "same" / "arr_00"
    assert (a / "ground_truth.geojson").read_bytes() == (b / "ground_truth.geojson").read_bytes()
    assert json.loads((a / "sim.json").read_text())["photo_per_view"] is True
    assert json.loads((b / "sim.json").read_text())["photo_per_view"] is False
    assert main(["table", "simulate", str(tmp_path / "x"), "--same-photo"]) == 2
    assert "--same-photo" in capsys.readouterr().err
