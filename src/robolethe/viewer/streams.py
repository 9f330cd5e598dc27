"""What the page draws for a snapshot of a robot's other streams, beside its raw fields.

A bag's scans, clouds, calibrations, IMU, GNSS, detections, diagnostics and TF transforms are
stored as the fields docs/guide/streams.md names; :func:`view_of` recognises each by its
fields (so a topic map may give it any entity) and says, as JSON, what the page shows:

==============  ===========================================================================
``kind``        what the page draws
==============  ===========================================================================
``scan``        a polar plot: each valid beam (finite, within ``[range_min, range_max]``) as a
                point at its angle and range, x forward (up), y left
``cloud``       a top-down scatter of the points (x up, y left), coloured by height
``camera_info`` the calibration's numbers: K, R, P as matrices, D, fx, fy, cx, cy, the
                field of view
``table``       labelled numbers: an IMU (with roll, pitch, yaw), a GNSS fix, a transform
``detections``  one row per detection: id, best class and score, box
``diagnostics`` one row per status: level, name, message, values
==============  ===========================================================================

Points are thinned to :data:`MAX_POINTS`, evenly. Times inside a view are decimal text, as
everywhere in the API.
"""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np

__all__ = ["MAX_POINTS", "view_of"]

#: The most points a scan or cloud view sends.
MAX_POINTS = 4000

_GNSS_STATUS = {-1: "no fix", 0: "fix", 1: "SBAS-augmented fix", 2: "GBAS-augmented fix"}
_GNSS_SERVICE = ((1, "GPS"), (2, "GLONASS"), (4, "COMPASS"), (8, "Galileo"))
_LEVELS = {0: "OK", 1: "WARN", 2: "ERROR", 3: "STALE"}


def view_of(fields: dict[str, Any], meta: dict[str, Any] | None = None) -> dict[str, Any] | None:
    """The view of a stored snapshot's ``fields`` (``meta``: its entity's topic metadata, for
    a cloud's point layout), or ``None`` for fields no view is made for (an image, a pose,
    joints: the page shows those already)."""
    keys = fields.keys()
    try:
        if {"ranges", "params"} <= keys:
            return _scan(fields)
        if {"points", "width", "height"} <= keys:
            layout = (meta or {}).get("layout")
            return _cloud(fields, layout, (meta or {}).get("extent")) if layout else None
        if {"k", "p", "distortion_model"} <= keys:
            return _camera_info(fields)
        if {"orientation", "angular_velocity", "linear_acceleration"} <= keys:
            return _imu(fields)
        if {"fix", "covariance_type"} <= keys:
            return _gnss(fields)
        if {"detections", "count"} <= keys:
            return _detections(str(fields["detections"]))
        if {"status", "level"} <= keys:
            return _diagnostics(str(fields["status"]))
        if {"translation", "rotation"} <= keys:
            return _transform(fields)
    except (ValueError, TypeError, KeyError, IndexError) as err:
        # a field that is not what the stream contract says: the raw fields still show
        return {"kind": "note", "text": f"cannot draw it: {type(err).__name__}: {err}"}
    return None


def _r(values: Any, digits: int = 4) -> list[Any]:
    """Finite floats rounded for JSON; NaN and infinities as ``None``."""
    out = np.round(np.asarray(values, np.float64).reshape(-1), digits)
    return [float(v) if math.isfinite(v) else None for v in out]


def _thin(n: int) -> np.ndarray:
    """Indices of at most :data:`MAX_POINTS` of ``n`` items, evenly spread."""
    if n <= MAX_POINTS:
        return np.arange(n)
    return np.linspace(0, n - 1, MAX_POINTS).round().astype(np.int64)


def _scan(fields: dict[str, Any]) -> dict[str, Any]:
    from robolethe.io.sensors import valid_ranges

    angle_min, angle_max, step, _, scan_time, range_min, range_max = (
        float(v) for v in np.asarray(fields["params"], np.float64).reshape(-1)[:7])
    ranges = np.asarray(fields["ranges"], np.float64).reshape(-1)
    valid = np.flatnonzero(valid_ranges(ranges, range_min, range_max))  # the valid beams
    beams = valid[_thin(valid.size)]
    angles = angle_min + beams * step
    r = ranges[beams]
    out: dict[str, Any] = {
        "kind": "scan", "beams": int(ranges.size), "valid": int(valid.size),
        "angle_min": angle_min, "angle_max": angle_max, "range_min": range_min,
        "range_max": range_max if math.isfinite(range_max) else None,
        "scan_time": scan_time, "x": _r(r * np.cos(angles), 3), "y": _r(r * np.sin(angles), 3),
        "nearest": float(r.min()) if r.size else None}
    intensities = fields.get("intensities")
    if intensities is not None and np.asarray(intensities).size == ranges.size:
        values = np.asarray(intensities, np.float64).reshape(-1)[beams]
        top = float(values.max()) if values.size else 0.0
        out["intensity"] = _r(values / top if top > 0 else values * 0, 3)
    return out


def _cloud(fields: dict[str, Any], layout: dict[str, Any], extent: Any) -> dict[str, Any]:
    from robolethe.io.cloud import cloud_xyz

    xyz = cloud_xyz(fields, layout)
    pick = xyz[_thin(len(xyz))]
    return {"kind": "cloud", "points": int(len(xyz)), "shown": int(len(pick)),
            "extent": float(extent) if extent is not None else None,
            "x": _r(pick[:, 0], 3), "y": _r(pick[:, 1], 3), "z": _r(pick[:, 2], 3),
            "z_range": _r([pick[:, 2].min(), pick[:, 2].max()], 3) if len(pick) else None}


def _camera_info(fields: dict[str, Any]) -> dict[str, Any]:
    k = np.asarray(fields["k"], np.float64).reshape(3, 3)
    width, height = int(fields["width"]), int(fields["height"])
    fx, fy, cx, cy = float(k[0, 0]), float(k[1, 1]), float(k[0, 2]), float(k[1, 2])
    fov = [math.degrees(2 * math.atan(side / (2 * f))) if f > 0 else None
           for side, f in ((width, fx), (height, fy))]
    return {"kind": "camera_info", "width": width, "height": height,
            "distortion_model": str(fields["distortion_model"]),
            "d": _r(json.loads(str(fields["d"])), 6),
            "k": [_r(row) for row in k],
            "r": [_r(row, 6) for row in np.asarray(fields["r"], np.float64).reshape(3, 3)],
            "p": [_r(row) for row in np.asarray(fields["p"], np.float64).reshape(3, 4)],
            "fx": fx, "fy": fy, "cx": cx, "cy": cy,
            "fov_deg": [None if v is None else round(v, 2) for v in fov],
            "binning": [int(v) for v in np.asarray(fields.get("binning", [0, 0])).reshape(-1)],
            "roi": [int(v) for v in np.asarray(fields.get("roi", [0] * 5)).reshape(-1)]}


def _rpy_deg(q: Any) -> list[Any]:
    """Roll, pitch, yaw (°, fixed axes x, y, z) of a quaternion (x, y, z, w)."""
    from transforms3d.euler import quat2euler  # type: ignore[import-untyped]

    x, y, z, w = (float(v) for v in np.asarray(q, np.float64).reshape(-1)[:4])
    if not math.isfinite(x + y + z + w) or x * x + y * y + z * z + w * w == 0:
        return [None, None, None]
    return _r(np.degrees(quat2euler((w, x, y, z), "sxyz")), 2)


def _diag(cov: Any) -> list[Any]:
    """The standard deviations on a 3 × 3 covariance's diagonal."""
    d = np.asarray(cov, np.float64).reshape(3, 3).diagonal()
    return _r(np.sqrt(np.where(d >= 0, d, np.nan)), 4)


def _imu(fields: dict[str, Any]) -> dict[str, Any]:
    acc = np.asarray(fields["linear_acceleration"], np.float64).reshape(-1)
    rows = [["orientation (x, y, z, w)", _r(fields["orientation"], 4)],
            ["roll, pitch, yaw (°)", _rpy_deg(fields["orientation"])],
            ["angular velocity (rad/s)", _r(fields["angular_velocity"])],
            ["linear acceleration (m/s²)", _r(acc)],
            ["|acceleration| (m/s²)", _r([np.linalg.norm(acc)])]]
    for key, label in (("orientation_covariance", "σ orientation (rad)"),
                       ("angular_velocity_covariance", "σ angular velocity (rad/s)"),
                       ("linear_acceleration_covariance", "σ acceleration (m/s²)")):
        if key in fields:
            rows.append([label, _diag(fields[key])])
    return {"kind": "table", "title": "IMU", "rows": rows}


def _gnss(fields: dict[str, Any]) -> dict[str, Any]:
    lat, lon, alt = (float(v) for v in np.asarray(fields["fix"], np.float64).reshape(-1)[:3])
    status = int(fields.get("status", 0))
    service = int(fields.get("service", 0))
    rows = [["latitude, longitude (°)", _r([lat, lon], 7)], ["altitude (m)", _r([alt], 2)],
            ["status", [_GNSS_STATUS.get(status, str(status))]],
            ["service", [", ".join(n for bit, n in _GNSS_SERVICE if service & bit) or "none"]]]
    if "position_covariance" in fields and int(fields.get("covariance_type", 0)) > 0:
        rows.append(["σ east, north, up (m)", _diag(fields["position_covariance"])])
    return {"kind": "table", "title": "GNSS fix", "rows": rows}


def _transform(fields: dict[str, Any]) -> dict[str, Any]:
    return {"kind": "table", "title": "transform (parent → child)",
            "rows": [["translation (m)", _r(fields["translation"])],
                     ["rotation (x, y, z, w)", _r(fields["rotation"], 5)],
                     ["roll, pitch, yaw (°)", _rpy_deg(fields["rotation"])]]}


def _detections(text: str) -> dict[str, Any]:
    rows: list[dict[str, Any]] = []
    for item in json.loads(text):
        results = item.get("results") or []
        best = max(results, key=lambda r: r.get("score", 0.0)) if results else None
        rows.append({"id": str(item.get("id", "")),
                     "class": None if best is None else str(best.get("class_id")),
                     "score": None if best is None else _r([best.get("score")], 3)[0],
                     "others": len(results) - (best is not None),
                     "bbox": _r(item.get("bbox", []), 2),
                     "stamp": None if "stamp" not in item else str(int(item["stamp"]))})
    two_d = not rows or len(rows[0]["bbox"]) == 5
    return {"kind": "detections", "rows": rows,
            "box": "center x, y, θ, size x, y (px, rad)" if two_d
            else "center x, y, z, rotation x, y, z, w, size x, y, z (m)"}


def _diagnostics(text: str) -> dict[str, Any]:
    rows = []
    for status in json.loads(text):
        level = int(status.get("level", 0))
        rows.append({"level": _LEVELS.get(level, str(level)), "name": str(status.get("name")),
                     "message": str(status.get("message")),
                     "hardware_id": str(status.get("hardware_id", "")),
                     "values": [[str(k), str(v)] for k, v in status.get("values", [])]})
    return {"kind": "diagnostics", "rows": rows}
