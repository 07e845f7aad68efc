"""``surgvision pose detect``: run the detector over frames and write COCO keypoint results."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from surgvision.errors import InputError
from surgvision.io.atomic import atomic_path, write_json
from surgvision.log import progress
from surgvision.pose.detect import detect
from surgvision.pose.frames import iter_frames, list_inputs
from surgvision.pose.model import RPMModel


def result_record(det, image_id: int, names) -> dict:
    """One COCO keypoint result; keypoints the component lacks get visibility 0, extra fields keep
    the shaft and the box."""
    kps = []
    for x, y in det.keypoints:
        kps += [0.0, 0.0, 0] if not np.isfinite(x) else [round(float(x), 2), round(float(y), 2), 2]
    rec = {"image_id": image_id, "category_id": 1, "keypoints": kps, "score": round(float(det.score), 6),
           "scale": round(det.scale, 6), "level": det.level, "component": det.component,
           "box": np.round(det.box, 2).tolist()}
    if det.shaft_end is not None:
        rec["shaft_end"] = np.round(det.shaft_end, 2).tolist()
        rec["shaft_begin"] = np.round(det.shaft_begin, 2).tolist()
        rec["shaft_angle"] = round(det.angle, 6)
    return rec


def image_ids_from_gt(gt_path) -> dict:
    """File name -> image id of a COCO keypoints file."""
    from surgvision.io.jsonfile import read_json

    d = read_json(gt_path, "COCO annotations")
    if not isinstance(d, dict) or not isinstance(d.get("images"), list):
        raise InputError("expected a COCO object with images", source=gt_path, field="images")
    out = {}
    for i, im in enumerate(d["images"]):
        if not isinstance(im, dict) or not isinstance(im.get("id"), int) or not isinstance(im.get("file_name"), str):
            raise InputError("each image needs an integer id and a file_name", gt_path, f"images[{i}]")
        out[Path(im["file_name"]).name] = im["id"]
    return out


def draw(image, dets, names, path) -> None:
    """Overlay like the paper's figures: box, shaft from entry to ending, keypoints."""
    import cv2

    img = cv2.cvtColor(np.asarray(image), cv2.COLOR_RGB2BGR)
    colours = {"shaft_begin": (255, 255, 0), "center": (0, 0, 255), "left_tip": (0, 255, 0),
               "right_tip": (255, 0, 255), "head": (0, 255, 255)}
    for d in dets:
        cv2.polylines(img, [np.rint(d.box).astype(np.int32)], True, (0, 200, 255), 1, cv2.LINE_AA)
        if d.shaft_end is not None:
            cv2.line(img, tuple(np.rint(d.shaft_begin).astype(int)), tuple(np.rint(d.shaft_end).astype(int)),
                     (255, 200, 0), 2, cv2.LINE_AA)
        for poly in d.skeleton:
            cv2.polylines(img, [np.rint(poly).astype(np.int32)], False, (255, 255, 255), 1, cv2.LINE_AA)
        for name, (x, y) in zip(names, d.keypoints):
            if np.isfinite(x):
                cv2.circle(img, (int(round(x)), int(round(y))), 3, colours.get(name, (255, 255, 255)), -1, cv2.LINE_AA)
        cv2.putText(img, f"{d.score:.2f}", tuple(np.rint(d.box[0]).astype(int)), cv2.FONT_HERSHEY_SIMPLEX, 0.4,
                    (0, 200, 255), 1, cv2.LINE_AA)
    with atomic_path(path) as tmp:
        cv2.imwrite(str(tmp), img)


def detect_job(model: RPMModel, inputs, out, gt=None, plot_dir=None, threshold=-np.inf, top: int = 1,
               mode: str = "full", show_progress=None, overlap: float = 0.1) -> dict:
    """Detect over all frames; write COCO keypoint results to ``out``.

    With ``gt`` the results are a plain COCO results list using its image ids (frames missing from
    it are an error); without, the file is ``{"images": [{id, file_name}], "results": [...]}``.
    """
    ids = image_ids_from_gt(gt) if gt is not None else None
    list_inputs(inputs)  # fail early on a missing path
    images, results = [], []
    for k, (name, frame) in enumerate(progress(iter_frames(inputs), "detect", enabled=show_progress)):
        if ids is not None:
            if name not in ids:
                raise InputError(f"frame {name!r} is not in the ground truth's images", source=gt, field="images")
            image_id = ids[name]
        else:
            image_id = k + 1
            images.append({"id": image_id, "file_name": name})
        dets, _ = detect(model, frame, threshold=threshold, mode=mode, overlap=overlap)
        dets = dets[:top] if top else dets
        results += [result_record(d, image_id, model.keypoint_names) for d in dets]
        if plot_dir is not None:
            stem = Path(name).stem if "#" not in name else name.replace("#", "_")  # frame.png, video.mp4_12
            draw(frame, dets, model.keypoint_names, Path(plot_dir) / (stem + ".png"))
    doc = results if ids is not None else {"images": images, "results": results,
                                            "keypoint_names": list(model.keypoint_names)}
    write_json(out, doc, indent=None)
    return {"frames": len(images) if ids is None else len({r["image_id"] for r in results}),
            "detections": len(results)}
