"""Per-view instrument detectors behind one interface: the protocol, training and loading.

A detector maps an RGB view to :class:`~surgvision.detection.instances.Instances` (masks, class
ids, scores), exported as COCO results; the voting reads only those (MVVS sec. 2.1 → 2.2).
Backends: ``classical`` (:mod:`~surgvision.detection.classical`, CPU) and ``maskrcnn``
(:mod:`~surgvision.detection.maskrcnn`, the optional PyTorch extra, imported only when asked for).
"""

from __future__ import annotations

import hashlib
import shutil
from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np

import surgvision.detection.maskrcnn as maskrcnn
from surgvision.detection.classical import COARSE_COPIES, ClassicalDetector, load_classical
from surgvision.detection.datasets import labelled_samples, list_singles
from surgvision.detection.instances import Instances
from surgvision.errors import InputError
from surgvision.io.jsonfile import read_json
from surgvision.io.modelfile import model_paths

BACKENDS = ("classical", "maskrcnn")


@runtime_checkable
class Detector(Protocol):
    """What every per-view detector offers.

    Attributes
    ----------
    class_names : list of str
        Names of the category ids ``1 .. n`` (``class_names[c - 1]``).
    backend : str
        ``"classical"`` or ``"maskrcnn"``.
    """

    class_names: list
    backend: str

    def predict(self, image: np.ndarray, top: int = 1) -> Instances:
        """Instances of one view: masks, classes and scores, as the MVVS voting reads them (sec. 2.1).

        Parameters
        ----------
        image : (H, W, 3) uint8 ndarray
            RGB view.
        top : int
            Classes per instance, at most.

        Returns
        -------
        Instances
            The predictions of the view.
        """

    def save(self, path) -> tuple[Path, Path]:
        """Write the model (arrays + versioned JSON) at ``path``.

        Parameters
        ----------
        path : str or Path
            The model's base path.

        Returns
        -------
        tuple of Path
            The arrays file and the JSON file written.
        """


def train_detector(data, backend: str = "classical", out=None, seed: int = 0, show_progress: bool | None = None,
                   options: dict | None = None, photos=None, backgrounds=None, coarse_copies: int | None = None) -> Detector:
    """Train a per-view detector and write it to ``out``.

    Parameters
    ----------
    data : str or Path
        A singles folder (``inst_XX/*.png`` + ``masks/``, ``BG/``;
        :func:`~surgvision.detection.datasets.list_singles`) or a label-image folder (``im_N.png`` +
        ``masks/``, e.g. from ``table compose``; its images without instruments are the empty tables).
    backend : {"classical", "maskrcnn"}
    out : str or Path, optional
        The model path (classical: ``out.npz`` + ``out.json``) or, for Mask R-CNN, the run folder.
        The classical backend caches features in ``out.cache/`` while training, so that an
        interrupted run resumes; the cache is removed when the model is written.
    seed : int
        Seeds every random draw (frame cuts, shuffling): the same seed gives the same model.
    show_progress : bool, optional
        Progress bars on stderr: None (default) when stderr is a terminal, True always, False never.
    options : dict, optional
        Mask R-CNN only: fields of :class:`~surgvision.detection.maskrcnn.MaskRCNNConfig` plus
        ``val`` (a label-image folder validated after every epoch) and ``max_steps``.
    photos, backgrounds : collection of int, optional
        Singles folders only: the photo numbers to train on (``inst_XX_K.png``, ``bg_K.png``;
        :func:`~surgvision.detection.datasets.list_singles`), so that others stay held out.
    coarse_copies : int, optional
        Classical backend only: copies of each training image learnt at a coarser resolution
        (:class:`~surgvision.detection.classical.ClassicalDetector`, step 8); default
        :data:`~surgvision.detection.classical.COARSE_COPIES`.

    Returns
    -------
    Detector
        The trained detector (already written when ``out`` is given).

    Raises
    ------
    InputError
        An unknown backend, options for the wrong backend, or a data folder of the wrong layout.
    """
    if backend not in BACKENDS:
        raise InputError(f"unknown backend {backend!r}; available: {', '.join(BACKENDS)}", field="backend")
    options = {k: v for k, v in (options or {}).items() if v is not None}
    root = Path(data)
    if backend == "maskrcnn":
        if coarse_copies is not None:
            raise InputError("only for the classical backend", field="coarse_copies")
        maskrcnn.require_torch()
        if out is None:
            raise InputError("a Mask R-CNN run needs an output folder", field="out")
        if not (root / "masks").is_dir():
            raise InputError("Mask R-CNN trains on a label-image folder (im_N.png + masks/), e.g. from "
                             "'table compose'", source=root)
        val, max_steps = options.pop("val", None), options.pop("max_steps", None)
        cfg = maskrcnn.MaskRCNNConfig(seed=seed, **options).validate()
        return maskrcnn.train_maskrcnn(root, out, cfg, val=val, show_progress=show_progress, max_steps=max_steps)
    if options:
        raise InputError(f"{', '.join(sorted(options))}: only for the maskrcnn backend", field="backend")
    copies = COARSE_COPIES if coarse_copies is None else coarse_copies
    cache = None if out is None else model_paths(out, ".cache")[0]
    if (root / "masks").is_dir() and not (root / "inst_00").is_dir():
        if photos is not None or backgrounds is not None:
            raise InputError("a selection of photos needs a singles folder (inst_XX/, BG/)", source=root,
                             field="photos")
        samples, empty, names = labelled_samples(root)
        det = ClassicalDetector(names, coarse_copies=copies).fit_samples(samples, empty, seed=seed,
                                                                         show_progress=show_progress, cache=cache)
    else:
        views, empty, names = list_singles(root, photos, backgrounds)
        det = ClassicalDetector(names, coarse_copies=copies).fit(views, empty, seed=seed, show_progress=show_progress,
                                                                 cache=cache)
        det.stats["photos"] = sorted(f"{v.image.parent.name}/{v.image.name}" for v in views)
        det.stats["backgrounds"] = sorted(p.name for p in empty)
    if out is not None:
        det.save(out)
        shutil.rmtree(cache, ignore_errors=True)
    return det


def resolve_model(path) -> Path:
    """A model's base path (``M`` for ``M.json`` + arrays).

    Parameters
    ----------
    path : str or Path
        ``M``, ``M.json``, ``M.npz``, ``M.pt``, or a Mask R-CNN run folder (which stands for its
        exported ``model``).

    Returns
    -------
    Path
        The base path without suffix.
    """
    p = Path(path)
    if p.is_dir() and (p / "model.json").is_file():
        return p / "model"
    return model_paths(p)[0]


def load_detector(path) -> Detector:
    """Load a detector model written by :func:`train_detector`; its JSON names the backend.

    Parameters
    ----------
    path : str or Path
        See :func:`resolve_model`.

    Returns
    -------
    Detector

    Raises
    ------
    InputError
        A missing or corrupt file, an unknown backend, or ``maskrcnn`` without PyTorch installed.
    """
    base = resolve_model(path)
    jpath = Path(str(base) + ".json")
    meta = read_json(jpath, "detector metadata")
    backend = meta.get("backend") if isinstance(meta, dict) else None
    if backend == "maskrcnn":
        maskrcnn.require_torch()
        return maskrcnn.load_maskrcnn(base)
    if backend != "classical":
        raise InputError(f"unknown detector backend {backend!r}", jpath, "backend")
    return load_classical(base)


def model_stamp(path) -> str:
    """Which model made a file: SHA-256 (first 16 hex digits) of the model's JSON and arrays.

    Parameters
    ----------
    path : str or Path
        See :func:`resolve_model`.

    Returns
    -------
    str
    """
    base = resolve_model(path)
    h = hashlib.sha256()
    for p in sorted(base.parent.glob(base.name + ".*")):
        if p.suffix in (".json", ".npz", ".pt"):
            h.update(p.read_bytes())
    return h.hexdigest()[:16]
