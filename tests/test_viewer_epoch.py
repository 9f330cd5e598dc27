"""The viewer on a recording with real epoch timestamps (≈ 1.7·10¹⁸ ns): every time the page
sends back has been through a JavaScript number (float64, 256 ns apart up there), and the
snapshot and image routes still find the stored snapshot."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

pytest.importorskip("starlette")
from starlette.testclient import TestClient  # noqa: E402

from robolethe import Memory  # noqa: E402
from robolethe.viewer import open_viewer  # noqa: E402
from robolethe.viewer.app import create_app  # noqa: E402
from robolethe.viewer.index import JS_ROUNDING_NS  # noqa: E402

IMG = "Vision/ImageRGB/cam/rgb"
T0 = 1_765_432_109_876_543_211  # odd nanoseconds: no float64 holds it exactly


def as_javascript(t: int) -> int:
    """What JSON.parse and back makes of an integer: the nearest float64."""
    return int(float(t))


@pytest.fixture()
def client(tmp_path: Path) -> Any:
    path = tmp_path / "epoch.ltm"
    rng = np.random.default_rng(0)
    with Memory(path, policy="table1-1") as mem:
        for i in range(30):
            mem.commit(IMG, T0 + i * 33_333_333, {"image": rng.integers(0, 255, (24, 32, 3),
                                                                          dtype=np.uint8)})
    viewer = open_viewer(path)
    with TestClient(create_app(viewer), base_url="http://127.0.0.1") as c:
        yield c
    viewer.reader.close()


def test_times_that_went_through_javascript_find_their_snapshots(client: Any) -> None:
    summary = client.get("/api/summary").json()
    start = as_javascript(summary["start_ns"])
    assert start != summary["start_ns"]  # the rounding is real here
    frames = client.get("/api/frames", params={"entity": IMG, "t": start, "n": 40}).json()
    assert frames["frames"]
    for frame in frames["frames"]:
        t = as_javascript(frame["t"])
        assert abs(t - frame["t"]) <= JS_ROUNDING_NS
        thumb = client.get("/api/image", params={"entity": IMG, "t": t, "size": "thumb"})
        assert thumb.status_code == 200, thumb.text
        snap = client.get("/api/snapshot", params={"entity": IMG, "t": t})
        assert snap.status_code == 200, snap.text
        assert snap.json()["t"] == frame["t"]  # the stored snapshot itself, exact


def test_a_time_far_from_any_snapshot_is_still_not_found(client: Any) -> None:
    far = T0 + 5 * 33_333_333 + 10_000_000  # 10 ms after a frame: no snapshot there
    assert client.get("/api/snapshot", params={"entity": IMG, "t": far}).status_code == 404
    assert client.get("/api/image", params={"entity": IMG, "t": far}).status_code == 404
