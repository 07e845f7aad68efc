"""The rigid part mixtures model (paper sec. 3.1, Eq. 1-3) and its file format.

A model is a pair of files: ``NAME.npz`` (arrays, read with ``allow_pickle=False``) and ``NAME.json``
(versioned metadata). Every field is validated on load: shapes, finite values, links pointing at
existing components; a model of another version or a truncated file is refused with the file and
field named.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from surgvision.errors import InputError
from surgvision.io.atomic import atomic_path, write_json
from surgvision.io.fields import check_keys, integer, mapping, number, string
from surgvision.io.modelfile import model_paths, read_meta, read_npz, write_npz
from surgvision.pose.detect import detect as detect_tools
from surgvision.pose.pooling import check_pooling

FORMAT = "surgvision.rpmm"
VERSION = 1
KEYPOINTS = ("shaft_begin", "center", "left_tip", "right_tip", "head")
META_KEYS = ("format", "version", "keypoint_names", "sbin", "n_levels", "pad", "pooling", "stripe", "end_effectors",
             "shafts")
#: resolution types of the end-effector components: 0 the base resolution, 1 the lower (sec. 4.2)
RESOLUTIONS = (0, 1)


def model_files(path) -> tuple[Path, Path]:
    """``(NAME.npz, NAME.json)`` of a model path given as ``NAME``, ``NAME.npz`` or ``NAME.json``
    (:func:`surgvision.io.modelfile.model_paths`: a model named ``m.v2`` is ``m.v2.npz`` +
    ``m.v2.json``).

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    npz, json : Path
    """
    npz, jsn = model_paths(path, ".npz", ".json")
    return npz, jsn


@dataclass
class EndEffector:
    """One end-effector mixture component: the node ``{w_E^i, l_A^i}`` of Eq. 1.

    Attributes
    ----------
    template : (h, w, c) float32 ndarray
        Appearance template ``w_E^i``.
    anchors : (A, 2) int ndarray
        Offsets ``(dy, dx)`` in cells from the window's top-left cell to the shaft ending, in the
        shaft table's grid.
    keypoints : (K, 2) float ndarray
        ``(x, y)`` of each model keypoint in cells from the window's top-left corner; NaN where the
        component has no such keypoint (e.g. no head).
    skeleton : list of (P, 2) float ndarray
        Optional polylines ``(x, y)`` in the same units, transferred like keypoints.
    resolution : int
        Resolution type (0 = the base resolution, 1 = lower, ...).
    """

    template: np.ndarray
    anchors: np.ndarray
    keypoints: np.ndarray
    skeleton: list = field(default_factory=list)
    resolution: int = 0


@dataclass
class Shaft:
    """One shaft mixture component: the node ``w_S^j`` of Eq. 1, one canonical sub-part template that
    Eq. 3 replicates for the shaft's ``N`` sub-parts.

    Attributes
    ----------
    template : (h, w, c) float32 ndarray
        Sub-part template ``w_S^j``.
    angle : float
        Orientation in radians, from the shaft ending towards where it enters the image
        (``atan2(dy, dx)``, image axes); a segment takes the component of nearest orientation.
    """

    template: np.ndarray
    angle: float


@dataclass
class RPMModel:
    """End-effector and shaft mixtures, their co-occurrence biases ``b_ES^ij`` (``-inf`` = not
    linked) and the detection settings: the bipartite graph ``M = {V, E}`` of Eq. 1-2.

    Construction validates the fields (:meth:`validate`) and the pooling settings.

    Attributes
    ----------
    end_effectors : list of EndEffector
        The ``n_E`` end-effector components; every template has the same channels.
    shafts : list of Shaft
        The ``n_S`` shaft components (may be empty: an end-effector-only model).
    bias : (n_E, n_S) float ndarray
        Co-occurrence biases ``b_ES^ij`` (Eq. 2); ``-inf`` marks pairs that are not linked. With
        shafts, every end-effector component links to at least one.
    keypoint_names : tuple of str
        Names of the keypoint rows of every component (default :data:`KEYPOINTS`).
    sbin : int
        FHOG cell size in pixels (paper: 8).
    n_levels : int
        Pyramid levels searched, down to half size (paper: 13).
    pad : (int, int)
        Cells of padding ``(pad_y, pad_x)`` around each pyramid level.
    pooling : dict
        ``{"rule", "n_best", "n_star"[, "max_angle_deg"]}``
        (:func:`surgvision.pose.pooling.check_pooling`; paper: partNbest, N = 6, N* = 3).
    stripe : dict
        Border stripe ``{"kind", "width"}`` (:func:`surgvision.pose.pooling.border_stripe`); the
        detector uses ``width`` (cells).

    Raises
    ------
    InputError
        When a field is invalid (see :meth:`validate`) or the pooling settings are.
    """

    end_effectors: list
    shafts: list
    bias: np.ndarray
    keypoint_names: tuple = KEYPOINTS
    sbin: int = 8
    n_levels: int = 13
    pad: tuple = (6, 6)
    pooling: dict = field(default_factory=lambda: {"rule": "partNbest", "n_best": 6, "n_star": 3})
    stripe: dict = field(default_factory=lambda: {"kind": "rect", "width": 1})

    def __post_init__(self):
        self.validate()
        check_pooling(self.pooling)

    def validate(self, source=None) -> None:
        """Check shapes, finiteness and links; raise :class:`InputError` naming the field.

        Parameters
        ----------
        source : str or Path, optional
            The file(s) named in the error.

        Raises
        ------
        InputError
            Without end-effector components; for a template that is not a finite ``(h, w, c)`` array
            or whose channels differ from the others'; anchors that are not ``(A, 2)`` (or none while
            there are shafts); keypoints that are not ``(K, 2)`` or hold an infinity; a shaft
            template that is not a finite ``(h, w, c)`` array or a non-finite angle; a bias that is
            not ``(n_E, n_S)``, holds NaN or ``+inf``, or leaves an end-effector component without a
            linked shaft component.
        """
        if not self.end_effectors:
            raise InputError("a model needs at least one end-effector component", source, "end_effectors")
        c = None
        for i, e in enumerate(self.end_effectors):
            f = f"end_effectors[{i}]"
            t = np.asarray(e.template)
            if t.ndim != 3 or 0 in t.shape or not np.all(np.isfinite(t)):
                raise InputError(f"template must be a finite (h, w, c) array, got {t.shape}", source, f"{f}.template")
            c = t.shape[2] if c is None else c
            if t.shape[2] != c:
                raise InputError(f"template has {t.shape[2]} channels, others {c}", source, f"{f}.template")
            a = np.asarray(e.anchors)
            if a.ndim != 2 or a.shape[1] != 2 or len(a) == 0 and self.shafts:
                raise InputError(f"anchors must be (A, 2) offsets, got {a.shape}", source, f"{f}.anchors")
            k = np.asarray(e.keypoints, float)
            if k.shape != (len(self.keypoint_names), 2):
                raise InputError(f"keypoints must be ({len(self.keypoint_names)}, 2), got {k.shape}", source,
                                 f"{f}.keypoints")
            if np.isinf(k).any():
                raise InputError("keypoints must be finite or NaN (absent)", source, f"{f}.keypoints")
        for j, s in enumerate(self.shafts):
            t = np.asarray(s.template)
            if t.ndim != 3 or t.shape[2] != c or not np.all(np.isfinite(t)):
                raise InputError(f"shaft template must be a finite (h, w, {c}) array, got {t.shape}", source,
                                 f"shafts[{j}].template")
            if not np.isfinite(s.angle):
                raise InputError("angle must be finite", source, f"shafts[{j}].angle")
        b = np.asarray(self.bias, float)
        if b.shape != (len(self.end_effectors), len(self.shafts)):
            raise InputError(f"bias must be ({len(self.end_effectors)}, {len(self.shafts)}), got {b.shape}",
                             source, "bias")
        if np.isnan(b).any() or np.isposinf(b).any():
            raise InputError("bias must be finite or -inf (not linked)", source, "bias")
        if self.shafts:
            for i in range(len(b)):
                if not np.isfinite(b[i]).any():
                    raise InputError(f"end-effector {i} links to no shaft component", source, f"bias[{i}]")

    def detect(self, image, **options) -> list:
        """Tools in one image with this model, best first (RPMM sec. 4.2-4.3).

        Parameters
        ----------
        image : (H, W[, 3]) array_like
            A frame, RGB or grey.
        **options
            ``threshold``, ``overlap`` (NMS, paper 0.1), ``mode``, ``max_per_level``, ``fov_mask``,
            ``pooling`` and ``pyramid`` of :func:`surgvision.pose.detect.detect`.

        Returns
        -------
        list of ToolDetection
            Keypoints, shaft, oriented box and skeleton of each tool, best first.
        """
        return detect_tools(self, image, **options)[0]

    def save(self, path) -> tuple[Path, Path]:
        """Write ``path.npz`` and ``path.json`` atomically (the npz with fixed zip timestamps, so the
        same model gives the same bytes).

        Parameters
        ----------
        path : str or Path
            Model path; a ``.npz`` or ``.json`` suffix is dropped (``m.npz`` and ``m`` both write
            ``m.npz`` + ``m.json``; ``m.v2`` writes ``m.v2.npz`` + ``m.v2.json``).

        Returns
        -------
        npz : Path
            The arrays: ``bias`` and per component ``ee{i}_template``, ``ee{i}_anchors``,
            ``ee{i}_keypoints``, ``ee{i}_skeleton{p}``, ``shaft{j}_template``.
        json : Path
            The metadata: ``format`` ``surgvision.rpmm``, ``version`` 1, keypoint names, ``sbin``,
            ``n_levels``, ``pad``, ``pooling``, ``stripe``, per component its resolution and number of
            skeleton polylines, per shaft its angle.
        """
        npz, jsn = model_files(path)
        arrays = {"bias": np.asarray(self.bias, float)}
        for i, e in enumerate(self.end_effectors):
            arrays[f"ee{i}_template"] = np.asarray(e.template, np.float32)
            arrays[f"ee{i}_anchors"] = np.asarray(e.anchors, np.int64).reshape(-1, 2)
            arrays[f"ee{i}_keypoints"] = np.asarray(e.keypoints, float)
            for p, poly in enumerate(e.skeleton):
                arrays[f"ee{i}_skeleton{p}"] = np.asarray(poly, float)
        for j, s in enumerate(self.shafts):
            arrays[f"shaft{j}_template"] = np.asarray(s.template, np.float32)
        with atomic_path(npz) as tmp:
            write_npz(tmp, arrays)
        meta = {"format": FORMAT, "version": VERSION, "keypoint_names": list(self.keypoint_names),
                "sbin": self.sbin, "n_levels": self.n_levels, "pad": list(self.pad), "pooling": dict(self.pooling),
                "stripe": dict(self.stripe),
                "end_effectors": [{"resolution": int(e.resolution), "skeleton_polylines": len(e.skeleton)}
                                  for e in self.end_effectors],
                "shafts": [{"angle": float(s.angle)} for s in self.shafts]}
        write_json(jsn, meta)
        return npz, jsn


def _get(meta, key, kind, src):
    if key not in meta:
        raise InputError("missing", src, key)
    v = meta[key]
    if not isinstance(v, kind) or isinstance(v, bool):
        raise InputError(f"expected {kind.__name__ if isinstance(kind, type) else kind}, got {v!r}", src, key)
    return v


def load_model(path) -> RPMModel:
    """Read and validate ``path.json`` + ``path.npz`` (see :meth:`RPMModel.save`).

    Parameters
    ----------
    path : str or Path
        Model path; a ``.npz`` or ``.json`` suffix is dropped, as in :meth:`RPMModel.save`.

    Returns
    -------
    RPMModel

    Raises
    ------
    InputError
        Naming the file and field, for a missing or corrupt file, another format or version, a missing
        or mistyped field or array, a field out of its range (``docs/formats.md``: ``sbin`` 2..64,
        ``n_levels`` 1..100, ``pad`` 0..1000, ``resolution`` 0 or 1, ``skeleton_polylines``
        0..100, ``stripe.width`` 1..100, shaft angles within ±7 rad), or a model that fails
        :meth:`RPMModel.validate` or :func:`surgvision.pose.pooling.check_pooling`. An unknown key
        is warned about (refused under ``--strict``).
    """

    npath, jpath = model_files(path)
    meta = read_meta(jpath, FORMAT, VERSION, "model")
    check_keys(meta, META_KEYS, jpath)
    names = _get(meta, "keypoint_names", list, jpath)
    for k, n in enumerate(names):
        string(n, jpath, f"keypoint_names[{k}]")
    if not names or len(set(names)) != len(names):
        raise InputError("expected a non-empty list of unique names", jpath, "keypoint_names")
    ees = _get(meta, "end_effectors", list, jpath)
    shafts = _get(meta, "shafts", list, jpath)
    sbin = integer(_get(meta, "sbin", int, jpath), jpath, "sbin", 2, 64)
    n_levels = integer(_get(meta, "n_levels", int, jpath), jpath, "n_levels", 1, 100)
    pad = _get(meta, "pad", list, jpath)
    if len(pad) != 2:
        raise InputError(f"expected [pad_y, pad_x], got {pad!r}", jpath, "pad")
    pad = tuple(integer(p, jpath, f"pad[{k}]", 0, 1000) for k, p in enumerate(pad))
    stripe = _get(meta, "stripe", dict, jpath)
    check_keys(stripe, ("kind", "width"), jpath, "stripe")
    string(stripe.get("kind", "rect"), jpath, "stripe.kind", ("rect", "circle"))
    integer(stripe.get("width", 1), jpath, "stripe.width", 1, 100)
    arrays = read_npz(npath, "model")

    def arr(key):
        if key not in arrays:
            raise InputError("missing array", npath, key)
        a = arrays[key]
        if a.dtype.kind not in "iuf":
            raise InputError(f"expected numbers, got dtype {a.dtype}", npath, key)
        return a

    end_effectors = []
    for i, e in enumerate(ees):
        f = f"end_effectors[{i}]"
        mapping(e, jpath, f)
        check_keys(e, ("resolution", "skeleton_polylines"), jpath, f)
        n_sk = integer(e.get("skeleton_polylines", 0), jpath, f"{f}.skeleton_polylines", 0, 100)
        res = integer(e.get("resolution", 0), jpath, f"{f}.resolution", min(RESOLUTIONS), max(RESOLUTIONS))
        end_effectors.append(EndEffector(arr(f"ee{i}_template").astype(np.float32), arr(f"ee{i}_anchors"),
                                         arr(f"ee{i}_keypoints"), [arr(f"ee{i}_skeleton{p}") for p in range(n_sk)],
                                         res))
    sh = []
    for j, s in enumerate(shafts):
        f = f"shafts[{j}]"
        mapping(s, jpath, f, "{\"angle\": radians}")
        check_keys(s, ("angle",), jpath, f)
        sh.append(Shaft(arr(f"shaft{j}_template").astype(np.float32), number(s.get("angle"), jpath, f"{f}.angle",
                                                                          -7.0, 7.0)))
    model = RPMModel.__new__(RPMModel)
    model.__dict__.update(end_effectors=end_effectors, shafts=sh, bias=arr("bias"), keypoint_names=tuple(names),
                          sbin=sbin, n_levels=n_levels, pad=pad, pooling=_get(meta, "pooling", dict, jpath),
                          stripe=stripe)
    model.validate(source=f"{jpath} / {npath.name}")
    check_pooling(model.pooling, jpath)
    return model
