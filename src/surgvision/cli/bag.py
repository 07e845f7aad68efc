"""``surgvision table import-bag``: a capture folder from a ROS bag or a RealSense recording.
Parsing and calls only; the work is in :mod:`surgvision.mapping.import_bag`."""

from __future__ import annotations

import argparse
import json

from surgvision.cli._common import json_arg, with_flags
from surgvision.errors import InputError

# fields of the library's errors -> the flags that set them
BAG_FLAGS = {"image_topic": "--image-topic", "depth_topic": "--depth-topic", "camera_info_topic": "--camera-info-topic",
             "depth_camera_info_topic": "--depth-topic", "base_frame": "--base-frame", "ee_frame": "--ee-frame",
             "at": "--at", "still": "--still", "hand_eye": "--hand-eye", "cam2ee": "--hand-eye",
             "ee2cam": "--hand-eye", "out": "--out", "classes": "--classes", "bags": "BAG"}


def _seconds(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected seconds, got {text!r}") from None
    if not v > 0:
        raise argparse.ArgumentTypeError(f"expected a positive number of seconds, got {text!r}")
    return v


def _classes(text: str | None):
    """``--classes``: comma-separated names, or a detector model's ``.json`` (its class_names)."""
    if text is None:
        return None
    if text.endswith(".json"):
        from surgvision.io.modelfile import read_class_names

        meta, src = json_arg(text, "classes")
        if not isinstance(meta, dict):
            raise InputError("expected a detector's metadata object", src, "class_names")
        return read_class_names(meta, src)
    names = [c.strip() for c in text.split(",") if c.strip()]
    if not names or len(set(names)) != len(names):
        raise InputError(f"expected unique comma-separated class names, got {text!r}", field="--classes")
    return names


def cmd_import_bag(args) -> int:
    from surgvision.io.rosbag import parse_stamp
    from surgvision.mapping.capture import hand_eye_from_dict
    from surgvision.mapping.import_bag import import_bag

    at = None
    if args.at is not None:
        at = [parse_stamp(s, f"--at[{k}]") for k, s in enumerate(t for t in args.at.split(",") if t.strip())]
    cam2ee = None
    he, hsrc = json_arg(args.hand_eye, "hand-eye")
    if he is not None:
        cam2ee = hand_eye_from_dict(he if isinstance(he, dict) else {"cam2ee": he}, hsrc)
    try:
        summary = import_bag(args.bag, args.out, args.image_topic, depth_topic=args.depth_topic,
                             camera_info_topic=args.camera_info_topic, base_frame=args.base_frame,
                             ee_frame=args.ee_frame, at=at, still_s=args.still, cam2ee=cam2ee,
                             classes=_classes(args.classes))
    except InputError as e:
        raise with_flags(e, BAG_FLAGS) from None
    if args.json:
        print(json.dumps(summary))
        return 0
    print(f"{summary['capture']}: {summary['views']} views of {summary['images']} images; hand-eye {summary['hand_eye']}"
          f"; depth {summary['depth']}; {summary['seconds']:.1f} s")
    print(f"wrote {args.out}; next: 'surgvision table detect {args.out} --model M'")
    return 0


def register_import_bag(ts) -> None:
    """Add ``import-bag`` to the subparsers ``ts`` of ``surgvision table``."""
    b = ts.add_parser("import-bag", help="a capture folder from a ROS bag (ROS 1, ROS 2 sqlite3/mcap) or a RealSense "
                                         "recording: views, robot poses from tf, intrinsics, depth")
    b.add_argument("bag", nargs="+", help="ROS 1 .bag (RealSense recordings too), ROS 2 bag folder, .db3 or .mcap; "
                                          "several are read as one recording (e.g. the camera's and the robot's)")
    b.add_argument("--image-topic", required=True, help="colour topic (sensor_msgs/Image or CompressedImage)")
    b.add_argument("--depth-topic", help="depth aligned to colour (16UC1 mm, 32FC1 m), or a depth stream with its own "
                                         "camera info and a fixed transform to colour (reprojected)")
    b.add_argument("--camera-info-topic", help="default: <image ns>/camera_info (RealSense: <stream>/info/camera_info)")
    b.add_argument("--base-frame", default="base_link", help="tf frame of the robot base (default base_link)")
    b.add_argument("--ee-frame", default="tool0", help="tf frame of the end effector (default tool0)")
    sel = b.add_mutually_exclusive_group(required=True)
    sel.add_argument("--at", help="view stamps in seconds (header stamps), comma-separated; the first is the home view")
    sel.add_argument("--still", type=_seconds, metavar="S",
                     help="a view wherever the arm stood still for S seconds (within 1 mm, 0.25 deg)")
    b.add_argument("--hand-eye", help="JSON with cam2ee or ee2cam in mm (e.g. from 'table calibrate'); default: the "
                                      "bag's fixed tf from the image's frame to --ee-frame")
    b.add_argument("--classes", help="class names, comma-separated, or a detector model's .json (default C00..C17)")
    b.add_argument("--out", required=True, help="capture folder to write")
    b.add_argument("--json", action="store_true", help="print a JSON summary")
    b.set_defaults(func=cmd_import_bag)
