"""``surgvision pose track``: track tools through a video and write COCO keypoint results with
``track_id``s, and optionally the video with the tracks drawn.

Frames come from :func:`surgvision.pose.frames.frame_source` (image files, folders, video files, a
camera index or a stream URL) read on a background thread, so that decoding overlaps detection. A
frame that cannot be read is skipped and listed; a frame of another size, or an interruption, stops
the run and keeps the results of the frames before it (written atomically, as the overlay video).
"""

from __future__ import annotations

import time
from pathlib import Path

import cv2
import numpy as np

from surgvision.errors import InputError
from surgvision.io.atomic import write_json
from surgvision.io.native import native_stderr
from surgvision.log import progress
from surgvision.pose.frames import VIDEO_SUFFIXES, BackgroundFrames, frame_source, is_capture, list_inputs
from surgvision.pose.jobs import image_ids_from_gt, overlay, result_record
from surgvision.pose.track import TrackConfig, Tracker

#: track id -> BGR colour of its box in the overlay (cycled)
PALETTE = ((0, 200, 255), (255, 120, 0), (80, 220, 80), (200, 80, 255), (0, 80, 255), (255, 255, 0))


class _Video:
    """An overlay video written to a temporary file beside ``path`` and renamed onto it when closed,
    so that an interrupted run leaves a playable file of the frames done and never half a rename."""

    def __init__(self, path, fps: float):
        self.path = Path(path)
        self.fps = float(fps)
        self.tmp = self.path.with_name(f".{self.path.stem}.partial{self.path.suffix}")
        self.writer = None

    def write(self, bgr) -> None:
        if self.writer is None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            h, w = bgr.shape[:2]
            self.writer = cv2.VideoWriter(str(self.tmp), cv2.VideoWriter_fourcc(*"mp4v"), self.fps, (w, h))
            if not self.writer.isOpened():
                raise InputError("cannot write a video here (OpenCV has no mp4v writer?)", source=self.path)
        self.writer.write(bgr)

    def close(self) -> None:
        if self.writer is not None:
            self.writer.release()
            self.tmp.replace(self.path)
            self.writer = None


def _draw(frame, tools, names, k: int, total: int | None):
    """The frame with its tracked tools (box and label in the track's colour), the frame number and a
    bar of the progress through the video."""
    dets = [t.detection for t in tools]
    img = overlay(frame, dets, names, labels=[f"#{t.track_id} {t.detection.score:.2f}" for t in tools],
                  colours=[PALETTE[(t.track_id - 1) % len(PALETTE)] for t in tools])
    h, w = img.shape[:2]
    cv2.putText(img, f"frame {k}" + (f" / {total}" if total else ""), (6, h - 10), cv2.FONT_HERSHEY_SIMPLEX,
                0.4, (255, 255, 255), 1, cv2.LINE_AA)
    if total:
        cv2.rectangle(img, (0, h - 4), (int(round(w * (k + 1) / total)), h - 1), (0, 200, 255), -1)
    return img


def _count_frames(inputs) -> int | None:
    """Frames the inputs hold, when that is cheap to know (image files; a video's own count)."""
    if any(is_capture(s) for s in inputs):
        return None
    n = 0
    for path, _ in list_inputs(inputs):
        if path.suffix.lower() in VIDEO_SUFFIXES:
            with native_stderr():  # a corrupt file's complaints: frame_source puts them in its error
                cap = cv2.VideoCapture(str(path))
            c = int(cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0)
            cap.release()
            if c <= 0:
                return None
            n += c
        else:
            n += 1
    return n


def track_job(model, inputs, out, gt=None, overlay_path=None, config: TrackConfig | None = None,
              show_progress=None, fps: float = 25.0) -> dict:
    """Track over all frames; write COCO keypoint results (with ``track_id``) to ``out``.

    With ``gt`` the results are a plain COCO results list using its image ids (a frame missing from
    it is an error); without, the file is ``{"images": [{id, file_name}], "results": [...],
    "keypoint_names": [...], "failures": [...]}``.

    Parameters
    ----------
    model : RPMModel
        The model.
    inputs : sequence of str or Path
        Image files, folders of frames, video files, or one camera index or stream URL
        (:func:`surgvision.pose.frames.frame_source`), in the order to track.
    out : str or Path
        Results file (JSON, written atomically; also when the run stops early).
    gt : str or Path, optional
        COCO keypoints whose image ids the results use (matched by file name).
    overlay_path : str or Path, optional
        Video file (``.mp4``) of the frames with the tracked tools drawn.
    config : TrackConfig, optional
        Tracker settings.
    show_progress : bool, optional
        Progress bar with frames per second; None decides from the terminal.
    fps : float
        Frame rate of the overlay video.

    Returns
    -------
    dict
        ``frames`` (tracked), ``detections`` (records written), ``tracks`` (ids given),
        ``failures`` (frames skipped, with why), ``ms_per_frame`` (median tracker time per frame),
        ``stats`` (:attr:`surgvision.pose.track.Tracker.stats`) and ``config``.

    Raises
    ------
    InputError
        For bad inputs or a source that cannot be opened, an unreadable ``gt``, a frame not among
        ``gt``'s images, or a frame of another size than the first; the results of the frames before
        are written first, and the message says so.
    """
    out = Path(out)
    ids = image_ids_from_gt(gt) if gt is not None else None
    cfg = config or TrackConfig()
    tracker = Tracker(model, cfg)
    names = model.keypoint_names
    video = _Video(overlay_path, fps) if overlay_path is not None else None
    total = _count_frames(inputs)
    images, results, failures, times = [], [], [], []

    def finish():
        doc = results if ids is not None else {"images": images, "results": results,
                                                "keypoint_names": list(names), "failures": failures}
        write_json(out, doc, indent=None)
        if video is not None:
            video.close()

    k = 0
    try:
        with BackgroundFrames(frame_source(inputs)) as frames:
            for name, frame in progress(frames, "track", total=total, enabled=show_progress, unit="frame"):
                if isinstance(frame, InputError):
                    failures.append(str(frame))
                    tracker.skip()
                    continue
                if ids is not None and name not in ids:
                    raise InputError(f"frame {name!r} is not in the ground truth's images", source=gt, field="images")
                t0 = time.perf_counter()
                try:
                    tools = tracker.step(frame)
                except InputError as e:
                    raise InputError(e.reason, source=name, field=e.field) from None
                times.append(time.perf_counter() - t0)
                if ids is not None:
                    image_id = ids[name]
                else:
                    image_id = len(images) + 1
                    images.append({"id": image_id, "file_name": name})
                results += [dict(result_record(t.detection, image_id, names), track_id=t.track_id) for t in tools]
                if video is not None:
                    video.write(_draw(frame, tools, names, k, total))
                k += 1
    except (InputError, KeyboardInterrupt) as e:
        finish()
        if isinstance(e, InputError):
            raise InputError(f"{e.reason} (stopped there; the results of the {k} frame(s) before are in {out})",
                             e.source, e.field) from None
        raise
    finish()
    return {"frames": k, "detections": len(results), "tracks": tracker.next_id - 1, "failures": failures,
            "ms_per_frame": 1000 * float(np.median(times)) if times else None, "stats": dict(tracker.stats),
            "config": cfg.to_dict()}
