"""The viewer on a recording with real epoch timestamps (≈ 1.7·10¹⁸ ns, odd nanoseconds):
every time leaves the server as decimal text, so the page can send back exactly the time it
was given (a JSON number is a float64 in the browser, 256 ns apart up there), and the clock
is wall-clock time."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

pytest.importorskip("starlette")
from starlette.testclient import TestClient  # noqa: E402

from helpers import EPOCH_CAMERA, EPOCH_T0, build_epoch_memory  # noqa: E402
from robolethe import Memory, open_ltm  # noqa: E402
from robolethe.recall import last_seen  # noqa: E402
from robolethe.viewer import open_viewer  # noqa: E402
from robolethe.viewer.app import create_app  # noqa: E402

IMG = "Vision/ImageRGB/cam/rgb"


def serve(path: Path) -> Any:
    viewer = open_viewer(path)
    return viewer, TestClient(create_app(viewer), base_url="http://127.0.0.1")


@pytest.fixture()
def close_together(tmp_path: Path) -> Any:
    """Frames 1 ns to 100 ns apart at epoch times: a float64 holds none of them, and any
    rounding would make several of them one."""
    path = tmp_path / "epoch.ltm"
    rng = np.random.default_rng(0)
    with Memory(path, policy="none") as mem:
        for i, gap in enumerate([0, 1, 2, 3, 100, 33_333_333]):
            mem.commit(IMG, EPOCH_T0 + gap, {"image": rng.integers(0, 255, (24, 32, 3),
                                                                    dtype=np.uint8) + i})
    viewer, client = serve(path)
    with client as c:
        yield c
    viewer.reader.close()


def test_every_time_is_text_and_names_its_own_snapshot(close_together: Any) -> None:
    c = close_together
    summary = c.get("/api/summary").json()
    assert summary["start_ns"] == str(EPOCH_T0) and summary["clock"] == "wall"
    frames = c.get("/api/frames", params={"entity": IMG, "t": summary["start_ns"],
                                          "n": 12}).json()["frames"]
    times = [f["t"] for f in frames]
    assert all(isinstance(t, str) for t in times)
    assert [int(t) - EPOCH_T0 for t in times] == [0, 1, 2, 3, 100, 33_333_333]
    assert len({float(t) for t in times}) < len(times)  # as JSON numbers some would collide
    images = set()
    for t in times:
        snap = c.get("/api/snapshot", params={"entity": IMG, "t": t}).json()
        assert snap["t"] == t and snap["id"] == f"{IMG}@{t}"
        img = c.get("/api/image", params={"entity": IMG, "t": t})
        assert img.status_code == 200
        images.add(img.content)
    assert len(images) == len(times)  # each time its own frame


def test_a_rounded_time_names_no_snapshot(close_together: Any) -> None:
    """The server no longer guesses: a time that went through a float64 is another time."""
    rounded = int(float(EPOCH_T0 + 100))
    assert rounded != EPOCH_T0 + 100
    assert close_together.get("/api/snapshot", params={"entity": IMG, "t": rounded}
                              ).status_code == 404


def test_an_epoch_memory_speaks_wall_clock_time(tmp_path: Path) -> None:
    path = build_epoch_memory(tmp_path / "epoch.ltm")
    with open_ltm(path) as r:
        gone = next(row for row in r.ledger(EPOCH_CAMERA) if not row.kept
                    and row.mechanism == "frequency")
    viewer, client = serve(path)
    try:
        with client as c:
            s = c.get("/api/snapshot", params={"entity": EPOCH_CAMERA,
                                               "t": str(gone.time_ns)}).json()
            assert s["state"] == "forgotten" and s["t"] == str(gone.time_ns)
            assert "2025-12-11 05:48:" in s["forgotten"]["decided"]  # UTC, not 1765432109 s
            assert int(s["forgotten"]["stand_in"]) < gone.time_ns
            runs = c.get("/api/summary").json()["sleep_runs"]
            assert runs == []
    finally:
        viewer.reader.close()


def test_a_real_robot_s_memory_answers_where_did_i_last_see_from_its_names(tmp_path: Path
                                                                         ) -> None:
    """Not a simulated episode, but its frames carry names: the names are offered, the
    answer is recall.last_seen's, and the map draws the robot's kept poses."""
    path = build_epoch_memory(tmp_path / "epoch.ltm")
    viewer, client = serve(path)
    try:
        with client as c:
            s = c.get("/api/summary").json()
            assert s["names"] == ["cup", "plate"] and s["has_map"] and s["episode"] is None
            with open_ltm(path) as r:
                for name in ("cup", "plate", "fork"):
                    for at in (s["end_ns"], str(EPOCH_T0 + 1_000_000_000)):
                        got = c.get("/api/where", params={"object": name, "t": at}).json()
                        want = last_seen(r, name, int(at))
                        assert got["source"] == "names" and got["as_of_ns"] == at
                        if want is None:
                            assert got["time_ns"] is None, (name, at)
                            continue
                        assert (got["time_ns"] == str(want.time_ns)
                                and got["camera"] == EPOCH_CAMERA)
                        assert got["position"] == pytest.approx(list(want.position[:2]))
                        assert got["pose"]["time_ns"] == str(want.pose.time_ns)
            m = c.get("/api/map").json()
            assert m["poses"]["entity"] == "RobotState/Localization/robot/pose"
            assert m["poses"]["total"] == 80 and m["poses"]["times"][0] == str(EPOCH_T0)
    finally:
        viewer.reader.close()
