import numpy as np
import pytest

from surgvision.pose.detect import detect
from surgvision.pose.model import KEYPOINTS
from surgvision.sim.tool import ANGLE, SBIN, render_tool
from surgvision.sim.tool import hand_built_model as build_model


def test_hand_built_model_finds_a_larger_tool_elsewhere():
    model = build_model()
    img, kp = render_tool((432, 576), (300, 280), ANGLE, 1.5, rng=np.random.default_rng(7))
    dets, timings = detect(model, img)
    best = dets[0]
    # the tool is 1.5x larger: the level at scale 2/3 (level 7 of 13 down to 0.5); at 1.25x the
    # HOG of these thick strokes was not distinctive enough to prefer the right level over level 0
    assert abs(best.scale - 2 / 3) < 0.04
    cell_px = SBIN / best.scale
    for name in ("center", "left_tip", "right_tip"):
        err = np.linalg.norm(best.keypoints[KEYPOINTS.index(name)] - kp[name])
        assert err < cell_px, (name, err)
    assert abs(np.angle(np.exp(1j * (best.angle - ANGLE)))) < np.radians(15)
    assert np.linalg.norm(best.shaft_begin - kp["shaft_begin"]) < cell_px
    assert set(timings) == {"features", "convolution", "pooling", "dp", "nms"}


def test_end_effector_only_baseline_runs():
    model = build_model()
    img, kp = render_tool((288, 384), (150, 170), ANGLE, 1.0, rng=np.random.default_rng(1))
    dets, _ = detect(model, img, mode="end_effector")
    best = dets[0]
    assert best.level == 0 and best.shaft_end is None
    assert np.linalg.norm(best.keypoints[KEYPOINTS.index("center")] - kp["center"]) < SBIN


def test_bad_input():
    from surgvision.errors import InputError

    model = build_model()
    with pytest.raises(InputError, match="alpha"):
        detect(model, np.zeros((100, 100, 4), np.uint8))
    assert detect(model, np.zeros((20, 20, 3), np.uint8))[0] == []  # smaller than any template
    with pytest.raises(InputError, match="mode"):
        detect(model, np.zeros((100, 100, 3), np.uint8), mode="fast")


def test_pose_detect_cli(tmp_path, capsys):
    import json

    import cv2

    from surgvision.cli import main

    build_model().save(tmp_path / "tool")
    frames = tmp_path / "frames"
    frames.mkdir()
    truth = {}
    for k, (c, s) in enumerate([((150, 170), 1.0), ((300, 280), 1.5)]):
        img, kp = render_tool((432, 576), c, ANGLE, s, rng=np.random.default_rng(k))
        cv2.imwrite(str(frames / f"{k:06d}.png"), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
        truth[k + 1] = kp
    (frames / "notes.txt").write_text("ignored")
    out = tmp_path / "res.json"
    assert main(["pose", "detect", str(tmp_path / "tool"), str(frames), "--out", str(out),
                 "--plot", str(tmp_path / "plots")]) == 0
    doc = json.loads(out.read_text())
    assert [im["file_name"] for im in doc["images"]] == ["000000.png", "000001.png"]
    for r in doc["results"]:
        kp = np.array(r["keypoints"]).reshape(-1, 3)
        centre = kp[KEYPOINTS.index("center")]
        assert centre[2] == 2
        assert np.linalg.norm(centre[:2] - truth[r["image_id"]]["center"]) < SBIN / r["scale"]
    assert len(list((tmp_path / "plots").glob("*.png"))) == 2
    # with a ground truth, its image ids are used and the file is a plain COCO results list
    gt = tmp_path / "gt.json"
    anns = []
    for image_id, k in ((7, 1), (9, 2)):
        kp = []
        for name in KEYPOINTS:
            kp += [*truth[k][name], 2] if name in truth[k] else [0, 0, 0]
        anns.append({"id": image_id, "image_id": image_id, "category_id": 1, "keypoints": kp, "shaft_angle": ANGLE})
    gt.write_text(json.dumps({"images": [{"id": 7, "file_name": "000000.png"}, {"id": 9, "file_name": "000001.png"}],
                              "annotations": anns, "categories": [{"id": 1, "name": "tool", "keypoints": list(KEYPOINTS)}]}))
    assert main(["pose", "detect", str(tmp_path / "tool"), str(frames), "--out", str(out), "--gt", str(gt)]) == 0
    assert sorted(r["image_id"] for r in json.loads(out.read_text())) == [7, 9]
    # and the evaluation of those results: both centres within 20 px, both shafts within K+ 2.0
    capsys.readouterr()
    assert main(["pose", "evaluate", "--gt", str(gt), "--pred", str(out), "--json", "--plot", str(tmp_path / "ev")]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["summary"]["center_kt20"] == 1.0 and doc["summary"]["tips_kbb0.2"] == 1.0
    assert (tmp_path / "ev" / "recall.png").is_file()
    # a corrupt frame: one-line error naming the file, exit 2
    (frames / "000002.png").write_bytes(b"not a png")
    assert main(["pose", "detect", str(tmp_path / "tool"), str(frames), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "000002.png" in err and "corrupt" in err and len(err.strip().splitlines()) == 1


def test_pose_detect_reads_video(tmp_path):
    import cv2

    from surgvision.pose.frames import iter_frames

    path = tmp_path / "clip.avi"
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 5, (64, 48))
    for k in range(3):
        w.write(np.full((48, 64, 3), 40 * k, np.uint8))
    w.release()
    names = [n for n, f in iter_frames([path])]
    assert names == ["clip.avi#0", "clip.avi#1", "clip.avi#2"]
    bad = tmp_path / "bad.mp4"
    bad.write_bytes(b"\x00" * 100)
    from surgvision.errors import InputError

    with pytest.raises(InputError, match="bad.mp4"):
        list(iter_frames([bad]))
