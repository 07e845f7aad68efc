"""Scrub-nurse table mapping (MVVS, Badilla-Solórzano et al., IJCARS 2023).

Data flow: a :class:`Capture` (views, robot poses, point clouds, per-view predictions) → per-view
location maps (:func:`view_map`, Eq. 1 and the projection onto the table plane) → multi-view voting
(:class:`MultiViewMap`: matching, Eq. 2, the class steps 1-4) → convergence (:func:`mnvc`) →
evaluation against ground truth (:func:`match_errors`, Table 1). :func:`map_capture` runs the
chain on one capture; :func:`map_job`, :func:`evaluate_dataset` and :func:`sweep_dataset` are the
``table map``, ``table evaluate`` and ``table sweep`` verbs with their files;
:func:`self_calibrate` (``table selfcal``) finds the hand-eye, the table plane and the intrinsics from a
capture's own views, and :func:`project_polygon` draws a map back into them (``table map --overlays``).

Example::

    import surgvision.mapping as mapping
    run = mapping.map_capture("captures/arr_00")
    classes, polygons = run.final.instruments()
"""

from surgvision.mapping.capture import (
                                        Capture,
                                        View,
                                        a0_views,
                                        capture_to_dict,
                                        find_captures,
                                        hand_eye_from_dict,
                                        is_a0_layout,
                                        open_capture,
                                        predictions_by_view,
                                        read_a0,
                                        read_capture,
)
from surgvision.mapping.convergence import mnvc, same_classes
from surgvision.mapping.detect_views import detect_capture, detect_dataset
from surgvision.mapping.evaluate import (
                                        ArrangementResult,
                                        ErrorReport,
                                        evaluate_run,
                                        iou_matrix,
                                        match_errors,
                                        summarize,
)
from surgvision.mapping.groundtruth import ground_truth
from surgvision.mapping.jobs import (
                                        compare_votings,
                                        evaluate_dataset,
                                        format_comparison,
                                        format_table,
                                        map_job,
                                        sweep_dataset,
                                        write_overlays,
)
from surgvision.mapping.locmap import (
                                        ViewMap,
                                        extents_rectangle,
                                        lift_pixels,
                                        mask_rectangle,
                                        rectangles_view_map,
                                        view_map,
)
from surgvision.mapping.overlays import cross_view_iou, overlay_view, project_polygon
from surgvision.mapping.pipeline import (
                                        MappingRun,
                                        decode_view_predictions,
                                        lift_capture,
                                        map_capture,
                                        vote_incrementally,
)
from surgvision.mapping.plot import plot_location_map, plot_sweep
from surgvision.mapping.selfcal import SelfCalResult, check_rotations, plane_homography, self_calibrate
from surgvision.mapping.selfcal_job import check_guess, selfcal_job
from surgvision.mapping.soft_voting import SoftVoting, assign_by_evidence
from surgvision.mapping.voting import Candidate, FinalMap, MultiViewMap, assign_classes, fuse

__all__ = ["ArrangementResult", "Candidate", "Capture", "ErrorReport", "FinalMap", "MappingRun", "MultiViewMap",
           "SelfCalResult", "SoftVoting", "View", "ViewMap", "a0_views", "assign_by_evidence", "assign_classes",
           "capture_to_dict", "check_guess", "check_rotations", "compare_votings", "cross_view_iou",
           "decode_view_predictions", "detect_capture", "detect_dataset", "evaluate_dataset", "evaluate_run",
           "extents_rectangle", "find_captures", "format_comparison", "format_table", "fuse", "ground_truth",
           "hand_eye_from_dict", "iou_matrix", "is_a0_layout", "lift_capture", "lift_pixels", "map_capture",
           "map_job", "mask_rectangle", "match_errors", "mnvc", "open_capture", "overlay_view", "plane_homography",
           "plot_location_map", "plot_sweep", "predictions_by_view", "project_polygon", "read_a0", "read_capture",
           "rectangles_view_map", "same_classes", "self_calibrate", "selfcal_job", "summarize", "sweep_dataset",
           "view_map", "vote_incrementally", "write_overlays"]
