"""sensor_msgs/PointCloud2 ↔ snapshot fields: the points losslessly packed, and a summary.

A cloud's point count changes from message to message, and a snapshot field's shape may not,
so the message's ``data`` travels in the string field ``points``: its point records
byte-shuffled (byte *k* of every record together, so each of the message's point fields lies
in its own run of bytes, the high bytes of floats next to each other) and zlib-compressed,
as base64 text; the bytes come back exactly, padding included. On a 16-ring lidar sweep
(28 800 points of 32 bytes, 0.92 MB) shuffling makes zlib's output a third smaller (259 kB
against 392 kB) and faster; the text is 345 kB (decision 019).
The layout (the message's ``fields``, ``point_step``, ``is_bigendian``) is the topic's
metadata; width, height and ``is_dense`` are snapshot fields.

The similarity filters compare the ``occupancy`` field: a top-down voxel count over a square
of half-side ``extent`` metres (fixed per topic from its first cloud), 64 × 64 cells, each
the share of 16 height slices (-2 m to +6 m in the cloud's frame) that hold a point, as 0–255.
"""

from __future__ import annotations

import base64
import math
import zlib
from typing import Any

import numpy as np

#: sensor_msgs/PointField datatypes → NumPy dtype (little-endian; big-endian clouds swap).
DATATYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}

GRID = 64
Z_SLICES = 16
Z_RANGE = (-2.0, 6.0)

_SHUFFLED = "s1:"  # point records byte-shuffled, zlib, base64
_PLAIN = "z1:"     # the data as it came (rows padded beyond width × point_step), zlib, base64


def layout_of(msg: Any) -> dict[str, Any]:
    """The per-topic layout of a PointCloud2: fields, point_step, is_bigendian."""
    return {"fields": [[str(f.name), int(f.offset), int(f.datatype), int(f.count)]
                       for f in msg.fields],
            "point_step": int(msg.point_step), "is_bigendian": bool(msg.is_bigendian)}


def pack(msg: Any) -> str:
    """The ``points`` text of a PointCloud2's data."""
    data = np.asarray(msg.data, dtype=np.uint8).reshape(-1)
    step, width, height = int(msg.point_step), int(msg.width), int(msg.height)
    if step > 0 and int(msg.row_step) == width * step and data.size == width * height * step:
        shuffled = np.ascontiguousarray(data.reshape(-1, step).T)
        return _SHUFFLED + base64.b64encode(zlib.compress(shuffled.tobytes(), 6)).decode("ascii")
    return _PLAIN + base64.b64encode(zlib.compress(data.tobytes(), 6)).decode("ascii")


def unpack(points: str, point_step: int) -> bytes:
    """The message's ``data`` bytes back from ``points``.

    Raises:
        ValueError: the text is not what :func:`pack` writes.
    """
    head, body = points[:3], points[3:]
    raw = zlib.decompress(base64.b64decode(body))
    if head == _PLAIN:
        return raw
    if head != _SHUFFLED or point_step <= 0 or len(raw) % point_step:
        raise ValueError("not a packed point cloud")
    return np.frombuffer(raw, np.uint8).reshape(point_step, -1).T.tobytes()


def point_dtype(layout: dict[str, Any]) -> np.dtype:
    """A structured NumPy dtype for one point record of this layout."""
    order = ">" if layout.get("is_bigendian") else "<"
    names, formats, offsets = [], [], []
    for name, offset, datatype, count in layout["fields"]:
        code = DATATYPES.get(int(datatype))
        if code is None or not name or name in names:
            continue
        names.append(str(name))
        base = np.dtype(order + code)
        formats.append(base if int(count) <= 1 else np.dtype((base, (int(count),))))
        offsets.append(int(offset))
    return np.dtype({"names": names, "formats": formats, "offsets": offsets,
                     "itemsize": int(layout["point_step"])})


def records(data: bytes, layout: dict[str, Any], width: int, height: int) -> np.ndarray:
    """The point records of a cloud's data (rows padded beyond width are skipped)."""
    step = int(layout["point_step"])
    n = width * height
    buf = np.frombuffer(data, np.uint8)
    if n and buf.size != n * step and height:
        row = buf.size // height
        buf = buf.reshape(height, row)[:, :width * step].reshape(-1)
    out: np.ndarray = (buf[:n * step].view(point_dtype(layout)) if step
                       else np.zeros(0, point_dtype(layout)))
    return out


def decode_points(fields: dict[str, Any], layout: dict[str, Any]) -> dict[str, np.ndarray]:
    """A stored cloud's points as one array per point field (``x``, ``y``, ``z``, …), in
    native byte order.

    Args:
        fields: the snapshot's fields (``points``, ``width``, ``height``).
        layout: the topic's metadata (as :func:`layout_of` gives it; export and the viewer
            read it from the LTM's topic metadata).
    """
    data = unpack(fields["points"], int(layout["point_step"]))
    recs = records(data, layout, int(fields["width"]), int(fields["height"]))
    names = recs.dtype.names or ()
    return {name: np.ascontiguousarray(recs[name]).astype(recs[name].dtype.newbyteorder("="))
            for name in names}


def xyz_of(recs: np.ndarray) -> np.ndarray:
    """The N × 3 float64 x, y, z of point records (empty when a coordinate is missing)."""
    names = recs.dtype.names or ()
    if not all(c in names for c in "xyz"):
        return np.zeros((0, 3), np.float64)
    return np.stack([recs[c].astype(np.float64) for c in "xyz"], axis=1)


def cloud_xyz(fields: dict[str, Any], layout: dict[str, Any]) -> np.ndarray:
    """A stored cloud's points as N × 3 float64 (x, y, z), non-finite points left out."""
    data = unpack(fields["points"], int(layout["point_step"]))
    xyz = xyz_of(records(data, layout, int(fields["width"]), int(fields["height"])))
    finite: np.ndarray = xyz[np.isfinite(xyz).all(axis=1)]
    return finite


def extent_of(xyz: np.ndarray) -> float:
    """The occupancy grid's half-side for a topic, from its first cloud: the 99th percentile
    of |x| and |y| of its finite points, rounded up to a power of two metres (1 to 256)."""
    finite = xyz[np.isfinite(xyz).all(axis=1)]
    if not finite.size:
        return 16.0
    reach = float(np.percentile(np.abs(finite[:, :2]).max(axis=1), 99))
    return float(min(256.0, max(1.0, 2.0 ** math.ceil(math.log2(max(reach, 1e-9))))))


def occupancy(xyz: np.ndarray, extent: float) -> np.ndarray:
    """The top-down voxel occupancy (uint8 GRID × GRID) of points within ``extent``."""
    out = np.zeros((GRID, GRID), np.uint8)
    if not xyz.size:
        return out
    cell = 2.0 * extent / GRID
    slab = (Z_RANGE[1] - Z_RANGE[0]) / Z_SLICES
    with np.errstate(invalid="ignore"):
        col = np.floor((xyz[:, 0] + extent) / cell)
        row = np.floor((xyz[:, 1] + extent) / cell)
        lev = np.floor((xyz[:, 2] - Z_RANGE[0]) / slab)
        ok = ((col >= 0) & (col < GRID) & (row >= 0) & (row < GRID) & (lev >= 0)
              & (lev < Z_SLICES))
    if not ok.any():
        return out
    voxel = (row[ok].astype(np.int64) * GRID + col[ok].astype(np.int64)) * Z_SLICES \
        + lev[ok].astype(np.int64)
    occupied = np.unique(voxel) // Z_SLICES
    counts = np.bincount(occupied, minlength=GRID * GRID)
    return np.round(counts * (255.0 / Z_SLICES)).astype(np.uint8).reshape(GRID, GRID)
