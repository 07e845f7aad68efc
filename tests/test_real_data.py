"""Tests on the MVVS authors' A0 capture (skipped where ../shared/data is absent)."""

import numpy as np
import pytest

from surgvision.data import dataset
from surgvision.errors import InputError
from surgvision.mapping.capture import read_a0

A0 = dataset("rsn-mvvs-A0")
pytestmark = pytest.mark.skipif(A0 is None, reason="real data rsn-mvvs-A0 not found (set SURGVISION_DATA)")

CONFIG = {"intrinsics": {"fx": 614.0, "fy": 614.0, "cx": 317.0, "cy": 249.0, "width": 640, "height": 480},
          "cam2ee": np.eye(4).tolist(), "table_plane": {"normal": [0, 0, 1], "offset": 0.0}}


def test_missing_pieces_are_named():
    with pytest.raises(InputError) as e:
        read_a0(A0, {})
    msg = str(e.value)
    assert "intrinsics" in msg and "hand-eye" in msg and "table plane" in msg


def test_reads_views_and_poses():
    cap = read_a0(A0, CONFIG)
    assert cap.view_ids == [2, 3, 4, 5, 8, 9, 13, 14, 16, 17, 18, 23, 24, 27]
    raw = np.loadtxt(A0 / "pose" / "pose.txt").reshape(-1, 6)
    for v in cap.views:
        np.testing.assert_allclose(v.pose, raw[v.id])
        R = v.ee2base[:3, :3]
        # every view looks down at the table: the tool z axis is within 35 degrees of -z
        assert R[2, 2] < -np.cos(np.radians(35))


def test_real_poses_respect_eq3_bounds():
    from surgvision.geometry.poses import wrap_angle

    p = np.load(A0 / "pose" / "pose.npy")
    d = p - [500, 0, 650, -np.pi, 0, np.pi]
    d[:, 3:] = wrap_angle(d[:, 3:])
    bounds = np.array([100, 300, 200, 2 * np.pi / 8, np.pi / 8, np.pi / 8])
    assert np.all(np.abs(d) <= bounds + 1e-9)


def test_the_a0_sampler_spreads_poses_as_the_published_ones():
    """PoseSampler.like_a0 draws each coordinate with the standard deviation of the 28 published
    poses about the home pose (within 15 % on 20,000 draws), inside Eq. 3's bounds; Eq. 3 as
    printed spreads Y and A more than twice as far as those poses."""
    from surgvision.geometry.poses import wrap_angle
    from surgvision.geometry.viewpoints import PoseSampler

    def spread(p):
        d = p - [500, 0, 650, -np.pi, 0, np.pi]
        d[:, 3:] = wrap_angle(d[:, 3:])
        return d.std(axis=0)

    real = spread(np.load(A0 / "pose" / "pose.npy"))
    rng = np.random.default_rng(0)
    like = PoseSampler.like_a0().sample(20000, rng)
    np.testing.assert_allclose(spread(like), real, rtol=0.15)
    printed = spread(PoseSampler().sample(20000, rng))
    assert printed[1] > 2 * real[1] and printed[3] > 2 * real[3]
    bounds = np.array([100, 300, 200, 2 * np.pi / 8, np.pi / 8, np.pi / 8])
    assert np.all(np.abs(spread(like) * np.sqrt(3)) <= bounds)


def test_invalid_depth_fraction_of_bg_images():
    import cv2

    fr = []
    for f in sorted((A0 / "bg").glob("BG_view_*.png")):
        im = cv2.imread(str(f))
        fr.append(np.all(im == 0, axis=2).mean())
    assert 0.005 < np.median(fr) < 0.07


def test_cli_maps_a0_with_plane_fallback(tmp_path, capsys):
    import json

    from surgvision.cli import main
    from surgvision.io.coco import encode_mask

    views = [2, 3, 4, 5, 8, 9, 13, 14, 16, 17, 18, 23, 24, 27]
    m = np.zeros((480, 640), np.uint8)
    m[200:230, 250:420] = 1  # one instrument-sized mask in the middle of every view
    preds = [{"image_id": k, "category_id": 4, "segmentation": encode_mask(m), "score": 0.9} for k in views]
    (tmp_path / "preds.json").write_text(json.dumps(preds))
    cfg = tmp_path / "he.json"
    cfg.write_text(json.dumps({"cam2ee": CONFIG["cam2ee"]}))
    args = ["table", "map", str(A0), "--out", str(tmp_path / "out"), "--no-plot",
            "--intrinsics", json.dumps(CONFIG["intrinsics"]), "--hand-eye", str(cfg),
            "--plane", json.dumps(CONFIG["table_plane"])]
    rc = main(args)
    err = capsys.readouterr().err
    assert rc == 2 and "no predictions" in err and len(err.strip().splitlines()) == 1
    assert main(args + ["--predictions", str(tmp_path / "preds.json")]) == 0
    geo = json.loads((tmp_path / "out" / "location_map.geojson").read_text())
    # a second reading of the geometry (scipy poses, rays cast by hand, shapely IoU): the same mask
    # lands on the table plane where each real pose puts it; polygons with IoU > 0.3 form candidates
    sizes = sorted(_candidate_sizes(views, [(249.5, 199.5), (419.5, 199.5), (419.5, 229.5), (249.5, 229.5)]))
    assert sizes[-1] > sizes[-2]  # one candidate has the most votes, so it alone takes the class
    feats = [f["properties"] for f in geo["features"]]
    assert sorted(f["n_polygons"] for f in feats) == sizes
    won = [f for f in feats if f["kind"] == "instrument"]
    assert len(won) == 1 and won[0]["class"] == "C03" and won[0]["votes"] == {"C03": sizes[-1]}
    assert all(f["kind"] == "unassigned" and f["status"] == "unassigned" for f in feats if f not in won)
    views_json = json.loads((tmp_path / "out" / "views.json").read_text())
    assert [v["view"] for v in views_json] == views


def _candidate_sizes(views, corners, match_iou=0.3):
    """Polygons per candidate when the pixel quadrilateral ``corners`` is seen in every view of A0
    with CONFIG (cam2ee = identity, plane z = 0), computed without the library's lifting or voting."""
    import shapely
    from scipy.spatial.transform import Rotation

    poses = np.load(A0 / "pose" / "pose.npy")
    K = CONFIG["intrinsics"]
    polys = []
    for k in views:
        R, t = Rotation.from_euler("ZYX", poses[k, 3:]).as_matrix(), poses[k, :3]
        rays = [R @ [(u - K["cx"]) / K["fx"], (v - K["cy"]) / K["fy"], 1.0] for u, v in corners]
        polys.append(shapely.Polygon([(t - t[2] / d[2] * d)[:2] for d in rays]))
    parent = list(range(len(polys)))

    def root(i):
        while parent[i] != i:
            i = parent[i]
        return i

    for i in range(len(polys)):
        for j in range(i + 1, len(polys)):
            if polys[i].intersection(polys[j]).area / polys[i].union(polys[j]).area > match_iou:
                parent[root(i)] = root(j)
    roots = [root(i) for i in range(len(polys))]
    return [roots.count(r) for r in set(roots)]


LAPA = dataset("lapa-sznitman-2012")


@pytest.mark.skipif(LAPA is None, reason="real data lapa-sznitman-2012 not found (set SURGVISION_DATA)")
def test_lapa_conversion_against_points_checked_by_eye(tmp_path):
    import json

    from surgvision.cli import main
    from surgvision.pose.model import KEYPOINTS

    out = tmp_path / "test.json"
    assert main(["pose", "convert", "lapa", str(LAPA / "test.xml"), "--images", str(LAPA / "test"),
                 "--out", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert len(doc["images"]) == 300  # 307 <frame>s: 7 frames are annotated twice, the first is kept
    # tool centres drawn on frames 1575 and 1723 and checked by eye (jaw-shaft joints, 2026-12-12):
    # frame 1575: (268, 208) lower-right tool, (174, 123) upper tool; frame 1723: (267, 235), (191, 109)
    seen = {(a["image_id"], tuple(np.array(a["keypoints"]).reshape(-1, 3)[KEYPOINTS.index("center"), :2]))
            for a in doc["annotations"]}
    for item in [(1575, (268.0, 208.0)), (1575, (174.0, 123.0)), (1723, (267.0, 235.0)), (1723, (191.0, 109.0))]:
        assert item in seen
    a = next(a for a in doc["annotations"] if a["image_id"] == 1575 and a["keypoints"][3] == 268.0)
    kp = np.array(a["keypoints"]).reshape(-1, 3)
    begin = kp[KEYPOINTS.index("shaft_begin")]
    # the lower-right tool's shaft runs up and right (angle 5.85 rad): it leaves at the right edge
    # of the field of view, inside the black frame border
    im = next(i for i in doc["images"] if i["id"] == 1575)
    assert begin[2] == 1 and a["shaft_begin_derived"]
    assert begin[0] == pytest.approx(im["fov"][2], abs=1) and 100 < begin[1] < 208
    assert 0 < im["fov"][0] < 20 and im["width"] - 20 < im["fov"][2] < im["width"]


@pytest.mark.skipif(LAPA is None, reason="real data lapa-sznitman-2012 not found (set SURGVISION_DATA)")
def test_learning_on_real_lapa_frames_finds_tools_in_later_frames(tmp_path):
    """A small model learned from 60 real frames (no augmentation, one mining round) finds a tool
    centre within 20 px in most of 20 later, unseen frames."""
    import json

    from surgvision.bench.train import split
    from surgvision.io.images import read_rgb
    from surgvision.pose.detect import detect
    from surgvision.pose.lapa import lapa_to_coco
    from surgvision.pose.model import KEYPOINTS, load_model
    from surgvision.pose.train import TrainConfig, train

    doc = lapa_to_coco(LAPA / "train.xml", LAPA / "train")
    tr, rest = split(doc, 60)
    va, _ = split(rest, 20)
    (tmp_path / "tr.json").write_text(json.dumps(tr))
    train(tmp_path / "tr.json", LAPA / "train", tmp_path / "m",
          config=TrainConfig(mining_rounds=1, random_negatives=1000), show_progress=False, plots=False)
    m = load_model(tmp_path / "m")
    ci = KEYPOINTS.index("center")
    hits = []
    for im in va["images"]:
        dets, _ = detect(m, read_rgb(LAPA / "train" / im["file_name"]), overlap=0.2)
        gts = [np.array(a["keypoints"]).reshape(-1, 3)[ci, :2] for a in va["annotations"] if a["image_id"] == im["id"]]
        hits.append(bool(dets) and min(np.hypot(*(dets[0].keypoints[ci] - g)) for g in gts) < 20)
    assert np.mean(hits) >= 0.6, hits
