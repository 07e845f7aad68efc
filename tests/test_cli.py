import json
import subprocess
import sys

import cv2
import numpy as np
import pytest

from surgvision.bench import perview
from surgvision.cli import main
from surgvision import demos
from surgvision.demos import pixels
from surgvision.demos.figure import GAP, side_by_side
from surgvision.errors import InputError
from surgvision.io.images import read_rgb


def test_help_is_fast_and_lists_tasks():
    out = subprocess.run([sys.executable, "-X", "importtime", "-m", "surgvision.cli", "--help"],
                         capture_output=True, text=True, check=True)
    assert "table" in out.stdout and "demo" in out.stdout
    # heavy libraries are imported lazily
    imported = {line.rsplit("|", 1)[-1].strip() for line in out.stderr.splitlines() if "|" in line}
    assert "surgvision.cli" in imported or "argparse" in imported
    assert not imported & {"cv2", "shapely", "numba", "matplotlib", "pycocotools", "scipy", "sklearn", "tqdm", "torch"}


def test_plan_writes_home_and_eq3_poses(tmp_path, capsys):
    out = tmp_path / "poses.json"
    assert main(["table", "plan", "--views", "15", "--seed", "4", "--out", str(out)]) == 0
    d = json.loads(out.read_text())
    assert len(d["views"]) == 15 and d["views"][0]["home"]
    np.testing.assert_allclose(d["views"][0]["xyz_mm"], [500, 0, 650])
    for v in d["views"][1:]:
        x, y, z = v["xyz_mm"]
        assert abs(x - 500) <= 100 and abs(y) <= 300 and abs(z - 650) <= 200
        T = np.array(v["ee2base"])
        np.testing.assert_allclose(T[:3, :3].T @ T[:3, :3], np.eye(3), atol=1e-8)
    again = tmp_path / "again.json"
    main(["table", "plan", "--views", "15", "--seed", "4", "--out", str(again)])
    assert again.read_bytes() == out.read_bytes()


def test_evaluate_json_schema(sim_dataset, capsys):
    assert main(["table", "evaluate", str(sim_dataset), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert {"arrangements", "sum", "mean", "error_reduction"} <= set(doc)
    a = doc["arrangements"][0]
    assert {"id", "esv", "emv", "mnvc", "miou"} <= set(a)
    assert doc["sum"]["esv"] == sum(x["esv"] for x in doc["arrangements"])


def test_evaluate_table_text(sim_dataset, capsys):
    assert main(["table", "evaluate", str(sim_dataset)]) == 0
    out = capsys.readouterr().out
    assert out.splitlines()[1].startswith("ESV") and "error reduction" in out


def test_map_writes_geojson_and_plot(sim_dataset, tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["table", "map", str(sim_dataset / "arr_01"), "--out", str(out)]) == 0
    geo = json.loads((out / "location_map.geojson").read_text())
    inst = [f for f in geo["features"] if f["properties"]["kind"] == "instrument"]
    assert 12 <= len(inst) <= 18
    f = inst[0]
    assert f["geometry"]["type"] == "Polygon" and f["properties"]["votes"] and f["properties"]["views"]
    assert (out / "location_map.png").stat().st_size > 10_000
    assert json.loads((out / "config.json").read_text())["match_iou"] == 0.3


def test_simulate_resumes(tmp_path, capsys):
    out = tmp_path / "ds"
    assert main(["table", "simulate", str(out), "--arrangements", "2", "--views", "3", "--profile", "M3"]) == 0
    stamp = (out / "arr_00" / "capture.json").stat().st_mtime_ns
    (out / "arr_01" / "capture.json").unlink()  # as if interrupted while writing arr_01
    assert main(["table", "simulate", str(out), "--arrangements", "2", "--views", "3", "--profile", "M3"]) == 0
    assert (out / "arr_00" / "capture.json").stat().st_mtime_ns == stamp
    assert (out / "arr_01" / "capture.json").is_file()
    rc = main(["table", "simulate", str(out), "--profile", "M9"])
    assert rc == 2 and "unknown detector profile" in capsys.readouterr().err


def test_calibrate_cli(tmp_path, capsys):
    cal = tmp_path / "cal"
    assert main(["table", "simulate", str(cal), "--boards", "chessboard", "--views", "8"]) == 0
    out = tmp_path / "he.json"
    assert main(["table", "calibrate", "--images", str(cal / "images"), "--poses", str(cal / "poses.json"),
                 "--board", str(cal / "board.json"), "--intrinsics", str(cal / "intrinsics.json"),
                 "--out", str(out)]) == 0
    d = json.loads(out.read_text())
    truth = np.array(json.loads((cal / "truth.json").read_text())["cam2ee"])
    assert np.linalg.norm(np.array(d["cam2ee"])[:3, 3] - truth[:3, 3]) < 1.0
    assert d["method"] == "PARK" and all(i["used"] for i in d["images"])


def test_bench_json_schema(capsys):
    assert main(["bench", "table", "--quick", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    for c in doc["cases"]:
        assert {"case", "median_s", "baseline", "baseline_median_s", "target_s", "paper_s", "peak_rss_mb"} <= set(c)
        assert c["median_s"] > 0
    assert {c["case"] for c in doc["cases"]} >= {"fuse_15_views_25_polygons", "add_15th_view_with_result"}


def test_demo_small(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(["demo", "--arrangements", "2", "--part", "table"]) == 0
    d = tmp_path / "surgvision-demo"
    for name in ("sweep.png", "evaluation/arr_00_map.png"):
        assert (d / name).stat().st_size > 0, name
    doc = json.loads((d / "evaluation" / "evaluation.json").read_text())
    assert [a["id"] for a in doc["arrangements"]] == ["arr_00", "arr_01"]
    # the printed Table 1 and the JSON are two renderings of one evaluation: they must agree
    rows = {line.split()[0]: line.split()[1:] for line in (d / "table1.txt").read_text().splitlines()[:3]}
    assert rows["ESV"] == [str(a["esv"]) for a in doc["arrangements"]] + [str(doc["sum"]["esv"]), f"{doc['mean']['esv']:.2f}"]
    assert rows["EMV"][:2] == [str(a["emv"]) for a in doc["arrangements"]]
    # the mapped capture: each class held by one candidate at most, and the M1 detector is good
    # enough that multi-view voting places most of the 18 instruments (the paper: 356 of 360)
    feats = json.loads((d / "map_arr_00" / "location_map.geojson").read_text())["features"]
    classes = [f["properties"]["class"] for f in feats if f["properties"]["kind"] == "instrument"]
    assert len(classes) == len(set(classes)) >= 15
    sweep = json.loads((d / "sweep.json").read_text())
    assert sweep["arrangements"] == ["arr_00", "arr_01"] and set(sweep["mean"]) == {"0.1", "0.3", "0.5", "0.7"}


def test_demo_video_half(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path / "d"), "--part", "video"]) == 0
    d = tmp_path / "d" / "video"
    for name in ("recall.png", "metrics.json", "results.json", "model.npz", "model.run/templates.png",
                 "overlays/frame_000000.png"):
        assert (d / name).is_file(), name
    summary = json.loads((d / "metrics.json").read_text())["summary"]
    assert summary["center_kt20"] >= 0.8  # seed 0 gives 93.3 %; a broken learner gives ~0


def test_bench_features_json_schema(capsys):
    assert main(["bench", "features", "--quick", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    names = {c["case"] for c in doc["cases"]}
    assert names == {"reduced_fhog_640x480", "pyramid_13_levels_640x480", "conv_111x6x6x10_pyramid_640x480",
                     "conv_1122x10x10x10_pyramid_640x360"}
    for c in doc["cases"]:
        assert {"case", "median_s", "baseline", "baseline_median_s", "target_s", "paper_s", "peak_rss_mb"} <= set(c)
    conv = [c for c in doc["cases"] if c["case"].startswith("conv")]
    assert all(c["flops"] > 1e9 and c["gemm_bound_s"] > 0 for c in conv)


def test_bench_pose_json_schema(capsys):
    assert main(["bench", "pose", "--quick", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert len(doc["cases"]) == 3
    for c in doc["cases"]:
        assert {"case", "median_s", "baseline", "baseline_median_s", "target_s", "paper_s", "peak_rss_mb"} <= set(c)
        assert set(c["step_share"]) == {"features", "convolution", "pooling", "dp", "nms"}


def test_bench_perview_json_schema(capsys, monkeypatch, trained):
    # the benchmark's training case times train_detector, whose results other tests check. Here the
    # photos are not rendered and the suite's session detector (3 procedural classes) stands in for
    # the trained one (45 s less on 2 cores), so the timings mean nothing; the cases are checked for
    # what they record
    monkeypatch.setattr(perview, "write_rendered_singles", lambda folder, *a, **kw: folder)
    monkeypatch.setattr(perview, "train_detector", lambda *a, **kw: trained[0])
    assert main(["bench", "perview", "--quick", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    names = [c["case"] for c in doc["cases"]]
    assert names[:2] == ["classical_train_rendered_singles", "classical_predict_rendered"]
    for c in doc["cases"]:
        assert {"case", "median_s", "baseline", "baseline_median_s", "target_s", "paper_s", "peak_rss_mb"} <= set(c)
    pred = doc["cases"][1]
    # timings are the benchmark's business (ratios printed in one run); the test checks what was timed
    assert pred["baseline"] and pred["baseline_median_s"] > 0 and pred["instances_per_view"] > 5


def test_demo_pixels_part(tmp_path, capsys, monkeypatch):
    """The pixels chain as ``surgvision demo --part pixels`` runs it, with 3 rendered photos per
    instrument and 2 empty tables instead of the demo's 6 and 4: training is most of the part's
    time, and the detector's quality is tested elsewhere (test_render, test_perview); here the
    chain and its files are."""
    real = pixels.write_rendered_singles
    monkeypatch.setattr(pixels, "write_rendered_singles",
                        lambda folder, **kw: real(folder, **{**kw, "views": 3, "backgrounds": 2}))
    assert main(["demo", "--out", str(tmp_path / "d"), "--part", "pixels"]) == 0
    out = capsys.readouterr().out
    assert "ESV" in out and "ms per 640x480 view" in out
    d = tmp_path / "d" / "pixels"
    assert (d / "table1.txt").is_file() and (d / "detector.json").is_file()
    assert len(list((d / "captures").glob("arr_*/predictions.json"))) == 3


def test_no_verb_prints_the_help_and_exits_2(capsys):
    from surgvision.cli import main

    assert main([]) == 2
    assert "TASK" in capsys.readouterr().out
    assert main(["table"]) == 2  # a task without its mode: that task's help
    assert "MODE" in capsys.readouterr().out


def test_pose_track_defaults_are_the_tracker_s():
    # the CLI spells its defaults out (the tracker module loads slowly, so help does not import it);
    # they must not drift from TrackConfig's
    from surgvision.cli import build_parser
    from surgvision.cli.pose import TRACK_FLAGS
    from surgvision.pose.track import TrackConfig

    args = build_parser().parse_args(["pose", "track", "model", "video.mp4", "--out", "r.json"])
    cfg = TrackConfig()
    for field, flag in TRACK_FLAGS.items():
        assert getattr(args, flag[2:].replace("-", "_")) == getattr(cfg, field), flag


def test_demo_figure_puts_the_map_beside_the_frame(tmp_path):
    """``surgvision demo`` (all parts) remakes the README's figure: the map as it is, then the video
    frame scaled to 0.8 of the map's height and centred on white."""
    rng = np.random.default_rng(0)
    left = rng.integers(0, 255, (100, 200, 3), dtype=np.uint8)
    right = np.zeros((50, 80, 3), np.uint8)
    right[:, :40] = (255, 0, 0)  # a red left half, a black right half
    cv2.imwrite(str(tmp_path / "l.png"), left[..., ::-1])
    cv2.imwrite(str(tmp_path / "r.png"), right[..., ::-1])
    img = read_rgb(side_by_side(tmp_path / "l.png", tmp_path / "r.png", tmp_path / "f.png"))
    assert img.shape == (100, 200 + GAP + 128, 3)  # 80 px wide at 50 px high -> 128 at 80
    np.testing.assert_array_equal(img[:, :200], left)
    assert (img[:, 200:200 + GAP] == 255).all() and (img[:10, 200 + GAP:] == 255).all()  # white above
    assert tuple(img[50, 200 + GAP + 20]) == (255, 0, 0) and tuple(img[50, -20]) == (0, 0, 0)
    with pytest.raises(InputError, match="missing.png"):
        side_by_side(tmp_path / "l.png", tmp_path / "missing.png", tmp_path / "g.png")
    for share in (0, -1, 1.5):
        with pytest.raises(InputError, match="share"):
            side_by_side(tmp_path / "l.png", tmp_path / "r.png", tmp_path / "g.png", right_share=share)
    assert not (tmp_path / "g.png").exists()


def test_only_the_whole_demo_writes_the_figure_from_its_parts_files(tmp_path, monkeypatch):
    """``run_demo("all")`` composes ``demo.png`` from the table part's ``map_arr_00`` map and the
    video part's first overlay frame (the parts stand in here: they write only those files)."""
    rng = np.random.default_rng(1)
    map_png = rng.integers(0, 255, (60, 90, 3), dtype=np.uint8)

    def table(out, arrangements, say):
        (out / "map_arr_00").mkdir(parents=True)
        cv2.imwrite(str(out / "map_arr_00" / "location_map.png"), map_png[..., ::-1])

    def video(out, say):
        (out / "overlays").mkdir(parents=True)
        for k in (1, 0):  # the first frame by name, whatever the order of writing
            cv2.imwrite(str(out / "overlays" / f"frame_00000{k}.png"), np.full((30, 40, 3), 200 * k, np.uint8))

    monkeypatch.setattr(demos, "table_demo", table)
    monkeypatch.setattr(demos, "video_demo", video)
    monkeypatch.setattr(demos, "pixels_demo", lambda out, say: None)
    demos.run_demo(tmp_path / "part", "table", say=lambda m: None)
    assert not (tmp_path / "part" / "demo.png").exists()
    demos.run_demo(tmp_path / "all", "all", say=lambda m: None)
    img = read_rgb(tmp_path / "all" / "demo.png")
    np.testing.assert_array_equal(img[:, :90], map_png)
    assert (img[30, 90 + GAP:] == 0).all()  # frame_000000, black, scaled to 48 x 64 and centred
