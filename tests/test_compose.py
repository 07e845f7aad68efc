"""Composed training images, training from them, and training resume."""

import json
from dataclasses import replace

import cv2
import numpy as np
import pytest

from surgvision.cli import main
from surgvision.detection import classical, train_detector, validate_detector
from surgvision.io.coco import decode_mask
from surgvision.sim.compose import compose_dataset
from surgvision.sim.cutouts import CutoutSet, procedural_cutouts


def _four_classes():
    full = procedural_cutouts()
    return CutoutSet([f"inst_{k:02d}" for k in range(4)],
                     [[replace(c, class_id=k + 1) for c in full.cutouts[(0, 3, 9, 12)[k]]] for k in range(4)],
                     full.cloths, full.cloth_px_per_mm)


@pytest.fixture(scope="module")
def composed(tmp_path_factory):
    return compose_dataset(_four_classes(), 24, tmp_path_factory.mktemp("ds"), seed=1, n_min=1, n_max=3,
                           empty_every=6, show_progress=False)


def test_composed_labels_and_coco_agree(composed):
    ann = json.loads((composed / "annotations.json").read_text())
    assert len(ann["images"]) == 24 and [c["name"] for c in ann["categories"]] == [f"inst_{k:02d}" for k in range(4)]
    by_image = {}
    for a in ann["annotations"]:
        by_image.setdefault(a["image_id"], []).append(a)
    for im in ann["images"]:
        lab = cv2.imread(str(composed / "masks" / im["file_name"]), cv2.IMREAD_UNCHANGED)
        assert set(np.unique(lab)) - {0} == {a["category_id"] for a in by_image.get(im["id"], [])}
        for a in by_image.get(im["id"], []):
            np.testing.assert_array_equal(decode_mask(a["segmentation"]), lab == a["category_id"])
    # every sixth image is an empty table
    assert all(i not in by_image for i in (6, 12, 18, 24))
    assert json.loads((composed / "compose.json").read_text())["format"] == "surgvision.composed"


def test_compose_resumes_identically(composed, tmp_path):
    import shutil

    ds = shutil.copytree(composed, tmp_path / "ds")
    before = (ds / "im_5.png").read_bytes()
    (ds / "im_5.png").unlink()
    mtime = (ds / "im_4.png").stat().st_mtime_ns
    compose_dataset(_four_classes(), 24, ds, seed=1, n_min=1, n_max=3, empty_every=6, show_progress=False)
    assert (ds / "im_5.png").read_bytes() == before
    assert (ds / "im_4.png").stat().st_mtime_ns == mtime


def test_train_on_composed_and_validate_on_other_composed(composed, tmp_path):
    det = train_detector(composed, out=tmp_path / "m", show_progress=False)
    assert det.class_names == [f"inst_{k:02d}" for k in range(4)]
    assert not (tmp_path / "m.cache").exists()  # the feature cache goes once the model is written
    other = compose_dataset(_four_classes(), 8, tmp_path / "val", seed=7, n_min=2, n_max=4, empty_every=0,
                            show_progress=False)
    report, _, _ = validate_detector(det, other, show_progress=False)
    # four clearly different drawn shapes: most are found and named
    assert report["segm"]["AP50"] >= 60


def test_interrupted_training_resumes_from_the_cache(composed, tmp_path, monkeypatch):
    real = classical.instance_features
    calls = {"n": 0}

    def counting(*a, **k):
        calls["n"] += 1
        if stop["on"] and calls["n"] == stop["at"]:
            raise KeyboardInterrupt
        return real(*a, **k)

    stop = {"on": False}
    monkeypatch.setattr(classical, "instance_features", counting)
    ref = train_detector(composed, out=tmp_path / "ref", show_progress=False)
    uncached = calls["n"]  # features computed by a run without a cache to resume from
    stop["on"], stop["at"], calls["n"] = True, uncached // 2, 0  # halfway: some images are cached, some not
    with pytest.raises(KeyboardInterrupt):
        train_detector(composed, out=tmp_path / "m", show_progress=False)
    assert any((tmp_path / "m.cache").iterdir())
    assert not (tmp_path / "m.json").exists()
    stop["on"], calls["n"] = False, 0
    det = train_detector(composed, out=tmp_path / "m", show_progress=False)
    assert calls["n"] < uncached and uncached >= 40  # the resumed run skipped the cached images
    np.testing.assert_allclose(det.coef, ref.coef)
    np.testing.assert_allclose(det.intercept, ref.intercept)


def test_labelled_folder_without_empty_tables_is_refused(composed, tmp_path, capsys):
    import shutil

    ds = shutil.copytree(composed, tmp_path / "ds")
    ann = json.loads((ds / "annotations.json").read_text())
    busy = {a["image_id"] for a in ann["annotations"]}
    for im in ann["images"]:
        if im["id"] not in busy:
            (ds / im["file_name"]).unlink()
            (ds / "masks" / im["file_name"]).unlink()
    assert main(["table", "train", "--data", str(ds), "--out", str(tmp_path / "m")]) == 2
    assert "empty tables" in capsys.readouterr().err


def test_cli_compose(tmp_path, capsys):
    assert main(["table", "compose", "--n", "3", "--per-image", "1,2", "--out", str(tmp_path / "c")]) == 0
    assert len(list((tmp_path / "c" / "masks").glob("*.png"))) == 3
    assert main(["table", "compose", "--n", "3", "--per-image", "3,1", "--out", str(tmp_path / "d")]) == 2
