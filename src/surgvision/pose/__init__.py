"""Tool pose in surgical video: the rigid part mixtures model (Wesierski & Jezierska, MedIA 2018).

The model and its files (:class:`RPMModel`, :func:`load_model`), shaft pooling (Step 2,
Algorithm 1, and the other pooling rules of sec. 5.4.2), the composition of Eq. 4-5, oriented-box
NMS, detection with keypoint, shaft and skeleton transfer (:func:`detect`), learning (:func:`train`:
mixture labels, the joint SVM of Eq. 9, hard-negative mining), the paper's metrics KT, strictPCP,
KBB, APK and K+ (:func:`evaluate`) and the LAPA annotations as COCO keypoints (:func:`lapa_to_coco`).

Example::

    from surgvision.pose import KEYPOINTS, load_model
    model = load_model("models/lapa")
    best = model.detect(frame)[0]
    best.keypoints[KEYPOINTS.index("center")], best.score
"""

from surgvision.pose.detect import ToolDetection, detect
from surgvision.pose.evaluate import evaluate, format_report, plot_curves, select_metrics
from surgvision.pose.frames import iter_frames, list_inputs
from surgvision.pose.jobs import detect_job
from surgvision.pose.lapa import lapa_to_coco, read_lapa_xml
from surgvision.pose.metrics import apk, k_plus, kbb, kt, strict_pcp
from surgvision.pose.model import KEYPOINTS, EndEffector, RPMModel, Shaft, load_model
from surgvision.pose.train import TrainConfig, read_config, train

__all__ = ["KEYPOINTS", "EndEffector", "RPMModel", "Shaft", "ToolDetection", "TrainConfig", "apk", "detect",
           "detect_job", "evaluate", "format_report", "iter_frames", "k_plus", "kbb", "kt", "lapa_to_coco",
           "list_inputs", "load_model", "plot_curves", "read_config", "read_lapa_xml", "select_metrics",
           "strict_pcp", "train"]
