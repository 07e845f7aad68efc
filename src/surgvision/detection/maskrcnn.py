"""The ``maskrcnn`` per-view detector: torchvision Mask R-CNN, trained offline, no model hub.

The MVVS paper's detectors are Mask R-CNN models (sec. 2.1, 82.6-83.8 box AP50 on its 18
instruments). This backend builds the same model family with torchvision, with a ResNet-50-FPN or a
MobileNetV3-Large-FPN backbone, from scratch or initialised from a local checkpoint file, and puts
it behind the per-view interface (:class:`~surgvision.detection.instances.Instances`), so that
``table val`` and ``table detect`` treat it as they treat the classical backend.

Choices and why:

* **Input size.** 480 px on the short side (torchvision's default is 800): the views are
  640 x 480 already, and 800 px costs about three times as much on the CPU for no new pixels.
* **Anchors.** Instruments are long and thin, so the anchors have aspect ratios 1:4 to 4:1
  (torchvision's default stops at 1:2).
* **From scratch**, the backbone's batch norms are trained (frozen statistics only make sense for
  a pretrained backbone); with ``init`` they stay as torchvision sets them.
* **Files.** A run folder holds ``config.json``, ``history.json`` and ``losses.png``, the
  checkpoints ``last.pt`` and ``best.pt`` (model, optimiser, scheduler, epoch, step, the position in
  the epoch) and the exported model ``model.json`` + ``model.pt``. Everything is written
  atomically and read with ``torch.load(weights_only=True)``: no pickled code.

PyTorch is an optional extra (``pip install 'surgvision[maskrcnn]'``); without it, asking for this
backend gives a one-line message naming the extra.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, fields
from pathlib import Path

import numpy as np

from surgvision.detection.datasets import labelled_samples
from surgvision.detection.instances import Instances
from surgvision.detection.metrics import validate_detector
from surgvision.errors import InputError
from surgvision.io.atomic import atomic_path, ensure_dir, write_json
from surgvision.io.figures import pyplot, save_figure
from surgvision.io.jsonfile import read_json
from surgvision.io.modelfile import model_paths, read_class_names, read_meta
from surgvision.log import logger
from surgvision.log import progress as bar

FORMAT = "surgvision-maskrcnn-detector"
VERSION = 1
CHECKPOINT_FORMAT = "surgvision-maskrcnn-checkpoint"
BACKBONES = ("mobilenet_v3", "resnet50")
ASPECT_RATIOS = (0.25, 0.5, 1.0, 2.0, 4.0)
EXTRA = "the maskrcnn backend needs PyTorch: pip install 'surgvision[maskrcnn]'"


def require_torch():
    """The optional PyTorch extra, imported on demand.

    Returns
    -------
    tuple of module
        ``(torch, torchvision)``.

    Raises
    ------
    InputError
        PyTorch or torchvision is not installed; the message names the extra to install.
    """
    try:
        import torch
        import torchvision
    except ImportError:
        raise InputError(EXTRA, field="backend") from None
    return torch, torchvision


@dataclass
class MaskRCNNConfig:
    """Architecture and schedule of a Mask R-CNN run (``config.json``).

    Attributes
    ----------
    backbone : {"mobilenet_v3", "resnet50"}
        MobileNetV3-Large-FPN or ResNet-50-FPN.
    min_size, max_size : int
        Images are scaled so that the short side is ``min_size`` pixels and the long side at most
        ``max_size`` (480 and 640: the views are 640 x 480 already).
    epochs : int
        Passes over the training images.
    batch_size : int
        Images per step.
    lr, momentum, weight_decay : float
        SGD's peak learning rate (see the warm-up and steps of ``_lr_at``), momentum and weight decay.
    warmup_steps : int
        Steps of linear learning-rate warm-up.
    save_every : int
        Steps between checkpoints (``last.pt``).
    score_threshold : float
        Detections scoring below this are dropped.
    detections_per_img : int
        Most detections per view (a table view holds at most 18-25 instruments).
    seed : int
        Seeds the initial weights, the epoch order and flips, and torch's generator at each step.
    device : str
        ``"auto"`` (CUDA when present), ``"cpu"``, ``"cuda"`` or ``"cuda:N"``.
    init : str or None
        A local checkpoint file to initialise the weights from; None: from scratch.
    """

    backbone: str = "mobilenet_v3"
    min_size: int = 480
    max_size: int = 640
    epochs: int = 12
    batch_size: int = 2
    lr: float = 0.01
    momentum: float = 0.9
    weight_decay: float = 1e-4
    warmup_steps: int = 100
    save_every: int = 50
    score_threshold: float = 0.05
    detections_per_img: int = 50  # a table view holds at most 18-25 instruments
    seed: int = 0
    device: str = "auto"
    init: str | None = None

    def validate(self, source=None) -> MaskRCNNConfig:
        """Check every field's type and range.

        Parameters
        ----------
        source : str or Path, optional
            The file named in error messages.

        Returns
        -------
        MaskRCNNConfig
            This configuration.

        Raises
        ------
        InputError
            An unknown backbone or device, a size, count or number of steps that is not a positive integer
            (``warmup_steps`` may be 0), or a rate that is not a finite non-negative number.
        """
        if self.backbone not in BACKBONES:
            raise InputError(f"unknown backbone {self.backbone!r}; one of {', '.join(BACKBONES)}", source, "backbone")
        for name in ("min_size", "max_size", "epochs", "batch_size", "save_every", "warmup_steps", "detections_per_img"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < (0 if name == "warmup_steps" else 1):
                raise InputError(f"must be a positive integer, got {v!r}", source, name)
        for name in ("lr", "momentum", "weight_decay", "score_threshold"):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or isinstance(v, bool) or not np.isfinite(v) or v < 0:
                raise InputError(f"must be a non-negative number, got {v!r}", source, name)
        if self.device not in ("auto", "cpu", "cuda") and not str(self.device).startswith("cuda:"):
            raise InputError(f"device must be auto, cpu or cuda[:N], got {self.device!r}", source, "device")
        return self

    @classmethod
    def from_dict(cls, d, source=None) -> MaskRCNNConfig:
        """A validated configuration from its JSON object.

        Parameters
        ----------
        d : dict
            Fields by name; missing ones take their defaults.
        source : str or Path, optional
            The file named in error messages.

        Returns
        -------
        MaskRCNNConfig
            The configuration, validated.

        Raises
        ------
        InputError
            ``d`` is not an object, names an unknown field, or a field fails :meth:`validate`.
        """
        if not isinstance(d, dict):
            raise InputError("expected an object", source, "config")
        known = {f.name for f in fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise InputError(f"unknown settings {sorted(unknown)}", source, "config")
        return cls(**d).validate(source)

    def architecture(self, n_classes: int) -> dict:
        """What must agree between a checkpoint and the model it is loaded into.

        Parameters
        ----------
        n_classes : int
            Instrument classes (without the background).

        Returns
        -------
        dict
            ``backbone``, ``n_classes`` and ``aspect_ratios`` of the anchors.
        """
        return {"backbone": self.backbone, "n_classes": int(n_classes), "aspect_ratios": list(ASPECT_RATIOS)}


def pick_device(name: str = "auto"):
    """The torch device to run on: CUDA when present (``auto``), else the CPU.

    Parameters
    ----------
    name : str
        ``"auto"``, ``"cpu"``, ``"cuda"`` or ``"cuda:N"``.

    Returns
    -------
    torch.device

    Raises
    ------
    InputError
        CUDA was asked for but torch sees no CUDA device, or PyTorch is not installed.
    """
    torch, _ = require_torch()
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise InputError("CUDA was asked for but torch sees no CUDA device", field="device")
    return torch.device(name)


def build_model(n_classes: int, cfg: MaskRCNNConfig):
    """torchvision Mask R-CNN, the per-view detector of the MVVS paper (sec. 2.1), with random weights.

    Anchors of aspect ratios 1:4 to 4:1 (:data:`ASPECT_RATIOS`, instruments are long and thin); the
    backbone's batch norms are trained (module docstring).

    Parameters
    ----------
    n_classes : int
        Instrument classes; the model has ``n_classes + 1`` outputs (0 is the background).
    cfg : MaskRCNNConfig
        Backbone, image sizes, score threshold, detections per image and ``seed`` (the initial weights).

    Returns
    -------
    torchvision.models.detection.MaskRCNN
        The untrained model.
    """
    torch, _ = require_torch()
    from torchvision.models.detection import MaskRCNN
    from torchvision.models.detection.anchor_utils import AnchorGenerator
    from torchvision.ops import MultiScaleRoIAlign

    torch.manual_seed(cfg.seed)
    kw = {"min_size": cfg.min_size, "max_size": cfg.max_size, "box_score_thresh": cfg.score_threshold,
          "box_detections_per_img": cfg.detections_per_img}
    if cfg.backbone == "resnet50":
        from torchvision.models.detection.backbone_utils import resnet_fpn_backbone

        backbone = resnet_fpn_backbone(backbone_name="resnet50", weights=None, trainable_layers=5,
                                       norm_layer=torch.nn.BatchNorm2d)
        sizes = ((32,), (64,), (128,), (256,), (512,))
        anchors = AnchorGenerator(sizes, (ASPECT_RATIOS,) * len(sizes))
        return MaskRCNN(backbone, n_classes + 1, rpn_anchor_generator=anchors, **kw)
    from torchvision.models.detection.backbone_utils import mobilenet_backbone

    backbone = mobilenet_backbone(backbone_name="mobilenet_v3_large", weights=None, fpn=True, trainable_layers=6,
                                  norm_layer=torch.nn.BatchNorm2d)
    # the MobileNet FPN has two levels and a pooled one ('0', '1', 'pool'), as torchvision's
    # fasterrcnn_mobilenet_v3_large_fpn: every anchor size on each level, and RoI pooling on '0', '1'
    sizes = ((32, 64, 128, 256, 512),) * 3
    anchors = AnchorGenerator(sizes, (ASPECT_RATIOS,) * 3)
    return MaskRCNN(backbone, n_classes + 1, rpn_anchor_generator=anchors,
                    box_roi_pool=MultiScaleRoIAlign(["0", "1"], 7, 2),
                    mask_roi_pool=MultiScaleRoIAlign(["0", "1"], 14, 2), **kw)


# ------------------------------------------------------------------ data

class LabelledImages:
    """A label-image folder (``im_N.png`` + ``masks/``) as Mask R-CNN training targets.

    Images without instruments are left out (torchvision's Mask R-CNN learns the background from the
    proposals of every image).

    Parameters
    ----------
    folder : str or Path
        The label-image folder (:func:`~surgvision.detection.datasets.labelled_samples`).
    n_classes : int, optional
        The number of classes the model has; the folder's must agree.

    Attributes
    ----------
    samples : list of TrainingSample
        The images with instruments.
    class_names : list of str
        Names of classes 1..n.

    Raises
    ------
    InputError
        No image with instruments, or another number of classes than ``n_classes``.
    """

    def __init__(self, folder, n_classes: int | None = None):
        samples, _, names = labelled_samples(folder, require_empty=False)
        if not samples:
            raise InputError("no image with instruments", source=folder)
        self.samples, self.class_names = samples, names
        if n_classes is not None and len(names) != n_classes:
            raise InputError(f"{len(names)} classes here, the model has {n_classes}", source=folder)

    def __len__(self) -> int:
        return len(self.samples)

    def item(self, i: int, flip: bool = False):
        """One training image and its targets, as torchvision's Mask R-CNN takes them.

        Parameters
        ----------
        i : int
            Index of the image.
        flip : bool
            Mirror the image and its masks left-right (the epoch's seeded coin, ``_epoch_order``).

        Returns
        -------
        image : (3, H, W) float32 torch.Tensor
            RGB in [0, 1].
        target : dict
            ``boxes`` ``(K, 4)`` float32 (``x0, y0, x1, y1``, exclusive ends), ``labels`` ``(K,)`` int64
            class ids and ``masks`` ``(K, H, W)`` uint8.
        """
        torch, _ = require_torch()
        im, inst = self.samples[i].load()
        masks = np.stack([m for m, _ in inst]).astype(np.uint8)
        if flip:
            im, masks = im[:, ::-1], masks[:, :, ::-1]
        boxes = []
        for m in masks:
            ys, xs = np.nonzero(m)
            boxes.append([xs.min(), ys.min(), xs.max() + 1, ys.max() + 1])
        img = torch.from_numpy(np.ascontiguousarray(im)).permute(2, 0, 1).float().div_(255.0)
        target = {"boxes": torch.tensor(boxes, dtype=torch.float32),
                  "labels": torch.tensor([c for _, c in inst], dtype=torch.int64),
                  "masks": torch.from_numpy(np.ascontiguousarray(masks))}
        return img, target


# ------------------------------------------------------------------ the detector

class _recording_distributions:
    """Within the block, ``heads.postprocess_detections`` also leaves, per image, the box head's
    softmax over the instrument classes of each detection's proposal in
    ``heads.surgvision_distributions`` (for soft voting's ``class_scores``).

    torchvision turns every (proposal, class) pair above its threshold into a detection and keeps
    only the box, the label and that class's score; the proposal of a detection is found again as
    the one whose softmax gives that score for that label (decoded box and score are both exact
    copies, so the match is exact). The distribution is renormalised without the background: the
    class of the instrument given that it is one, as the classical detector writes it.
    """

    def __init__(self, heads):
        self.heads = heads

    def __enter__(self):
        heads, original = self.heads, self.heads.postprocess_detections
        torch, _ = require_torch()

        def postprocess(class_logits, box_regression, proposals, image_shapes):
            boxes, scores, labels = original(class_logits, box_regression, proposals, image_shapes)
            probs = torch.softmax(class_logits, -1).split([len(p) for p in proposals], 0)
            out = []
            for P, sc, lab in zip(probs, scores, labels):
                if len(sc) == 0:
                    out.append(np.zeros((0, P.shape[1] - 1)))
                    continue
                # per detection, the proposal whose probability of its label is its score
                row = (P[:, lab].T - sc[:, None]).abs().argmin(dim=1)
                D = P[row, 1:].double()
                out.append((D / D.sum(dim=1, keepdim=True).clamp_min(1e-12)).cpu().numpy())
            heads.surgvision_distributions = out
            return boxes, scores, labels

        heads.postprocess_detections = postprocess
        return heads

    def __exit__(self, *exc):
        del self.heads.postprocess_detections  # the class's method again
        return False


class MaskRCNNDetector:
    """A trained Mask R-CNN behind the per-view interface (MVVS sec. 2.1).

    Parameters
    ----------
    class_names : list of str
        Names of classes 1..n.
    cfg : MaskRCNNConfig
        The run's configuration.
    model : torch.nn.Module, optional
        The network; default :func:`build_model` (random weights).
    device : torch.device, optional
        Where the model runs; default :func:`pick_device` of ``cfg.device``.

    Attributes
    ----------
    backend : str
        ``"maskrcnn"``.
    stats : dict
        Training steps, epochs, time, device and best validation mask AP50 (set by training or
        loading).
    """

    backend = "maskrcnn"

    def __init__(self, class_names, cfg: MaskRCNNConfig, model=None, device=None):
        self.class_names = list(class_names)
        self.cfg = cfg
        self.model = model if model is not None else build_model(len(self.class_names), cfg)
        self.device = device or pick_device(cfg.device)
        self.model.to(self.device)
        self.stats: dict = {}

    def predict(self, image, top: int = 1, min_score: float | None = None):
        """Instances of one RGB view: masks (soft masks > 0.5), classes and scores.

        Parameters
        ----------
        image : (H, W, 3) uint8 ndarray
            RGB view.
        top : int
            Accepted for the interface; Mask R-CNN scores each class of a box separately already.
        min_score : float, optional
            Detections scoring below this are dropped; default ``cfg.score_threshold``.

        Returns
        -------
        Instances
            The detections whose mask is not empty, with ``class_scores``: the box head's softmax
            over the instrument classes for each detection's proposal.

        Raises
        ------
        InputError
            ``image`` is not an ``H x W x 3`` uint8 array, or PyTorch is not installed.
        """
        torch, _ = require_torch()
        im = np.asarray(image)
        if im.ndim != 3 or im.shape[2] != 3 or im.dtype != np.uint8:
            raise InputError(f"expected an H x W x 3 uint8 RGB image, got {im.dtype} {im.shape}", field="image")
        thr = self.cfg.score_threshold if min_score is None else min_score
        self.model.eval()
        x = torch.from_numpy(np.ascontiguousarray(im)).permute(2, 0, 1).float().div_(255.0).to(self.device)
        heads = self.model.roi_heads
        with torch.inference_mode(), _recording_distributions(heads):
            out = self.model([x])[0]
        keep = (out["scores"] >= thr).cpu().numpy()
        masks = (out["masks"][keep, 0] > 0.5).cpu().numpy()
        nonempty = masks.reshape(len(masks), -1).any(axis=1)
        dist = heads.surgvision_distributions[0][keep][nonempty]
        return Instances(masks[nonempty], out["labels"].cpu().numpy()[keep][nonempty].astype(np.int64),
                         out["scores"].cpu().numpy()[keep][nonempty].astype(np.float64), class_scores=dist)

    def save(self, path) -> tuple[Path, Path]:
        """Write the model: ``path.pt`` (the state dict) and ``path.json`` (versioned metadata), atomically.

        Parameters
        ----------
        path : str or Path
            Base path; a suffix is replaced. Missing folders are made.

        Returns
        -------
        tuple of Path
            ``(pt, json)`` paths written.
        """
        torch, _ = require_torch()
        ppath, jpath = model_paths(path, ".pt", ".json")
        ensure_dir(ppath.parent)
        with atomic_path(ppath) as tmp:
            torch.save({k: v.detach().cpu() for k, v in self.model.state_dict().items()}, tmp)
        write_json(jpath, {
            "format": FORMAT, "version": VERSION, "backend": "maskrcnn", "class_names": self.class_names,
            "architecture": self.cfg.architecture(len(self.class_names)), "config": asdict(self.cfg),
            "training": {k: v for k, v in self.stats.items() if k != "seconds_this_call"}})
        return ppath, jpath


def _torch_load(path, what: str):
    torch, _ = require_torch()
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise InputError(f"{what} not found", source=path) from None
    except Exception as e:  # noqa: BLE001 -- torch raises many kinds: truncated zip, not a torch file,
        # pickled objects refused by weights_only; each is one clear message naming the file
        raise InputError(f"unreadable or truncated {what} ({type(e).__name__}: {str(e).splitlines()[0][:120]})",
                         source=path) from None


def _load_state(model, state, source) -> None:
    if not isinstance(state, dict):
        raise InputError("expected a state dict", source=source)
    try:
        missing, unexpected = model.load_state_dict(state, strict=False)
    except RuntimeError as e:  # same names, other shapes
        detail = (str(e).splitlines()[1:2] or [str(e)])[0]  # torch's first line only says "Error(s) in loading"
        raise InputError("checkpoint is for another architecture: " + detail[:160].strip(), source=source) from None
    if missing or unexpected:
        raise InputError(f"checkpoint is for another architecture ({len(missing)} weights missing, e.g. "
                         f"{(missing or unexpected)[0]!r}; {len(unexpected)} unknown)", source=source)


def load_maskrcnn(path, device: str | None = None) -> MaskRCNNDetector:
    """Read and validate a model written by :meth:`MaskRCNNDetector.save`.

    Parameters
    ----------
    path : str or Path
        Base path of the model (a suffix is replaced): ``path.json`` and ``path.pt`` are read.
    device : str, optional
        Run on this device instead of the configured one.

    Returns
    -------
    MaskRCNNDetector
        The trained detector.

    Raises
    ------
    InputError
        A missing, unreadable or truncated file, another format or version, a configuration that
        fails :meth:`MaskRCNNConfig.from_dict`, or weights of another architecture.
    """
    jpath, ppath = model_paths(path, ".json", ".pt")
    meta = read_meta(jpath, FORMAT, VERSION, "detector")
    names = read_class_names(meta, jpath)
    cfg = MaskRCNNConfig.from_dict(meta.get("config"), jpath)
    if device is not None:
        cfg.device = device
    if meta.get("architecture") != cfg.architecture(len(names)):
        raise InputError(f"architecture {meta.get('architecture')!r} does not match the configuration", jpath,
                         "architecture")
    state = _torch_load(ppath, "model weights")
    det = MaskRCNNDetector(names, cfg, device=pick_device(cfg.device))
    _load_state(det.model, state, ppath)
    det.model.to(det.device)
    det.stats = meta.get("training", {})
    return det


# ------------------------------------------------------------------ training

def _collate(batch):
    return [b[0] for b in batch], [b[1] for b in batch]


def _epoch_order(n: int, seed: int, epoch: int) -> tuple[np.ndarray, np.ndarray]:
    """The item order and flips of one epoch: a function of (seed, epoch) only, so a resumed run
    sees the batches the interrupted one would have seen."""
    rng = np.random.default_rng([seed, epoch])
    return rng.permutation(n), rng.uniform(size=n) < 0.5


def _step_seed(seed: int, step: int) -> int:
    """The seed of torch's generator at one training step: a function of (seed, step) only."""
    return int(np.random.default_rng([seed, step, 7]).integers(2**31))


def _lr_at(step: int, cfg: MaskRCNNConfig, total: int) -> float:
    """Linear warm-up, then steps down by 10 at 2/3 and 8/9 of the run (torchvision's recipe)."""
    if step < cfg.warmup_steps:
        return cfg.lr * (0.001 + 0.999 * step / max(cfg.warmup_steps, 1))
    f = step / max(total, 1)
    return cfg.lr * (0.01 if f >= 8 / 9 else 0.1 if f >= 2 / 3 else 1.0)


def _checkpoint(path, model, opt, state: dict) -> None:
    torch, _ = require_torch()
    with atomic_path(path) as tmp:
        torch.save({"format": CHECKPOINT_FORMAT, "version": VERSION, "model": model.state_dict(),
                    "optimizer": opt.state_dict(), **state}, tmp)


def _read_checkpoint(path, arch: dict) -> dict:
    ck = _torch_load(path, "checkpoint")
    if not isinstance(ck, dict) or ck.get("format") != CHECKPOINT_FORMAT:
        raise InputError(f"not a {CHECKPOINT_FORMAT} file", source=path, field="format")
    if ck.get("version") != VERSION:
        raise InputError(f"checkpoint version {ck.get('version')!r}; this surgvision reads {VERSION}", path, "version")
    if ck.get("architecture") != arch:
        raise InputError(f"checkpoint is for another architecture ({ck.get('architecture')}, this run: {arch})",
                         path, "architecture")
    for k, t in (("epoch", int), ("step", int), ("position", int), ("history", list)):
        if not isinstance(ck.get(k), t):
            raise InputError(f"missing or malformed {k}", path, k)
    return ck


def train_maskrcnn(data, out, cfg: MaskRCNNConfig | None = None, val=None, show_progress: bool | None = None,
                   max_steps: int | None = None) -> MaskRCNNDetector:
    """Train a Mask R-CNN on a label-image folder into a run folder; resumes from ``out/last.pt``.

    On resuming, the run's own ``config.json`` wins over ``cfg`` except for the number of epochs.

    Parameters
    ----------
    data : str or Path
        A label-image folder (``im_N.png`` + ``masks/``, e.g. from ``table compose``).
    out : str or Path
        The run folder (module docstring, Files).
    cfg : MaskRCNNConfig, optional
        Architecture and schedule; default :class:`MaskRCNNConfig`.
    val : str or Path, optional
        A label-image folder validated after every epoch (COCO box and mask AP); ``best.pt`` keeps the
        best mask AP50.
    show_progress : bool, optional
        Progress bars on stderr: None (default) when stderr is a terminal, True always, False never.
    max_steps : int, optional
        Stop after this many steps in all (tests, a time budget); the next call continues from there.

    Returns
    -------
    MaskRCNNDetector
        The model, also exported as ``out/model.json`` + ``out/model.pt``: the ``best.pt`` weights
        when ``val`` is given and the run finished, else the last ones.

    Raises
    ------
    InputError
        A folder without images with instruments, an invalid configuration, a checkpoint of another
        architecture or version, or a loss that is not finite (lower the learning rate).
    """
    torch, _ = require_torch()
    out = Path(out)
    ensure_dir(out)
    ds = LabelledImages(data)
    cfg_path = out / "config.json"
    if cfg_path.is_file():  # resume: the run's own configuration wins, except the number of epochs
        saved = MaskRCNNConfig.from_dict(read_json(cfg_path, "run configuration").get("config"), cfg_path)
        if cfg is not None and cfg.epochs != saved.epochs:
            saved.epochs = cfg.epochs
        cfg = saved
    cfg = (cfg or MaskRCNNConfig()).validate()
    arch = cfg.architecture(len(ds.class_names))
    write_json(cfg_path, {"config": asdict(cfg), "architecture": arch, "class_names": ds.class_names,
                          "data": str(data), "val": str(val) if val else None})
    device = pick_device(cfg.device)
    det = MaskRCNNDetector(ds.class_names, cfg, device=device)
    model = det.model
    if cfg.init:
        init = _torch_load(cfg.init, "initial checkpoint")
        _load_state(model, init.get("model", init) if isinstance(init, dict) else init, cfg.init)
    params = [p for p in model.parameters() if p.requires_grad]
    opt = torch.optim.SGD(params, lr=cfg.lr, momentum=cfg.momentum, weight_decay=cfg.weight_decay)
    n_batches = (len(ds) + cfg.batch_size - 1) // cfg.batch_size
    total = n_batches * cfg.epochs
    epoch, step, position, history, best = 0, 0, 0, [], -1.0
    if (out / "last.pt").is_file():
        ck = _read_checkpoint(out / "last.pt", arch)
        _load_state(model, ck["model"], out / "last.pt")
        opt.load_state_dict(ck["optimizer"])
        epoch, step, position, history = ck["epoch"], ck["step"], ck["position"], ck["history"]
        best = float(ck.get("best", -1.0))
        logger.info("resuming %s at epoch %d, step %d", out, epoch + 1, step)
    amp = device.type == "cuda"
    scaler = torch.amp.GradScaler("cuda") if amp else None
    t0 = time.perf_counter()
    stopped = False

    def state():
        return {"architecture": arch, "epoch": epoch, "step": step, "position": position, "history": history,
                "best": best, "class_names": ds.class_names}

    while epoch < cfg.epochs and not stopped:
        order, flips = _epoch_order(len(ds), cfg.seed, epoch)
        model.train()
        batches = range(position, n_batches)
        for b in bar(batches, f"epoch {epoch + 1}/{cfg.epochs}", enabled=show_progress):
            idx = order[b * cfg.batch_size:(b + 1) * cfg.batch_size]
            imgs, targets = _collate([ds.item(int(i), bool(flips[i])) for i in idx])
            imgs = [x.to(device) for x in imgs]
            targets = [{k: v.to(device) for k, v in t.items()} for t in targets]
            for g in opt.param_groups:
                g["lr"] = _lr_at(step, cfg, total)
            # the proposal samplers draw from torch's generator: seeded by the step, a resumed run
            # draws what the uninterrupted one would have drawn
            torch.manual_seed(_step_seed(cfg.seed, step))
            with torch.autocast(device.type, enabled=amp):
                losses = model(imgs, targets)
                loss = sum(losses.values())
            if not torch.isfinite(loss):
                raise InputError(f"training diverged at step {step} (loss {float(loss.detach())}); lower the "
                                 "learning rate", field="lr")
            opt.zero_grad(set_to_none=True)
            if scaler is not None:
                scaler.scale(loss).backward()
                scaler.step(opt)
                scaler.update()
            else:
                loss.backward()
                opt.step()
            step += 1
            position = b + 1
            history.append({"step": step, "epoch": epoch + 1, "loss": round(float(loss.detach()), 5),
                            **{k: round(float(v.detach()), 5) for k, v in losses.items()}})
            if step % cfg.save_every == 0:
                _checkpoint(out / "last.pt", model, opt, state())
                logger.info("step %d of %d: loss %.3f (checkpoint written)", step, total, history[-1]["loss"])
            if max_steps is not None and step >= max_steps:
                stopped = True
                break
        if not stopped:
            epoch, position = epoch + 1, 0
            if val is not None:
                report, _, _ = validate_detector(det, val, show_progress=False)
                history.append({"step": step, "epoch": epoch, "val_box_AP": report["bbox"]["AP"],
                                "val_box_AP50": report["bbox"]["AP50"], "val_mask_AP": report["segm"]["AP"],
                                "val_mask_AP50": report["segm"]["AP50"]})
                logger.info("epoch %d: val mask AP50 %.1f", epoch, report["segm"]["AP50"])
                if report["segm"]["AP50"] > best:
                    best = report["segm"]["AP50"]
                    _checkpoint(out / "best.pt", model, opt, state())
        _checkpoint(out / "last.pt", model, opt, state())
    write_json(out / "history.json", history, indent=None)
    plot_history(history, out / "losses.png")
    if (out / "best.pt").is_file() and not stopped and val is not None:
        _load_state(model, _read_checkpoint(out / "best.pt", arch)["model"], out / "best.pt")
    det.stats = {"steps": step, "epochs_done": epoch, "seconds_this_call": round(time.perf_counter() - t0, 1),
                 "device": str(device), "best_val_mask_AP50": best if best >= 0 else None,
                 "finished": epoch >= cfg.epochs}
    det.save(out / "model")
    return det


def plot_history(history, path) -> None:
    """Training losses per step and validation mask AP50 per epoch, one PNG written atomically.

    Parameters
    ----------
    history : list of dict
        ``history.json`` of a run: step records with ``loss`` and its parts, epoch records with
        ``val_mask_AP50``.
    path : str or Path
        The PNG file.
    """
    plt = pyplot()
    steps = [h for h in history if "loss" in h]
    vals = [h for h in history if "val_mask_AP50" in h]
    fig, ax = plt.subplots(figsize=(8, 4.5))
    if steps:
        s = np.array([h["step"] for h in steps])
        for key in ("loss", "loss_classifier", "loss_box_reg", "loss_mask", "loss_objectness", "loss_rpn_box_reg"):
            if key in steps[0]:
                v = np.array([h[key] for h in steps])
                k = max(1, len(v) // 50)
                smooth = np.convolve(v, np.ones(k) / k, mode="valid")
                ax.plot(s[k - 1:], smooth, label=key, lw=2 if key == "loss" else 1)
        ax.set_yscale("log")
    ax.set_xlabel("step")
    ax.set_ylabel("training loss (moving mean)")
    if vals:
        ax2 = ax.twinx()
        ax2.plot([h["step"] for h in vals], [h["val_mask_AP50"] for h in vals], "ko-", label="val mask AP50")
        ax2.set_ylabel("validation mask AP50 (%)")
        ax2.legend(loc="upper right")
    ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    save_figure(fig, path, dpi=100)
