"""The viewer's views of a robot's other streams (robolethe.viewer.streams): a scan's beams and
a cloud's points top-down where the recording put them, a calibration's numbers, IMU, GNSS,
transform, detections and diagnostics as labelled values; nothing for an image or a scalar."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

pytest.importorskip("starlette")
from starlette.testclient import TestClient  # noqa: E402

from helpers import (  # noqa: E402
    CAMERA_INFO,
    CLOUD,
    EPOCH_T0,
    SCAN,
    STREAMS_PERIOD,
    STREAMS_STEPS,
    build_streams_bag,
)
from robolethe.io import ingest  # noqa: E402
from robolethe.viewer import open_viewer  # noqa: E402
from robolethe.viewer.app import create_app  # noqa: E402
from robolethe.viewer.streams import MAX_POINTS, view_of  # noqa: E402

LAST = str(EPOCH_T0 + (STREAMS_STEPS - 1) * STREAMS_PERIOD)


@pytest.fixture(scope="module")
def client(tmp_path_factory: pytest.TempPathFactory) -> Any:
    folder = tmp_path_factory.mktemp("viewer-streams")
    ltm = folder / "streams.ltm"
    ingest([build_streams_bag(folder / "streams.mcap")], ltm, policy="table1-6")
    viewer = open_viewer(ltm)
    with TestClient(create_app(viewer), base_url="http://127.0.0.1") as c:
        yield c
    viewer.reader.close()


def view(client: Any, entity: str, t: str | None = None) -> Any:
    if t is None:
        e = next(e for e in client.get("/api/summary").json()["entities"] if e["id"] == entity)
        t = e["last_ns"]
    got = client.get("/api/snapshot", params={"entity": entity, "t": t})
    assert got.status_code == 200, got.text
    return got.json()["view"]


def test_a_scan_is_its_valid_beams_where_they_hit(client: Any) -> None:
    v = view(client, SCAN, LAST)
    assert v["kind"] == "scan" and v["beams"] == 360 and v["valid"] == 357  # inf, NaN, < min
    x, y = np.array(v["x"]), np.array(v["y"])
    # every point on the room's walls: x = ±2 m or y = ±1.5 m, nearest wall 1.5 m away
    on_wall = np.isclose(np.abs(x), 2.0, atol=0.01) | np.isclose(np.abs(y), 1.5, atol=0.01)
    assert on_wall.all() and v["nearest"] == pytest.approx(1.5, abs=1e-3)
    assert len(v["intensity"]) == len(x) and max(v["intensity"]) == pytest.approx(1.0)
    assert v["range_max"] == 12.0


def test_a_cloud_is_its_points_top_down(client: Any) -> None:
    v = view(client, CLOUD, LAST)
    assert v["kind"] == "cloud" and v["points"] == v["shown"] == 200
    assert np.allclose(v["x"], 1.5) and max(map(abs, v["y"])) <= 1.0
    assert 0 <= v["z_range"][0] < v["z_range"][1] <= 1.5 and v["extent"] == 2.0


def test_a_calibration_is_its_numbers(client: Any) -> None:
    v = view(client, CAMERA_INFO)
    assert v["kind"] == "camera_info" and (v["width"], v["height"]) == (32, 24)
    assert (v["fx"], v["fy"], v["cx"], v["cy"]) == (30.0, 30.0, 16.0, 12.0)
    assert v["k"] == [[30.0, 0.0, 16.0], [0.0, 30.0, 12.0], [0.0, 0.0, 1.0]]
    assert len(v["p"]) == 3 and len(v["p"][0]) == 4 and v["d"][:2] == [0.1, -0.05]
    assert v["fov_deg"][0] == pytest.approx(np.degrees(2 * np.arctan(32 / 60)), abs=0.01)


def rows(v: dict[str, Any]) -> dict[str, list[Any]]:
    return dict((k, vals) for k, vals in v["rows"])


def test_imu_gnss_and_a_transform_are_labelled_values(client: Any) -> None:
    imu = rows(view(client, "RobotState/Imu/ros/imu"))
    assert imu["roll, pitch, yaw (°)"] == pytest.approx([0.0, 0.0, np.degrees(0.5)], abs=0.01)
    assert imu["|acceleration| (m/s²)"] == [9.81]
    assert imu["σ orientation (rad)"] == pytest.approx([0.02] * 3)
    fix = rows(view(client, "Sensor/GNSS/gps/fix"))
    assert fix["latitude, longitude (°)"] == [48.137, 11.575]
    assert fix["status"] == ["fix"] and fix["service"] == ["GPS"]
    assert fix["σ east, north, up (m)"] == [2.0, 2.0, 3.0]
    tf_id = "RobotState/TF/map/base_link"
    newest = next(e for e in client.get("/api/summary").json()["entities"] if e["id"] == tf_id)
    tf = rows(view(client, tf_id, newest["last_ns"]))
    i = (int(newest["last_ns"]) - EPOCH_T0) // STREAMS_PERIOD  # the robot drives 0.1 m a step
    assert tf["translation (m)"] == pytest.approx([0.1 * i, 0.0, 0.0])


def test_detections_and_diagnostics_are_rows(client: Any) -> None:
    det = view(client, "Perception/Detections2D/ros/detections", LAST)
    assert det["kind"] == "detections"
    assert det["rows"] == [{"id": "cup1", "class": "cup", "score": 0.9, "others": 0,
                            "bbox": [10.0, 12.0, 0.0, 6.0, 8.0], "stamp": None}]
    diag = view(client, "Sensor/Diagnostics/ros/diagnostics", LAST)
    assert diag["rows"][0]["level"] == "WARN" and diag["rows"][0]["values"] == [
        ["voltage", "22.2"]]
    first = view(client, "Sensor/Diagnostics/ros/diagnostics", str(EPOCH_T0))
    assert first["rows"][0]["level"] == "OK"


def test_images_poses_and_scalars_have_no_view(client: Any) -> None:
    for entity in ("Vision/ImageRGB/cam/image_raw", "Signal/Float64/ros/battery",
                   "RobotState/Localization/tf/base_link_in_map"):
        assert view(client, entity) is None, entity


def test_long_scans_are_thinned_evenly_and_bad_fields_say_so() -> None:
    n = 3 * MAX_POINTS
    angles = np.linspace(-np.pi, np.pi, n, endpoint=False)
    v = view_of({"ranges": np.full(n, 2.0, np.float32),
                 "params": np.array([-np.pi, np.pi, 2 * np.pi / n, 0, 0.1, 0.1, 10.0])})
    assert v is not None and len(v["x"]) == MAX_POINTS and v["valid"] == n
    assert np.hypot(v["x"], v["y"]) == pytest.approx(2.0, abs=1e-3)
    assert min(np.arctan2(v["y"], v["x"])) == pytest.approx(angles[0], abs=1e-3)
    bad = view_of({"detections": "not json", "count": 1})
    assert bad is not None and bad["kind"] == "note" and "cannot draw it" in bad["text"]
