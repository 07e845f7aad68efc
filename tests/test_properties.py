"""Property tests (hypothesis) of the promise "a clear error, and nothing lost" (issue 22).

Generated inputs: ``capture.json`` documents with fields mutated, dropped, retyped, set to extreme
values or misspelt, and truncations of every file type a verb reads. The property: exit 0 with a
result that passes the capture's own validation, or exit 2 with exactly one line on stderr naming
the file and the field; never a traceback; earlier outputs unchanged.

The runs are seeded (``derandomize``) and bounded: ``SURGVISION_PROPERTY_EXAMPLES`` (default 60 per
test) sets the number of examples, so CI spends a few minutes at most.
"""

import copy
import json
import os
import re
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

hypothesis = pytest.importorskip("hypothesis", reason="the property tests need the test extra (hypothesis)")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from surgvision.cli import main  # noqa: E402
from surgvision.io.coco import encode_mask  # noqa: E402

EXAMPLES = int(os.environ.get("SURGVISION_PROPERTY_EXAMPLES", "60"))
SETTINGS = settings(max_examples=EXAMPLES, deadline=None, derandomize=True, database=None,
                    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow,
                                           HealthCheck.data_too_large])
ERROR = re.compile(r"^surgvision: error: (?P<file>[^:]+): (?P<field>[^:]+): \S")
W, H = 64, 48
CLASSES = ["C00", "C01", "C02"]


def _cloud(ee_x: float) -> np.ndarray:
    """The camera 500 mm above the table z = 0, looking down: every pixel's point at depth 500."""
    u, v = np.meshgrid(np.arange(W, dtype=np.float32), np.arange(H, dtype=np.float32))
    z = np.full((H, W), 500.0, np.float32)
    return np.stack([(u - 32) / 60 * z, (v - 24) / 60 * z, z], axis=-1)


def make_capture(root: Path) -> Path:
    """A small two-view capture (64 x 48 px): one view with a point cloud, one with a 16-bit depth
    PNG, three instruments seen in both, a ground-truth location map."""
    (root / "xyz").mkdir(parents=True)
    (root / "depth").mkdir()
    np.save(root / "xyz" / "view_1.npy", _cloud(0.0))
    cv2.imwrite(str(root / "depth" / "view_2.png"), np.full((H, W), 5000, np.uint16))  # 0.1 mm units
    boxes = [(4, 4, 20, 12), (30, 6, 44, 40), (50, 20, 60, 44)]
    preds = []
    for vid, shift in ((1, 0), (2, 1)):
        for c, (x0, y0, x1, y1) in enumerate(boxes):
            m = np.zeros((H, W), np.uint8)
            m[y0:y1, x0 + shift:x1 + shift] = 1
            preds.append({"image_id": vid, "category_id": c + 1, "segmentation": encode_mask(m), "score": 0.9})
    (root / "predictions.json").write_text(json.dumps(preds))
    feats = []
    for c, (x0, y0, x1, y1) in enumerate(boxes):  # the first view's footprints on the table, mm
        X0, X1 = (x0 - 32) / 60 * 500 - 4, (x1 - 32) / 60 * 500 - 4
        Y0, Y1 = -((y1 - 24) / 60 * 500), -((y0 - 24) / 60 * 500)
        ring = [[X0, Y0], [X1, Y0], [X1, Y1], [X0, Y1], [X0, Y0]]
        feats.append({"type": "Feature", "properties": {"kind": "ground_truth", "class": CLASSES[c]},
                      "geometry": {"type": "Polygon", "coordinates": [ring]}})
    (root / "gt.geojson").write_text(json.dumps({"type": "FeatureCollection", "features": feats}))
    anns = [dict(r, id=k + 1, iscrowd=0, area=1) for k, r in enumerate(preds) if r["image_id"] == 1]
    for a in anns:
        del a["score"]
    (root / "gt_coco.json").write_text(json.dumps({
        "images": [{"id": 1, "width": W, "height": H, "file_name": "rgb/view_1.png"}], "annotations": anns,
        "categories": [{"id": k + 1, "name": c} for k, c in enumerate(CLASSES)]}))
    doc = {"format": "surgvision.capture", "version": 1, "name": "tiny", "pose_convention": "xyzabc_zyx_mm_rad",
           "intrinsics": {"fx": 60.0, "fy": 60.0, "cx": 32.0, "cy": 24.0, "width": W, "height": H},
           "cam2ee": np.eye(4).tolist(), "classes": CLASSES,
           "table_plane": {"normal": [0.0, 0.0, 1.0], "offset": 0.0}, "depth_scale_mm": 0.1,
           "views": [{"id": 1, "pose": [0.0, 0.0, 500.0, 0.0, 3.141592654, 0.0], "xyz": "xyz/view_1.npy"},
                     {"id": 2, "pose": [0.0, 0.0, 500.0, 0.0, 3.141592654, 0.0], "depth": "depth/view_2.png"}],
           "predictions": "predictions.json", "ground_truth": {"location_map": "gt.geojson", "coco": "gt_coco.json"}}
    (root / "capture.json").write_text(json.dumps(doc, indent=1))
    return root


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    """The capture and the outputs of a first, good run (which every later run must leave intact
    when it fails)."""
    root = make_capture(tmp_path_factory.mktemp("prop") / "cap")
    out = root.parent / "out"
    assert main(["--strict", "table", "map", str(root), "--out", str(out), "--no-plot"]) == 0
    snapshot = {p.name: p.read_bytes() for p in out.iterdir()}
    return root, out, snapshot


def _paths(obj, prefix=()):
    """Every path into a JSON document (keys and list indices), the document itself excluded."""
    out = []
    items = obj.items() if isinstance(obj, dict) else enumerate(obj) if isinstance(obj, list) else ()
    for k, v in items:
        out.append(prefix + (k,))
        out += _paths(v, prefix + (k,))
    return out


def _dict_paths(obj, prefix=()):
    out = [prefix] if isinstance(obj, dict) else []
    items = obj.items() if isinstance(obj, dict) else enumerate(obj) if isinstance(obj, list) else ()
    for k, v in items:
        out += _dict_paths(v, prefix + (k,))
    return out


EXTREMES = st.one_of(
    st.sampled_from([None, True, False, 0, -1, 1, 2**31, 10**30, -(10**30), 0.5, 1e-300, 1e300, -1e308,
                     float("nan"), float("inf"), float("-inf"), "", "350", "../../../../etc/passwd", "/etc/passwd",
                     "depth/../../x.png", [], {}, [0, 0, 1], [[1, 0, 0, 0]] * 4, {"normal": [0, 0, 1]}]),
    st.integers(-(10**6), 10**6),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=8),
    st.lists(st.floats(-1e4, 1e4), max_size=7),
)


@st.composite
def mutations(draw, doc):
    """1 to 3 edits of ``doc``: drop a key or element, set a value, or add a misspelt key."""
    paths = _paths(doc)
    dicts = [p for p in _dict_paths(doc) if _get(doc, p)]  # a key to misspell: not in an empty object
    numeric = [p for p in paths if _is_number(_get(doc, p))]
    kinds = ["drop", "set", "set"] + ["perturb", "perturb"] * bool(numeric) + ["misspell"] * bool(dicts)
    edits = []
    for _ in range(draw(st.integers(1, 3))):
        kind = draw(st.sampled_from(kinds))
        if kind == "perturb":  # a plausible change of a number: most of these are valid captures
            edits.append(("set", (p := draw(st.sampled_from(numeric))),
                          _get(doc, p) * draw(st.sampled_from([1.0, 0.999, 1.001, 0.5, 2.0, -1.0]))
                          + draw(st.sampled_from([0, 0.001, 1, -1]))))
            continue
        if kind == "misspell":
            where = draw(st.sampled_from(dicts))
            target = doc
            for k in where:
                target = target[k]
            key = draw(st.sampled_from(sorted(target)))
            i = draw(st.integers(0, len(key) - 1))
            edits.append(("misspell", where, key[:i] + key[i + 1:i + 2] + key[i:i + 1] + key[i + 2:]
                          if i + 1 < len(key) else key + "x"))
        else:
            edits.append((kind, draw(st.sampled_from(paths)), draw(EXTREMES) if kind == "set" else None))
    return edits


def _get(doc, path):
    for k in path:
        doc = doc[k]
    return doc


def _is_number(v):
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def apply(doc, edits):
    doc = copy.deepcopy(doc)
    for kind, path, value in edits:
        parent, ok = doc, True
        for k in path[:-1] if kind != "misspell" else path:
            try:
                parent = parent[k]
            except (KeyError, IndexError, TypeError):
                ok = False
                break
        if not ok:
            continue
        if kind == "misspell":
            if isinstance(parent, dict) and parent:
                key = next(iter(parent)) if value is None else value
                parent[key] = "misspelt"
            continue
        last = path[-1]
        try:
            if kind == "drop":
                del parent[last]
            else:
                parent[last] = value
        except (KeyError, IndexError, TypeError):
            pass
    return doc


def check_run(rc, err, cap_root: Path, out: Path, snapshot: dict):
    """The promise, for one run of a verb on a generated input."""
    assert "Traceback" not in err, err
    assert rc in (0, 2), (rc, err)
    if rc == 2:
        lines = [ln for ln in err.splitlines() if ln.strip()]
        assert len(lines) == 1, err
        m = ERROR.match(lines[0])
        assert m, f"no file and field named: {lines[0]}"
        assert str(cap_root) in m["file"] or m["file"].startswith(str(cap_root.parent)), lines[0]
        assert {p.name: p.read_bytes() for p in out.iterdir()} == snapshot, "an earlier output changed"
    return rc


def _fresh(base, tmp_path):
    root, out, snapshot = base
    cap = tmp_path / "cap"
    if cap.exists():
        shutil.rmtree(cap)
    shutil.copytree(root, cap)
    o = tmp_path / "out"
    if o.exists():
        shutil.rmtree(o)
    shutil.copytree(out, o)
    return cap, o, snapshot


@SETTINGS
@given(data=st.data())
def test_mutated_capture_json(base, tmp_path, capfd, data):
    from surgvision.io.geojson import read_instruments
    from surgvision.mapping.capture import read_capture

    cap, out, snapshot = _fresh(base, tmp_path)
    doc = json.loads((cap / "capture.json").read_text())
    edited = apply(doc, data.draw(mutations(doc), label="edits"))
    (cap / "capture.json").write_text(json.dumps(edited))  # NaN and infinities as the Python literals
    capfd.readouterr()
    rc = main(["--strict", "table", "map", str(cap), "--out", str(out), "--no-plot"])
    err = capfd.readouterr().err
    hypothesis.event(f"exit {rc}")
    if check_run(rc, err, cap, out, snapshot) == 0:
        os.environ["SURGVISION_STRICT"] = "1"
        try:
            c = read_capture(cap)  # the capture passes its own validation ...
        finally:
            del os.environ["SURGVISION_STRICT"]
        cls, polys = read_instruments(out / "location_map.geojson", c.classes)  # ... and so does the map
        assert all(np.isfinite(p).all() for p in polys)
        assert all(ln.startswith("WARNING: ") for ln in err.splitlines() if ln.strip()), err


@SETTINGS
@given(data=st.data(), name=st.sampled_from(["predictions.json", "gt.geojson", "gt_coco.json"]))
def test_mutated_predictions_and_ground_truth(base, tmp_path, capfd, data, name):
    cap, out, snapshot = _fresh(base, tmp_path)
    doc = json.loads((cap / name).read_text())
    (cap / name).write_text(json.dumps(apply(doc, data.draw(mutations(doc), label="edits"))))
    capfd.readouterr()
    kind = "coco" if name == "gt_coco.json" else "location_map"
    rc = main(["--strict", "table", "evaluate", str(cap), "--out", str(out / "eval"), "--gt", kind])
    err = capfd.readouterr().err
    hypothesis.event(f"{name}: exit {rc}")
    shutil.rmtree(out / "eval", ignore_errors=True)
    check_run(rc, err, cap, out, snapshot)
    if rc == 2:
        assert name in err, err


FILES = ["capture.json", "predictions.json", "gt.geojson", "gt_coco.json", "xyz/view_1.npy", "depth/view_2.png"]


@SETTINGS
@given(name=st.sampled_from(FILES), cut=st.floats(0.0, 1.0, exclude_max=True))
def test_truncated_capture_files(base, tmp_path, capfd, name, cut):
    cap, out, snapshot = _fresh(base, tmp_path)
    f = cap / name
    b = f.read_bytes()
    f.write_bytes(b[:int(cut * len(b))])
    capfd.readouterr()
    kind = "coco" if name == "gt_coco.json" else "location_map"
    rc = main(["--strict", "table", "evaluate", str(cap), "--out", str(out / "eval"), "--gt", kind])
    err = capfd.readouterr().err
    hypothesis.event(f"{name}: exit {rc}")
    snapshot = dict(snapshot)
    if rc == 2:  # evaluate writes nothing when it fails: the folder must not even appear
        assert not (out / "eval").exists()
    shutil.rmtree(out / "eval", ignore_errors=True)
    check_run(rc, err, cap, out, snapshot)
    if rc == 2:
        assert name.split("/")[-1] in err, err


@pytest.fixture(scope="module")
def pose_files(tmp_path_factory):
    """A hand-built tool model, two frames, their annotations and detections."""
    from surgvision.sim.tool import hand_built_model
    from surgvision.sim.video import simulate_video

    root = tmp_path_factory.mktemp("pose")
    ann = simulate_video(root / "v", 2, seed=5, smoke_every=0)
    hand_built_model().save(root / "m")
    assert main(["pose", "detect", str(root / "m"), str(root / "v"), "--gt", str(ann), "--out",
                 str(root / "pred.json")]) == 0
    (root / "train.yaml").write_text("rotation_range_deg: [270, 360]\nrotation_step_deg: 5\nflip: false\n"
                                     "regularisation: intent\nmining_rounds: 3\n")
    return root, ann


POSE_FILES = ["m.json", "m.npz", "annotations.json", "pred.json", "train.yaml"]


def _work_copy(root: Path, tmp_path: Path, name: str):
    """A fresh copy of ``root`` for one example, and the path of its file ``name``."""
    work = tmp_path / "w"
    if work.exists():
        shutil.rmtree(work)
    shutil.copytree(root, work)
    return work, (work / "v" / "annotations.json" if name == "annotations.json" else work / name)


@SETTINGS
@given(data=st.data(), name=st.sampled_from(["m.json", "annotations.json", "pred.json"]))
def test_mutated_pose_files(pose_files, tmp_path, capfd, data, name):
    root, ann = pose_files
    work, src = _work_copy(root, tmp_path, name)
    doc = json.loads(src.read_text())
    src.write_text(json.dumps(apply(doc, data.draw(mutations(doc), label="edits"))))
    frame = sorted((work / "v").glob("*.png"))[0]
    capfd.readouterr()
    if name == "m.json":
        rc = main(["--strict", "pose", "detect", str(work / "m"), str(frame), "--out", str(tmp_path / "r.json")])
    else:
        rc = main(["--strict", "pose", "evaluate", "--gt", str(work / "v" / "annotations.json"), "--pred",
                   str(work / "pred.json"), "--json"])
    err = capfd.readouterr().err
    hypothesis.event(f"{name}: exit {rc}")
    assert "Traceback" not in err and rc in (0, 2), err
    if rc == 2:
        lines = [ln for ln in err.splitlines() if ln.strip()]
        assert len(lines) == 1 and ERROR.match(lines[0]) and name in lines[0], err


@pytest.fixture(scope="module")
def settings_files(tmp_path_factory):
    """The small JSON files of calibration and mapping settings, and a classical detector's files."""
    from surgvision.detection.classical import ALIGNMENTS, ClassicalDetector
    from surgvision.geometry.viewpoints import PoseSampler, plan_to_dict

    root = tmp_path_factory.mktemp("settings")
    (root / "board.json").write_text(json.dumps({"type": "charuco", "cols": 8, "rows": 6, "square_mm": 30.0,
                                                 "marker_mm": 22.0, "dictionary": "DICT_5X5_100"}))
    (root / "intrinsics.json").write_text(json.dumps({"fx": 614.0, "fy": 614.0, "cx": 317.0, "cy": 249.0,
                                                      "width": 640, "height": 480}))
    (root / "handeye.json").write_text(json.dumps({"cam2ee": np.eye(4).tolist()}))
    sampler = PoseSampler()
    (root / "plan.json").write_text(json.dumps(plan_to_dict(sampler.plan(3, 0), sampler, 0)))
    (root / "plane.json").write_text(json.dumps({"normal": [0, 0, 1], "offset": 350.0}))
    det = ClassicalDetector(["a", "b"], 150, 2)
    a, k, n, d = len(ALIGNMENTS), 3, 3, 4
    det.threshold = 20.0
    det.mean, det.scale = np.zeros((a, k, d)), np.ones((a, k, d))
    det.coef, det.intercept = np.zeros((a, k, n, d)), np.zeros((a, k, n))
    det.stats = {}
    det.save(root / "det")
    return root


def _read_settings(path: Path):
    from surgvision.detection import load_detector
    from surgvision.geometry.board import Board
    from surgvision.geometry.camera import PinholeCamera
    from surgvision.geometry.handeye import read_poses
    from surgvision.geometry.plane import Plane
    from surgvision.io.jsonfile import read_json
    from surgvision.mapping.capture import hand_eye_from_dict

    if path.name.startswith("det."):
        return load_detector(path.with_name("det"))
    if path.name == "plan.json":
        return read_poses(path)
    d = read_json(path)
    reader = {"board.json": Board.from_dict, "intrinsics.json": PinholeCamera.from_dict,
              "handeye.json": hand_eye_from_dict, "plane.json": Plane.from_dict}[path.name]
    return reader(d, path)


SETTINGS_FILES = ["board.json", "intrinsics.json", "handeye.json", "plan.json", "plane.json", "det.json", "det.npz"]


@SETTINGS
@given(name=st.sampled_from(SETTINGS_FILES), cut=st.floats(0.0, 1.0, exclude_max=True), data=st.data())
def test_truncated_or_mutated_settings_and_detector_files(settings_files, tmp_path, name, cut, data):
    from surgvision.errors import InputError

    work, f = _work_copy(settings_files, tmp_path, name)
    if name.endswith(".json") and data.draw(st.booleans(), label="mutate"):
        doc = json.loads(f.read_text())
        f.write_text(json.dumps(apply(doc, data.draw(mutations(doc), label="edits"))))
        how = "mutated"
    else:
        b = f.read_bytes()
        f.write_bytes(b[:int(cut * len(b))])
        how = "truncated"
    os.environ["SURGVISION_STRICT"] = "1"
    try:
        _read_settings(f)
        hypothesis.event(f"{name} {how}: read")
    except InputError as e:  # the library's error: it names the file, and is one line
        hypothesis.event(f"{name} {how}: refused")
        assert e.source is not None and Path(e.source).name == name and "\n" not in str(e), str(e)
    finally:
        del os.environ["SURGVISION_STRICT"]


@SETTINGS
@given(name=st.sampled_from(POSE_FILES), cut=st.floats(0.0, 1.0, exclude_max=True))
def test_truncated_pose_files(pose_files, tmp_path, capfd, name, cut):
    from surgvision.errors import InputError
    from surgvision.pose.train import read_config

    root, ann = pose_files
    work, src = _work_copy(root, tmp_path, name)
    b = src.read_bytes()
    src.write_bytes(b[:int(cut * len(b))])
    frame = sorted((work / "v").glob("*.png"))[0]
    out = tmp_path / "o"
    out.mkdir(exist_ok=True)
    (out / "keep.json").write_text("[]")
    snapshot = {p.name: p.read_bytes() for p in out.iterdir()}
    capfd.readouterr()
    if name == "train.yaml":  # training itself is minutes: the configuration's reader is the verb's first step
        try:
            read_config(src)
            rc = 0
        except InputError as e:
            assert e.source == str(src) and "\n" not in str(e)
            rc = 2
    elif name in ("m.json", "m.npz"):
        rc = main(["pose", "detect", str(work / "m"), str(frame), "--out", str(out / "keep.json")])
    else:
        rc = main(["pose", "evaluate", "--gt", str(work / "v" / "annotations.json"), "--pred",
                   str(work / "pred.json"), "--json"])
    err = capfd.readouterr().err
    hypothesis.event(f"{name}: exit {rc}")
    assert "Traceback" not in err and rc in (0, 2), err
    if rc == 2 and name != "train.yaml":
        lines = [ln for ln in err.splitlines() if ln.strip()]
        assert len(lines) == 1 and lines[0].startswith("surgvision: error: ") and name in lines[0], err
        assert {p.name: p.read_bytes() for p in out.iterdir()} == snapshot
