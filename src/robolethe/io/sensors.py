"""The stream types beyond cameras, joints and poses: message → snapshot fields → message.

LaserScan, PointCloud2 (packing in :mod:`robolethe.io.cloud`), CameraInfo, Imu, NavSatFix,
vision_msgs Detection2DArray / Detection3DArray, DiagnosticArray and the std_msgs scalars.
The fields of each are the contract of docs/guide/streams.md; every builder here writes back
exactly what its decoder read (tests/test_export_whole.py checks it field by field).

Decoders take the message and the topic's metadata dict (``meta``; what export needs is
recorded there from the first message) and raise :class:`~robolethe.io.convert.Skip` for a
message that cannot become a snapshot of the entity. Builders take a typestore (ROS 1 or
ROS 2: CameraInfo's matrices are ``K``/``D``/… in ROS 1 and ``k``/``d``/… in ROS 2).
"""

from __future__ import annotations

import json
from collections.abc import Callable
from typing import Any

import numpy as np

from robolethe.io import cloud
from robolethe.io import types as T


class Skip(Exception):
    """This message cannot become a snapshot of its entity; the reason says why."""


_MAX_INT = 2**63 - 1

# --- shared pieces --------------------------------------------------------------------------


def _f64(values: Any, n: int | None = None) -> np.ndarray:
    out = np.array(values, dtype=np.float64).reshape(-1)
    if n is not None and out.size != n:
        raise Skip(f"expected {n} values, got {out.size}")
    return out


def _attr(msg: Any, name: str) -> Any:
    """A field in its ROS 2 spelling or, failing that, the ROS 1 one (CameraInfo's ``K``)."""
    if hasattr(msg, name):
        return getattr(msg, name)
    return getattr(msg, name.upper())


def _kwargs(store: Any, msgtype: str, values: dict[str, Any]) -> dict[str, Any]:
    """``values`` under the names this store's definition of ``msgtype`` uses."""
    names = store.types[msgtype].__dataclass_fields__
    return {(k if k in names else k.upper()): v for k, v in values.items()}


def _stamp(store: Any, ns: int) -> Any:
    return store.types["builtin_interfaces/msg/Time"](sec=ns // 1_000_000_000,
                                                      nanosec=ns % 1_000_000_000)


def header(store: Any, stamp_ns: int, frame_id: str, seq: int = 0) -> Any:
    """A std_msgs/Header for ``store`` (ROS 1 headers also carry ``seq``)."""
    types = store.types
    if "seq" in types["std_msgs/msg/Header"].__dataclass_fields__:
        return types["std_msgs/msg/Header"](seq=seq, stamp=_stamp(store, stamp_ns),
                                            frame_id=frame_id)
    return types["std_msgs/msg/Header"](stamp=_stamp(store, stamp_ns), frame_id=frame_id)


def _stamp_ns(head: Any) -> int:
    return int(head.stamp.sec) * 1_000_000_000 + int(head.stamp.nanosec)


def _pose7(pose: Any) -> list[float]:
    p, q = pose.position, pose.orientation
    return [float(p.x), float(p.y), float(p.z), float(q.x), float(q.y), float(q.z), float(q.w)]


def _pose_msg(store: Any, v: list[float]) -> Any:
    types = store.types
    return types["geometry_msgs/msg/Pose"](
        position=types["geometry_msgs/msg/Point"](x=v[0], y=v[1], z=v[2]),
        orientation=types["geometry_msgs/msg/Quaternion"](x=v[3], y=v[4], z=v[5], w=v[6]))


# --- LaserScan ------------------------------------------------------------------------------

_SCAN_PARAMS = ("angle_min", "angle_max", "angle_increment", "time_increment", "scan_time",
                "range_min", "range_max")


def scan_fields(msg: Any, meta: dict[str, Any]) -> dict[str, Any]:
    ranges = np.array(msg.ranges, dtype=np.float32).reshape(-1)
    if ranges.size == 0:
        raise Skip("LaserScan has no ranges")
    intensities = np.array(msg.intensities, dtype=np.float32).reshape(-1)
    if "intensities" not in meta:
        meta["intensities"] = intensities.size == ranges.size
    out: dict[str, Any] = {"ranges": ranges}
    if meta["intensities"]:
        if intensities.size != ranges.size:
            raise Skip("LaserScan lacks intensities (the entity's first message had them)")
        out["intensities"] = intensities
    out["params"] = np.array([float(getattr(msg, k)) for k in _SCAN_PARAMS], np.float64)
    return out


def scan_msg(store: Any, head: Any, fields: dict[str, Any]) -> Any:
    params = [float(v) for v in np.asarray(fields["params"]).reshape(-1)]
    ranges = np.asarray(fields["ranges"], np.float32).reshape(-1)
    intensities = np.asarray(fields.get("intensities", np.zeros(0, np.float32)),
                             np.float32).reshape(-1)
    return store.types[T.LASER_SCAN](header=head, **dict(zip(_SCAN_PARAMS, params, strict=True)),
                                     ranges=ranges, intensities=intensities)


def valid_ranges(ranges: np.ndarray, range_min: float, range_max: float) -> np.ndarray:
    """Which ranges are readings: finite and within [range_min, range_max]."""
    r = np.asarray(ranges)
    with np.errstate(invalid="ignore"):
        valid: np.ndarray = np.isfinite(r) & (r >= range_min) & (r <= range_max)
    return valid


# --- PointCloud2 ----------------------------------------------------------------------------


def cloud_fields(msg: Any, meta: dict[str, Any]) -> dict[str, Any]:
    layout = cloud.layout_of(msg)
    known = meta.get("layout")
    if known is None:
        meta["layout"] = layout
    elif known != layout:
        raise Skip("PointCloud2 point layout differs from the entity's first message")
    width, height = int(msg.width), int(msg.height)
    data = np.asarray(msg.data, dtype=np.uint8).reshape(-1).tobytes()
    xyz = cloud.xyz_of(cloud.records(data, layout, width, height))
    if "extent" not in meta:
        meta["extent"] = cloud.extent_of(xyz)
    return {"points": cloud.pack(msg), "width": width, "height": height,
            "is_dense": bool(msg.is_dense),
            "occupancy": cloud.occupancy(xyz, float(meta["extent"]))}


def cloud_msg(store: Any, head: Any, fields: dict[str, Any], meta: dict[str, Any]) -> Any:
    layout = meta["layout"]
    step = int(layout["point_step"])
    width, height = int(fields["width"]), int(fields["height"])
    data = cloud.unpack(fields["points"], step)
    types = store.types
    pfs = [types["sensor_msgs/msg/PointField"](name=n, offset=o, datatype=d, count=c)
           for n, o, d, c in layout["fields"]]
    return types[T.POINT_CLOUD2](
        header=head, height=height, width=width, fields=pfs,
        is_bigendian=bool(layout["is_bigendian"]), point_step=step,
        row_step=len(data) // height if height else width * step,
        data=np.frombuffer(data, np.uint8), is_dense=bool(fields["is_dense"]))


# --- CameraInfo -----------------------------------------------------------------------------


def camera_info_fields(msg: Any, meta: dict[str, Any]) -> dict[str, Any]:
    roi = msg.roi
    return {"width": int(msg.width), "height": int(msg.height),
            "distortion_model": str(msg.distortion_model),
            "d": json.dumps([float(v) for v in np.asarray(_attr(msg, "d")).reshape(-1)]),
            "k": _f64(_attr(msg, "k"), 9), "r": _f64(_attr(msg, "r"), 9),
            "p": _f64(_attr(msg, "p"), 12),
            "binning": np.array([int(msg.binning_x), int(msg.binning_y)], np.int64),
            "roi": np.array([int(roi.x_offset), int(roi.y_offset), int(roi.height),
                             int(roi.width), int(bool(roi.do_rectify))], np.int64)}


def same_calibration(a: dict[str, Any], b: dict[str, Any]) -> bool:
    """Whether two CameraInfo snapshots' fields hold the same calibration."""
    for key in ("width", "height", "distortion_model", "d", "k", "r", "p", "binning", "roi"):
        x, y = a.get(key), b.get(key)
        if isinstance(x, np.ndarray) or isinstance(y, np.ndarray):
            if not np.array_equal(np.asarray(x), np.asarray(y)):
                return False
        elif x != y:
            return False
    return True


def camera_info_msg(store: Any, head: Any, fields: dict[str, Any]) -> Any:
    types = store.types
    roi = [int(v) for v in np.asarray(fields["roi"]).reshape(-1)]
    binning = [int(v) for v in np.asarray(fields["binning"]).reshape(-1)]
    values = {"d": np.array(json.loads(fields["d"]), np.float64),
              "k": _f64(fields["k"], 9), "r": _f64(fields["r"], 9), "p": _f64(fields["p"], 12)}
    return types[T.CAMERA_INFO](
        header=head, height=int(fields["height"]), width=int(fields["width"]),
        distortion_model=str(fields["distortion_model"]),
        **_kwargs(store, T.CAMERA_INFO, values), binning_x=binning[0], binning_y=binning[1],
        roi=types["sensor_msgs/msg/RegionOfInterest"](
            x_offset=roi[0], y_offset=roi[1], height=roi[2], width=roi[3],
            do_rectify=bool(roi[4])))


# --- Imu, NavSatFix -------------------------------------------------------------------------


def _xyz(v: Any) -> list[float]:
    return [float(v.x), float(v.y), float(v.z)]


def imu_fields(msg: Any, meta: dict[str, Any]) -> dict[str, Any]:
    q = msg.orientation
    return {"orientation": np.array([q.x, q.y, q.z, q.w], np.float64),
            "angular_velocity": np.array(_xyz(msg.angular_velocity), np.float64),
            "linear_acceleration": np.array(_xyz(msg.linear_acceleration), np.float64),
            "orientation_covariance": _f64(msg.orientation_covariance, 9),
            "angular_velocity_covariance": _f64(msg.angular_velocity_covariance, 9),
            "linear_acceleration_covariance": _f64(msg.linear_acceleration_covariance, 9)}


def imu_msg(store: Any, head: Any, fields: dict[str, Any]) -> Any:
    types = store.types
    vec = types["geometry_msgs/msg/Vector3"]
    o = [float(v) for v in fields["orientation"]]
    return types[T.IMU](
        header=head, orientation=types["geometry_msgs/msg/Quaternion"](*o),
        orientation_covariance=_f64(fields["orientation_covariance"], 9),
        angular_velocity=vec(*(float(v) for v in fields["angular_velocity"])),
        angular_velocity_covariance=_f64(fields["angular_velocity_covariance"], 9),
        linear_acceleration=vec(*(float(v) for v in fields["linear_acceleration"])),
        linear_acceleration_covariance=_f64(fields["linear_acceleration_covariance"], 9))


def navsat_fields(msg: Any, meta: dict[str, Any]) -> dict[str, Any]:
    return {"fix": np.array([msg.latitude, msg.longitude, msg.altitude], np.float64),
            "position_covariance": _f64(msg.position_covariance, 9),
            "covariance_type": int(msg.position_covariance_type),
            "status": int(msg.status.status), "service": int(msg.status.service)}


def navsat_msg(store: Any, head: Any, fields: dict[str, Any]) -> Any:
    types = store.types
    lat, lon, alt = (float(v) for v in fields["fix"])
    return types[T.NAV_SAT_FIX](
        header=head, status=types["sensor_msgs/msg/NavSatStatus"](
            status=int(fields["status"]), service=int(fields["service"])),
        latitude=lat, longitude=lon, altitude=alt,
        position_covariance=_f64(fields["position_covariance"], 9),
        position_covariance_type=int(fields["covariance_type"]))


# --- vision_msgs detections -----------------------------------------------------------------


def _hypotheses(results: Any) -> list[dict[str, Any]]:
    return [{"class_id": str(r.hypothesis.class_id), "score": float(r.hypothesis.score),
             "pose": _pose7(r.pose.pose),
             "covariance": [float(v) for v in np.asarray(r.pose.covariance).reshape(-1)]}
            for r in results]


def top_class_ids(msg: Any) -> list[str]:
    """Per detection of a Detection2DArray / 3DArray with hypotheses, the ``class_id`` of its
    top-scoring one (the first of equal scores): the names its ``labels`` field joins."""
    return [str(max(det.results, key=lambda r: float(r.hypothesis.score)).hypothesis.class_id)
            for det in msg.detections if len(det.results)]


def detections_fields(msg: Any, meta: dict[str, Any]) -> dict[str, Any]:
    three = T.normalize_type(meta["msgtype"]) == T.DETECTION3D_ARRAY
    stamp, frame = _stamp_ns(msg.header), str(msg.header.frame_id)
    items = []
    for det in msg.detections:
        b = det.bbox
        if three:
            bbox = _pose7(b.center) + _xyz(b.size)
        else:
            c = b.center
            bbox = [float(c.position.x), float(c.position.y), float(c.theta), float(b.size_x),
                    float(b.size_y)]
        item: dict[str, Any] = {"id": str(det.id), "bbox": bbox,
                                "results": _hypotheses(det.results)}
        if _stamp_ns(det.header) != stamp:
            item["stamp"] = _stamp_ns(det.header)
        if str(det.header.frame_id) != frame:
            item["frame"] = str(det.header.frame_id)
        if hasattr(det.header, "seq"):  # ROS 1
            item["seq"] = int(det.header.seq)
        items.append(item)
    return {"labels": ",".join(top_class_ids(msg)), "count": len(items),
            "detections": json.dumps(items)}


def detections_msg(store: Any, head: Any, fields: dict[str, Any], msgtype: str,
                   seq: int = 0) -> Any:
    types = store.types
    three = msgtype == T.DETECTION3D_ARRAY
    stamp = _stamp_ns(head)
    dets = []
    for item in json.loads(fields["detections"]):
        results = [types["vision_msgs/msg/ObjectHypothesisWithPose"](
            hypothesis=types["vision_msgs/msg/ObjectHypothesis"](class_id=r["class_id"],
                                                                 score=float(r["score"])),
            pose=types["geometry_msgs/msg/PoseWithCovariance"](
                pose=_pose_msg(store, r["pose"]),
                covariance=np.array(r["covariance"], np.float64)))
            for r in item["results"]]
        b = item["bbox"]
        if three:
            bbox = types["vision_msgs/msg/BoundingBox3D"](
                center=_pose_msg(store, b[:7]),
                size=types["geometry_msgs/msg/Vector3"](x=b[7], y=b[8], z=b[9]))
            det_type = "vision_msgs/msg/Detection3D"
        else:
            bbox = types["vision_msgs/msg/BoundingBox2D"](
                center=types["vision_msgs/msg/Pose2D"](
                    position=types["vision_msgs/msg/Point2D"](x=b[0], y=b[1]), theta=b[2]),
                size_x=b[3], size_y=b[4])
            det_type = "vision_msgs/msg/Detection2D"
        dets.append(types[det_type](
            header=header(store, int(item.get("stamp", stamp)),
                          str(item.get("frame", head.frame_id)), int(item.get("seq", seq))),
            results=results, bbox=bbox, id=str(item["id"])))
    return types[msgtype](header=head, detections=dets)


# --- DiagnosticArray ------------------------------------------------------------------------


def diagnostics_fields(msg: Any, meta: dict[str, Any]) -> dict[str, Any]:
    levels = [int.from_bytes(s.level, "little", signed=True) if isinstance(s.level, bytes)
              else int(s.level) for s in msg.status]
    status = [{"level": level, "name": str(s.name), "message": str(s.message),
               "hardware_id": str(s.hardware_id),
               "values": [[str(kv.key), str(kv.value)] for kv in s.values]}
              for level, s in zip(levels, msg.status, strict=True)]
    return {"level": max(levels, default=-1), "status": json.dumps(status)}


def diagnostics_msg(store: Any, head: Any, fields: dict[str, Any]) -> Any:
    types = store.types
    status = [types["diagnostic_msgs/msg/DiagnosticStatus"](
        level=int(s["level"]), name=s["name"], message=s["message"],
        hardware_id=s["hardware_id"],
        values=[types["diagnostic_msgs/msg/KeyValue"](key=k, value=v) for k, v in s["values"]])
        for s in json.loads(fields["status"])]
    return types[T.DIAGNOSTIC_ARRAY](header=head, status=status)


# --- std_msgs scalars -----------------------------------------------------------------------


def scalar_fields(msg: Any, meta: dict[str, Any]) -> dict[str, Any]:
    kind = T.STD_SCALARS[T.normalize_type(meta["msgtype"])]
    value = msg.data
    if kind == "bool":
        return {"data": bool(value)}
    if kind == "int":
        number = int.from_bytes(value, "little") if isinstance(value, bytes) else int(value)
        if number > _MAX_INT:
            raise Skip(f"{meta['msgtype']} value {number} does not fit a signed 64-bit field")
        return {"data": number}
    if kind == "float":
        return {"data": float(value)}
    return {"data": str(value)}


def scalar_msg(store: Any, msgtype: str, fields: dict[str, Any]) -> Any:
    return store.types[msgtype](data=fields["data"])


#: Decoders by message type: (message, topic meta) → fields.
DECODERS: dict[str, Callable[[Any, dict[str, Any]], dict[str, Any]]] = {
    T.LASER_SCAN: scan_fields,
    T.POINT_CLOUD2: cloud_fields,
    T.CAMERA_INFO: camera_info_fields,
    T.IMU: imu_fields,
    T.NAV_SAT_FIX: navsat_fields,
    T.DETECTION2D_ARRAY: detections_fields,
    T.DETECTION3D_ARRAY: detections_fields,
    T.DIAGNOSTIC_ARRAY: diagnostics_fields,
    **dict.fromkeys(T.STD_SCALARS, scalar_fields),
}


def build(store: Any, msgtype: str, head: Any, fields: dict[str, Any], meta: dict[str, Any],
          seq: int = 0) -> Any:
    """The message of a stored snapshot of one of :data:`DECODERS`' types."""
    if msgtype == T.LASER_SCAN:
        return scan_msg(store, head, fields)
    if msgtype == T.POINT_CLOUD2:
        return cloud_msg(store, head, fields, meta)
    if msgtype == T.CAMERA_INFO:
        return camera_info_msg(store, head, fields)
    if msgtype == T.IMU:
        return imu_msg(store, head, fields)
    if msgtype == T.NAV_SAT_FIX:
        return navsat_msg(store, head, fields)
    if msgtype in (T.DETECTION2D_ARRAY, T.DETECTION3D_ARRAY):
        return detections_msg(store, head, fields, msgtype, seq)
    if msgtype == T.DIAGNOSTIC_ARRAY:
        return diagnostics_msg(store, head, fields)
    if msgtype in T.STD_SCALARS:
        return scalar_msg(store, msgtype, fields)
    raise ValueError(f"no builder for {msgtype}")
