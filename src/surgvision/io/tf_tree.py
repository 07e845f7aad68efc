"""The tf tree: transforms between frames at any stamp, interpolated as ROS's tf2 does.

:class:`TfBuffer` holds ``tf`` and ``tf_static`` and looks up the transform between two frames at
any stamp, interpolating each moving edge between its samples (linear in translation, SLERP in
rotation); it never extrapolates. Rotations are unit quaternions ``(x, y, z, w)`` (ROS order),
translations mm.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from surgvision.errors import InputError
from surgvision.io.ros_messages import decode_transform
from surgvision.io.rosbag import format_stamp, stamp_ns


def matrices_from_quaternions(q) -> np.ndarray:
    """Rotation matrices of unit quaternions ``(x, y, z, w)`` (ROS order).

    Parameters
    ----------
    q : (..., 4) array_like
        Unit quaternions.

    Returns
    -------
    (..., 3, 3) ndarray

    Examples
    --------
    >>> R = matrices_from_quaternions([0, 0, np.sin(np.pi / 4), np.cos(np.pi / 4)])  # 90 deg about z
    >>> np.round(R).astype(int).tolist()
    [[0, -1, 0], [1, 0, 0], [0, 0, 1]]
    """
    q = np.asarray(q, dtype=float)
    x, y, z, w = np.moveaxis(q, -1, 0)
    R = np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w),
                  2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w),
                  2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], axis=-1)
    return R.reshape(q.shape[:-1] + (3, 3))


def slerp(q0, q1, f) -> np.ndarray:
    """Spherical linear interpolation of unit quaternions, the shorter way round.

    Parameters
    ----------
    q0, q1 : (..., 4) array_like
        Unit quaternions ``(x, y, z, w)`` at ``f = 0`` and ``f = 1``.
    f : (...) array_like
        Fractions in ``[0, 1]``.

    Returns
    -------
    (..., 4) ndarray
        Unit quaternions; nearly equal ones are interpolated linearly and renormalised.

    Examples
    --------
    >>> q90 = [0, 0, np.sin(np.pi / 4), np.cos(np.pi / 4)]
    >>> np.round(slerp([0, 0, 0, 1], q90, 0.5), 6).tolist()  # 45 deg about z
    [0.0, 0.0, 0.382683, 0.92388]
    """
    q0 = np.asarray(q0, dtype=float)
    q1 = np.asarray(q1, dtype=float)
    f = np.asarray(f, dtype=float)[..., None]
    d = np.sum(q0 * q1, axis=-1, keepdims=True)
    q1 = np.where(d < 0, -q1, q1)  # q and -q are one rotation: take the shorter arc
    d = np.abs(d)
    theta = np.arccos(np.clip(d, -1.0, 1.0))
    s = np.sin(theta)
    near = s < 1e-9
    safe = np.where(near, 1.0, s)
    w0 = np.where(near, 1.0 - f, np.sin((1.0 - f) * theta) / safe)
    w1 = np.where(near, f, np.sin(f * theta) / safe)
    q = w0 * q0 + w1 * q1
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


@dataclass
class _Edge:
    parent: str
    static: bool
    samples: list
    times: np.ndarray | None = None
    t: np.ndarray | None = None
    q: np.ndarray | None = None


class TfBuffer:
    """The transforms of ``tf`` and ``tf_static``, looked up between any two frames at any stamp.

    Each edge maps its child frame into its parent (``child2parent``, as in ``TransformStamped``).
    A moving edge is interpolated between its two samples around the stamp: translation linearly,
    rotation by SLERP; a stamp before the first or after the last sample of an edge on the chain is
    refused (tf2 does not extrapolate either). A static edge holds at every stamp.

    Parameters
    ----------
    source : str or Path, optional
        The recording, named in errors.
    """

    def __init__(self, source=None):
        self.source = source
        self._edges: dict = {}
        self._ready = True

    def add_message(self, msg, static: bool) -> None:
        """Add the transforms of a ``tf2_msgs/TFMessage``.

        Parameters
        ----------
        msg : TFMessage
            Its ``transforms`` (``TransformStamped``: parent ``header.frame_id``, ``child_frame_id``).
        static : bool
            From ``tf_static``.

        Raises
        ------
        InputError
            A transform that is not rigid, or a frame given two parents.
        """
        for ts in msg.transforms:
            parent, child = ts.header.frame_id.lstrip("/"), ts.child_frame_id.lstrip("/")
            t, q = decode_transform(ts.transform, self.source, f"tf {parent} -> {child}")
            self.add(parent, child, stamp_ns(ts.header.stamp), t, q, static)

    def add(self, parent: str, child: str, stamp: int, t_mm, q_xyzw, static: bool = False) -> None:
        """Add one sample of the edge ``child2parent``.

        Parameters
        ----------
        parent, child : str
            Frame names.
        stamp : int
            Nanoseconds (ignored for a static edge).
        t_mm : (3,) array_like
            Translation of the child's origin in the parent, mm.
        q_xyzw : (4,) array_like
            Unit quaternion of the child's axes in the parent.
        static : bool
            A static transform (``tf_static``).

        Raises
        ------
        InputError
            ``child`` already has another parent, or ``parent == child``.
        """
        if parent == child or not child:
            raise InputError(f"a transform from frame {child!r} to itself or to no frame", self.source, "tf")
        e = self._edges.get(child)
        if e is None:
            e = self._edges[child] = _Edge(parent, static, [])
        elif e.parent != parent:
            raise InputError(f"frame {child!r} has two parents in tf: {e.parent!r} and {parent!r}", self.source, "tf")
        e.static = e.static and static
        e.samples.append((int(stamp), np.asarray(t_mm, float), np.asarray(q_xyzw, float)))
        self._ready = False

    def _prepare(self) -> None:
        if self._ready:
            return
        for e in self._edges.values():
            if e.static:  # the latest publication holds
                e.samples = e.samples[-1:]
            order = sorted(range(len(e.samples)), key=lambda i: e.samples[i][0])
            times, keep = [], []
            for i in order:  # one sample per stamp: the last one recorded
                if times and times[-1] == e.samples[i][0]:
                    keep[-1] = i
                else:
                    times.append(e.samples[i][0])
                    keep.append(i)
            e.times = np.array(times, dtype=np.int64)
            e.t = np.array([e.samples[i][1] for i in keep])
            e.q = np.array([e.samples[i][2] for i in keep])
        self._ready = True

    @property
    def frames(self) -> list:
        """Every frame named in the buffer, sorted."""
        return sorted(set(self._edges) | {e.parent for e in self._edges.values()})

    def _ancestors(self, frame: str) -> list:
        out = [frame]
        while out[-1] in self._edges:
            out.append(self._edges[out[-1]].parent)
            if len(out) > len(self._edges) + 1:
                raise InputError(f"tf has a loop through frame {frame!r}", self.source, "tf")
        return out

    def chain(self, target: str, source: str):
        """The edges from ``source`` up to the common ancestor and from ``target`` up to it.

        Parameters
        ----------
        target, source : str
            Frame names.

        Returns
        -------
        up : list of str
            Child frames of the edges from ``source`` to the common ancestor.
        down : list of str
            Child frames of the edges from ``target`` to the common ancestor.

        Raises
        ------
        InputError
            A frame not in tf, or two frames in trees that do not connect.
        """
        known = set(self.frames)
        for f in (target, source):
            if f not in known:
                shown = ", ".join(sorted(known)[:12]) or "none"
                raise InputError(f"frame {f!r} is not in tf (frames there: {shown})", self.source, "tf")
        a, b = self._ancestors(source), self._ancestors(target)
        common = next((f for f in a if f in set(b)), None)
        if common is None:
            raise InputError(f"the tf chain from {source!r} to {target!r} does not connect: {source!r} hangs from "
                             f"{a[-1]!r} and {target!r} from {b[-1]!r}", self.source, "tf")
        return a[:a.index(common)], b[:b.index(common)]

    def is_static(self, target: str, source: str) -> bool:
        """Whether every edge between the two frames is static.

        Parameters
        ----------
        target, source : str
            Frame names.

        Returns
        -------
        bool

        Raises
        ------
        InputError
            As :meth:`chain`.
        """
        up, down = self.chain(target, source)
        return all(self._edges[c].static for c in up + down)

    def covered(self, target: str, source: str, stamps) -> np.ndarray:
        """Which stamps lie within the samples of every moving edge between the two frames.

        Parameters
        ----------
        target, source : str
            Frame names.
        stamps : (N,) array_like of int
            Nanoseconds.

        Returns
        -------
        (N,) bool ndarray

        Raises
        ------
        InputError
            As :meth:`chain`.
        """
        self._prepare()
        s = np.asarray(stamps, dtype=np.int64)
        ok = np.ones(s.shape, bool)
        up, down = self.chain(target, source)
        for c in up + down:
            e = self._edges[c]
            if not e.static:
                ok &= (s >= e.times[0]) & (s <= e.times[-1])
        return ok

    def _edge_at(self, child: str, s: np.ndarray) -> np.ndarray:
        e = self._edges[child]
        T = np.zeros(s.shape + (4, 4))
        T[..., 3, 3] = 1.0
        bad = np.zeros(s.shape, bool) if e.static else (s < e.times[0]) | (s > e.times[-1])
        if bad.any():
            first = int(s[bad][0])
            raise InputError(f"stamp {format_stamp(first)} is outside the tf samples of {e.parent} -> {child} "
                             f"({format_stamp(e.times[0])} to {format_stamp(e.times[-1])}); tf is not "
                             "extrapolated", self.source, "tf")
        if e.static or len(e.times) == 1:  # one sample holds (a moving one only at its own stamp)
            T[..., :3, :3] = matrices_from_quaternions(e.q[0])
            T[..., :3, 3] = e.t[0]
            return T
        i = np.clip(np.searchsorted(e.times, s, side="right") - 1, 0, len(e.times) - 2)
        f = (s - e.times[i]) / (e.times[i + 1] - e.times[i]).astype(float)
        T[..., :3, 3] = e.t[i] + f[..., None] * (e.t[i + 1] - e.t[i])
        T[..., :3, :3] = matrices_from_quaternions(slerp(e.q[i], e.q[i + 1], f))
        return T

    def lookup(self, target: str, source: str, stamps) -> np.ndarray:
        """The transform ``source2target`` at each stamp (mm), e.g. ``ee2base`` = ``lookup(base, ee, t)``.

        Parameters
        ----------
        target, source : str
            Frame names.
        stamps : (N,) array_like of int
            Nanoseconds.

        Returns
        -------
        (N, 4, 4) ndarray
            ``p_target = T @ p_source``, translations in mm.

        Raises
        ------
        InputError
            As :meth:`chain`, or a stamp outside the samples of a moving edge on the chain.
        """
        self._prepare()
        s = np.asarray(stamps, dtype=np.int64).reshape(-1)
        up, down = self.chain(target, source)
        src2anc = np.broadcast_to(np.eye(4), s.shape + (4, 4)).copy()
        for c in up:
            src2anc = self._edge_at(c, s) @ src2anc
        tgt2anc = np.broadcast_to(np.eye(4), s.shape + (4, 4)).copy()
        for c in down:
            tgt2anc = self._edge_at(c, s) @ tgt2anc
        R = np.swapaxes(tgt2anc[..., :3, :3], -1, -2)  # rigid inverse of tgt2anc
        anc2tgt = np.zeros_like(tgt2anc)
        anc2tgt[..., :3, :3] = R
        anc2tgt[..., :3, 3] = -np.einsum("nij,nj->ni", R, tgt2anc[..., :3, 3])
        anc2tgt[..., 3, 3] = 1.0
        return anc2tgt @ src2anc
