"""Request bodies of the map service, every field validated (pydantic, strict: no silent coercion).

What pydantic checks here is the shape: types, ranges, lengths, finite numbers (NaN and infinities
are refused), no unknown fields. What needs the session (an image size, a class list, a rotation)
is checked by :mod:`surgvision.serve.ingest` and :mod:`surgvision.serve.session`, with the same
field names. The same models validate the bodies stored in the SQLite log when it is read back.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from surgvision.mapping.soft_voting import CUT_WEIGHT, FILL_VIEWS, LABEL_NOISE, MIN_EVIDENCE, MISS_RATE

#: idempotency key of a request: what a robot controller retries with
ClientId = Annotated[str, Field(min_length=1, max_length=128, pattern=r"^[A-Za-z0-9._:-]+$")]
Finite = Annotated[float, Field(allow_inf_nan=False)]
Row4 = Annotated[list[Finite], Field(min_length=4, max_length=4)]
Matrix4 = Annotated[list[Row4], Field(min_length=4, max_length=4)]
ClassName = Annotated[str, Field(min_length=1, max_length=64, pattern=r"^[^\x00-\x1f<>&\"']+$")]
#: base64 text of a file (PNG, JPEG, .npy); the body limit bounds it first
Base64 = Annotated[str, Field(min_length=4, max_length=64 * 1024 * 1024, pattern=r"^[A-Za-z0-9+/]+={0,2}$")]

MAX_PREDICTIONS = 1000
MAX_CLASSES = 1000


class _Strict(BaseModel):
    model_config = ConfigDict(strict=True, extra="forbid", allow_inf_nan=False)


class Intrinsics(_Strict):
    """Pinhole intrinsics (pixels) and image size, as in ``capture.json``."""

    fx: Annotated[float, Field(gt=0, allow_inf_nan=False)]
    fy: Annotated[float, Field(gt=0, allow_inf_nan=False)]
    cx: Finite
    cy: Finite
    width: Annotated[int, Field(ge=1, le=20000)]
    height: Annotated[int, Field(ge=1, le=20000)]


class TablePlane(_Strict):
    """``n . p = d`` in the robot base frame (mm), as in ``capture.json``."""

    normal: Annotated[list[Finite], Field(min_length=3, max_length=3)]
    offset: Finite


class SessionCreate(_Strict):
    """``POST /sessions``: one table, its camera, hand-eye, classes, plane and voting (paper or soft).

    Exactly one of ``cam2ee`` and ``ee2cam`` (the MVVS paper's X).
    """

    client_id: ClientId | None = None
    name: Annotated[str, Field(max_length=200, pattern=r"^[^\x00-\x1f<>&\"']*$")] = ""
    intrinsics: Intrinsics
    cam2ee: Matrix4 | None = None
    ee2cam: Matrix4 | None = None
    classes: Annotated[list[ClassName], Field(min_length=1, max_length=MAX_CLASSES)]
    table_plane: TablePlane
    depth_scale_mm: Annotated[float, Field(gt=0, le=100, allow_inf_nan=False)] = 1.0  # capture.json's (0, 100]
    match_iou: Annotated[float, Field(ge=0, lt=1, allow_inf_nan=False)] = 0.3
    assign_first: bool = True
    radius_px: Annotated[int, Field(ge=0, le=50)] = 4
    confirm_views: Annotated[int, Field(ge=1, le=100)] = 2
    #: the paper's class steps 1-4, or soft voting (``table map --voting soft``, its min_evidence, miss_rate,
    #: fill_views, label_noise, cut_weight and view_matching)
    voting: Literal["paper", "soft"] = "paper"
    min_evidence: Annotated[float, Field(ge=0, le=1e6, allow_inf_nan=False)] = MIN_EVIDENCE
    miss_rate: Annotated[float, Field(ge=0, lt=1, allow_inf_nan=False)] = MISS_RATE
    fill_views: Annotated[int, Field(ge=0, le=10_000)] = FILL_VIEWS
    label_noise: Annotated[float, Field(ge=0, lt=1, allow_inf_nan=False)] = LABEL_NOISE
    cut_weight: Annotated[float, Field(ge=0, le=1, allow_inf_nan=False)] = CUT_WEIGHT
    view_matching: bool = True

    @model_validator(mode="after")
    def _one_hand_eye(self):
        if (self.cam2ee is None) == (self.ee2cam is None):
            raise ValueError("give exactly one of cam2ee (camera to end effector) and ee2cam (the paper's X)")
        if len(set(self.classes)) != len(self.classes):
            raise ValueError("class names must be unique")
        return self


class Rle(_Strict):
    """A COCO RLE mask: ``size`` ``[H, W]`` and compressed (str) or uncompressed (list) ``counts``."""

    size: Annotated[list[Annotated[int, Field(ge=1, le=20000)]], Field(min_length=2, max_length=2)]
    counts: Annotated[str, Field(min_length=1, max_length=4_000_000)] | Annotated[
        list[Annotated[int, Field(ge=0)]], Field(min_length=1, max_length=4_000_000)]


class Prediction(_Strict):
    """One COCO result record of the view (``image_id``, when given, must be the view's id)."""

    image_id: int | None = None
    category_id: Annotated[int, Field(ge=1)]
    segmentation: Rle
    score: Annotated[float, Field(ge=0, le=1, allow_inf_nan=False)]
    bbox: Annotated[list[Finite], Field(min_length=4, max_length=4)] | None = None
    #: the detector's probability of each class (COCO-results extension, docs/formats.md); soft voting reads it
    class_scores: Annotated[list[Annotated[float, Field(ge=0, le=1, allow_inf_nan=False)]],
                            Field(min_length=1, max_length=MAX_CLASSES)] | None = None


class ViewCreate(_Strict):
    """``POST /sessions/{id}/views``: the robot pose and the view's predictions or image.

    Exactly one of ``pose`` (X, Y, Z in mm, A, B, C in rad, ``R = Rz(A) Ry(B) Rx(C)``) and
    ``ee2base``; exactly one of ``predictions`` and ``image`` (base64 PNG or JPEG, for the server's
    detector). ``depth`` (base64 16-bit PNG in the session's ``depth_scale_mm``) or ``xyz`` (base64
    ``.npy``, H x W x 3 camera-frame points in mm) lift the corners through the cloud; without
    either every corner falls back to the table plane.
    """

    client_id: ClientId
    view_id: Annotated[int, Field(ge=0, le=2**31 - 1)]
    pose: Annotated[list[Finite], Field(min_length=6, max_length=6)] | None = None
    ee2base: Matrix4 | None = None
    predictions: Annotated[list[Prediction], Field(max_length=MAX_PREDICTIONS)] | None = None
    image: Base64 | None = None
    depth: Base64 | None = None
    xyz: Base64 | None = None

    @model_validator(mode="after")
    def _exactly_one(self):
        if (self.pose is None) == (self.ee2base is None):
            raise ValueError("give exactly one of pose [X, Y, Z, A, B, C] and ee2base (4x4)")
        if (self.predictions is None) == (self.image is None):
            raise ValueError("give exactly one of predictions (COCO results) and image (for the server's detector)")
        if self.depth is not None and self.xyz is not None:
            raise ValueError("give depth or xyz, not both")
        return self


class EventCreate(_Strict):
    """``POST /sessions/{id}/events``: an instrument handed to the surgeon, or returned to the table."""

    model_config = ConfigDict(strict=True, extra="forbid", populate_by_name=True)

    client_id: ClientId
    kind: Literal["handover", "return"]
    class_name: ClassName = Field(alias="class")
