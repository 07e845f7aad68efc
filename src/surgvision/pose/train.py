"""Learning a rigid part mixtures model from keypoint-annotated frames (paper sec. 4.2, 5.2, 5.4.1).

Stages, each timed: annotations (read, radii smoothed by the IIR filter along each track),
positives (warped windows and one shaft sub-part per augmented example), labels (mixture types,
masks, keypoints, anchors, links), negatives (tool-free images, random windows), then mining
rounds: train the joint SVM (Eq. 9), mine hard negatives with the detector, repeat. The run folder
keeps the configuration used, per-type counts, training curves, pictures of the learned templates
(like Fig. 4) and the state after every completed round, from which an interrupted run resumes.
Why the learner is as it is, and the experiments behind it: ``docs/design/pose-learning.md``.
"""

from __future__ import annotations

import difflib
import hashlib
import json
import time
from dataclasses import asdict, dataclass, fields
from pathlib import Path

import numpy as np
import yaml

from surgvision.batch import InProcess, TaskFailure
from surgvision.errors import InputError
from surgvision.io.atomic import atomic_path, ensure_dir, write_json
from surgvision.io.digest import files_digest
from surgvision.io.fields import boolean, integer, number
from surgvision.io.jsonfile import read_json
from surgvision.io.modelfile import write_npz
from surgvision.log import logger, progress
from surgvision.pose import negatives as neg_mod
from surgvision.pose import svm
from surgvision.pose.annotations import read_training_annotations
from surgvision.pose.examples import KP_NAMES, Positives, canonical_window, extract_positives
from surgvision.pose.labels import assign_types, iir_smooth, shaft_keys
from surgvision.pose.model import KEYPOINTS, EndEffector, RPMModel, Shaft, model_files
from surgvision.pose.negatives import negative_images, random_negatives
from surgvision.pose.regularise import READINGS, scale_vectors, shaft_masks, type_masks
from surgvision.pose.trainplot import plot_curves, plot_templates

STATE_VERSION = 1
SOLVERS = ("dcd", "liblinear")
#: augmentation rotations at most (every 0.1 degree of a full turn)
MAX_ROTATIONS = 3600


@dataclass
class TrainConfig:
    """Learning settings; defaults are the paper's (sec. 5.2) where it gives them.

    ``rotation_range_deg`` is inclusive, stepped by ``rotation_step_deg`` (paper: every 5 degrees;
    LAPA 270-360); a rotation turns the frame about the tool centre so that a shaft direction
    ``phi`` becomes ``phi + theta`` (image axes).

    Attributes
    ----------
    sbin : int
        FHOG cell size in pixels (paper: 8).
    template_cells : int or None
        End-effector window side ``T`` in cells; None: ``2 r_c / sbin`` from the data.
    shaft_cells : int
        Shaft sub-part side ``w_s`` in cells.
    forceps_bin_deg, head_bin_deg, shaft_bin_deg : float
        Angular bins of the mixture labels for the tips (and the jaw direction), the head and the
        shaft (paper: 10, 45, 20 degrees). ``shaft_bin_deg`` is also the model's angular limit on
        pooled segments (``pooling.max_angle_deg``).
    iir_alpha : float
        Weight of the IIR filter on the window radii (paper: 0.1), in ``(0, 1]``.
    multiresolution : bool
        Examples with radii below the canonical radius become resolution-1 types (paper: on).
    rotation_range_deg : (float, float)
        Inclusive ``[start, stop]`` of the rotations in degrees; a stop below the start gives the
        start alone, so a range across 0 is written past 360 (Table 1's 270-90 is ``[270, 450]``).
    rotation_step_deg : float
        Step of the rotations (paper: 5 degrees).
    flip : bool
        Add mirrored frames (paper: PHDV only).
    regularisation : {"intent", "printed", "none"}
        Reading of Eq. 9 (:mod:`surgvision.pose.regularise`). Files may still spell the key
        ``regularization``, the name before 0.2.
    tau : float
        Attenuation off the masks (paper: 0.1), in ``(0, 1]``.
    mask_share : float
        Share of a type's exemplars that must cover a mask cell.
    c_pos, c_neg : float
        SVM costs ``C+`` and ``C-`` (paper: 2.0 and 0.2).
    bias_feature : float
        Value of the co-occurrence indicator in the features (voc-dpm: 10).
    solver : {"liblinear", "dcd"}
        SVM solver (:mod:`surgvision.pose.svm`).
    svm_tol : float
        Projected-gradient spread at which both solvers stop.
    min_examples : int
        Smaller types are merged into their nearest type, or dropped.
    random_negatives : int
        Random negative windows of round 0.
    mining_rounds : int
        Hard-negative mining rounds after round 0 (each followed by training).
    max_negatives : int
        Size of the negative cache (the highest-scoring are kept).
    mine_per_level : int
        Candidates per pyramid level and image in mining.
    max_negative_side : int
        Negative images are shrunk to this longer side in pixels.
    n_levels : int
        Pyramid levels of the model (paper: 13).
    seed : int
        Seeds the shaft sub-parts, the random negatives and the solvers.
    """

    sbin: int = 8
    template_cells: int | None = None     # None: 2 r_c / sbin from the data
    shaft_cells: int = 3
    forceps_bin_deg: float = 10.0
    head_bin_deg: float = 45.0
    shaft_bin_deg: float = 20.0
    iir_alpha: float = 0.1
    multiresolution: bool = True
    rotation_range_deg: tuple = (0.0, 0.0)
    rotation_step_deg: float = 5.0
    flip: bool = False
    regularisation: str = "intent"
    tau: float = 0.1
    mask_share: float = 0.1
    c_pos: float = 2.0
    c_neg: float = 0.2
    bias_feature: float = 10.0
    solver: str = "liblinear"             # measured 2x faster than "dcd" at equal objective (see svm.py)
    svm_tol: float = 0.01                 # projected-gradient spread at which both solvers stop
    min_examples: int = 5
    random_negatives: int = 4000
    mining_rounds: int = 3
    max_negatives: int = 10000
    mine_per_level: int = 20
    max_negative_side: int = 640
    n_levels: int = 13
    seed: int = 0

    @classmethod
    def from_mapping(cls, d, source=None) -> "TrainConfig":
        """Validate a mapping (from YAML or JSON) field by field.

        Parameters
        ----------
        d : dict or None
            Settings by name (None: all defaults).
        source : str or Path, optional
            The file named in errors.

        Returns
        -------
        TrainConfig

        Raises
        ------
        InputError
            For a mapping that is not one, an unknown key, a value of the wrong type, or settings
            that fail :meth:`check`.
        """
        if d is None:
            d = {}
        if not isinstance(d, dict):
            raise InputError("the configuration must be a mapping of settings", source)
        known = {f.name: f for f in fields(cls)}
        if "regularization" in d:  # the key's spelling before 0.2
            if "regularisation" in d:
                raise InputError("give regularisation once (regularization is its old spelling)", source,
                                 "regularization")
            logger.warning("%s: 'regularization' is now spelt 'regularisation'", source or "configuration")
            d = {("regularisation" if k == "regularization" else k): v for k, v in d.items()}
        for k in d:
            if k not in known:
                near = difflib.get_close_matches(str(k), list(known), n=1, cutoff=0.6)
                hint = f"did you mean {near[0]!r}?" if near else f"known: {', '.join(known)}"
                raise InputError(f"unknown setting ({hint})", source, str(k))
        cfg = cls()
        for k, v in d.items():
            default = getattr(cfg, k)
            if k == "rotation_range_deg":
                if not (isinstance(v, (list, tuple)) and len(v) == 2 and all(_num(x) for x in v)):
                    raise InputError(f"expected [start, stop] in degrees, got {v!r}", source, k)
                v = (float(v[0]), float(v[1]))
            elif k == "template_cells":
                if v is not None and not (isinstance(v, int) and not isinstance(v, bool) and v >= 2):
                    raise InputError(f"expected null or an integer >= 2, got {v!r}", source, k)
            elif isinstance(default, bool):
                if not isinstance(v, bool):
                    raise InputError(f"expected true or false, got {v!r}", source, k)
            elif isinstance(default, int):
                if not (isinstance(v, int) and not isinstance(v, bool)):
                    raise InputError(f"expected an integer, got {v!r}", source, k)
            elif isinstance(default, float):
                if not _num(v) or not np.isfinite(v):
                    raise InputError(f"expected a number, got {v!r}", source, k)
                v = float(v)
            elif isinstance(default, str):
                if not isinstance(v, str):
                    raise InputError(f"expected a string, got {v!r}", source, k)
            setattr(cfg, k, v)
        cfg.check(source)
        return cfg

    def check(self, source=None) -> None:
        """Check the settings' ranges.

        Parameters
        ----------
        source : str or Path, optional
            The file named in errors.

        Raises
        ------
        InputError
            Naming the field, for an unknown regularisation reading or solver, or a setting outside
            its range (``docs/formats.md``): sizes and counts, costs and tolerances in
            ``(0, 1e6]``, bin widths in ``(0, 360]``, ``tau``, ``iir_alpha`` and ``mask_share`` in
            ``(0, 1]``, ``rotation_range_deg`` within ±720, ``rotation_step_deg`` in
            ``[0.01, 360]`` and at most 3600 rotations.
        """
        if self.regularisation not in READINGS:
            raise InputError(f"must be one of {READINGS}", source, "regularisation")
        if self.solver not in SOLVERS:
            raise InputError(f"must be one of {SOLVERS}", source, "solver")
        ints = {"sbin": (2, 64), "shaft_cells": (1, 64), "min_examples": (1, 10**6), "n_levels": (1, 100),
                "random_negatives": (1, 10**7), "mining_rounds": (0, 1000), "max_negatives": (1, 10**7),
                "mine_per_level": (1, 10**5), "max_negative_side": (16, 100_000), "seed": (0, 2**31 - 1)}
        for k, (lo, hi) in ints.items():
            integer(getattr(self, k), source, k, lo, hi)
        if self.template_cells is not None:
            integer(self.template_cells, source, "template_cells", 2, 256)
        for k in ("c_pos", "c_neg", "bias_feature", "svm_tol"):
            number(getattr(self, k), source, k, 0.0, 1e6, lo_open=True)
        for k in ("forceps_bin_deg", "head_bin_deg", "shaft_bin_deg"):
            number(getattr(self, k), source, k, 0.0, 360.0, lo_open=True)
        for k in ("tau", "iir_alpha", "mask_share"):
            number(getattr(self, k), source, k, 0.0, 1.0, lo_open=True)
        for k in ("multiresolution", "flip"):
            boolean(getattr(self, k), source, k)
        a, b = (number(v, source, "rotation_range_deg", -720.0, 720.0) for v in self.rotation_range_deg)
        step = number(self.rotation_step_deg, source, "rotation_step_deg", 0.01, 360.0)
        if b >= a and (b - a) / step + 1 > MAX_ROTATIONS:
            raise InputError(f"{int((b - a) / step) + 1} rotations from {a:g} to {b:g} degrees; at most "
                             f"{MAX_ROTATIONS} (a larger rotation_step_deg)", source, "rotation_step_deg")

    def rotations(self) -> np.ndarray:
        """The augmentation rotations.

        Returns
        -------
        (n,) float ndarray
            ``start, start + step, ...`` up to ``stop`` inclusive, in radians (only ``start`` when
            ``stop < start``).
        """
        a, b = self.rotation_range_deg
        n = int(np.floor((b - a) / self.rotation_step_deg + 1e-9)) + 1 if b >= a else 1
        return np.radians(a + self.rotation_step_deg * np.arange(max(n, 1)))

    def to_dict(self) -> dict:
        """The settings as a JSON-ready mapping.

        Returns
        -------
        dict
            Every field by name (``rotation_range_deg`` as a list); :meth:`from_mapping` reads it back.
        """
        d = asdict(self)
        d["rotation_range_deg"] = list(self.rotation_range_deg)
        return d


def _num(v):
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def read_config(path) -> TrainConfig:
    """A YAML (or JSON, a subset of YAML) configuration file, validated (``yaml.safe_load``).

    Parameters
    ----------
    path : str or Path
        The file; an empty file gives the defaults.

    Returns
    -------
    TrainConfig

    Raises
    ------
    InputError
        For a missing, unreadable or corrupt file (with the line and column) or bad settings
        (:meth:`TrainConfig.from_mapping`).
    """
    path = Path(path)
    try:
        d = yaml.safe_load(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError("configuration file not found", source=path) from None
    except UnicodeDecodeError as e:
        raise InputError(f"unreadable configuration: {e}", source=path) from None
    except yaml.YAMLError as e:  # one line: the problem and where (PyYAML's text spans lines)
        mark = getattr(e, "problem_mark", None)
        where = f" (line {mark.line + 1}, column {mark.column + 1})" if mark is not None else ""
        raise InputError(f"corrupt configuration{where}: {getattr(e, 'problem', None) or e}", source=path) from None
    return TrainConfig.from_mapping(d, path)


@dataclass
class Labelled:
    """Positive examples with their types, and everything per type the model needs.

    Attributes
    ----------
    pos : Positives
        The examples kept (those whose end-effector and shaft types survived).
    comp : (n,) int ndarray
        End-effector type ``i`` of each example.
    shaft : (n,) int ndarray
        Shaft type ``j`` of each example.
    ee_types : list of (key, resolution)
        The end-effector types in index order.
    shaft_types : list of (key, resolution)
        The shaft types in index order.
    ee_masks : (n_E, T, T) bool ndarray
        Regularisation masks of the end-effector types.
    sh_masks : (n_S, w_s, w_s) bool ndarray
        Regularisation masks of the shaft types.
    shaft_angles : (n_S,) float ndarray
        Circular mean of each shaft type's example directions, radians.
    links : (n_E, n_S) bool ndarray
        Pairs ``(i, j)`` that occur together in some example (the edges of Eq. 2 that get a bias).
    can : Canonical
        The canonical window.
    """

    pos: object                # examples.Positives (rows kept)
    comp: np.ndarray
    shaft: np.ndarray
    ee_types: list
    shaft_types: list
    ee_masks: np.ndarray
    sh_masks: np.ndarray
    shaft_angles: np.ndarray
    links: np.ndarray          # (nE, nS) bool
    can: object


def label_examples(pos, can, cfg: TrainConfig) -> Labelled:
    """Mixture labels (sec. 4.2), masks (Eq. 9) and links of the positive examples.

    Parameters
    ----------
    pos : Positives
        The examples (:func:`surgvision.pose.examples.extract_positives`).
    can : Canonical
        The canonical window.
    cfg : TrainConfig
        Bin widths, ``min_examples`` and ``mask_share`` are used.

    Returns
    -------
    Labelled
        Examples whose types were dropped are removed, and types left without examples renumbered.

    Raises
    ------
    InputError
        When no end-effector or shaft type reaches ``min_examples``.
    """
    nb = {"t": int(round(360 / cfg.forceps_bin_deg)), "j": int(round(360 / cfg.forceps_bin_deg)),
          "h": int(round(360 / cfg.head_bin_deg)), "s": int(round(360 / cfg.shaft_bin_deg))}
    comp, ee_types = assign_types(pos.keys, list(pos.resolution), cfg.min_examples, nb, "end-effector")
    sk = [(("s", int(k)),) for k in shaft_keys(pos.angle, cfg.shaft_bin_deg)]
    shaft, sh_types = assign_types(sk, [0] * len(sk), cfg.min_examples, nb, "shaft")
    keep = (comp >= 0) & (shaft >= 0)
    if not keep.any() or not ee_types or not sh_types:
        raise InputError(f"too few examples: no type reaches min_examples = {cfg.min_examples}",
                         field="min_examples")
    pos = Positives(*(getattr(pos, f.name)[keep] if isinstance(getattr(pos, f.name), np.ndarray)
                      else [v for v, k in zip(getattr(pos, f.name), keep) if k] for f in fields(Positives)))
    comp, shaft = comp[keep], shaft[keep]
    # types that lost every example to the other part's dropping are removed and renumbered
    used_e, used_s = np.unique(comp), np.unique(shaft)
    comp = np.searchsorted(used_e, comp)
    shaft = np.searchsorted(used_s, shaft)
    ee_types = [ee_types[i] for i in used_e]
    sh_types = [sh_types[j] for j in used_s]
    angles = np.array([np.angle(np.mean(np.exp(1j * pos.angle[shaft == j]))) for j in range(len(sh_types))])
    links = np.zeros((len(ee_types), len(sh_types)), bool)
    links[comp, shaft] = True
    return Labelled(pos, comp, shaft, ee_types, sh_types, type_masks(pos.masks, comp, len(ee_types), cfg.mask_share),
                    shaft_masks(angles, can.shaft_cells, can.sbin), angles, links, can)


def assemble_model(w: svm.Weights, lab: Labelled, re: np.ndarray, rs: np.ndarray, cfg: TrainConfig):
    """The :class:`RPMModel` of the learned weights (templates = scale * beta~).

    Each end-effector component gets the mean keypoints of its examples (pose transfer, sec. 4.1),
    one anchor (the sub-part window centred on the mean tool centre), the tip-centre-tip polyline as
    its skeleton when both tips are known, and its resolution; biases are ``bias_feature * b`` on the
    links and ``-inf`` elsewhere; padding is ``max(6, T // 2)`` cells; pooling is partNbest with
    ``N = 6``, ``N* = 3`` and ``max_angle_deg = shaft_bin_deg``.

    Parameters
    ----------
    w : Weights
        The learned weights ``beta~`` (on scaled features).
    lab : Labelled
        The labelled examples.
    re, rs : ndarray
        Feature scales of the end-effector and shaft types (:func:`surgvision.pose.regularise.scale_vectors`).
    cfg : TrainConfig
        ``sbin``, ``n_levels``, ``bias_feature`` and ``shaft_bin_deg`` are used.

    Returns
    -------
    RPMModel
    """
    T, ws, c = lab.can.cells, lab.can.shaft_cells, lab.pos.xe.shape[-1]
    ees = []
    for i, (_, res) in enumerate(lab.ee_types):
        sel = lab.comp == i
        kp_in = lab.pos.keypoints[sel]
        with np.errstate(all="ignore"):
            mean = {nm: np.nanmean(kp_in[:, k], axis=0) for k, nm in enumerate(KP_NAMES)
                    if np.isfinite(kp_in[:, k]).all(axis=1).any()}
        kps = np.full((len(KEYPOINTS), 2), np.nan)
        for nm, v in mean.items():
            if nm != "shaft_begin":
                kps[KEYPOINTS.index(nm)] = v
        # the anchor: the shaft-table cell whose sub-part window is centred on the tool centre
        cy, cx = mean["center"][1], mean["center"][0]
        anchor = np.array([[int(round(cy - ws / 2)), int(round(cx - ws / 2))]])
        skeleton = []
        if "left_tip" in mean and "right_tip" in mean:
            skeleton = [np.stack([mean["left_tip"], mean["center"], mean["right_tip"]])]
        ees.append(EndEffector((w.we[i] * re[i]).reshape(T, T, c).astype(np.float32), anchor, kps, skeleton,
                               int(res)))
    shafts = [Shaft((w.ws[j] * rs[j]).reshape(ws, ws, c).astype(np.float32), float(lab.shaft_angles[j]))
              for j in range(len(lab.shaft_types))]
    bias = np.where(lab.links, w.b * cfg.bias_feature, -np.inf)
    pad = max(6, T // 2)
    # a shaft type knows the orientations of its bin: segments more than one bin away from every
    # learned type are not pooled (they cannot be a shaft this model has seen)
    pooling = {"rule": "partNbest", "n_best": 6, "n_star": 3, "max_angle_deg": cfg.shaft_bin_deg}
    return RPMModel(ees, shafts, bias, sbin=cfg.sbin, n_levels=cfg.n_levels, pad=(pad, pad), pooling=pooling)


def _digest(cfg: TrainConfig, coco_path, frames, negs) -> str:
    """What a saved training state was made from: the configuration, the annotations, the frames'
    contents (new frames under the same names start afresh) and the negative images' pixels."""
    h = hashlib.sha256(json.dumps(cfg.to_dict(), sort_keys=True).encode())
    h.update(Path(coco_path).read_bytes())
    h.update(files_digest(sorted(set(frames)), mtime=False).encode())
    for name, img in negs:
        h.update(name.encode() + b"\0" + hashlib.sha256(np.ascontiguousarray(img).tobytes()).digest())
    return h.hexdigest()


def _save_state(run: Path, rnd: int, digest: str, w, neg, curves) -> None:
    with atomic_path(run / "state.npz") as tmp:
        write_npz(tmp, {"b": w.b, "we": w.we, "ws": w.ws, "neg_xe": neg[0], "neg_xs": neg[1], "neg_comp": neg[2],
                        "neg_shaft": neg[3], "neg_alpha": neg[4], "pos_alpha": neg[5]})
    write_json(run / "state.json", {"version": STATE_VERSION, "round": rnd, "digest": digest, "curves": curves})


def _load_state(run: Path, digest: str):
    sj, sn = run / "state.json", run / "state.npz"
    if not sj.is_file() or not sn.is_file():
        return None
    meta = read_json(sj, "training state")
    if not isinstance(meta, dict) or meta.get("version") != STATE_VERSION or meta.get("digest") != digest:
        logger.warning("%s: the saved state belongs to another configuration or data; starting afresh", sj)
        return None
    try:
        with open(sn, "rb") as fh, np.load(fh, allow_pickle=False) as z:
            a = {k: z[k] for k in z.files}
        w = svm.Weights(a["b"], a["we"], a["ws"])
        neg = [a["neg_xe"], a["neg_xs"], a["neg_comp"], a["neg_shaft"], a["neg_alpha"], a["pos_alpha"]]
    except (OSError, ValueError, KeyError, EOFError) as e:
        logger.warning("%s: unreadable training state (%s); starting afresh", sn, e)
        return None
    if not isinstance(meta.get("round"), int) or not isinstance(meta.get("curves"), list):
        return None
    return meta["round"], w, neg, meta["curves"]


def _svm_round(lab, pxe, pxs, neg, n_e, n_s, cfg, rnd):
    """Train Eq. 9 on the positives and the negative cache (warm-started); update the cache's duals."""
    t0 = time.perf_counter()
    npos = len(lab.comp)
    ex = svm.Examples(np.concatenate([pxe, neg[0]]), np.concatenate([pxs, neg[1]]),
                      np.concatenate([lab.comp, neg[2]]), np.concatenate([lab.shaft, neg[3]]),
                      np.concatenate([np.ones(npos, np.int8), -np.ones(len(neg[2]), np.int8)]))
    cost = ex.costs(cfg.c_pos, cfg.c_neg)
    if cfg.solver == "dcd":
        w, alpha, epochs = svm.train_dcd(ex, n_e, n_s, cost, cfg.bias_feature, np.concatenate([neg[5], neg[4]]),
                                         seed=cfg.seed + rnd, max_epochs=2000, eps=cfg.svm_tol)
    else:
        w = svm.train_liblinear(ex, n_e, n_s, cost, cfg.bias_feature, seed=cfg.seed + rnd, tol=cfg.svm_tol,
                                max_iter=20000)
        alpha, epochs = np.zeros(len(ex)), -1
    sc = svm.scores(ex, w, cfg.bias_feature)
    obj = svm.objective(ex, w, cost, cfg.bias_feature)
    neg[5], neg[4] = alpha[:npos], alpha[npos:]
    t = time.perf_counter() - t0
    logger.info("round %d: objective %.4g, %d negatives, %d epochs, %.2f s", rnd, obj, len(neg[2]), epochs, t)
    return w, {"round": rnd, "objective": obj, "negatives": int(len(neg[2])), "epochs": int(epochs),
               "positives_above_margin": float(np.mean(sc[:npos] >= 1.0 - 1e-9)),
               "negatives_below_margin": float(np.mean(sc[npos:] <= -1.0 + 1e-9)), "svm_s": t}


def _mine_image(item, shared):
    """Hard negatives of one tool-free image (a batch task)."""
    model, shaft_w, cells, shaft_cells, per_level = shared
    return neg_mod.hard_negatives(model, item[1], shaft_w, cells, shaft_cells, per_level)


def train(coco_path, images_dir, out, negatives=None, config: TrainConfig | None = None, run_dir=None,
          show_progress=None, plots: bool = True, executor=None) -> dict:
    """Learn a model; write ``out.npz`` / ``out.json`` and the run folder; return the report.

    Parameters
    ----------
    coco_path, images_dir : path
        COCO keypoint annotations and the folder of the frames they name.
    out : path
        Model path (``.npz`` + ``.json`` written atomically).
    negatives : path, optional
        Folder of images without tools (default: scikit-image's bundled images).
    config : TrainConfig, optional
        Settings (default :class:`TrainConfig`).
    run_dir : path, optional
        Default ``out`` with the suffix ``.run``; holds the resumable state.
    show_progress : bool, optional
        Progress bars; None decides from the terminal.
    plots : bool
        Write ``templates.png`` (like Fig. 4) and ``curves.png`` into the run folder.
    executor : optional
        Runs the mining over the negative images (:mod:`surgvision.batch`; default in-process).

    Returns
    -------
    dict
        The report, also written as ``curves.json``: the configuration, seconds per stage, numbers of
        positives, types and links, the canonical radius and window, one entry per round (objective,
        negatives, epochs, shares outside the margin, mined), the run folder and the model file.

    Raises
    ------
    InputError
        For bad annotations, images, negatives or settings, too few examples, or a failed mining
        task.
    """
    cfg = config or TrainConfig()
    cfg.check()
    ex = executor or InProcess()
    npz_path, _ = model_files(out)
    out = npz_path.with_suffix("")
    run = Path(run_dir) if run_dir is not None else out.with_name(out.name + ".run")
    ensure_dir(run)
    times = {}
    t0 = time.perf_counter()
    anns = read_training_annotations(coco_path, images_dir)
    radii = iir_smooth([a.radius for a in anns], [(a.sequence, a.track) for a in anns], cfg.iir_alpha)
    can = canonical_window(radii, cfg.sbin, cfg.template_cells, cfg.shaft_cells)
    negs = negative_images(negatives, cfg.max_negative_side)
    times["annotations"] = time.perf_counter() - t0
    logger.info("%d annotated tools; canonical radius %.1f px, window %d x %d cells", len(anns), can.radius,
                can.cells, can.cells)

    t0 = time.perf_counter()
    flips = (False, True) if cfg.flip else (False,)
    with progress(None, "positives", total=len({a.image for a in anns}), enabled=show_progress) as bar:
        pos = extract_positives(anns, radii, can, cfg.rotations(), flips, cfg.multiresolution, cfg.forceps_bin_deg,
                                cfg.head_bin_deg, cfg.seed, bar)
    times["positives"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    lab = label_examples(pos, can, cfg)
    n_e, n_s = len(lab.ee_types), len(lab.shaft_types)
    ch = lab.pos.xe.shape[-1]
    re = scale_vectors(lab.ee_masks, ch, cfg.regularisation, cfg.tau)
    rs = scale_vectors(lab.sh_masks, ch, cfg.regularisation, cfg.tau)
    pxe = lab.pos.xe.reshape(len(lab.comp), -1) * re[lab.comp]
    pxs = lab.pos.xs.reshape(len(lab.comp), -1) * rs[lab.shaft]
    times["labels"] = time.perf_counter() - t0
    counts = np.bincount(lab.comp, minlength=n_e)
    logger.info("%d positives, %d end-effector types, %d shaft types, %d links", len(lab.comp), n_e, n_s,
                int(lab.links.sum()))

    digest = _digest(cfg, coco_path, [a.image for a in anns], negs)
    state = _load_state(run, digest)
    pairs = np.argwhere(lab.links)
    t0 = time.perf_counter()
    if state is None:
        start, curves = 0, []
        xe, xs, ci, sj = random_negatives(negs, cfg.random_negatives, can.cells, can.shaft_cells, pairs, cfg.sbin,
                                          cfg.n_levels, cfg.seed)
        neg = [xe * re[ci], xs * rs[sj], ci, sj, np.zeros(len(ci)), np.zeros(len(lab.comp))]
        w = None
    else:
        start, w, neg, curves = state
        start += 1
        logger.info("resuming after mining round %d from %s", start - 1, run)
    times["negatives"] = time.perf_counter() - t0
    times["svm"] = times["mining"] = 0.0
    cfg_doc = cfg.to_dict()
    write_json(run / "config.json", cfg_doc)

    for rnd in range(start, cfg.mining_rounds + 1):
        # every round trains, a resumed one on the negatives mined before the run stopped
        w, entry = _svm_round(lab, pxe, pxs, neg, n_e, n_s, cfg, rnd)
        times["svm"] += entry["svm_s"]
        curves.append(entry)
        if rnd == cfg.mining_rounds:
            _save_state(run, rnd, digest, w, neg, curves)
            break
        # mine hard negatives with the current model
        t0 = time.perf_counter()
        model = assemble_model(w, lab, re, rs, cfg)
        shaft_w = np.stack([s.template.ravel() for s in model.shafts])
        new = [[], [], [], []]
        mined = ex.map(_mine_image, negs, shared=(model, shaft_w, can.cells, can.shaft_cells, cfg.mine_per_level),
                       desc=f"mining round {rnd + 1}", show_progress=show_progress)
        for (name, _), got in zip(negs, mined):
            if isinstance(got, TaskFailure):
                raise InputError(f"mining on {name}: {got.error}")
            if got is not None:
                for k in range(4):
                    new[k].append(got[k])
        n_new = sum(len(a) for a in new[2])
        if n_new:
            nxe = np.concatenate(new[0]) * re[np.concatenate(new[2])]
            nxs = np.concatenate(new[1]) * rs[np.concatenate(new[3])]
            nci, nsj = np.concatenate(new[2]), np.concatenate(new[3])
            neg = [np.concatenate([neg[0], nxe]), np.concatenate([neg[1], nxs]), np.concatenate([neg[2], nci]),
                   np.concatenate([neg[3], nsj]), np.concatenate([neg[4], np.zeros(len(nci))]), neg[5]]
            if len(neg[2]) > cfg.max_negatives:  # keep the hardest (bounded cache)
                ex_n = svm.Examples(neg[0], neg[1], neg[2], neg[3], -np.ones(len(neg[2]), np.int8))
                keep = np.sort(np.argsort(-svm.scores(ex_n, w, cfg.bias_feature), kind="stable")[:cfg.max_negatives])
                neg = [a[keep] for a in neg[:5]] + [neg[5]]
        t_mine = time.perf_counter() - t0
        times["mining"] += t_mine
        curves[-1]["mined"] = int(n_new)
        curves[-1]["mining_s"] = t_mine
        _save_state(run, rnd, digest, w, neg, curves)
        if n_new == 0:
            logger.info("round %d: no hard negatives left; stopping early", rnd + 1)
            break

    t0 = time.perf_counter()
    model = assemble_model(w, lab, re, rs, cfg)
    model.save(out)
    types = [{"index": i, "key": [list(k) for k in key], "resolution": int(res), "examples": int(counts[i]),
              "mask_cells": int(lab.ee_masks[i].sum()), "links": [int(j) for j in np.flatnonzero(lab.links[i])]}
             for i, (key, res) in enumerate(lab.ee_types)]
    write_json(run / "types.json", {"end_effectors": types,
                                    "shafts": [{"index": j, "angle_deg": float(np.degrees(a)),
                                                "examples": int(np.sum(lab.shaft == j))}
                                               for j, a in enumerate(lab.shaft_angles)]})
    times["model"] = time.perf_counter() - t0
    report = {"config": cfg_doc, "times_s": times, "positives": int(len(lab.comp)), "end_effector_types": n_e,
              "shaft_types": n_s, "links": int(lab.links.sum()), "canonical_radius_px": can.radius,
              "template_cells": can.cells, "rounds": curves, "run_dir": str(run),
              "model": str(npz_path)}
    write_json(run / "curves.json", report)
    if plots:
        plot_templates(model, counts, run / "templates.png")
        plot_curves(curves, run / "curves.png")
    return report
