"""Per-view detector: classical backend, COCO AP, model files, bad input, real images."""

import shutil

import cv2
import numpy as np
import pytest

from surgvision.cli import main
from surgvision.data import dataset
from surgvision.detection import classical, train_detector, validate_detector
from surgvision.detection.classical import load_classical
from surgvision.detection.datasets import TrainingSample, list_singles
from surgvision.detection.metrics import coco_ap
from surgvision.errors import InputError
from surgvision.io.coco import encode_mask
from surgvision.io.images import read_mask, read_rgb
from surgvision.sim.singles import write_labelled, write_singles


def test_finds_and_names_rendered_instruments(trained, tmp_path):
    det, _ = trained
    labelled = write_labelled(tmp_path / "val")
    report, gt, results = validate_detector(det, labelled, show_progress=False)
    # three images with every class once, drawn by the simulator: the truth is known exactly
    assert report["instances"] == 9
    assert np.trace(np.array(report["confusion"])[:, :3]) >= 8
    assert report["segm"]["AP50"] >= 80 and report["bbox"]["AP50"] >= 80


@pytest.mark.parametrize("n_classes", [1, 2])
def test_one_and_two_class_detectors_name_their_instruments(tmp_path, n_classes):
    """scikit-learn fits a binary problem with one logit and refuses a single class; the heads
    must still give the instrument's class a clear probability (a tied 0.5 means they learnt nothing)."""
    from surgvision.detection import Detector
    from surgvision.io.images import read_rgb

    root = write_singles(tmp_path / "s", n_classes=n_classes)
    det = train_detector(root, show_progress=False)
    assert isinstance(det, Detector) and det.backend == "classical"
    for k in range(n_classes):
        inst = det.predict(read_rgb(root / f"inst_{k:02d}" / f"inst_{k:02d}_1.png"), top=1)
        assert inst.class_ids.tolist() == [k + 1] and inst.scores[0] > 0.9


def test_model_round_trip_gives_identical_predictions(trained, tmp_path):
    det, path = trained
    again = load_classical(path)
    img = cv2.cvtColor(cv2.imread(str(write_labelled(tmp_path / "v") / "im_1.png")), cv2.COLOR_BGR2RGB)
    a, b = det.predict(img), again.predict(img)
    assert np.array_equal(a.masks, b.masks) and np.array_equal(a.class_ids, b.class_ids)
    np.testing.assert_allclose(a.scores, b.scores)


def test_instance_mask_drops_the_halo_that_the_component_keeps():
    """A bright bar with a faint shadow hugging it (3 px, HALO): the shadow (Lab distance 14.7 to the
    cloth, between the threshold 10 and 1.5 times it) joins the component but not the output mask."""
    assert classical.HALO == 3
    im = np.full((120, 200, 3), 128, np.uint8)
    im[47:73, 37:163] = 108
    im[50:70, 40:160] = 230
    bar = np.zeros(im.shape[:2], bool)
    bar[50:70, 40:160] = True
    assert 10 < classical.cloth_distance(im)[48, 100] < 15
    [(component, mask)] = classical.instance_masks(im, 10.0, 50)
    assert component[48, 100] and not mask[48, 100]
    assert np.array_equal(mask, bar) and not (mask & ~component).any()
    assert component.sum() > 1.3 * bar.sum()


def test_instance_mask_keeps_a_thin_part_that_is_weak_all_along():
    """A ring handle or a mirror's shaft, resampled to the detector's scale, is weak all along: a
    faint line 2 px wide and 60 px long leaving the bright bar is in the output mask, so the mask's
    minimal-area rectangle reaches the line's end. A 3 x 3 opening of the foreground used to erase it."""
    im = np.full((120, 260, 3), 128, np.uint8)
    im[50:70, 40:160] = 230
    im[59:61, 160:220] = 108  # the faint line, as far from the cloth as the shadow above
    assert 10 < classical.cloth_distance(im)[60, 200] < 15
    [(component, mask)] = classical.instance_masks(im, 10.0, 50)
    assert mask[60, 190] and mask[60, 215]
    # the strong bar (its blur included) ends at column 160: the line's first HALO = 3 px off it are halo
    assert not mask[60, 163] and mask[60, 164]
    (_, _), (w, h), _ = cv2.minAreaRect(np.argwhere(mask)[:, ::-1].astype(np.float32))
    assert max(w, h) > 175  # bar 120 + line 60, less the 3 px of the line next to the bar


def test_instance_mask_bridges_a_seam_of_one_pixel():
    """A seam across a bright bar (a joint, a hinge) leaves a one-pixel gap in its strong pixels; the
    mask's 3 x 3 closing bridges it, so the mask stays in one piece like the component."""
    im = np.full((120, 200, 3), 128, np.uint8)
    im[50:70, 40:160] = 230
    im[50:70, 99:102] = 128  # cloth-coloured: after the Lab conversion's blur only column 100 is weak
    d = classical.cloth_distance(im)
    assert d[60, 100] < 15 < d[60, 99] and d[60, 101] > 15
    [(component, mask)] = classical.instance_masks(im, 10.0, 50)
    assert component[50:70, 100].all() and mask[52:68, 100].all()
    assert cv2.connectedComponents(mask.astype(np.uint8))[0] == 2  # the cloth and one piece


def test_instance_mask_smaller_than_min_area_is_the_component():
    """A thin bright line in a faint halo: its narrowed mask (474 px) is smaller than a ``min_area`` of
    500, so the instance keeps its component (1196 px) as mask; at 400 it keeps the narrowed one."""
    im = np.full((120, 200, 3), 128, np.uint8)
    im[55:65, 40:160] = 108
    im[60, 40:160] = 200
    [(component, narrowed)] = classical.instance_masks(im, 10.0, 400)
    assert narrowed.sum() < 500 <= component.sum() and not np.array_equal(narrowed, component)
    [(component, mask)] = classical.instance_masks(im, 10.0, 500)
    assert np.array_equal(mask, component)


def test_foreground_drops_specks_but_keeps_a_line_one_pixel_wide():
    """Step 1 drops specks of fewer than SPECK pixels (noise), not structures thinner than 3 px."""
    im = np.full((100, 200, 3), 128, np.uint8)
    im[20, 20] = 255  # a speck: 5 pixels beyond the threshold after the Lab conversion's 3 x 3 blur
    im[20:22, 80:82] = 255  # a blob: 12 pixels beyond it
    im[60, 30:170] = 170  # a line one pixel wide, also after the blur
    d = classical.cloth_distance(im)
    assert (d[15:27, 15:27] > 10.0).sum() == 5 and (d[15:27, 75:87] > 10.0).sum() == 12
    assert (d[55:66, 100] > 10.0).sum() == 1
    fg = classical.foreground(im, 10.0)
    assert not fg[15:27, 15:27].any()
    assert fg[20:22, 80:82].all()
    assert fg[60, 40:160].all()


def test_the_table_edge_in_an_empty_table_photo_does_not_raise_the_threshold():
    """The threshold describes the cloth: the same cloth with the table's edge along the top of the
    frame (4 % of the pixels, far from the cloth colour) or a tool half in view must give the same
    threshold. Taken over all pixels, the 99.9th percentile would be the edge's distance."""
    rng = np.random.default_rng(3)
    cloth = np.clip(rng.normal(128, 6, (240, 320, 3)), 0, 255).astype(np.uint8)
    cloth = cv2.GaussianBlur(cloth, (0, 0), 1.5)
    edge = cloth.copy()
    edge[:10] = (230, 140, 90)  # the orange table top beyond the cloth
    tool = cloth.copy()
    tool[100:110, 280:] = 220  # a shaft entering from the right
    speck = cloth.copy()
    speck[50:52, 60:62] = 230  # a speck of the cloth itself stays in
    clean = classical.fit_threshold([cloth], floor=3.0)
    assert classical.fit_threshold([edge], floor=3.0) == pytest.approx(clean, rel=0.05)
    assert classical.fit_threshold([tool], floor=3.0) == pytest.approx(clean, rel=0.05)
    assert np.percentile(classical.cloth_distance(edge), 99.9) > 3 * clean  # what the old rule took
    assert not classical.non_cloth(classical.cloth_distance(speck) > 3 * clean).any()

def test_unique_scores_by_hand():
    """Both instances prefer class 1. Jointly, (0->2, 1->1) has log .4 + log .7 = -1.27 against
    log .6 + log .1 = -2.81 for (0->1, 1->2): instance 0 is demoted on class 1."""
    S = classical.unique_scores([[0.6, 0.4], [0.7, 0.1]], demote=0.5)
    np.testing.assert_allclose(S, [[0.3, 0.4], [0.7, 0.05]])
    # more instances than classes: the third is matched to nothing and demoted everywhere
    S = classical.unique_scores([[0.9, 0.1], [0.2, 0.8], [0.5, 0.5]], demote=0.5)
    np.testing.assert_allclose(S, [[0.9, 0.05], [0.1, 0.8], [0.25, 0.25]])
    assert classical.unique_scores(np.zeros((0, 3))).shape == (0, 3)


def test_first_guesses_name_each_class_once(trained, monkeypatch):
    """Two instruments that both look most like class 1 (0.8 and 0.9): the joint labelling gives the
    first class 2 (log .2 + log .9 > log .8 + log .1), and its first guess must be class 2 although
    its demoted class 1 scores 0.4 > 0.2. A map reads the first guesses: a class named twice in one
    view is a conflict for the paper's voting."""
    det, _ = trained
    im = np.full((120, 200, 3), 128, np.uint8)
    im[20:40, 20:180] = 230
    im[80:100, 20:180] = 230
    probs = iter([np.array([0.0, 0.8, 0.2, 0.0]), np.array([0.0, 0.9, 0.1, 0.0])])
    monkeypatch.setattr(det, "class_probabilities", lambda feats, border=False: next(probs))
    monkeypatch.setattr(det, "threshold", 10.0)
    inst = det.predict(im, top=1)
    assert sorted(inst.class_ids.tolist()) == [1, 2]
    first = inst.class_ids[np.argmax([m[30].any() for m in inst.masks])]
    assert first == 2 and inst.scores[inst.class_ids == 2][0] == pytest.approx(0.2)


def test_truncations_are_cut_by_the_frame():
    img = np.random.default_rng(0).integers(0, 255, (120, 160, 3), np.uint8)
    mask = np.zeros((120, 160), bool)
    mask[40:50, 20:140] = True  # a bar, long along x
    assert not classical.touches_border(mask)
    assert classical.touches_border(mask[:, 25:])
    cuts = classical.truncations(img, mask, np.random.default_rng(1), n=40, min_area=1)
    assert len(cuts) == 40
    for im, m in cuts:
        assert im.shape[:2] == m.shape and classical.touches_border(m)
        kept = m.sum() / mask.sum()
        assert 0.2 <= kept <= 0.95  # 25 to 90 % of the extent along the cut axis stays in view
        # a crop of the view, not a new image: its pixels are those of the original
        assert np.shares_memory(im, img)
    again = classical.truncations(img, mask, np.random.default_rng(1), n=40, min_area=1)
    assert all(np.array_equal(a[1], b[1]) for a, b in zip(cuts, again))


def test_frame_cuts_depend_on_the_seed_and_the_image_not_on_the_path_spelling():
    draw = lambda name, seed=0: classical._sample_rng(name, seed).random(4)  # noqa: E731
    a = draw("/data/rsn/singles/inst_03/inst_03_7.png")
    assert np.array_equal(a, draw("../rsn/singles/inst_03/inst_03_7.png"))
    assert not np.array_equal(a, draw("/data/rsn/singles/inst_03/inst_03_8.png"))
    assert not np.array_equal(a, draw("/data/rsn/singles/inst_03/inst_03_7.png", seed=1))


def test_coarsened_is_what_a_coarser_camera_sees_at_the_same_size():
    # second method: numpy's block means, for a checkerboard whose 2 x 2 blocks a camera twice as coarse averages
    yy, xx = np.mgrid[:48, :64]
    board = np.repeat((((yy + xx) % 2) * 200 + 20).astype(np.uint8)[..., None], 3, axis=2)
    blocks = board.reshape(24, 2, 32, 2, 3).mean(axis=(1, 3))
    out = classical.coarsened(board, 2.0)
    assert out.shape == board.shape and out.dtype == np.uint8
    assert np.abs(out.astype(float) - blocks.mean()).max() <= 1.0 and np.ptp(blocks) == 0
    assert np.array_equal(classical.coarsened(board, 1.0), board)
    # an edge survives but is smeared over about the factor in pixels
    step = np.zeros((40, 80, 3), np.uint8)
    step[:, 40:] = 255
    row = classical.coarsened(step, 2.0)[20, :, 0].astype(int)
    assert row[:37].max() == 0 and row[43:].min() == 255 and 0 < row[39] < 255
    with pytest.raises(InputError, match="factor"):
        classical.coarsened(board, 0.5)


def test_each_training_photo_is_also_learnt_coarser(trained, singles):
    """Step 8: the photo as it is gives the rows it gave before; its coarse copy adds rows of the same
    class, with other features."""
    det, path = trained
    assert det.stats["coarse_copies"] == classical.COARSE_COPIES == 1 == load_classical(path).coarse_copies
    v = list_singles(singles)[0][0]
    im = read_rgb(v.image)
    gt = read_mask(v.mask, im.shape).astype(bool)
    smp = TrainingSample(v.image, (v.image, v.mask), lambda: (im, [(gt, v.class_id)]))
    plain, coarse = classical.ClassicalDetector(det.class_names, coarse_copies=0), classical.ClassicalDetector(det.class_names)
    plain.threshold = coarse.threshold = det.threshold
    a, b = plain._sample_copies(smp, 0), coarse._sample_copies(smp, 0)
    n = len(a[1])
    np.testing.assert_array_equal(b[0][:n], a[0])
    assert len(b[1]) > n and set(b[1][n:].tolist()) == set(a[1].tolist()) == {v.class_id}
    assert not np.allclose(b[0][n:n + 4], a[0][:4])  # the whole instance, coarser
    for bad in (-1, 1.9, True):
        with pytest.raises(InputError, match="coarse_copies"):
            classical.ClassicalDetector(["a"], coarse_copies=bad)


def test_instances_cut_by_the_frame_use_the_border_head(trained, tmp_path):
    """Make the interior head say class 2 for everything: an instrument cut by the frame keeps
    its class and score (border head alone), the whole ones turn to class 2 (both heads)."""
    det, path = trained
    d = write_labelled(tmp_path / "v")
    img = cv2.cvtColor(cv2.imread(str(d / "im_1.png")), cv2.COLOR_BGR2RGB)
    lab = cv2.imread(str(d / "masks" / "im_1.png"), cv2.IMREAD_UNCHANGED)
    top = int(np.nonzero((lab == 1).any(axis=1))[0].mean())
    cut = np.ascontiguousarray(img[top:])  # instrument 1 now leaves the view at the top
    forced = load_classical(path)
    forced.coef[:, 0] = 0.0  # the interior head of every alignment
    forced.intercept[:, 0] = -50.0
    forced.intercept[:, 0, 2] = 50.0
    a, b = det.predict(cut, top=1, unique=False), forced.predict(cut, top=1, unique=False)
    assert np.array_equal(a.masks, b.masks) and len(a.masks) == 3
    edge = np.array([classical.touches_border(m) for m in a.masks])
    assert edge.sum() == 1
    assert a.class_ids[edge] == b.class_ids[edge] == 1
    np.testing.assert_allclose(a.scores[edge], b.scores[edge])
    assert (b.class_ids[~edge] == 2).all() and (a.class_ids[~edge] != 2).any()


def test_border_members_are_averaged_by_hand():
    """Two border members say (0.9, 0.1) and (0.5, 0.5) for classes (a, b), whatever the features;
    the interior head says (0.3, 0.7). An instance cut by the frame gets their mean (0.7, 0.3)
    (a geometric mean would give 0.75, 0.25); a whole one the normalised geometric mean of that
    and the interior head, (sqrt(.21), sqrt(.21)) normalised: (0.5, 0.5)."""
    det = classical.ClassicalDetector(["a", "b"], border_members=2)
    A = len(classical.ALIGNMENTS)
    det.mean, det.scale = np.zeros((A, 3, 1)), np.ones((A, 3, 1))
    det.coef = np.zeros((A, 3, 3, 1))
    det.intercept = np.log(np.array([[1e-9, 0.3, 0.7], [1e-9, 0.9, 0.1], [1e-9, 0.5, 0.5]]))[None].repeat(A, 0)
    feats = np.random.default_rng(0).normal(size=(4, A, 1))
    np.testing.assert_allclose(det.class_probabilities(feats, border=True), [0, 0.7, 0.3], atol=1e-6)
    np.testing.assert_allclose(det.class_probabilities(feats, border=False), [0, 0.5, 0.5], atol=1e-6)


def test_border_members_learn_from_their_own_cuts(trained):
    det, _ = trained
    K = classical.BORDER_MEMBERS
    assert det.coef.shape[1] == 1 + K and det.stats["border_members"] == K
    # each member saw other cuts: no two have the same coefficients
    flat = det.coef[0, 1:].reshape(K, -1)
    assert min(np.abs(flat[i] - flat[j]).max() for i in range(K) for j in range(i)) > 1e-4


def _gt_two_instances():
    m1 = np.zeros((40, 60), bool)
    m1[5:15, 5:25] = True
    m2 = np.zeros((40, 60), bool)
    m2[25:35, 30:55] = True
    anns = [{"id": k + 1, "image_id": 1, "category_id": 1, "iscrowd": 0, "area": float(m.sum()),
             "segmentation": encode_mask(m), "bbox": list(map(float, cv2.boundingRect(m.astype(np.uint8))))}
            for k, m in enumerate((m1, m2))]
    gt = {"images": [{"id": 1, "height": 40, "width": 60}], "annotations": anns,
          "categories": [{"id": 1, "name": "a"}, {"id": 2, "name": "b"}]}
    return gt, m1, m2


def _res(m, cat, score):
    return {"image_id": 1, "category_id": cat, "score": score, "segmentation": encode_mask(m),
            "bbox": list(map(float, cv2.boundingRect(m.astype(np.uint8))))}


def test_ap_by_hand():
    gt, m1, m2 = _gt_two_instances()
    assert coco_ap(gt, [_res(m1, 1, 0.9), _res(m2, 1, 0.8)])["segm"]["AP"] == 100.0
    # one of two found, no false positive: precision 1 up to recall 0.5 -> 51 of COCO's 101 recall points
    r = coco_ap(gt, [_res(m1, 1, 0.9)])
    assert r["segm"]["AP50"] == pytest.approx(50.5, abs=0.1) and r["bbox"]["AP50"] == pytest.approx(50.5, abs=0.1)
    # its precision-recall curve: 1 up to recall 0.5, then nothing found
    pr = np.array(r["segm"]["pr50"])
    assert len(pr) == 101 and (pr[:51] == 1).all() and (pr[51:] == 0).all()
    # the right masks with the wrong class score nothing for class a
    assert coco_ap(gt, [_res(m1, 2, 0.9), _res(m2, 2, 0.8)])["segm"]["per_class_AP"]["a"] == 0.0


def _copy(singles, tmp_path):
    dst = tmp_path / "s"
    shutil.copytree(singles, dst)
    return dst


def test_bad_singles_folders(singles, tmp_path):
    d = _copy(singles, tmp_path)
    (d / "inst_01" / "masks" / "inst_01_2.png").unlink()
    with pytest.raises(InputError, match="without its mask"):
        train_detector(d, show_progress=False)
    d = _copy(singles, tmp_path / "b")
    cv2.imwrite(str(d / "inst_00" / "masks" / "inst_00_1.png"), np.zeros((10, 10), np.uint8))
    with pytest.raises(InputError, match="mask is 10x10"):
        train_detector(d, show_progress=False)
    d = _copy(singles, tmp_path / "c")
    cv2.imwrite(str(d / "inst_00" / "masks" / "inst_00_1.png"), np.zeros((240, 320), np.uint8))
    with pytest.raises(InputError, match="empty mask"):
        train_detector(d, show_progress=False)
    d = _copy(singles, tmp_path / "d")
    (d / "inst_02" / "inst_02_3.png").write_bytes(b"\x89PNG\r\n\x1a\n truncated")
    with pytest.raises(InputError, match="corrupt image"):
        train_detector(d, show_progress=False)
    d = _copy(singles, tmp_path / "e")
    for p in (d / "BG").iterdir():
        p.unlink()
    with pytest.raises(InputError, match="background folder has no images"):
        train_detector(d, show_progress=False)


def test_photo_names_win_over_their_folder(singles, tmp_path, caplog):
    """The published singles have inst_00's photos in inst_04/ and the reverse; a photo's own name
    labels it, with a warning naming the folder."""
    from surgvision.detection.datasets import list_singles

    d = _copy(singles, tmp_path)
    ref = {v.image.name: v.class_id for v in list_singles(d)[0]}
    (d / "inst_00").rename(d / "tmp")
    (d / "inst_02").rename(d / "inst_00")
    (d / "tmp").rename(d / "inst_02")
    with caplog.at_level("WARNING"):
        views, _, _ = list_singles(d)
    moved = [v for v in views if v.image.parent.name == "inst_02"]
    assert moved and all(v.image.name.startswith("inst_00") and v.class_id == 1 for v in moved)
    assert {v.image.name: v.class_id for v in views} == ref
    assert "inst_02: photos named inst_00" in caplog.text and "file names" in caplog.text
    for q in [*(d / "inst_02").glob("inst_00_*.png"), *(d / "inst_02" / "masks").glob("inst_00_*.png")]:
        q.rename(q.parent / q.name.replace("inst_00", "inst_99"))
    with pytest.raises(InputError, match="no class folder inst_99"):
        list_singles(d)


def test_bad_model_files(trained, tmp_path, capsys):
    _, path = trained
    j = path.with_suffix(".json").read_text()
    (tmp_path / "v.json").write_text(j.replace('"version": 3', '"version": 99'))
    shutil.copy(path.with_suffix(".npz"), tmp_path / "v.npz")
    with pytest.raises(InputError, match="version 99"):
        load_classical(tmp_path / "v")
    (tmp_path / "k.json").write_text(j.replace('"border_members": 5', '"border_members": 4'))
    shutil.copy(path.with_suffix(".npz"), tmp_path / "k.npz")
    with pytest.raises(InputError, match="4 border members"):
        load_classical(tmp_path / "k")
    assert '"coarse_copies": 1' in j
    (tmp_path / "c.json").write_text(j.replace('"coarse_copies": 1', '"coarse_copies": "one"'))
    shutil.copy(path.with_suffix(".npz"), tmp_path / "c.npz")
    with pytest.raises(InputError, match="training.coarse_copies"):
        load_classical(tmp_path / "c")
    (tmp_path / "t.json").write_text(j)
    (tmp_path / "t.npz").write_bytes(path.with_suffix(".npz").read_bytes()[:200])
    with pytest.raises(InputError, match="truncated"):
        load_classical(tmp_path / "t")
    assert main(["table", "val", "--model", str(tmp_path / "t"), "--data", str(tmp_path)]) == 2
    assert "truncated" in capsys.readouterr().err


def test_cli_train_and_val(singles, tmp_path, capsys):
    model = tmp_path / "m" / "det"
    assert main(["table", "train", "--data", str(singles), "--out", str(model), "--coarse-copies", "0"]) == 0
    assert load_classical(model).stats["coarse_copies"] == 0
    with pytest.raises(SystemExit) as e:  # argparse's own check
        main(["table", "train", "--data", str(singles), "--out", str(tmp_path / "x"), "--coarse-copies", "-1"])
    assert e.value.code == 2 and "--coarse-copies" in capsys.readouterr().err
    assert main(["table", "train", "--data", str(singles), "--out", str(tmp_path / "x"), "--coarse-copies", "1",
                 "--backend", "maskrcnn"]) == 2
    assert "--coarse-copies" in capsys.readouterr().err
    val = write_labelled(tmp_path / "val")
    assert main(["table", "val", "--model", str(model), "--data", str(val), "--out", str(tmp_path / "r")]) == 0
    assert (tmp_path / "r" / "validation.png").stat().st_size > 1000
    assert "mask AP" in capsys.readouterr().out


REAL = dataset("rsn-instruments-2022")


@pytest.mark.skipif(REAL is None, reason="real data rsn-instruments-2022 not found (set SURGVISION_DATA)")
def test_real_validation_images(real_detector):
    """Trained only on singles photos 1-8 and empty tables 52-65 (the held-out protocol's part),
    measured on the 27 real validation images: mask AP50 82.4 and 83.1 % of the first guesses named
    right with seed 0 (81.2 and 79.9 % without the coarse copies of step 8). A cloth threshold
    raised by the table's edge in some of those empty tables gave 41.8 and 48.0 %. The issue's
    target is 80; the bound leaves room for other BLAS and solver builds."""
    det, _ = real_detector
    report, _, _ = validate_detector(det, REAL / "val", show_progress=False)
    assert report["instances"] == 154
    assert report["segm"]["AP50"] >= 78 and report["bbox"]["AP50"] >= 78
    assert report["single_view"]["named_right"] >= 0.75
