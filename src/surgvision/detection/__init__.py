"""Per-view instrument detectors (MVVS sec. 2.1): one result type, one interface, two backends.

Every detector returns :class:`Instances` (masks, class ids, scores) for an RGB view; the mapping
reads them as COCO results. ``classical`` trains on the CPU from single-instrument photos;
``maskrcnn`` is torchvision's Mask R-CNN (``pip install "surgvision[maskrcnn]"``).

Example::

    from surgvision.detection import Instances, load_detector, train_detector
    det = train_detector("singles/", out="models/det")
    inst = load_detector("models/det").predict(rgb)
    inst.to_coco(image_id=1)[0]["category_id"]
"""

from surgvision.detection.classical import ClassicalDetector
from surgvision.detection.datasets import label_images_to_coco, labelled_samples, list_singles
from surgvision.detection.detector import BACKENDS, Detector, load_detector, model_stamp, resolve_model, train_detector
from surgvision.detection.instances import Instances
from surgvision.detection.metrics import coco_ap, confusion, validate_detector
from surgvision.detection.plot import plot_validation

__all__ = ["BACKENDS", "ClassicalDetector", "Detector", "Instances", "coco_ap", "confusion", "label_images_to_coco",
           "labelled_samples", "list_singles", "load_detector", "model_stamp", "plot_validation", "resolve_model",
           "train_detector", "validate_detector"]
