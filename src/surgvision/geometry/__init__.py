"""Geometry: poses and their conventions, hand-eye calibration, pinhole camera, point clouds, planes.

Conventions (see ``docs/conventions.md``): right-handed frames, active transforms, transforms
named by the frames they map (``cam2ee`` maps camera-frame points into the end-effector frame),
millimetres and radians inside the library.
"""
