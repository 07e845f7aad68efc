"""``surgvision pose detect``: run the detector over frames and write COCO keypoint results."""

from __future__ import annotations

import hashlib
import json
import shutil
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from surgvision.batch import InProcess
from surgvision.errors import InputError
from surgvision.io.atomic import atomic_path, ensure_dir, write_json
from surgvision.io.digest import files_digest
from surgvision.io.fields import document, integer
from surgvision.io.jsonfile import read_json
from surgvision.log import logger, progress
from surgvision.pose.detect import detect
from surgvision.pose.frames import VIDEO_SUFFIXES, iter_frames, list_inputs
from surgvision.pose.model import RPMModel


def result_record(det, image_id: int, names) -> dict:
    """One COCO keypoint result; keypoints the component lacks get visibility 0, extra fields keep
    the shaft and the box.

    Parameters
    ----------
    det : ToolDetection
        The detection.
    image_id : int
        The record's ``image_id``.
    names : sequence of str
        The model's keypoint names (unused: the keypoints are written in the detection's order).

    Returns
    -------
    dict
        ``image_id``, ``category_id`` (1), ``keypoints`` (``[x, y, v] * K``, v = 2 or 0), ``score``,
        ``scale``, ``level``, ``component``, ``box`` (4 corners ``(x, y)``) and, with a shaft,
        ``shaft_end``, ``shaft_begin`` and ``shaft_angle`` (rad, ending -> entry point).
    """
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
    """File name -> image id of a COCO keypoints file.

    Parameters
    ----------
    gt_path : str or Path
        COCO keypoints (or any COCO) file.

    Returns
    -------
    dict of str to int
        The base name of each image's ``file_name`` and its id.

    Raises
    ------
    InputError
        For an unreadable file, one without an ``images`` list, an image without an integer id
        (not a boolean) and a ``file_name``, or two images with one id or one file name.
    """
    d = document(read_json(gt_path, "COCO annotations"), ("images",), gt_path, "COCO")
    out, ids = {}, set()
    for i, im in enumerate(d["images"]):
        if not isinstance(im, dict) or "id" not in im or not isinstance(im.get("file_name"), str):
            raise InputError("each image needs an integer id and a file_name", gt_path, f"images[{i}]")
        iid = integer(im["id"], gt_path, f"images[{i}].id")
        name = Path(im["file_name"]).name
        if iid in ids or name in out:  # a frame's results would be given to two images, or two frames to one
            raise InputError(f"duplicate image id {iid} or file name {name!r}", gt_path, f"images[{i}]")
        ids.add(iid)
        out[name] = iid
    return out


def overlay(image, dets, names, labels=None, colours=None) -> np.ndarray:
    """The frame with the detections drawn like the paper's figures: box, shaft from entry to ending,
    skeleton, keypoints and a label.

    Parameters
    ----------
    image : (H, W, 3) array_like
        The frame, RGB.
    dets : list of ToolDetection
        Detections to draw.
    names : sequence of str
        Keypoint names, in the detections' keypoint order (they pick the keypoints' colours).
    labels : list of str, optional
        One label per detection (default: its score).
    colours : list of (int, int, int), optional
        One BGR colour per detection for its box and label (a tracker's ids); default orange.

    Returns
    -------
    (H, W, 3) uint8 ndarray
        The drawing, **BGR** (OpenCV's order, for ``imwrite`` and ``VideoWriter``).
    """
    img = cv2.cvtColor(np.asarray(image), cv2.COLOR_RGB2BGR)
    kp_colours = {"shaft_begin": (255, 255, 0), "center": (0, 0, 255), "left_tip": (0, 255, 0),
                  "right_tip": (255, 0, 255), "head": (0, 255, 255)}
    for n, d in enumerate(dets):
        col = colours[n] if colours is not None else (0, 200, 255)
        cv2.polylines(img, [np.rint(d.box).astype(np.int32)], True, col, 1, cv2.LINE_AA)
        if d.shaft_end is not None:
            cv2.line(img, tuple(np.rint(d.shaft_begin).astype(int)), tuple(np.rint(d.shaft_end).astype(int)),
                     (255, 200, 0), 2, cv2.LINE_AA)
        for poly in d.skeleton:
            cv2.polylines(img, [np.rint(poly).astype(np.int32)], False, (255, 255, 255), 1, cv2.LINE_AA)
        for name, (x, y) in zip(names, d.keypoints):
            if np.isfinite(x):
                cv2.circle(img, (int(round(x)), int(round(y))), 3, kp_colours.get(name, (255, 255, 255)), -1,
                           cv2.LINE_AA)
        text = labels[n] if labels is not None else f"{d.score:.2f}"
        cv2.putText(img, text, tuple(np.rint(d.box[0]).astype(int)), cv2.FONT_HERSHEY_SIMPLEX, 0.4, col, 1,
                    cv2.LINE_AA)
    return img


def draw(image, dets, names, path) -> None:
    """Write :func:`overlay` of one frame to an image file (atomically; format from the suffix).

    Parameters
    ----------
    image : (H, W, 3) array_like
        The frame, RGB.
    dets : list of ToolDetection
        Detections to draw, with their scores.
    names : sequence of str
        Keypoint names, in the detections' keypoint order.
    path : str or Path
        Image file to write.
    """
    img = overlay(image, dets, names)
    with atomic_path(path) as tmp:
        cv2.imwrite(str(tmp), img)


CHUNK = 16  # image frames per task: large enough to amortise a task, small enough to balance


@dataclass
class DetectTask:
    """One task: a chunk of image files, or one whole video (read in order on the worker).

    Attributes
    ----------
    index : int
        The task's position in the job (names its part file ``task_NNNNN.json``).
    paths : list of Path
        Image files, or one video file.
    """

    index: int
    paths: list

    def __str__(self):
        return ", ".join(str(p) for p in self.paths)


def detect_tasks(inputs, chunk: int | None = None) -> list[DetectTask]:
    """Image files in chunks of ``chunk`` (default :data:`CHUNK`), each video file on its own.

    Parameters
    ----------
    inputs : iterable of str or Path
        As :func:`surgvision.pose.frames.list_inputs`.
    chunk : int, optional
        Image files per task.

    Returns
    -------
    list of DetectTask
        In input order; a video ends the current chunk of images.

    Raises
    ------
    InputError
        As :func:`surgvision.pose.frames.list_inputs`.
    """
    chunk = chunk or CHUNK
    tasks, pending = [], []
    for path, _ in list_inputs(inputs):
        if path.suffix.lower() in VIDEO_SUFFIXES:
            if pending:
                tasks.append(DetectTask(len(tasks), pending))
                pending = []
            tasks.append(DetectTask(len(tasks), [path]))
        else:
            pending.append(path)
            if len(pending) == chunk:
                tasks.append(DetectTask(len(tasks), pending))
                pending = []
    if pending:
        tasks.append(DetectTask(len(tasks), pending))
    return tasks


def _detect_task(task: DetectTask, shared) -> dict:
    """Frames of one task -> ``{"frames": [[name, [detections as records without ids]]], "failures": [...]}``.
    A corrupt image is a failure of its own; the other frames of the chunk still run."""
    model, settings = shared
    frames, failures = [], []
    for path in task.paths:
        try:
            for name, frame in iter_frames([path]):
                dets, _ = detect(model, frame, threshold=settings["threshold"], mode=settings["mode"],
                                 overlap=settings["overlap"], refine_deg=settings.get("refine_deg"))
                dets = dets[:settings["top"]] if settings["top"] else dets
                frames.append([name, [result_record(d, 0, model.keypoint_names) for d in dets]])
                if settings["plot_dir"] is not None:
                    stem = Path(name).stem if "#" not in name else name.replace("#", "_")  # frame.png, video.mp4_12
                    draw(frame, dets, model.keypoint_names, Path(settings["plot_dir"]) / (stem + ".png"))
        except InputError as e:
            failures.append(str(e))
    return {"frames": frames, "failures": failures}


def _job_digest(model, settings) -> str:
    """What identifies a detection job apart from its inputs: the settings and the model's arrays."""
    h = hashlib.sha256(json.dumps({k: str(v) for k, v in settings.items()}, sort_keys=True).encode())
    m = model
    h.update(json.dumps([m.pooling, m.stripe, list(m.pad), m.sbin, m.n_levels], sort_keys=True, default=str).encode())
    arrays = [np.asarray(m.bias)] + [s.template for s in m.shafts]
    for e in m.end_effectors:
        arrays += [e.template, np.asarray(e.anchors), np.asarray(e.keypoints, float)]
    for a in arrays:
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


def _task_digest(job: str, task: DetectTask) -> str:
    """A task's inputs as they are now (names, sizes, modification times, contents) under the job's
    digest: a part is reused only for the same frames, not for new frames under the same names."""
    return hashlib.sha256(f"{job}\n{files_digest(task.paths)}".encode()).hexdigest()


def _reusable_parts(parts: Path, job: str, tasks, task_digests: dict) -> dict:
    """The finished tasks of an interrupted run of this job whose inputs have not changed since."""
    meta = parts / "job.json"
    done, changed = {}, 0
    if not meta.is_file():
        return done
    try:
        state = read_json(meta, "job state")
    except InputError:
        return done
    if not isinstance(state, dict) or state.get("digest") != job:
        logger.warning("%s: the saved results belong to another model or settings; starting afresh", parts)
        return done
    for t in tasks:
        f = parts / f"task_{t.index:05d}.json"
        if not f.is_file():
            continue
        try:
            r = read_json(f, "task result")
        except InputError:
            continue
        if not isinstance(r, dict) or not isinstance(r.get("frames"), list) or not isinstance(r.get("failures"), list):
            continue
        if r.get("digest") != task_digests[t.index]:
            changed += 1
            continue
        done[t.index] = r
    if changed:
        logger.warning("%s: %d finished task(s) had inputs that changed since (other size, time or content); "
                       "detecting them again", parts, changed)
    return done


def detect_job(model: RPMModel, inputs, out, gt=None, plot_dir=None, threshold=-np.inf, top: int = 1,
               mode: str = "full", show_progress=None, overlap: float = 0.1, executor=None,
               refine_deg: float | None = None) -> dict:
    """Detect over all frames; write COCO keypoint results to ``out``.

    With ``gt`` the results are a plain COCO results list using its image ids (frames missing from
    it are an error); without, the file is ``{"images": [{id, file_name}], "results": [...]}``.

    Work runs as tasks (:func:`detect_tasks`) on ``executor`` (default in-process,
    :mod:`surgvision.batch`). Each finished task is kept in ``out``'s ``.parts`` folder (atomic
    files) with a digest of the model, the settings and its input files' sizes, modification
    times and contents; a rerun of the same job skips the tasks whose inputs are unchanged, so an
    interrupted job resumes and frames replaced under the same names are detected again. Corrupt
    frames are listed in the returned ``failures`` and the rest is done.

    Parameters
    ----------
    model : RPMModel
        The model.
    inputs : iterable of str or Path
        Image files, folders of frames and video files (:func:`surgvision.pose.frames.list_inputs`).
    out : str or Path
        Results file (JSON, written atomically).
    gt : str or Path, optional
        COCO keypoints whose image ids the results use (matched by file name).
    plot_dir : str or Path, optional
        Folder for overlays (:func:`draw`), one PNG per frame.
    threshold : float
        Detection threshold (:func:`surgvision.pose.detect.detect`).
    top : int
        Best detections kept per frame; 0 keeps all.
    mode : {"full", "end_effector", "shaft"}
        Detection mode (:func:`surgvision.pose.detect.detect`).
    show_progress : bool, optional
        Progress bar; None decides from the terminal (:func:`surgvision.log.progress`).
    overlap : float
        NMS IoU threshold (paper: 0.1).
    executor : optional
        A :mod:`surgvision.batch` executor.
    refine_deg : float, optional
        Shaft orientation refinement (:func:`surgvision.pose.detect.detect`).

    Returns
    -------
    dict
        ``frames`` (number of frames done), ``detections`` (records written) and ``failures``
        (messages of the frames or tasks that failed).

    Raises
    ------
    InputError
        For bad inputs (:func:`detect_tasks`), an unreadable ``gt``, a frame whose file name is
        not among ``gt``'s images, or a ``refine_deg`` outside ``(0, 90]``.
    """
    ids = image_ids_from_gt(gt) if gt is not None else None
    tasks = detect_tasks(inputs)
    settings = {"threshold": threshold, "top": top, "mode": mode, "overlap": overlap,
                "plot_dir": None if plot_dir is None else str(plot_dir)}
    if refine_deg is not None:  # absent otherwise: the parts of earlier jobs stay reusable
        if isinstance(refine_deg, bool) or not isinstance(refine_deg, (int, float)) or not 0 < refine_deg <= 90:
            raise InputError(f"must be a number in (0, 90] degrees, got {refine_deg!r}", field="refine_deg")
        settings["refine_deg"] = refine_deg
    out = Path(out)
    if out.is_dir():
        raise InputError("is a folder; the results file goes here", source=out)
    parts = out.with_name(out.name + ".parts")
    digest = _job_digest(model, settings)
    task_digests = {t.index: _task_digest(digest, t) for t in tasks}  # the inputs as they are before detection
    done = _reusable_parts(parts, digest, tasks, task_digests)
    ensure_dir(parts)
    write_json(parts / "job.json", {"digest": digest, "tasks": len(tasks)})
    todo = [t for t in tasks if t.index not in done]
    ex = executor or InProcess()
    # one round of the executor per batch of tasks, so that finished tasks are saved as they come
    batch = ex.batch_size
    for k in progress(range(0, len(todo), batch), "detect", total=(len(todo) + batch - 1) // batch,
                      enabled=show_progress):
        chunk = todo[k:k + batch]
        for t, r in zip(chunk, ex.map(_detect_task, chunk, shared=(model, settings), desc="frames",
                                      show_progress=False)):
            if not isinstance(r, dict):  # a whole task failed (e.g. a video that cannot be opened)
                r = {"frames": [], "failures": [r.error]}
            r = dict(r, digest=task_digests[t.index])
            write_json(parts / f"task_{t.index:05d}.json", r, indent=None)
            done[t.index] = r
    images, results, failures = [], [], []
    k = 0
    for t in tasks:
        r = done[t.index]
        failures += r["failures"]
        for name, recs in r["frames"]:
            if ids is not None:
                if name not in ids:
                    raise InputError(f"frame {name!r} is not in the ground truth's images", source=gt, field="images")
                image_id = ids[name]
            else:
                k += 1
                image_id = k
                images.append({"id": image_id, "file_name": name})
            results += [dict(rec, image_id=image_id) for rec in recs]
    doc = results if ids is not None else {"images": images, "results": results,
                                            "keypoint_names": list(model.keypoint_names)}
    write_json(out, doc, indent=None)
    shutil.rmtree(parts, ignore_errors=True)
    n_frames = len(images) if ids is None else sum(len(done[t.index]["frames"]) for t in tasks)
    return {"frames": n_frames, "detections": len(results), "failures": failures}
