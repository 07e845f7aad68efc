"""The synthetic tool video: seeded, annotated where the tool is drawn."""

import json

import numpy as np


def test_video_is_seeded_and_keypoints_lie_on_the_tool(tmp_path):
    import cv2

    from surgvision.pose.model import KEYPOINTS
    from surgvision.sim.video import simulate_video

    a = simulate_video(tmp_path / "a", 12, seed=3, tools=2, smoke_every=0)
    b = simulate_video(tmp_path / "b", 12, seed=3, tools=2, smoke_every=0)
    assert a.read_bytes() == b.read_bytes()
    assert (a.parent / "frame_000007.png").read_bytes() == (b.parent / "frame_000007.png").read_bytes()
    doc = json.loads(a.read_text())
    assert len(doc["images"]) == 12 and len(doc["annotations"]) == 24
    assert {x["track_id"] for x in doc["annotations"]} == {0, 1}
    bright, dark = [], []
    for ann in doc["annotations"]:
        img = cv2.imread(str(a.parent / doc["images"][ann["image_id"] - 1]["file_name"]))
        g = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY).astype(float)
        kp = np.array(ann["keypoints"]).reshape(-1, 3)
        H, W = g.shape
        for name in ("left_tip", "right_tip"):
            x, y = kp[KEYPOINTS.index(name), :2]
            if 2 <= x < W - 2 and 2 <= y < H - 2:
                # the jaw ends at the tip: the brightest pixel within 2 px is the metal, not tissue
                bright.append(g[int(y) - 2:int(y) + 3, int(x) - 2:int(x) + 3].max() > np.median(g) + 40)
        # the shaft starts at the centre: 15 px along the shaft direction is the dark shaft
        x, y = kp[KEYPOINTS.index("center"), :2] + 15 * np.array([np.cos(ann["shaft_angle"]),
                                                                     np.sin(ann["shaft_angle"])])
        if 0 <= x < W and 0 <= y < H:
            dark.append(g[int(y), int(x)] < np.median(g) - 20)
        bx, by = kp[KEYPOINTS.index("shaft_begin"), :2]
        assert min(bx, by, W - 1 - bx, H - 1 - by) < 1.0  # the shaft enters at the border
    assert np.mean(bright) > 0.9 and np.mean(dark) > 0.9


def test_cli_pose_simulate(tmp_path, capsys):
    from surgvision.cli import main

    assert main(["pose", "simulate", str(tmp_path / "v"), "--frames", "3", "--tools", "1"]) == 0
    assert len(list((tmp_path / "v").glob("frame_*.png"))) == 3
    assert "annotations.json" in capsys.readouterr().out
