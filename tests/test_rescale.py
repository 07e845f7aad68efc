"""Detection at the detector's pixel scale: views resampled by their depth or table plane."""

import numpy as np
import pytest

from surgvision.detection.instances import Instances
from surgvision.detection.rescale import predict_at_scale
from surgvision.errors import InputError


class BrightBlobs:
    """A stand-in detector: one instance per view, the pixels brighter than 128; it records the
    sizes it was shown."""

    def __init__(self):
        self.seen = []

    def predict(self, image, top=1):
        self.seen.append(image.shape[:2])
        m = image[..., 0] > 128
        return Instances(m[None], np.array([3]), np.array([0.9]), np.eye(4)[[2]])


def _view():
    img = np.zeros((120, 160, 3), np.uint8)
    img[30:70, 40:110] = 255  # a 70 x 40 px instrument
    img[90:96, 20:23] = 255   # and a small one, 3 px wide
    return img


@pytest.mark.parametrize("factor", [1.8, 0.6])
def test_masks_come_back_at_the_view_s_size_where_the_detector_saw_them(factor):
    det, img = BrightBlobs(), _view()
    inst = predict_at_scale(det, img, factor)
    assert det.seen == [(round(120 * factor), round(160 * factor))]
    truth = img[..., 0] > 128
    iou = (inst.masks[0] & truth).sum() / (inst.masks[0] | truth).sum()
    assert inst.masks.shape == (1, 120, 160) and iou > 0.95
    assert inst.class_ids.tolist() == [3] and inst.class_scores.argmax() == 2


def test_a_factor_near_one_detects_the_view_as_it_is_and_a_wild_one_is_refused():
    det, img = BrightBlobs(), _view()
    inst = predict_at_scale(det, img, 1.03)
    assert det.seen == [(120, 160)] and np.array_equal(inst.masks[0], img[..., 0] > 128)
    for bad in (0.05, 9.0, float("nan")):
        with pytest.raises(InputError, match="resampling factor") as e:
            predict_at_scale(det, img, bad)
        assert e.value.field == "px_per_mm"


def test_a_view_s_scale_from_its_depth_and_from_the_table_plane_agree(tmp_path):
    """Rendered A0 twin: the home view sees the table 640 mm away (615 px focal length: 0.96 px/mm);
    every view's scale from its depth equals the one from the principal ray and the table plane."""
    from surgvision.mapping.capture import read_capture
    from surgvision.mapping.detect_views import view_px_per_mm
    from surgvision.sim.rendered_capture import render_dataset
    from surgvision.sim.scene import Rig

    (path,) = render_dataset(tmp_path / "ds", 1, 4, seed=2, n_instruments=4, show_progress=False)
    cap = read_capture(path)
    by_depth = [view_px_per_mm(cap, v) for v in cap.views]
    assert by_depth[0] == pytest.approx(615.0 / 640.0, rel=0.02)
    cap.load_cloud = lambda view: None  # no depth: the plane fallback
    cap.table_plane = Rig.a0().plane
    by_plane = [view_px_per_mm(cap, v) for v in cap.views]
    assert by_plane == pytest.approx(by_depth, rel=0.02)
    assert len(set(np.round(by_plane, 3))) > 1  # the views differ in scale
    cap.table_plane = None
    with pytest.raises(InputError, match="table_plane"):
        view_px_per_mm(cap, cap.views[0])


def test_cli_detect_refuses_a_scale_that_is_not_positive(tmp_path, capsys):
    from surgvision.cli import main

    assert main(["table", "detect", str(tmp_path), "--model", str(tmp_path / "none"), "--px-per-mm", "-1"]) == 2
    err = capsys.readouterr().err
    assert "--px-per-mm" in err and "positive" in err and "Traceback" not in err
