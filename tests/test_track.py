"""Tracking by detection (issue 20): the window search, the tracker, ``pose track`` and its inputs."""

import numpy as np
import pytest

from surgvision.errors import InputError
from surgvision.pose.detect import Window, detect
from surgvision.sim.tool import ANGLE, hand_built_model, render_tool


def _same(a, b):
    return (a.score == b.score and a.level == b.level and a.component == b.component and a.angle == b.angle
            and np.array_equal(a.keypoints, b.keypoints, equal_nan=True) and np.array_equal(a.box, b.box))


def test_a_window_search_finds_the_full_frame_detection_inside_the_window():
    model = hand_built_model()
    img, kp = render_tool((288, 384), (180, 160), ANGLE, 1.2, rng=np.random.default_rng(3))
    full, _ = detect(model, img)
    best = full[0]
    c = best.keypoints[1]
    # a window around it at the levels next to its own, the shaft types and orientations near its
    # own: the same detection, bit for bit (the same scoring, on part of the search space)
    allowed = np.zeros(len(model.shafts), bool)
    allowed[best.shaft_type] = True
    levels = tuple(k for k in (best.level - 1, best.level, best.level + 1) if 0 <= k < model.n_levels)
    w = Window((c[0] - 25, c[1] - 25, c[0] + 25, c[1] + 25), levels,
               allowed, (best.angle, np.radians(20)))
    win, _ = detect(model, img, window=w)
    assert _same(win[0], best)
    # a window elsewhere does not find it: its best lies inside the window, and scores lower
    far = Window((20, 200, 60, 240), (best.level,))
    other, _ = detect(model, img, window=far)
    assert all(d.score < best.score for d in other)
    assert all(20 - 8 <= d.keypoints[1][0] <= 60 + 8 and 200 - 8 <= d.keypoints[1][1] <= 240 + 8 for d in other)


def _frames(path, n=None, hidden=(), shape=(288, 384), scale=1.0):
    """Frames of one tool (the hand-built model's orientation) on one tissue, its centre moving
    along ``path`` (pixels per frame); the tool is not drawn in ``hidden`` frames."""
    imgs, truth = [], []
    bg, _ = render_tool(shape, (-500, -500), ANGLE, scale, rng=np.random.default_rng(0))  # tool off-frame
    for k, c in enumerate(path):
        if k in hidden:
            imgs.append(bg)
            truth.append(None)
            continue
        img, kp = render_tool(shape, c, ANGLE, scale, rng=np.random.default_rng(0))
        imgs.append(img)
        truth.append(np.asarray(kp["center"]))
    return imgs, truth


def test_a_tracked_tool_stays_within_the_kt_threshold_through_a_fast_motion():
    from surgvision.pose.track import TrackConfig, Tracker

    # 14 px per frame to the right, then as fast back: the prediction overshoots by 28 px at the turn
    xs = [110 + 14 * k for k in range(10)] + [110 + 14 * (9 - k) for k in range(1, 10)]
    imgs, truth = _frames([(x, 170 - 0.3 * (x - 110)) for x in xs])
    model = hand_built_model()
    tracker = Tracker(model, TrackConfig(full_every=100, max_tracks=1))  # window searches after frame 0
    errs, ids = [], set()
    for img, c in zip(imgs, truth):
        [tool] = tracker.step(img)
        ids.add(tool.track_id)
        errs.append(np.linalg.norm(tool.detection.keypoints[1] - c))
    assert max(errs) < 20, np.round(errs, 1)  # KT@20 in every frame, smoothed keypoints included
    # window searches in every frame after the first; a full-frame search only where a score dropped
    # (at the turns), besides the first frame's
    st = tracker.stats
    assert ids == {1} and st["window"] == len(imgs) - 1 and st["full"] == 1 + st["triggered"] <= 5, st
    # the smoothing does not lag behind: the mean error is that of the raw detections' cell accuracy
    assert np.mean(errs) < 8


def test_track_ids_survive_a_short_occlusion():
    from surgvision.pose.track import TrackConfig, Tracker

    path = [(150 + 3 * k, 170) for k in range(20)]
    imgs, truth = _frames(path, hidden=range(8, 12))
    model = hand_built_model()
    # a threshold between the tool's score and the best the empty tissue gives, measured here
    tool_score = detect(model, imgs[0])[0][0].score
    empty = detect(model, imgs[8])[0]
    floor = empty[0].score if empty else tool_score - 2
    assert floor < tool_score
    tracker = Tracker(model, TrackConfig(full_every=3, max_tracks=1, threshold=(floor + tool_score) / 2))
    seen = [[t.track_id for t in tracker.step(img)] for img in imgs]
    assert all(s == [1] for s in seen[:8]), seen
    assert all(s == [] for s in seen[8:12]), seen   # hidden: nothing reported ...
    assert all(s == [1] for s in seen[13:]), seen   # ... and found again under its own id
    assert tracker.stats["births"] == 1 and tracker.stats["refound"] == 1


def _write(folder, imgs):
    import cv2

    folder.mkdir(parents=True, exist_ok=True)
    for k, img in enumerate(imgs):
        cv2.imwrite(str(folder / f"{k:06d}.png"), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))


def test_pose_track_cli_writes_track_ids_and_an_overlay_video(tmp_path, capsys):
    import json

    import cv2

    from surgvision.cli import main

    hand_built_model().save(tmp_path / "tool")
    imgs, truth = _frames([(140 + 4 * k, 170) for k in range(12)])
    _write(tmp_path / "frames", imgs)
    out, video = tmp_path / "res.json", tmp_path / "overlay.mp4"
    assert main(["pose", "track", str(tmp_path / "tool"), str(tmp_path / "frames"), "--out", str(out),
                 "--overlay", str(video), "--top", "1", "--full-every", "4"]) == 0
    assert "12 frames" in capsys.readouterr().out
    doc = json.loads(out.read_text())
    assert len(doc["images"]) == 12 and doc["failures"] == []
    assert {r["track_id"] for r in doc["results"]} == {1}
    for r in doc["results"]:
        c = np.array(r["keypoints"]).reshape(-1, 3)[1, :2]
        assert np.linalg.norm(c - truth[r["image_id"] - 1]) < 20
    cap = cv2.VideoCapture(str(video))
    n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    ok, first = cap.read()
    cap.release()
    assert ok and n == 12 and first.shape == (288, 384, 3)
    # the same frames as a video file: one input, frames named VIDEO#k
    video_in = tmp_path / "in.avi"
    w = cv2.VideoWriter(str(video_in), cv2.VideoWriter_fourcc(*"MJPG"), 25, (384, 288))
    for img in imgs:
        w.write(cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
    w.release()
    assert main(["pose", "track", str(tmp_path / "tool"), str(video_in), "--out", str(tmp_path / "v.json"),
                 "--top", "1"]) == 0
    names = [im["file_name"] for im in json.loads((tmp_path / "v.json").read_text())["images"]]
    assert names == [f"in.avi#{k}" for k in range(12)]


def test_pose_track_bad_input(tmp_path, capsys):
    import json

    import cv2

    from surgvision.cli import main

    hand_built_model().save(tmp_path / "tool")
    imgs, _ = _frames([(140 + 4 * k, 170) for k in range(8)])
    # a corrupt frame in the middle: skipped, listed at the end (exit 2), the others tracked
    _write(tmp_path / "a", imgs)
    (tmp_path / "a" / "000004.png").write_bytes(b"\x89PNG not really")
    out = tmp_path / "a.json"
    assert main(["pose", "track", str(tmp_path / "tool"), str(tmp_path / "a"), "--out", str(out), "--top", "1"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "000004.png" in err and "1 frame(s) skipped" in err
    doc = json.loads(out.read_text())
    assert [im["file_name"] for im in doc["images"]] == [f"{k:06d}.png" for k in range(8) if k != 4]
    assert len(doc["failures"]) == 1
    # a frame of another size: one line naming it, the frames before kept
    _write(tmp_path / "b", imgs[:3] + [cv2.resize(imgs[3], (200, 150))] + imgs[4:])
    out = tmp_path / "b.json"
    assert main(["pose", "track", str(tmp_path / "tool"), str(tmp_path / "b"), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "000003.png" in err and "shape" in err and "3 frame(s) before" in err
    assert len(json.loads(out.read_text())["images"]) == 3
    # sources that cannot be opened
    bad_video = tmp_path / "broken.mp4"
    bad_video.write_bytes(b"not a video")
    for source, what in ((str(tmp_path / "missing"), "no such file"), (str(bad_video), "video"),
                         ("97", "camera")):
        assert main(["pose", "track", str(tmp_path / "tool"), source, "--out", str(tmp_path / "c.json")]) == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith("surgvision: error:") and err.count("\n") == 0 and what in err, err
    # settings the library refuses are named by their flag
    assert main(["pose", "track", str(tmp_path / "tool"), str(tmp_path / "a"), "--out", str(out),
                 "--overlap", "1.5"]) == 2
    assert "--overlap" in capsys.readouterr().err


def test_an_interrupted_track_run_keeps_what_it_finished(tmp_path, monkeypatch):
    import json

    from surgvision.pose import track as track_mod
    from surgvision.pose.trackjob import track_job

    imgs, _ = _frames([(140 + 4 * k, 170) for k in range(8)])
    _write(tmp_path / "f", imgs)
    calls = {"n": 0}
    real = track_mod.Tracker.step

    def step(self, frame):
        calls["n"] += 1
        if calls["n"] == 6:
            raise KeyboardInterrupt
        return real(self, frame)

    monkeypatch.setattr(track_mod.Tracker, "step", step)
    out = tmp_path / "r.json"
    with pytest.raises(KeyboardInterrupt):
        track_job(hand_built_model(), [tmp_path / "f"], out, overlay_path=tmp_path / "o.mp4", show_progress=False)
    doc = json.loads(out.read_text())
    assert len(doc["images"]) == 5 and (tmp_path / "o.mp4").is_file()


def test_identity_switches_by_hand(tmp_path):
    import json

    from surgvision.pose.evaluate import identity_switches

    def kp(x, y):
        return [0, 0, 0, x, y, 2, 0, 0, 0, 0, 0, 0, 0, 0, 0]

    # two annotated tools crossing over four frames; the tracker swaps its ids at frame 3
    gt = {"images": [{"id": k, "file_name": f"{k}.png"} for k in range(1, 5)],
          "annotations": [], "categories": [{"id": 1, "keypoints": ["shaft_begin", "center", "left_tip",
                                                                    "right_tip", "head"]}]}
    res = []
    for k, (a, b) in enumerate([(100, 200), (140, 160), (160, 140), (200, 100)], start=1):
        gt["annotations"] += [{"image_id": k, "keypoints": kp(a, 50), "track_id": 0},
                              {"image_id": k, "keypoints": kp(b, 52), "track_id": 1}]
        ids = (7, 8) if k < 3 else (8, 7)
        res += [{"image_id": k, "keypoints": kp(a + 2, 50), "score": 1.0, "track_id": ids[0]},
                {"image_id": k, "keypoints": kp(b - 2, 52), "score": 1.0, "track_id": ids[1]}]
    (tmp_path / "gt.json").write_text(json.dumps(gt))
    (tmp_path / "res.json").write_text(json.dumps(res))
    r = identity_switches(tmp_path / "gt.json", tmp_path / "res.json")
    assert r["switches"] == 2 and r["matched"] == 8 and r["by_track"] == {"0": 1, "1": 1}
    (tmp_path / "res.json").write_text(json.dumps([dict(x, track_id=None) for x in res]))
    with pytest.raises(InputError, match="track_id"):
        identity_switches(tmp_path / "gt.json", tmp_path / "res.json")


def test_identity_switches_keep_a_valid_correspondence_through_an_overlap(tmp_path):
    import json

    from surgvision.pose.evaluate import identity_switches

    def kp(x, y):
        return [0, 0, 0, x, y, 2, 0, 0, 0, 0, 0, 0, 0, 0, 0]

    # tools 0 and 1 pass through each other; in frames 2-4 one result is found, 1-3 px from both. By
    # CLEAR MOT step 1, result 7, tool 0's, stays tool 0's while within 20 px even where it is nearer
    # tool 1 (frame 3): no switch. Hungarian matching alone would give it to tool 1 in frame 3 and
    # count a switch there and one back in frame 5. In the second video result 7 really goes on with
    # tool 1 after the overlap and 8 with tool 0: both tools switch once (frame 5)
    where = {1: (100, 140), 2: (118, 121), 3: (120, 119), 4: (121, 118), 5: (140, 100)}
    one = {1: [(7, 100), (8, 140)], 2: [(7, 119)], 3: [(7, 119)], 4: [(7, 120)], 5: [(7, 140), (8, 100)]}
    swapped = {**one, 5: [(7, 100), (8, 140)]}
    gt = {"images": [{"id": k, "file_name": f"{k}.png"} for k in where], "annotations": [],
          "categories": [{"id": 1, "keypoints": ["shaft_begin", "center", "left_tip", "right_tip", "head"]}]}
    for k, xs in where.items():
        gt["annotations"] += [{"image_id": k, "keypoints": kp(x, 50), "track_id": t} for t, x in enumerate(xs)]
    (tmp_path / "gt.json").write_text(json.dumps(gt))
    for results, expected in ((one, {"0": 0, "1": 0}), (swapped, {"0": 1, "1": 1})):
        res = [{"image_id": k, "keypoints": kp(x, 50), "score": 1.0, "track_id": i}
               for k, rs in results.items() for i, x in rs]
        (tmp_path / "res.json").write_text(json.dumps(res))
        r = identity_switches(tmp_path / "gt.json", tmp_path / "res.json")
        assert r["by_track"] == expected and r["matched"] == 7, r


def test_the_tracker_s_features_are_the_full_level_s_where_its_windows_read():
    from surgvision.features.pyramid import feature_pyramid
    from surgvision.pose.detect import search_region
    from surgvision.pose.track import window_pyramid

    model = hand_built_model()
    img, _ = render_tool((288, 384), (180, 160), ANGLE, 1.0, rng=np.random.default_rng(3))
    full = feature_pyramid(img, model.sbin, model.n_levels, pad=tuple(model.pad))
    best = detect(model, img)[0][0]
    c = best.keypoints[1]
    w = Window((c[0] - 20, c[1] - 20, c[0] + 20, c[1] + 20), (0, 1, 3), None, (best.angle, np.radians(15)))
    pyr = window_pyramid(model, img, [w])
    for k in (0, 1, 3):
        y0, y1, x0, x1 = search_region(model, img.shape, w, k)
        assert 0 < (y1 - y0) * (x1 - x0) < full.levels[k].shape[0] * full.levels[k].shape[1]
        # equal up to float32 rounding (FHOG sums the bands of a crop in another order)
        np.testing.assert_allclose(pyr.levels[k][y0:y1, x0:x1], full.levels[k][y0:y1, x0:x1], atol=1e-6)
    assert pyr.levels[2] is None
    win, _ = detect(model, img, pyramid=pyr, window=w)
    assert (win[0].level, win[0].component, win[0].shaft_type) == (best.level, best.component, best.shaft_type)
    np.testing.assert_allclose(win[0].keypoints, best.keypoints)
    assert abs(win[0].score - best.score) < 1e-5 and abs(win[0].angle - best.angle) < 1e-9


def test_the_refined_shaft_orientation_is_nearer_the_rendered_one_than_the_pooled():
    # renders at orientations up to 9 degrees off the model's one shaft type: six good sub-parts
    # (partNbest 6/3) fix the entry point loosely, the shaft's edges in the image fix it better
    model = hand_built_model()

    def err(d, a):
        return np.degrees(abs((d.angle - a + np.pi) % (2 * np.pi) - np.pi))

    pooled, refined = [], []
    for da in (-8, -4, 0, 3, 6, 9):
        for c in ((170, 190), (120, 200)):
            a = ANGLE + np.radians(da)
            img, _ = render_tool((288, 384), c, a, 1.0, rng=np.random.default_rng(5))
            p = detect(model, img)[0][0]
            r = detect(model, img, refine_deg=12)[0][0]
            # the refinement moves the orientation and the entry point only
            assert np.array_equal(p.keypoints[1], r.keypoints[1]) and p.score == r.score
            u = np.array([np.cos(r.angle), np.sin(r.angle)])
            np.testing.assert_allclose(r.shaft_begin, r.shaft_end + u * np.linalg.norm(r.shaft_begin - r.shaft_end),
                                       atol=1e-6)
            pooled.append(err(p, a))
            refined.append(err(r, a))
    assert np.mean(refined) < 2.0 < np.mean(pooled), (np.round(pooled, 1), np.round(refined, 1))
    assert max(refined) < 1.5


def test_the_shaft_axis_of_a_band_is_that_of_a_drawn_bar_and_keeps_the_pooled_one_when_far():
    import cv2

    from surgvision.pose.shaft import shaft_orientation

    rng = np.random.default_rng(4)
    for deg in (-170, -95, -35, 12, 61, 150):
        img = rng.integers(90, 110, (288, 384, 3)).astype(np.uint8)  # textured background
        c = np.array([190.0, 150.0])
        d = np.array([np.cos(np.radians(deg)), np.sin(np.radians(deg))])
        cv2.line(img, tuple(np.rint(c).astype(int)), tuple(np.rint(c + 400 * d).astype(int)), (40, 40, 45), 13,
                 cv2.LINE_AA)
        for guess in (-9, 7):
            a = shaft_orientation(img, c, np.radians(deg + guess), np.radians(15))
            assert abs((np.degrees(a) - deg + 180) % 360 - 180) < 1.0, (deg, guess, np.degrees(a))
        # an axis farther than max_change from the pooled orientation: the pooled one is kept
        assert shaft_orientation(img, c, np.radians(deg + 9), np.radians(5)) == np.radians(deg + 9)
    # a band outside the image, or without any gradient
    assert shaft_orientation(img, (-500.0, -500.0), 0.3, np.radians(15)) == 0.3
    assert shaft_orientation(np.full((100, 100), 7, np.uint8), (50.0, 50.0), 0.3, np.radians(15)) == 0.3


def test_the_shaft_band_refuses_settings_that_are_no_band():
    from surgvision.pose.shaft import shaft_orientation

    img = np.zeros((50, 50), np.uint8)
    for kw, field in (({"max_change": 0.0}, "max_change"), ({"max_change": np.nan}, "max_change"),
                      ({"max_change": 0.2, "start": 30, "stop": 10}, "band")):
        with pytest.raises(InputError) as e:
            shaft_orientation(img, (10.0, 10.0), 0.0, **kw)
        assert e.value.field == field


def test_two_tools_whose_shafts_cross_are_two_tracks_by_their_centres():
    from surgvision.pose.detect import ToolDetection
    from surgvision.pose.track import TrackConfig, Tracker

    model = hand_built_model()

    def tool(cx, cy, angle):
        kp = np.full((len(model.keypoint_names), 2), np.nan)
        kp[1] = (cx, cy)
        u = np.array([np.cos(angle), np.sin(angle)])
        n = np.array([-u[1], u[0]])
        end = np.array([cx, cy], float)
        far = end + 120 * u
        box = np.array([end - 15 * n, far - 15 * n, far + 15 * n, end + 15 * n])
        return ToolDetection(1.0, 0, 1.0, 0, kp, end, far, angle, box)

    # two shafts from opposite sides, side by side after the tools' heads passed each other; the
    # centres 80 px apart: the boxes overlap (IoU 0.36 > 0.2), the tools are distinct
    a = tool(160, 150, 0.0)
    b = tool(240, 156, np.pi)
    by_box = Tracker(model, TrackConfig(separation_px=None))
    by_centre = Tracker(model, TrackConfig(separation_px=24))
    assert by_box._duplicate(b, [a]) and not by_centre._duplicate(b, [a])
    # one tool found twice (centres 5 px apart) is one tool either way
    c = tool(164, 153, 0.05)
    assert by_box._duplicate(c, [a]) and by_centre._duplicate(c, [a])
    with pytest.raises(InputError, match="positive distance"):
        TrackConfig(separation_px=0)


def _scripted(tools_at, model):
    """A stand-in for :func:`surgvision.pose.detect.detect` that returns, for frame ``k``, the
    detections ``tools_at(k)`` lists (centre, angle, score), best first, inside a window's box."""
    from surgvision.pose.detect import ToolDetection

    state = {"k": 0}

    def tool(c, angle, score):
        kp = np.full((len(model.keypoint_names), 2), np.nan)
        kp[1] = c
        u = np.array([np.cos(angle), np.sin(angle)])
        n = np.array([-u[1], u[0]])
        end = np.asarray(c, float)
        far = end + 150 * u
        box = np.array([end - 12 * n - 20 * u, far - 12 * n, far + 12 * n, end + 12 * n - 20 * u])
        head = np.array([end - 12 * n - 20 * u, end - 12 * n + 10 * u, end + 12 * n + 10 * u, end + 12 * n - 20 * u])
        d = ToolDetection(float(score), 0, 1.0, 0, kp, end, far, float(angle), box)
        d.head_box = head
        return d

    def detect(model_, img, window=None, **kw):
        dets = sorted((tool(*t) for t in tools_at(state["k"])), key=lambda d: -d.score)
        if window is not None:
            x0, y0, x1, y1 = window.box
            dets = [d for d in dets if x0 <= d.keypoints[1][0] <= x1 and y0 <= d.keypoints[1][1] <= y1]
        return dets, {}

    return state, detect


def test_two_crossing_tools_keep_their_track_ids(monkeypatch):
    from surgvision.pose import track as track_mod
    from surgvision.pose.track import TrackConfig, Tracker

    # tool A sweeps right to left, shaft to the upper right; tool B left to right, shaft to the upper
    # left. Where their heads are within 30 px the detector finds one tool (the stronger, A) and a
    # false head 30 px up A's shaft (as the learned model does on the synthetic crossing video)
    n = 60
    a_x = np.linspace(300, 80, n)
    b_x = np.linspace(80, 300, n)
    ua = np.array([np.cos(np.radians(-40)), np.sin(np.radians(-40))])

    def tools_at(k):
        a = ((a_x[k], 160.0), np.radians(-40), 1.0)
        b = ((b_x[k], 170.0), np.radians(-140), 0.9)
        if abs(a_x[k] - b_x[k]) < 30:
            return [a, (tuple(np.array(a[0]) + 30 * ua), np.radians(-40), 0.5)]
        return [a, b]

    model = hand_built_model()
    state, fake = _scripted(tools_at, model)
    monkeypatch.setattr(track_mod, "detect", fake)
    monkeypatch.setattr(track_mod, "window_pyramid", lambda *a, **k: None)
    tracker = Tracker(model, TrackConfig(smoothing="none"))
    owner = {0: [], 1: []}  # the track id reported within 20 px of each tool, frame by frame
    for k in range(n):
        state["k"] = k
        tools = tracker.step(np.zeros((288, 384, 3), np.uint8))
        for i, (x, y) in enumerate(((a_x[k], 160.0), (b_x[k], 170.0))):
            near = [t.track_id for t in tools if np.hypot(*(t.detection.keypoints[1] - (x, y))) < 20]
            if near and abs(a_x[k] - b_x[k]) >= 30:  # where the two are told apart
                owner[i].append(near[0])
    # each tool is one track from start to end: no identity switch, two ids in all
    assert len(set(owner[0])) == 1 and len(set(owner[1])) == 1 and owner[0][0] != owner[1][0], owner
    assert owner[0][-1] == owner[0][0] and len(owner[1]) > 40
    assert tracker.stats["births"] == 2, tracker.stats


def test_identity_switches_match_only_pairs_within_the_radius(tmp_path):
    import json

    from surgvision.pose.evaluate import identity_switches

    def kp(x, y):
        return [0, 0, 0, x, y, 2, 0, 0, 0, 0, 0, 0, 0, 0, 0]

    # frame 2: the tools 16 px apart, one result between them (9 px from tool 0, 7 px from tool 1:
    # tool 1's) and tool 0's own result astray, 54 px from tool 0 and 47 px from tool 1. Matched by
    # the sum of all distances, the stray result would hand tool 0 the near result (9 + 47 < 54 + 7),
    # a switch there and one back in frame 3; matched only within 20 px, tool 1 keeps it: none
    gt = {"images": [{"id": k, "file_name": f"{k}.png"} for k in (1, 2, 3)], "annotations": [],
          "categories": [{"id": 1, "keypoints": ["shaft_begin", "center", "left_tip", "right_tip", "head"]}]}
    where = {1: ((100, 50), (140, 50)), 2: ((120, 50), (136, 50)), 3: ((140, 50), (120, 50))}
    results = {1: [(7, 100, 50), (8, 140, 50)], 2: [(8, 129, 50), (7, 150, 95)], 3: [(7, 140, 50), (8, 120, 50)]}
    res = []
    for k in (1, 2, 3):
        for t, (x, y) in enumerate(where[k]):
            gt["annotations"].append({"image_id": k, "keypoints": kp(x, y), "track_id": t})
        res += [{"image_id": k, "keypoints": kp(x, y), "score": 1.0, "track_id": i} for i, x, y in results[k]]
    (tmp_path / "gt.json").write_text(json.dumps(gt))
    (tmp_path / "res.json").write_text(json.dumps(res))
    r = identity_switches(tmp_path / "gt.json", tmp_path / "res.json")
    assert r["switches"] == 0 and r["matched"] == 5, r
