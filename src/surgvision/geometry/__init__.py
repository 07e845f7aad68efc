"""Geometry: poses and their conventions, pinhole camera and point clouds, planes, hand-eye
calibration, boards, rays, convex polygons and robot viewpoints.

Conventions (``docs/conventions.md``): right-handed frames, active transforms, transforms named by
the frames they map (``cam2ee`` maps camera-frame points into the end-effector frame, so
``p_base = ee2base @ cam2ee @ p_cam``; the MVVS paper's X is ``ee2cam``), millimetres and radians.
"""

from surgvision.geometry.board import Board, board_pose, detect_board
from surgvision.geometry.camera import PinholeCamera, check_cloud, lookup_points, valid_depth
from surgvision.geometry.handeye import (
                                         HandEyeResult,
                                         calibrate_from_images,
                                         calibrate_hand_eye,
                                         hand_eye_residual,
                                         read_poses,
)
from surgvision.geometry.matching import Features, build_tracks, detect_features, guided_match, match_pair
from surgvision.geometry.plane import Plane, fit_plane_ransac
from surgvision.geometry.polygons import areas, bboxes, orient_ccw, pairwise_iou, quad_stats
from surgvision.geometry.poses import (
                                         check_rotation,
                                         check_transform,
                                         invert,
                                         matrix_from_xyzabc,
                                         read_pose_array,
                                         rotation_angle,
                                         transform_points,
                                         wrap_angle,
                                         xyzabc_from_matrix,
)
from surgvision.geometry.rays import frame_box, ray_exit
from surgvision.geometry.viewpoints import PoseSampler, plan_to_dict

__all__ = ["Board", "Features", "HandEyeResult", "PinholeCamera", "Plane", "PoseSampler", "areas", "bboxes",
           "board_pose", "build_tracks", "calibrate_from_images", "calibrate_hand_eye", "check_cloud",
           "check_rotation", "check_transform", "detect_board", "detect_features", "fit_plane_ransac", "frame_box",
           "guided_match", "hand_eye_residual", "invert", "lookup_points", "match_pair", "matrix_from_xyzabc",
           "orient_ccw", "pairwise_iou", "plan_to_dict", "quad_stats", "ray_exit", "read_pose_array", "read_poses",
           "rotation_angle", "transform_points", "valid_depth", "wrap_angle", "xyzabc_from_matrix"]
