"""Simulated per-view instance detectors: the error profiles M1, M2, M3.

The paper's Mask R-CNN models (Fig. 2c, Table 1) make 4.9, 6.7 and 6.4 errors per arrangement in the
home view; M2 and M3 each have two weak "outlier" classes (below 50 box AP). The voting can only be
tested against errors that can defeat it, so the errors here are **not** independent per view.

The model, per instrument i and view v:

* **Visibility.** f = visible fraction of the footprint (table-plane area inside the view). Below
  ``min_visible`` the instrument is not predicted (out of view, not a detector error); otherwise its
  mask is the visible part, so partly visible instruments give truncated polygons.
* **Viewpoint-coherent latent fields.** For each instrument and each error kind (miss, confusion,
  redundancy) a smooth random function g(d) of the viewing direction d (unit vector from the
  instrument to the camera, in the instrument's own frame) is drawn as random Fourier features
  (an approximate Gaussian process with an RBF kernel of length ``1/coherence``); u = Phi(g) is
  uniform over views. The error happens when u < p, so similar viewpoints make the same error and a
  hard instrument stays hard.
* **Rates.** p = base rate of the class x (1 + ``oblique_gain`` x tilt / 22.5 deg) x
  (1 + ``partial_gain`` x (1 - f)) x view quality (lognormal per view, lighting/blur), capped at 0.95.
  The home view looks straight down at fully visible instruments, so it sees the base rates. In
  every later view the rates of the classes that are not weak, and the false-detection rate, are
  multiplied by ``later_view_rate``; the weak classes are hard from any viewpoint.
* **Why later views err less (an inference under this model).** The paper's Table 1 gives M1 an
  MNVC of 2 (no class change in views 3-15) in 5 of its 20 arrangements and of at most 3 in 8,
  while its home views err 4.9 times per table of 18. The paper gives no error rates for the later
  views. In this simulator, with the home view's rates in every view, no M1 arrangement converged
  before view 4 (0 of 30 of the calibration seed): over 13 more views some instrument's votes
  still tie or flip. ``later_view_rate`` (fitted together with ``coherence`` and the weak classes'
  settings, to the paper's MNVC) makes the later views err less than the home view. That the weak
  classes stay hard from any viewpoint is an assumption; the paper says only that they score below
  50 box AP.
* **Confusion.** A confused instrument takes its look-alike's class
  (:data:`surgvision.sim.scene.LOOKALIKE`) or, with probability 0.2, a random class; which one is
  drawn once per instrument, so the confusion is consistent.
* **Redundancy.** A second prediction covering 50-75 % of the instrument from its handle end, of the
  same class or (30 %) the look-alike's.
* **False detections.** Poisson(``false_rate``) instrument-sized rectangles per view anywhere in the
  view, of a random class; plus ``persistent_sites`` fixed places per arrangement (cloth folds, the
  table edge) detected from a viewpoint-coherent subset of views with a fixed class.
* **Mask noise.** Vertex jitter (``mask_jitter_px``) and a random 1-pixel dilation or erosion.
* **Class distributions** (``class_scores``, :func:`class_distribution`): the predicted label
  holds its score; the rest of the mass goes half to the label's look-alike (where this detector
  errs) and half evenly to the other classes. Correct labels score 0.7-1.0, confused ones 0.5-0.9,
  so a confident wrong label happens, as with real detectors.

Base rates per profile were calibrated (``surgvision table simulate`` + ``table evaluate`` over 60
arrangements of a seed that is not reported) so that the mean home-view error count under the
paper's per-instrument count (instruments not correctly identified) is close to the paper's (4.9,
6.7, 6.4); the weak classes' errors are more coherent over viewpoints (``weak_coherence``), which is
what lets them defeat the voting, and the view dependence was chosen so that the paper's voting
gives the paper's mean MNVC and at least its error reduction (see :data:`PROFILES`); soft voting's
figures are outcomes.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
from scipy.special import ndtr

from surgvision.errors import InputError
from surgvision.sim.scene import LOOKALIKE

N_CLASSES = 18


@dataclass(frozen=True)
class DetectorProfile:
    """Error rates of a simulated detector (see the module docstring)."""

    name: str
    miss: float
    confusion: float
    redundant: float
    false_rate: float
    weak_classes: tuple = ()
    weak_miss: float = 0.0
    weak_confusion: float = 0.0
    weak_coherence: float = 3.0
    persistent_sites: int = 1
    persistent_rate: float = 0.3
    oblique_gain: float = 0.3
    partial_gain: float = 0.5
    view_quality_sigma: float = 0.2
    later_view_rate: float = 1.0
    coherence: float = 8.0
    min_visible: float = 0.3
    mask_jitter_px: float = 1.0

    def class_rates(self) -> tuple[np.ndarray, np.ndarray]:
        miss = np.full(N_CLASSES, self.miss)
        conf = np.full(N_CLASSES, self.confusion)
        for k in self.weak_classes:
            miss[k], conf[k] = self.weak_miss, self.weak_confusion
        return miss, conf

    def to_dict(self) -> dict:
        d = {k: getattr(self, k) for k in self.__dataclass_fields__}
        d["weak_classes"] = list(self.weak_classes)
        return d


# Calibrated on 60 arrangements of seed 400 (not the seeds reported in docs/benchmarks.md): the base
# rates set the home view's per-instrument error count (ESV) to the paper's Table 1 means; the view
# dependence (later views at half the home view's rates, errors that vary from view to view but are
# alike in neighbouring ones, no oblique or partial gain, little view-quality spread, few false and
# redundant detections) and the weak classes' coherence and severity were chosen so that the
# paper's voting reproduces the paper's MNVC and at least its error reduction. Soft voting's figures
# are outcomes.
_COMMON = {"oblique_gain": 0.0, "partial_gain": 0.0, "view_quality_sigma": 0.1, "false_rate": 0.5,
           "redundant": 0.03, "coherence": 15.0, "later_view_rate": 0.5}
PROFILES = {
    "M1": DetectorProfile("M1", miss=0.18, confusion=0.105, persistent_sites=0, **_COMMON),
    "M2": DetectorProfile("M2", miss=0.20, confusion=0.16, weak_classes=(6, 11), weak_miss=0.3,
                          weak_confusion=0.43, weak_coherence=8.0, persistent_sites=0, **_COMMON),
    "M3": DetectorProfile("M3", miss=0.19, confusion=0.12, weak_classes=(4, 16), weak_miss=0.45,
                          weak_confusion=0.7, weak_coherence=8.0, persistent_sites=1, persistent_rate=0.4,
                          **_COMMON),
}


def get_profile(name: str, **overrides) -> DetectorProfile:
    if name not in PROFILES:
        raise InputError(f"unknown detector profile {name!r}; one of {', '.join(PROFILES)}", field="profile")
    return replace(PROFILES[name], **overrides) if overrides else PROFILES[name]


@dataclass
class LatentField:
    """Random Fourier features of a unit direction: an approximate GP with an RBF kernel."""

    omega: np.ndarray
    phase: np.ndarray

    @classmethod
    def draw(cls, rng: np.random.Generator, coherence: float, m: int = 48) -> "LatentField":
        return cls(rng.normal(0.0, coherence, size=(m, 3)), rng.uniform(0, 2 * np.pi, size=m))

    def uniform(self, d) -> np.ndarray:
        """u = Phi(g(d)) in (0, 1), uniform over random fields at any fixed d."""
        g = np.sqrt(2.0 / len(self.phase)) * np.cos(np.asarray(d) @ self.omega.T + self.phase).sum(axis=-1)
        return ndtr(g)


@dataclass
class InstrumentErrors:
    """The per-instrument randomness drawn once per arrangement."""

    miss: LatentField
    confusion: LatentField
    redundant: LatentField
    confused_as: int
    redundant_class_swap: bool
    redundant_frac: float


@dataclass
class ArrangementErrors:
    """Everything random about the detector for one arrangement, drawn once."""

    instruments: list
    sites: list = field(default_factory=list)  # (centre uv, angle, length, width, class, LatentField)


def draw_arrangement_errors(profile: DetectorProfile, classes, site_region, rng) -> ArrangementErrors:
    """Draw the latent fields, confusion targets and persistent false sites of one arrangement.

    ``site_region`` is ``(xmin, ymin, xmax, ymax)`` of the table area where persistent false
    detections may sit.
    """
    inst = []
    for k in classes:
        k = int(k)
        coh = profile.weak_coherence if k in profile.weak_classes else profile.coherence
        if rng.uniform() < 0.8:
            target = LOOKALIKE[k]
        else:
            target = int(rng.choice([c for c in range(N_CLASSES) if c != k]))
        inst.append(InstrumentErrors(LatentField.draw(rng, coh), LatentField.draw(rng, coh),
                                     LatentField.draw(rng, coh), target,
                                     bool(rng.uniform() < 0.3), float(rng.uniform(0.5, 0.75))))
    sites = []
    x0, y0, x1, y1 = site_region
    for _ in range(profile.persistent_sites):
        sites.append((rng.uniform([x0, y0], [x1, y1]), rng.uniform(-np.pi, np.pi), rng.uniform(50, 120),
                      rng.uniform(8, 25), int(rng.integers(N_CLASSES)), LatentField.draw(rng, profile.coherence)))
    return ArrangementErrors(inst, sites)


LOOKALIKE_SHARE = 0.5  # of the mass a prediction leaves to other classes, the share of its look-alike


def class_distribution(label: int, score: float, n_classes: int = N_CLASSES) -> list[float]:
    """The ``class_scores`` of a simulated prediction (module docstring), rounded to 4 digits.

    Parameters
    ----------
    label : int
        The predicted class (0-based).
    score : float
        Its detection score, the label's probability.
    n_classes : int

    Returns
    -------
    list of float
        ``n_classes`` probabilities summing to 1 (within rounding).
    """
    rest = 1.0 - score
    out = np.full(n_classes, rest * (1 - LOOKALIKE_SHARE) / (n_classes - 2))
    out[LOOKALIKE.get(label, (label + 1) % n_classes)] = rest * LOOKALIKE_SHARE
    out[label] = score
    return [round(float(v), 4) for v in out]


def rate(base, tilt_rad, visible, quality, profile: DetectorProfile):
    """Effective error probability (module docstring)."""
    p = base * (1 + profile.oblique_gain * tilt_rad / (np.pi / 8)) * (1 + profile.partial_gain * (1 - visible)) * quality
    return np.minimum(p, 0.95)
