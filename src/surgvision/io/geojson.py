"""Location maps as GeoJSON FeatureCollections (robot base frame, table-plane coordinates, mm).

Coordinates are the table plane's 2D frame (:class:`surgvision.geometry.plane.Plane`), which for a
horizontal table is the base frame's (x, y) in mm; the plane itself is stored in the collection's
``properties`` so the map can be lifted back to 3D. GeoJSON readers that assume longitude/latitude
will misplace it: the ``crs``-free file is meant for robots and for our own tools.

Feature kinds (``properties.kind``): ``instrument`` (an assigned candidate), ``unassigned`` (a
candidate that got no class, with its votes), ``rejected`` (an instance that could not be lifted;
no geometry) and ``ground_truth``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from surgvision.errors import InputError
from surgvision.io.atomic import write_json
from surgvision.io.jsonfile import read_json

FORMAT = "surgvision.location_map"
VERSION = 1
#: table-plane coordinates beyond 100 m are mistakes, mm
MAX_COORD_MM = 1e5


def _ring(poly) -> list:
    p = [[round(float(x), 3), round(float(y), 3)] for x, y in np.asarray(poly)]
    return [p + [p[0]]]


def location_map_geojson(final_map, classes, plane=None, rejected=(), view_ids_of=None, meta=None) -> dict:
    """Build the GeoJSON object of a :class:`~surgvision.mapping.voting.FinalMap`.

    One feature per candidate: an ``instrument`` (assigned a class) or ``unassigned`` feature whose
    geometry is the candidate's final polygon (the MVVS paper's Eq. 2), with its votes, member count
    and views; then one geometry-free ``rejected`` feature per instance that could not be lifted.

    Parameters
    ----------
    final_map : FinalMap
        The final location map (candidates, polygon corners in table-plane mm, view ids, conflicts).
    classes : sequence of str
        Class names indexed by 0-based class id.
    plane : Plane, optional
        The table plane, stored in the collection's ``properties`` so the map can be lifted back to 3D.
    rejected : iterable of dict
        Rejected instances, each with ``view_id``, ``det_index``, ``class_id``, ``score`` and ``reason``.
    view_ids_of : optional
        Not used.
    meta : dict, optional
        Extra collection properties (e.g. capture name, matching IoU), added last.

    Returns
    -------
    dict
        A GeoJSON ``FeatureCollection`` (``format`` ``surgvision.location_map``, ``version`` 1), ready
        for :func:`write_geojson`. Rings repeat their first vertex; coordinates are rounded to 0.001 mm.
    """
    feats = []
    for cid, c in enumerate(final_map.candidates):
        views = sorted({int(v) for v in final_map.view_ids[c.members]})
        props = {
            "kind": "instrument" if c.class_id is not None else "unassigned",
            "class": classes[c.class_id] if c.class_id is not None else None,
            "class_id": c.class_id,
            "candidate": cid,
            "votes": {classes[k]: v for k, v in sorted(c.votes.items())},
            "n_polygons": int(len(c.members)),
            "views": views,
            "final_polygon_view": int(final_map.view_ids[c.final]),
            "status": c.status,
        }
        if c.evidence is not None:  # soft voting: summed log-likelihood ratio per class
            props["evidence"] = {classes[k]: v for k, v in sorted(c.evidence.items())}
        feats.append({"type": "Feature", "properties": props,
                      "geometry": {"type": "Polygon", "coordinates": _ring(final_map.corners[c.final])}})
    for r in rejected:
        feats.append({"type": "Feature", "geometry": None,
                      "properties": {"kind": "rejected", "view": int(r["view_id"]), "det_index": int(r["det_index"]),
                                     "class": classes[r["class_id"]], "score": round(float(r["score"]), 6),
                                     "reason": r["reason"]}})
    props = {"format": FORMAT, "version": VERSION, "frame": "robot base, table-plane coordinates",
             "units": "mm", "n_views": final_map.n_views, "conflicts": [classes[k] for k in final_map.conflicts]}
    if plane is not None:
        props["table_plane"] = plane.to_dict()
    if meta:
        props.update(meta)
    return {"type": "FeatureCollection", "properties": props, "features": feats}


def ground_truth_geojson(gt_classes, gt_polys, classes, plane=None) -> dict:
    """Build the GeoJSON object of a ground-truth instrument layout.

    Parameters
    ----------
    gt_classes : sequence of int
        0-based class id of each instrument.
    gt_polys : sequence of (K, 2) array_like
        Each instrument's polygon in table-plane coordinates (mm), in the order of ``gt_classes``.
    classes : sequence of str
        Class names indexed by class id.
    plane : Plane, optional
        The table plane, stored in the collection's ``properties``.

    Returns
    -------
    dict
        A GeoJSON ``FeatureCollection`` of ``ground_truth`` features, readable by
        :func:`read_instruments`.
    """
    feats = [{"type": "Feature", "properties": {"kind": "ground_truth", "class": classes[k], "class_id": int(k)},
              "geometry": {"type": "Polygon", "coordinates": _ring(p)}} for k, p in zip(gt_classes, gt_polys)]
    props = {"format": FORMAT, "version": VERSION, "frame": "robot base, table-plane coordinates", "units": "mm"}
    if plane is not None:
        props["table_plane"] = plane.to_dict()
    return {"type": "FeatureCollection", "properties": props, "features": feats}


def write_geojson(path, obj) -> None:
    """Write a GeoJSON object atomically as one compact line of JSON.

    Parameters
    ----------
    path : str or Path
        The ``.geojson`` file; missing parent folders are created.
    obj : dict
        E.g. from :func:`location_map_geojson` or :func:`ground_truth_geojson`.

    Raises
    ------
    InputError
        ``path`` is a folder, or one of its parents is a file.
    """
    write_json(path, obj, indent=None)


def read_instruments(path: str | Path, classes) -> tuple[list, list]:
    """Read the instruments of a location map (or a ground truth) as ``(class_ids, polygons)``.

    Features of kind ``instrument`` or ``ground_truth`` (or with no kind) with a Polygon geometry are
    read; ``unassigned`` and ``rejected`` ones are skipped. Class names must be in ``classes``.

    Parameters
    ----------
    path : str or Path
        A GeoJSON ``FeatureCollection`` (e.g. written by :func:`location_map_geojson` or
        :func:`ground_truth_geojson`).
    classes : sequence of str
        Class names indexed by 0-based class id.

    Returns
    -------
    class_ids : list of int
        0-based class id of each instrument.
    polygons : list of (K, 2) float ndarray
        The exterior ring of each instrument in table-plane coordinates (mm), without the repeated
        closing vertex; the vertex order is kept as stored.

    Raises
    ------
    InputError
        The file is missing, corrupt or not a FeatureCollection, or an instrument feature has
        properties that are not an object, an unknown class, no Polygon geometry, fewer than 3 finite
        vertices, or a vertex beyond 100 m.
    """
    d = read_json(path, "location map")
    if not isinstance(d, dict):
        raise InputError("expected a GeoJSON FeatureCollection", source=path)
    if d.get("type") != "FeatureCollection":
        raise InputError(f"expected \"FeatureCollection\", got {d.get('type')!r}", path, "type")
    if not isinstance(d.get("features"), list):
        raise InputError("expected a list of features", path, "features")
    index = {c: i for i, c in enumerate(classes)}
    cls, polys = [], []
    for i, f in enumerate(d["features"]):
        fld = f"features[{i}]"
        if not isinstance(f, dict):
            raise InputError("expected a Feature", path, fld)
        props = f.get("properties")
        if props is None:
            props = {}
        if not isinstance(props, dict):
            raise InputError(f"expected an object, got {type(props).__name__}", path, f"{fld}.properties")
        if props.get("kind", "instrument") not in ("instrument", "ground_truth"):
            continue
        name = props.get("class")
        if not isinstance(name, str) or name not in index:
            raise InputError(f"unknown class {name!r}", path, f"{fld}.properties.class")
        g = f.get("geometry")
        if not isinstance(g, dict) or g.get("type") != "Polygon":
            raise InputError("expected a Polygon geometry", path, f"{fld}.geometry")
        try:
            ring = np.asarray(g["coordinates"][0], dtype=float)
        except (KeyError, IndexError, TypeError, ValueError):
            raise InputError("bad polygon coordinates", path, f"{fld}.geometry.coordinates") from None
        if ring.ndim != 2 or ring.shape[1] != 2 or len(ring) < 4 or not np.all(np.isfinite(ring)):
            raise InputError("a polygon needs >= 3 finite (x, y) vertices", path, f"{fld}.geometry.coordinates")
        if np.abs(ring).max() > MAX_COORD_MM:
            raise InputError("a vertex lies beyond 100 m from the base", path, f"{fld}.geometry.coordinates")
        if np.allclose(ring[0], ring[-1]):
            ring = ring[:-1]
        cls.append(index[name])
        polys.append(ring)
    return cls, polys
