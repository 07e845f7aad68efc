"""Mask R-CNN backend (torchvision): training, files, resume, bad checkpoints, the missing extra.

Tiny models at a small input size, a few steps each: seconds on the CPU."""

import json
import os
import sys

import numpy as np
import pytest

from surgvision.cli import main
from surgvision.errors import InputError

torch = pytest.importorskip("torch", reason="the maskrcnn extra is not installed (pip install 'surgvision[maskrcnn]')")
pytest.importorskip("torchvision")

from surgvision.detection import load_detector
from surgvision.detection import maskrcnn as mr
from surgvision.io.images import read_rgb

SMALL = {"min_size": 160, "max_size": 224, "batch_size": 2, "save_every": 1, "warmup_steps": 0, "device": "cpu"}


@pytest.fixture(scope="module")
def toy(tmp_path_factory):
    from dataclasses import replace

    from surgvision.sim.compose import compose_dataset
    from surgvision.sim.cutouts import CutoutSet, procedural_cutouts

    full = procedural_cutouts()
    cs = CutoutSet(["inst_00", "inst_01"], [[replace(c, class_id=k + 1) for c in full.cutouts[(0, 9)[k]]]
                                            for k in range(2)], full.cloths, full.cloth_px_per_mm)
    return compose_dataset(cs, 4, tmp_path_factory.mktemp("toy"), seed=3, n_min=1, n_max=2, empty_every=0,
                           show_progress=False)


def test_training_steps_decrease_the_loss_on_a_fixed_batch(toy):
    ds = mr.LabelledImages(toy)
    cfg = mr.MaskRCNNConfig(**SMALL)
    model = mr.build_model(2, cfg)
    model.train()
    imgs, targets = mr._collate([ds.item(0), ds.item(1)])
    opt = torch.optim.SGD(model.parameters(), lr=0.01, momentum=0.9)

    def loss():
        return sum(model(imgs, targets).values())

    torch.manual_seed(0)
    first = float(loss().detach())
    for _ in range(8):
        opt.zero_grad()
        loss().backward()
        opt.step()
    torch.manual_seed(0)
    assert float(loss().detach()) < 0.8 * first


def test_save_load_predict_round_trip(toy, tmp_path):
    det = mr.MaskRCNNDetector(["inst_00", "inst_01"], mr.MaskRCNNConfig(**SMALL, score_threshold=0.0))
    det.save(tmp_path / "m")
    back = load_detector(tmp_path / "m")
    assert isinstance(back, mr.MaskRCNNDetector) and back.class_names == det.class_names
    img = read_rgb(toy / "im_1.png")
    a, b = det.predict(img), back.predict(img)
    assert len(a.scores) > 0
    np.testing.assert_array_equal(a.masks, b.masks)
    np.testing.assert_array_equal(a.class_ids, b.class_ids)
    np.testing.assert_allclose(a.scores, b.scores, rtol=1e-6)
    assert a.masks.shape[1:] == img.shape[:2] and a.masks.dtype == bool


def test_an_interrupted_and_resumed_run_equals_the_uninterrupted_one(toy, tmp_path, capsys):
    flags = ["--epochs", "2", "--min-size", "160", "--batch-size", "2", "--device", "cpu", "--seed", "5"]

    def train(run, *extra):
        return main(["table", "train", "--backend", "maskrcnn", "--data", str(toy), "--out", str(run), *flags, *extra])

    assert train(tmp_path / "whole") == 0
    capsys.readouterr()
    assert train(tmp_path / "cut", "--max-steps", "3") == 0  # 2 batches per epoch: stops inside epoch 2
    assert "stopped early" in capsys.readouterr().out
    ck = torch.load(tmp_path / "cut" / "last.pt", weights_only=True)
    assert (ck["epoch"], ck["step"], ck["position"]) == (1, 3, 1)
    assert train(tmp_path / "cut") == 0
    run = tmp_path / "cut"
    hist = json.loads((run / "history.json").read_text())
    assert [h["step"] for h in hist if "loss" in h] == [1, 2, 3, 4]  # the step counter went on
    assert torch.load(run / "last.pt", weights_only=True)["step"] == 4
    assert (run / "losses.png").stat().st_size > 0 and (run / "model.json").is_file()
    # the exported model predicts through the common interface
    res = load_detector(run).predict(read_rgb(toy / "im_2.png"), min_score=0.0).to_coco(7)
    assert all(r["image_id"] == 7 and r["category_id"] in (1, 2) for r in res)
    a = torch.load(tmp_path / "whole" / "model.pt", weights_only=True)
    b = torch.load(tmp_path / "cut" / "model.pt", weights_only=True)
    assert a.keys() == b.keys()
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=0, atol=1e-6, msg=k)
    losses = [[h["loss"] for h in json.loads((tmp_path / r / "history.json").read_text()) if "loss" in h]
              for r in ("whole", "cut")]
    assert len(losses[0]) == 4 and losses[0] == losses[1]


def test_other_architecture_and_truncated_files_are_refused(tmp_path, capsys):
    det = mr.MaskRCNNDetector(["a", "b"], mr.MaskRCNNConfig(**SMALL))
    det.save(tmp_path / "m")
    other = mr.build_model(3, mr.MaskRCNNConfig(**SMALL))  # 3 classes: other head shapes
    torch.save(other.state_dict(), tmp_path / "m.pt")
    with pytest.raises(InputError, match="another architecture"):
        mr.load_maskrcnn(tmp_path / "m")
    det.save(tmp_path / "t")
    data = (tmp_path / "t.pt").read_bytes()
    (tmp_path / "t.pt").write_bytes(data[: len(data) // 2])
    with pytest.raises(InputError, match="truncated"):
        mr.load_maskrcnn(tmp_path / "t")
    assert main(["table", "val", "--model", str(tmp_path / "t"), "--data", str(tmp_path)]) == 2
    assert "t.pt" in capsys.readouterr().err
    meta = json.loads((tmp_path / "m.json").read_text())
    meta["version"] = 99
    (tmp_path / "m.json").write_text(json.dumps(meta))
    with pytest.raises(InputError, match="version"):
        mr.load_maskrcnn(tmp_path / "m")


def test_a_pickled_object_in_a_checkpoint_is_not_executed(tmp_path):
    det = mr.MaskRCNNDetector(["a", "b"], mr.MaskRCNNConfig(**SMALL))
    det.save(tmp_path / "m")

    marker = tmp_path / "payload-ran"

    class Evil:
        def __reduce__(self):
            return (os.mkdir, (str(marker),))

    torch.save({"x": Evil()}, tmp_path / "m.pt")
    with pytest.raises(InputError, match="unreadable"):
        mr.load_maskrcnn(tmp_path / "m")
    assert not marker.exists()
    # the same file unpickled without weights_only would run it: the marker shows the payload is live
    torch.load(tmp_path / "m.pt", weights_only=False)
    assert marker.is_dir()


def test_without_torch_the_message_names_the_extra(monkeypatch, tmp_path, capsys):
    monkeypatch.setitem(sys.modules, "torch", None)
    with pytest.raises(InputError, match=r"surgvision\[maskrcnn\]"):
        mr.require_torch()
    assert main(["table", "train", "--backend", "maskrcnn", "--data", str(tmp_path), "--out", str(tmp_path / "r")]) == 2
    assert "surgvision[maskrcnn]" in capsys.readouterr().err


def test_maskrcnn_options_are_refused_for_the_classical_backend(tmp_path, capsys):
    assert main(["table", "train", "--data", str(tmp_path), "--out", str(tmp_path / "m"), "--epochs", "3"]) == 2
    assert "--epochs" in capsys.readouterr().err


def test_predictions_carry_the_box_heads_class_distribution(toy):
    det = mr.MaskRCNNDetector(["inst_00", "inst_01"], mr.MaskRCNNConfig(**SMALL, score_threshold=0.0))
    img = read_rgb(toy / "im_1.png")
    inst = det.predict(img)
    assert len(inst.scores) > 0 and inst.class_scores.shape == (len(inst.scores), 2)
    np.testing.assert_allclose(inst.class_scores.sum(axis=1), 1.0, atol=1e-9)
    # a detection's score is its proposal's softmax for its label, p_label = class_scores[label] * (1 - p_bg):
    # renormalising without the background can only raise it
    rows = np.take_along_axis(inst.class_scores, (inst.class_ids - 1)[:, None], axis=1)[:, 0]
    assert np.all(rows >= inst.scores - 1e-6)
    assert "postprocess_detections" not in vars(det.model.roi_heads)  # the patch is undone
    recs = inst.to_coco(3)
    assert all(len(r["class_scores"]) == 2 for r in recs)
