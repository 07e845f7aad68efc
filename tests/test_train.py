"""Learning (paper sec. 4.2, 5.2, 5.4.1): labels, smoothing, warping, the SVM, training end to end."""

import json

import numpy as np
import pytest

from surgvision.errors import InputError

# ------------------------------------------------------------------ labels and smoothing

def test_iir_matches_the_formula_and_restarts_per_track():
    from surgvision.pose.labels import iir_smooth

    d = [10.0, 20.0, 20.0, 50.0, 30.0]
    # by hand: d1 = .1*20 + .9*10 = 11; d2 = .1*20 + .9*11 = 11.9; track 2 starts again at 50
    assert iir_smooth(d, [0, 0, 0, 1, 1]) == pytest.approx([10, 11, 11.9, 50, 0.1 * 30 + 0.9 * 50])


def test_end_effector_types_from_hand_made_keypoints():
    from surgvision.pose.labels import assign_types, end_effector_key

    c = (100.0, 100.0)
    # tips at 3 and 33 degrees -> forceps bins 0 and 3 (10-degree bins)
    k = end_effector_key(c, 0.0, {"left_tip": (100 + np.cos(np.radians(3)), 100 + np.sin(np.radians(3))),
                                  "right_tip": (100 + np.cos(np.radians(33)), 100 + np.sin(np.radians(33)))})
    assert k == (("t", 0), ("t", 3))
    # head at 100 degrees -> head bin 2 (45-degree bins)
    kh = end_effector_key(c, 0.0, {"head": (100 + np.cos(np.radians(100)), 100 + np.sin(np.radians(100)))})
    assert kh == (("j", 18), ("h", 2))   # no tips: the jaws, opposite the shaft (180 deg -> bin 18)
    # LAPA-like: only the shaft direction; 350 degrees -> jaws at 170 -> bin 17
    assert end_effector_key(c, np.radians(350), {}) == (("j", 17),)
    # types: two well-populated bins, one small bin next to the first, one isolated resolution
    keys = [(("j", 3),)] * 6 + [(("j", 10),)] * 6 + [(("j", 4),)] * 2 + [(("j", 3),)] * 1
    res = [0] * 14 + [1]
    labels, types = assign_types(keys, res, min_examples=5, n_bins={"j": 36})
    assert types == [((("j", 3),), 0), ((("j", 10),), 0)]
    assert labels[12] == labels[13] == 0          # bin 4 merged into its neighbour bin 3
    assert labels[14] == -1                       # resolution 1 alone: dropped


def test_small_types_merge_until_every_type_is_large_enough(caplog):
    from surgvision.pose.labels import assign_types

    keys = [(("j", b),) for b in (0, 1, 2, 3, 20, 21)]  # six singletons
    with caplog.at_level("WARNING", logger="surgvision"):
        labels, types = assign_types(keys, [0] * 6, min_examples=2, n_bins={"j": 36})
    assert len(types) == 2 and set(labels[:4]) == {labels[0]} and labels[4] == labels[5] != labels[0]
    assert "merged" in caplog.text
    # without bin counts the distance is not circular: bin 35 is 35 from bin 0 (not 1), so the
    # singleton at 35 joins the pair at 30 rather than the pair at 0
    keys = [(("j", b),) for b in (0, 0, 30, 30, 35)]
    labels, types = assign_types(keys, [0] * 5, min_examples=2)
    assert labels[4] == labels[2] != labels[0]
    labels, _ = assign_types(keys, [0] * 5, min_examples=2, n_bins={"j": 36})
    assert labels[4] == labels[0] != labels[2]  # circular: 35 is 1 from 0, 5 from 30


# ------------------------------------------------------------------ warping

def test_warp_puts_a_marked_keypoint_where_the_canonical_window_expects_it():
    from surgvision.pose.examples import scaled_frame, to_canonical, warp_patch

    img = np.zeros((200, 300, 3), np.uint8)
    centre, tip = np.array([150.0, 100.0]), np.array([190.0, 80.0])
    img[80, 190] = 255  # the marked keypoint (x=190, y=80)
    # s > 1: the crop is enlarged by the warp itself, and to_canonical agrees
    for theta, s in ((0.0, 1.0), (np.radians(90), 1.0), (np.radians(-35), 1.0), (np.radians(30), 0.5),
                     (np.radians(20), 1.5)):
        side = 180 if s > 1 else 120  # the enlarged tip lies beyond 60 px
        crop = warp_patch(scaled_frame(img.astype(np.float32), s), s, centre, theta, side).max(axis=2)
        ys, xs = np.nonzero(crop > 0.3 * crop.max())
        found = np.array([np.average(xs, weights=crop[ys, xs]), np.average(ys, weights=crop[ys, xs])])
        assert found == pytest.approx(to_canonical(tip, centre, theta, s, side), abs=0.6 if s == 1 else 1.0), s
        # and the tool centre at the crop centre
        assert to_canonical(centre, centre, theta, s, side) == pytest.approx([(side - 1) / 2] * 2)


def _one_tool(tmp_path):
    """A rendered tool (radius 38 px, shaft at -30 degrees) saved as a frame, its annotation and
    its keypoints."""
    import cv2

    from surgvision.pose.annotations import ToolAnnotation
    from surgvision.sim.tool import render_tool

    img, kp = render_tool((288, 384), (180, 160), np.radians(-30), 1.0, rng=np.random.default_rng(3))
    path = tmp_path / "f.png"
    cv2.imwrite(str(path), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
    t = ToolAnnotation(path, 1, 1, np.array(kp["center"]), np.radians(-30), 38.0,
                       {"left_tip": np.array(kp["left_tip"]), "right_tip": np.array(kp["right_tip"])})
    return t, kp


def test_positive_keypoints_follow_the_rotation(tmp_path):
    from surgvision.pose.examples import Canonical, extract_positives

    t, kp = _one_tool(tmp_path)
    can = Canonical(10, 8, 38.0, 3)
    pos = extract_positives([t], [38.0], can, rotations=np.radians([0, 90]))
    # centre at the window's middle; tips 38 px = 4.75 cells from it, rotated by 90 degrees in row 2
    for n, theta in enumerate(np.radians([0, 90])):
        c = pos.keypoints[n, 0]
        assert c == pytest.approx([can.cells / 2] * 2, abs=0.1)
        lt = pos.keypoints[n, 1] - c
        d0 = (np.array(kp["left_tip"]) - kp["center"]) / 8
        rot = np.array([[np.cos(theta), -np.sin(theta)], [np.sin(theta), np.cos(theta)]])
        assert lt == pytest.approx(rot @ d0, abs=1e-6)
    assert pos.angle[1] == pytest.approx(np.radians(60))


def test_a_tool_smaller_than_the_canonical_one_is_never_enlarged(tmp_path):
    # the detector's pyramid only shrinks frames, so a small tool's example is cut at its own
    # scale with or without multiresolution; the setting only decides its resolution type
    from surgvision.pose.examples import Canonical, extract_positives

    t, kp = _one_tool(tmp_path)
    can = Canonical(10, 8, 60.0, 3)  # canonical radius 60 px, the tool's 38 px
    on = extract_positives([t], [38.0], can, multiresolution=True)
    off = extract_positives([t], [38.0], can, multiresolution=False)
    assert on.resolution.tolist() == [1] and off.resolution.tolist() == [0]
    assert np.array_equal(on.xe, off.xe) and np.allclose(on.keypoints, off.keypoints, equal_nan=True)
    tip = off.keypoints[0, 1] - off.keypoints[0, 0]  # 38 px from the centre: 4.75 cells, unscaled
    assert np.hypot(*tip) == pytest.approx(np.hypot(*(np.array(kp["left_tip"]) - kp["center"])) / 8, rel=1e-6)


# ------------------------------------------------------------------ the SVM

def test_dcd_agrees_with_liblinear_on_a_small_problem():
    from surgvision.pose.svm import Examples, objective, train_dcd, train_liblinear

    rng = np.random.default_rng(0)
    n, n_e, n_s, de, ds = 400, 3, 2, 40, 9
    y = np.where(rng.random(n) < 0.3, 1, -1).astype(np.int8)
    comp, shaft = rng.integers(0, n_e, n), rng.integers(0, n_s, n)
    xe = (rng.normal(0, 0.3, (n, de)) + 0.1 * y[:, None]).astype(np.float32)
    xs = rng.normal(0, 0.3, (n, ds)).astype(np.float32)
    ex = Examples(xe, xs, comp, shaft, y)
    c = ex.costs(2.0, 0.2)
    w1, alpha, _ = train_dcd(ex, n_e, n_s, c, 10.0, eps=1e-5, max_epochs=20000)
    w2 = train_liblinear(ex, n_e, n_s, c, 10.0, tol=1e-6, max_iter=200000)
    o1, o2 = objective(ex, w1, c, 10.0), objective(ex, w2, c, 10.0)
    assert abs(o1 - o2) <= 1e-3 * max(1.0, abs(o2))
    # KKT: the duals stay in the box and rebuild the primal
    assert np.all(alpha >= 0) and np.all(alpha <= c + 1e-12)


# ------------------------------------------------------------------ training end to end

@pytest.fixture(scope="module")
def synth(tmp_path_factory):
    import cv2

    from surgvision.sim.tool import simulate_tool_frames, tissue

    root = tmp_path_factory.mktemp("synth")
    neg = root / "negatives"
    neg.mkdir()
    rng = np.random.default_rng(5)
    for k in range(4):
        cv2.imwrite(str(neg / f"n{k}.png"), tissue((192, 256), rng))
    train = simulate_tool_frames(root / "train", 30, seed=0, scales=(0.9, 1.2))
    test = simulate_tool_frames(root / "test", 15, seed=1, scales=(0.9, 1.2))
    return root, train, test, neg


def _centre_hits(model_path, coco, folder, tol=10.0):
    from surgvision.io.images import read_rgb
    from surgvision.pose.detect import detect
    from surgvision.pose.model import load_model

    m = load_model(model_path)
    doc = json.loads(coco.read_text())
    hits = []
    for im, a in zip(doc["images"], doc["annotations"]):
        dets, _ = detect(m, read_rgb(folder / im["file_name"]))
        c = np.array(a["keypoints"]).reshape(-1, 3)[1, :2]
        hits.append(bool(dets) and np.hypot(*(dets[0].keypoints[1] - c)) < tol)
    return float(np.mean(hits))


def _cfg(**kw):
    from surgvision.pose.train import TrainConfig

    return TrainConfig(**{"mining_rounds": 1, "random_negatives": 500, **kw})


def test_trained_model_finds_held_out_synthetic_tools_and_is_deterministic(synth, tmp_path):
    from surgvision.pose.train import train

    root, coco, test, neg = synth
    rep = train(coco, coco.parent, tmp_path / "a", negatives=neg, config=_cfg(), show_progress=False)
    assert rep["end_effector_types"] >= 1 and rep["shaft_types"] >= 1
    assert _centre_hits(tmp_path / "a", test, test.parent) >= 0.8
    run = tmp_path / "a.run"
    for f in ("config.json", "types.json", "curves.json", "templates.png", "curves.png", "state.npz"):
        assert (run / f).is_file(), f
    train(coco, coco.parent, tmp_path / "b", negatives=neg, config=_cfg(), show_progress=False, plots=False)
    for suffix in (".npz", ".json"):
        assert (tmp_path / f"a{suffix}").read_bytes() == (tmp_path / f"b{suffix}").read_bytes()


def test_regularised_model_beats_unregularised_on_a_background_biased_set(synth, tmp_path):
    from surgvision.pose.train import train
    from surgvision.sim.tool import simulate_tool_frames

    root, _, _, neg = synth
    coco = simulate_tool_frames(tmp_path / "train", 30, seed=0, scales=(0.9, 1.2), background_bias="near")
    test = simulate_tool_frames(tmp_path / "test", 20, seed=1, scales=(0.9, 1.2), background_bias="away")
    rates = {}
    for reg in ("intent", "none"):
        train(coco, coco.parent, tmp_path / reg, negatives=neg, config=_cfg(regularisation=reg), show_progress=False,
              plots=False)
        rates[reg] = _centre_hits(tmp_path / reg, test, test.parent)
    assert rates["intent"] >= rates["none"] + 0.1, rates


def test_interrupted_training_resumes_from_the_last_round(synth, tmp_path, monkeypatch):
    import surgvision.pose.negatives as negatives
    from surgvision.pose.train import train

    root, coco, _, neg = synth
    cfg = _cfg(mining_rounds=2)
    train(coco, coco.parent, tmp_path / "full", negatives=neg, config=cfg, show_progress=False, plots=False)
    real, calls = negatives.hard_negatives, []

    def flaky(*a, **k):
        calls.append(1)
        if len(calls) > 8:  # the second mining round (8 images per round: 4 and their mirrors)
            raise KeyboardInterrupt
        return real(*a, **k)

    monkeypatch.setattr(negatives, "hard_negatives", flaky)
    with pytest.raises(KeyboardInterrupt):
        train(coco, coco.parent, tmp_path / "cut", negatives=neg, config=cfg, show_progress=False, plots=False)
    assert not (tmp_path / "cut.npz").exists()
    state = json.loads((tmp_path / "cut.run" / "state.json").read_text())
    assert state["round"] == 0
    monkeypatch.setattr(negatives, "hard_negatives", real)
    calls.clear()
    rep = train(coco, coco.parent, tmp_path / "cut", negatives=neg, config=cfg, show_progress=False, plots=False)
    assert [r["round"] for r in rep["rounds"]] == [0, 1, 2]
    assert (tmp_path / "cut.npz").read_bytes() == (tmp_path / "full.npz").read_bytes()


# ------------------------------------------------------------------ bad input

def _coco(tmp_path, ann_kw=None, image_name="f.png", make_image=True):
    import cv2

    from surgvision.pose.model import KEYPOINTS

    if make_image:
        cv2.imwrite(str(tmp_path / "f.png"), np.zeros((100, 120, 3), np.uint8))
    kp = [0.0] * (3 * len(KEYPOINTS))
    i = KEYPOINTS.index("center")
    kp[3 * i:3 * i + 3] = [50.0, 40.0, 2]
    a = {"id": 7, "image_id": 1, "category_id": 1, "keypoints": kp, "shaft_angle": 0.5, "scale": 20.0}
    a.update(ann_kw or {})
    doc = {"images": [{"id": 1, "file_name": image_name, "width": 120, "height": 100}], "annotations": [a],
           "categories": [{"id": 1, "keypoints": list(KEYPOINTS)}]}
    p = tmp_path / "a.json"
    p.write_text(json.dumps(doc))
    return p


def test_bad_annotations_are_named(tmp_path):
    from surgvision.pose.annotations import read_training_annotations
    from surgvision.pose.model import KEYPOINTS

    assert len(read_training_annotations(_coco(tmp_path), tmp_path)) == 1
    with pytest.raises(InputError, match=r"missing image 'g.png'.*|annotations\[0\]"):
        read_training_annotations(_coco(tmp_path, image_name="g.png"), tmp_path)
    i = 3 * KEYPOINTS.index("center")
    kp = [0.0] * (3 * len(KEYPOINTS))
    kp[i:i + 3] = [500.0, 40.0, 2]
    with pytest.raises(InputError, match=r"outside the 120x100 image.*|annotations\[0\]\.keypoints"):
        read_training_annotations(_coco(tmp_path, {"keypoints": kp}), tmp_path)
    kp[i] = float("nan")
    with pytest.raises(InputError, match=r"annotations\[0\]\.keypoints"):
        read_training_annotations(_coco(tmp_path, {"keypoints": kp}), tmp_path)
    with pytest.raises(InputError, match="shaft direction"):
        read_training_annotations(_coco(tmp_path, {"shaft_angle": None}), tmp_path)


def test_empty_negative_folder_and_bad_config(tmp_path):
    from surgvision.pose.negatives import negative_images
    from surgvision.pose.train import read_config

    (tmp_path / "neg").mkdir()
    with pytest.raises(InputError, match="no readable images"):
        negative_images(tmp_path / "neg")
    (tmp_path / "c.yaml").write_text("tau: [1\n")
    with pytest.raises(InputError, match=r"corrupt configuration \(line 2, column 1\)") as e:
        read_config(tmp_path / "c.yaml")
    assert "\n" not in str(e.value)
    (tmp_path / "c.yaml").write_text("tau: 2.0\n")
    with pytest.raises(InputError, match="tau"):
        read_config(tmp_path / "c.yaml")
    (tmp_path / "c.yaml").write_text("rotations: [0, 90]\n")
    with pytest.raises(InputError, match="unknown setting"):
        read_config(tmp_path / "c.yaml")
    (tmp_path / "c.yaml").write_text("rotation_range_deg: [270, 360]\nflip: true\n")
    cfg = read_config(tmp_path / "c.yaml")
    assert np.degrees(cfg.rotations()) == pytest.approx(np.arange(270, 361, 5)) and cfg.flip


def test_too_few_examples_is_said(tmp_path, caplog):
    from surgvision.pose.train import train

    p = _coco(tmp_path)
    with pytest.raises(InputError, match="min_examples"):
        train(p, tmp_path, tmp_path / "m", negatives=tmp_path, config=_cfg(min_examples=5), show_progress=False)


def test_cli_train_reports_bad_input_with_exit_2(tmp_path, capsys):
    from surgvision.cli import main

    p = _coco(tmp_path, image_name="missing.png")
    assert main(["pose", "train", "--coco", str(p), "--images", str(tmp_path), "--out", str(tmp_path / "m")]) == 2
    err = capsys.readouterr().err
    assert "missing.png" in err and "Traceback" not in err


def test_the_shipped_lapa_config_is_the_benchmark_s():
    from pathlib import Path

    from surgvision.bench.lapa import LAPA_CONFIG
    from surgvision.pose.train import TrainConfig, read_config

    shipped = read_config(Path(__file__).parents[1] / "configs" / "sznitman2012.yaml")
    assert shipped.to_dict() == TrainConfig.from_mapping(LAPA_CONFIG).to_dict()


@pytest.mark.parametrize("ann_kw,image_name,field", [
    ({}, "../f.png", "images[0].file_name"),  # outside --images, though the file exists
    ({"id": "seven"}, "f.png", "annotations[0].id"),
    ({"track_id": True}, "f.png", "annotations[0].track_id"),
    ({"scale": 1e300, "shaft_angle": 0.5}, "f.png", "annotations[0].scale"),
    ({"shaft_angle": "0.5"}, "f.png", "annotations[0].shaft_angle"),
])
def test_mistyped_or_escaping_annotation_fields_are_named(tmp_path, ann_kw, image_name, field):
    from surgvision.pose.annotations import read_training_annotations

    sub = tmp_path / "frames"
    sub.mkdir()
    _coco(tmp_path)  # f.png beside the frames folder: reachable only by climbing out of it
    _coco(sub, ann_kw, image_name=image_name)
    with pytest.raises(InputError) as e:
        read_training_annotations(sub / "a.json", sub)
    assert e.value.field == field
