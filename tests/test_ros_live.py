"""The live path: a real DDS "robot" process publishes ROS 2 topics on the loopback
interface, and robolethe records them, forgets online, sleeps when idle and plays back.

Discovery is unicast to 127.0.0.1 only (``dds.loopback_config()`` as ``CYCLONEDDS_URI``) on a
domain of its own per test, so nothing leaves this machine and parallel runs do not meet.
"""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from click.testing import CliRunner

pytest.importorskip("cyclonedds")

from robolethe.cli import cli  # noqa: E402
from robolethe.io import ingest  # noqa: E402
from robolethe.recall import open_ltm  # noqa: E402
from robolethe.ros import dds  # noqa: E402
from robolethe.ros.recorder import (  # noqa: E402
    IdleDetector,
    Recorder,
    RecordError,
    release_free_memory,
)

HERE = Path(__file__).resolve().parent
PUBLISHER = HERE / "ros_publisher.py"
POLICY = "table1-6"


@pytest.fixture
def domain(monkeypatch: pytest.MonkeyPatch) -> Iterator[int]:
    """A DDS domain of this test's own, discovery on loopback only (this process and the
    processes it starts)."""
    number = random.randint(100, 200)
    monkeypatch.setenv("ROS_DOMAIN_ID", str(number))
    monkeypatch.setenv("CYCLONEDDS_URI", dds.loopback_config())
    yield number


def publisher(bag: Path, *args: str) -> subprocess.Popen[str]:
    proc = subprocess.Popen([sys.executable, str(PUBLISHER), str(bag), *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=dict(os.environ))
    assert proc.stdout is not None
    line = proc.stdout.readline()
    assert line.strip() == "ready", (line, proc.stderr.read() if proc.stderr else "")
    return proc


def finish(proc: subprocess.Popen[str], timeout: float = 120) -> str:
    out, err = proc.communicate(timeout=timeout)
    assert proc.returncode == 0, err
    return out


def kill(proc: subprocess.Popen[str]) -> None:
    proc.kill()
    proc.communicate()


def record_process(ltm: Path, *args: str) -> subprocess.Popen[str]:
    """``robolethe record -o LTM -p POLICY --reliable ARGS -q`` in a process of its own."""
    return subprocess.Popen([sys.executable, "-m", "robolethe.cli", "record", "-o", str(ltm),
                             "-p", POLICY, "--reliable", *args, "-q"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=dict(os.environ))


def kept_times(ltm: Path) -> dict[str, list[int]]:
    with open_ltm(ltm) as store:
        return {str(e): store.times(e).tolist() for e in store.entities()}


def record_while(ltm: Path, proc: subprocess.Popen[str], **kwargs: object) -> Recorder:
    """Record until the publisher is done and its messages have been taken."""
    stop = threading.Event()
    rec = Recorder(ltm, POLICY, reliable=True, discover_s=0.0, **kwargs)  # type: ignore[arg-type]
    rec.open()
    worker = threading.Thread(target=rec.run, args=(stop,), daemon=True)
    worker.start()
    out = finish(proc)
    assert out.strip().endswith(f"done {out.split()[-1]}")
    expected = int(out.split()[-1])
    deadline = time.monotonic() + 30
    while sum(rec.report.received.values()) < expected and time.monotonic() < deadline:
        time.sleep(0.05)
    stop.set()
    worker.join(30)
    rec.close()
    return rec


def test_the_recorder_keeps_what_replaying_the_same_messages_as_a_bag_keeps(
        domain: int, tmp_path: Path) -> None:
    bag = tmp_path / "robot.mcap"
    proc = publisher(bag, "--frames", "40", "--rate", "4", "--wait", "3")
    live = tmp_path / "live.ltm"
    rec = record_while(live, proc)
    report = rec.report
    assert set(report.received) >= {"/camera/image_raw", "/joint_states", "/odom", "/tf"}
    sent = {"/camera/image_raw": 40, "/odom": 40, "/tf": 40, "/joint_states": 120}
    for topic, n in sent.items():
        assert report.received[topic] == n, report.summary()  # reliable: nothing lost
        assert report.lost.get(topic, 0) == 0
    from_bag = tmp_path / "bag.ltm"
    ingest([bag], from_bag, policy=POLICY)
    assert kept_times(live) == kept_times(from_bag)
    # the kept frames are the published frames, pixel for pixel
    with open_ltm(live) as a, open_ltm(from_bag) as b:
        for eid in a.entities():
            for sa, sb in zip(a.range(eid, 0, 2**63 - 1), b.range(eid, 0, 2**63 - 1),
                              strict=True):
                assert sa.fields is not None and sb.fields is not None
                for name, value in sb.fields.items():
                    np.testing.assert_array_equal(sa.fields[name], value)
            # the same decisions (scores and thresholds too) and the same stored bytes
            assert list(a.ledger(eid)) == list(b.ledger(eid))
            for t in a.times(eid).tolist():
                for name in a.schema(eid):
                    assert a.stored_blob(eid, t, name) == b.stored_blob(eid, t, name)
        # the report's counts (the entities' counters) are info()'s
        infos = [a.info(e) for e in a.entities()]
        assert (report.offered, report.kept) == (sum(i.offered for i in infos),
                                                 sum(i.kept_online for i in infos))


@pytest.mark.slow
def test_idle_robot_sleeps_and_the_summary_counts_it(domain: int, tmp_path: Path) -> None:
    proc = publisher(tmp_path / "robot.mcap", "--frames", "60", "--rate", "6", "--wait", "3")
    rec = record_while(tmp_path / "idle.ltm", proc, idle_after_s=0.5)
    assert "idle" in rec.report.sleeps, rec.report.summary()
    assert "sleeps" in rec.report.summary()


def test_free_memory_goes_back_to_the_system_and_the_period_is_checked(tmp_path: Path) -> None:
    assert release_free_memory() is sys.platform.startswith("linux")  # glibc here
    for bad in (0, -1.0):
        with pytest.raises(RecordError, match="release_every_s"):
            Recorder(tmp_path / "x.ltm", release_every_s=bad)
    assert Recorder(tmp_path / "x.ltm", release_every_s=None).release_every_s is None


def test_idle_detector_is_data_time_and_fires_once_per_still_period() -> None:
    idle = IdleDetector(1.0)
    pose = "RobotState/Localization/r/pose"
    for i in range(5):  # moving
        idle.update(pose, i * 10**8, {"pose": np.array([i * 0.1, 0.0, 0.0])})
        assert not idle.idle()
    for i in range(5, 30):  # still for 2.5 s of message time
        idle.update(pose, i * 10**8, {"pose": np.array([0.4, 0.0, 0.0])})
    assert idle.idle() and not idle.idle()  # once
    idle.update("Vision/ImageRGB/cam/rgb", 31 * 10**8, {"image": np.zeros((2, 2, 3))})
    assert not idle.idle()  # images do not count
    idle.update(pose, 32 * 10**8, {"pose": np.array([0.5, 0.0, 0.0])})  # moves again
    for i in range(33, 50):
        idle.update(pose, i * 10**8, {"pose": np.array([0.5, 0.0, 0.0])})
    assert idle.idle()


@pytest.mark.slow
def test_sigint_mid_stream_flushes_and_loses_nothing_taken(domain: int, tmp_path: Path) -> None:
    # 90 frames at 30 Hz of message time, played at 0.2x: about 15 s of publishing
    proc = publisher(tmp_path / "robot.mcap", "--frames", "90", "--rate", "0.2", "--wait", "3")
    ltm = tmp_path / "cut.ltm"
    rec = record_process(ltm, "--discover", "3")
    time.sleep(9)  # mid-stream
    rec.send_signal(signal.SIGINT)
    out, err = rec.communicate(timeout=60)
    kill(proc)
    assert rec.returncode == 0, err
    assert "Traceback" not in err
    received = int(out.split("recorded ", 1)[1].split()[0])
    assert 0 < received < 540, out  # stopped mid-stream
    made = sum(int(line.rsplit(": ", 1)[1].split()[0]) for line in out.splitlines()
               if line.endswith(" snapshots"))
    with open_ltm(ltm) as store:
        offered = sum(store.info(e).offered for e in store.entities())
    # every snapshot made of a message taken was judged, and is in the LTM's counters
    assert made > 0 and offered == made, (out, offered)


def test_a_second_recorder_on_one_ltm_is_refused(domain: int, tmp_path: Path) -> None:
    ltm = tmp_path / "one.ltm"
    with Recorder(ltm, POLICY, discover_s=0.0):
        result = CliRunner().invoke(cli, ["record", "-o", str(ltm), "--duration", "1s", "-q",
                                          "--discover", "0"])
        assert result.exit_code == 2 and isinstance(result.exception, SystemExit)
        assert "error:" in result.output and "one.ltm" in result.output


def test_play_publishes_what_the_ltm_holds_in_order(domain: int, tmp_path: Path) -> None:
    from robolethe.io import types as T
    from robolethe.ros.player import play

    bag = tmp_path / "robot.mcap"
    proc = publisher(bag, "--frames", "20", "--rate", "0", "--wait", "0", "--linger", "0")
    finish(proc)
    ltm = tmp_path / "kept.ltm"
    ingest([bag], ltm, policy=POLICY)
    participant = dds.participant()
    store = T.ros2_typestore()
    reader = dds.open_reader(participant, "/camera/image_raw", T.IMAGE, reliable=True,
                             depth=1000, typestore=store)
    got: list[object] = []
    worker = threading.Thread(
        target=lambda: got.append(play(ltm, rate=0, wait_for_subscribers_s=2.0)))
    worker.start()
    frames: list[bytes] = []
    deadline = time.monotonic() + 30
    with open_ltm(ltm) as kept:
        eid = next(e for e in kept.entities() if str(e).startswith("Vision"))
        want = kept.range(eid, 0, 2**63 - 1)
    while len(frames) < len(want) and time.monotonic() < deadline:
        frames += [data for data, _ in dds.take_cdr(reader, 100)]
        time.sleep(0.02)
    worker.join(30)
    assert len(frames) == len(want)
    for sample, snap in zip(frames, want, strict=True):
        msg: Any = store.deserialize_cdr(sample, T.IMAGE)
        stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        assert stamp == snap.time_ns  # in order, the recorded times
        assert snap.fields is not None
        image = np.frombuffer(bytes(msg.data), np.uint8).reshape(msg.height, msg.width)
        np.testing.assert_array_equal(image, snap.fields["image"].reshape(image.shape))


def test_dry_run_prints_the_live_graph_as_a_map(domain: int, tmp_path: Path) -> None:
    proc = publisher(tmp_path / "robot.mcap", "--frames", "5", "--rate", "0", "--wait", "6",
                     "--linger", "0")
    result = CliRunner().invoke(cli, ["record", "-o", str(tmp_path / "x.ltm"), "--dry-run",
                                      "--discover", "3"])
    kill(proc)
    assert result.exit_code == 0 and result.exception is None, result.output
    assert "/odom [nav_msgs/msg/Odometry] → RobotState/Odometry/ros/odom" in result.output
    assert "/camera/image_raw [sensor_msgs/msg/Image] → an image entity" in result.output
    assert 'topic = "/joint_states"' in result.output  # the map itself, to edit
    assert not (tmp_path / "x.ltm").exists()  # nothing recorded


@pytest.mark.slow
def test_serve_answers_queries_while_recording(domain: int, tmp_path: Path,
                                               monkeypatch: pytest.MonkeyPatch) -> None:
    import robolethe

    token = "live-test-token-0123456789"
    registry = tmp_path / "registry"
    monkeypatch.setenv("ROBOLETHE_TOKEN", token)
    monkeypatch.setenv("ROBOLETHE_REGISTRY", str(registry))
    proc = publisher(tmp_path / "robot.mcap", "--frames", "90", "--rate", "0.3", "--wait", "3")
    ltm = tmp_path / "served.ltm"
    rec = record_process(ltm, "--discover", "2", "--serve", "Robot")
    try:
        client = robolethe.connect("Robot", registry=registry, token=token, wait=20)
        deadline = time.monotonic() + 20
        seen: list[str] = []
        while time.monotonic() < deadline and not any(e.startswith("RobotState/Odometry")
                                                      for e in seen):
            seen = [str(e) for e in client.entities()]
            time.sleep(0.2)
        assert "RobotState/Odometry/ros/odom" in seen, seen
        latest = client.latest("RobotState/Odometry/ros/odom")
        assert latest is not None and latest.time_ns > 0
        client.close()
    finally:
        rec.send_signal(signal.SIGINT)
        out, err = rec.communicate(timeout=60)
        kill(proc)
    assert rec.returncode == 0, err
    assert "serving Robot at" in err and "recorded" in out


def test_a_topic_whose_type_differs_from_the_map_is_one_warning_not_a_crash(
        domain: int, tmp_path: Path) -> None:
    topic_map = tmp_path / "map.toml"
    topic_map.write_text('[[topic]]\ntopic = "/odom"\ntype = "geometry_msgs/msg/PoseStamped"\n')
    proc = publisher(tmp_path / "robot.mcap", "--frames", "10", "--rate", "0", "--wait", "5",
                     "--linger", "1")
    result = CliRunner().invoke(cli, ["record", "-o", str(tmp_path / "m.ltm"), "--map",
                                      str(topic_map), "--discover", "3", "--duration", "4s",
                                      "-q"])
    kill(proc)
    assert result.exit_code == 0 and result.exception is None, result.output
    # one line names the topic and both types: the summary's, and the warning printed as the
    # topic is seen (unless Python's warnings are turned off, e.g. pytest -W ignore)
    said = [line for line in result.output.splitlines()
            if "/odom" in line and "PoseStamped" in line and "nav_msgs/msg/Odometry" in line]
    assert said and all(line.startswith(("warning:", "  /odom: 0 messages not recorded"))
                        for line in said), result.output
    assert "Traceback" not in result.output
