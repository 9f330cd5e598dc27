"""ROS bags and MCAP: ingest, export, filter (robolethe.io).

Every bag and episode here is generated, tiny and deterministic; nothing depends on the
simulator's modules.
"""

from __future__ import annotations

import csv
import json
import os
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from robolethe import Memory, open_ltm
from robolethe.cli import cli
from robolethe.io import (
    BagError,
    BagReader,
    BagWriter,
    MapError,
    TopicMap,
    export,
    filter_bag,
    ingest,
)
from robolethe.io import convert as C
from robolethe.io import types as T
from robolethe.io.atomic import TEMP_PREFIX
from robolethe.io.filter import ledger_path
from robolethe.snapshot import Snapshot
from robolethe.store import SQLiteReader

IMG = "Vision/ImageRGB/head_camera/rgb"
POSE = "RobotState/Localization/tiago/global_pose"
JOINTS = "RobotState/Proprioception/tiago/joints"
JOINT_NAMES = ["torso", "head_1", "head_2", "arm_1"]
T0 = 1_700_000_000_000_000_000


def make_episode(folder: Path, frames: int = 24, states: int = 80) -> Path:
    """An episode folder as the simulator writes it: raw.ltm (policy none) + episode.json."""
    folder.mkdir(parents=True)
    rng = np.random.default_rng(7)
    base = rng.integers(0, 256, (24, 32, 3), dtype=np.uint8)
    with Memory(folder / "raw.ltm", policy="none") as mem:
        prev = base
        for i in range(frames):
            img = base.copy()
            img[: (i * 3) % 24] = (i * 37) % 256  # some frames differ a lot, some little
            if i % 4 == 1:
                img = prev.copy()  # an exact repeat: similarity forgets it
            mem.commit(IMG, T0 + i * 33_333_333, {"image": img})
            prev = img
        for i in range(states):
            t = T0 + i * 10_000_000
            step = i // 10  # the robot stands still for 10 states at a time
            mem.commit(POSE, t, {"pose": np.array([0.1 * step, -0.05 * step, 0.2 * step - 0.7])})
            mem.commit(JOINTS, t, {"positions": np.sin(np.arange(4) + 0.3 * step)})
    (folder / "episode.json").write_text(json.dumps({"seed": 1, "joint_names": JOINT_NAMES}))
    return folder


@pytest.fixture(scope="module")
def episode(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_episode(tmp_path_factory.mktemp("ep") / "ep1")


@pytest.fixture(scope="module")
def episode_bag(episode: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("bag") / "ep1.mcap"
    export(episode, out)
    return out


def snapshots(ltm: Path, entity: str) -> list[Snapshot]:
    with open_ltm(ltm) as store:
        return list(store.iter_forward(entity))


def assert_same_snapshots(a: Path, b: Path, entities: list[str]) -> None:
    for entity in entities:
        sa, sb = snapshots(a, entity), snapshots(b, entity)
        assert [s.time_ns for s in sa] == [s.time_ns for s in sb], entity
        for x, y in zip(sa, sb, strict=True):
            assert set(x.fields) == set(y.fields)
            for name, value in x.fields.items():
                other = y.fields[name]
                if not isinstance(value, np.ndarray):  # a number, a string (`ros`): as it was
                    assert other == value, (entity, name)
                    continue
                assert other.dtype == value.dtype and other.shape == value.shape
                if value.dtype.kind == "f":
                    # [x, y, yaw] goes through a quaternion: equal to rounding
                    np.testing.assert_allclose(other, value, rtol=0, atol=1e-12)
                else:
                    np.testing.assert_array_equal(other, value)


def no_leftovers(folder: Path) -> bool:
    return not any(p.name.startswith(TEMP_PREFIX) for p in folder.iterdir())


# --- episode → bag → ingest --------------------------------------------------------------


def test_episode_to_mcap_and_back_gives_the_same_snapshots(episode: Path, episode_bag: Path,
                                                           tmp_path: Path) -> None:
    report = ingest([episode_bag], tmp_path / "back.ltm")
    assert report.maps == [f"map embedded in {episode_bag}"]
    assert_same_snapshots(episode / "raw.ltm", tmp_path / "back.ltm", [IMG, POSE, JOINTS])
    with open_ltm(tmp_path / "back.ltm") as store:
        assert sorted(map(str, store.entities())) == sorted([IMG, POSE, JOINTS])


def test_exported_mcap_opens_in_standard_readers_with_standard_schemas(episode_bag: Path
                                                                      ) -> None:
    from mcap.reader import make_reader

    with episode_bag.open("rb") as handle:
        reader = make_reader(handle)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None  # indexed file
        schemas = {s.name: s for s in summary.schemas.values()}
        channels = {c.topic: summary.schemas[c.schema_id].name
                    for c in summary.channels.values()}
        counts = {summary.channels[cid].topic: n
                  for cid, n in summary.statistics.channel_message_counts.items()}
        assert all(c.message_encoding == "cdr" for c in summary.channels.values())
    assert channels == {"/head_camera/rgb": T.IMAGE, "/tiago/joints": T.JOINT_STATE,
                        "/tiago/global_pose": T.POSE_STAMPED, "/tf": T.TF_MESSAGE,
                        "/robolethe/map": T.STRING}
    assert counts["/head_camera/rgb"] == 24 and counts["/tiago/joints"] == 80
    for name, schema in schemas.items():
        assert schema.encoding == "ros2msg"
        assert schema.data.decode() == T.ros2_typestore().generate_msgdef(name,
                                                                          ros_version=2)[0]
    # Foxglove's own decoder (mcap_ros2, independent of rosbags) reads every message from
    # the embedded schemas alone; joint names come from episode.json.
    from mcap_ros2.decoder import DecoderFactory

    seen: dict[str, Any] = {}
    with episode_bag.open("rb") as handle:
        reader = make_reader(handle, decoder_factories=[DecoderFactory()])
        for _, channel, message, msg in reader.iter_decoded_messages():
            seen.setdefault(channel.topic, (message.log_time, msg))
    assert list(seen["/tiago/joints"][1].name) == JOINT_NAMES
    t, img = seen["/head_camera/rgb"]
    assert (img.encoding, img.height, img.width, img.step) == ("rgb8", 24, 32, 96)
    assert t == T0 == img.header.stamp.sec * 10**9 + img.header.stamp.nanosec
    tf = seen["/tf"][1].transforms[0]
    assert (tf.header.frame_id, tf.child_frame_id) == ("map", "base_footprint")
    # and rosbags' AnyReader, the reader ROS users script with
    from rosbags.highlevel import AnyReader

    with AnyReader([episode_bag]) as any_reader:
        assert {c.topic for c in any_reader.connections} == set(channels)
        assert any_reader.message_count == sum(counts.values())


def test_ros1_bag_and_ros2_folder_round_trip(episode: Path, tmp_path: Path) -> None:
    for out in (tmp_path / "ep1.bag", tmp_path / "ep1_sqlite"):
        export(episode, out, storage="sqlite3")
        ltm = tmp_path / f"{out.name}.ltm"
        ingest([out], ltm)
        assert_same_snapshots(episode / "raw.ltm", ltm, [IMG, POSE, JOINTS])
    assert (tmp_path / "ep1_sqlite" / "ep1_sqlite.db3").is_file()
    with BagReader(tmp_path / "ep1.bag") as bag:
        assert bag.is_ros1 and bag.message_count == 24 + 80 * 3 + 1


def test_reconstructed_images_go_to_their_own_topic(episode: Path, tmp_path: Path,
                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    real = SQLiteReader.iter_forward

    def marked(self: SQLiteReader, entity: Any, *args: Any, **kwargs: Any) -> Any:
        for i, snap in enumerate(real(self, entity, *args, **kwargs)):
            if str(snap.id) == IMG and i % 2:
                snap.reconstructed = frozenset({"image"})
            yield snap

    monkeypatch.setattr(SQLiteReader, "iter_forward", marked)
    report = export(episode, tmp_path / "r.mcap")
    assert report.reconstructed == 12
    assert report.topics["/head_camera/rgb/reconstructed"][2] == 12
    assert report.topics["/head_camera/rgb"][2] == 12
    monkeypatch.undo()
    # Both topics come back into the one entity, in time order.
    ingest([tmp_path / "r.mcap"], tmp_path / "r.ltm")
    assert_same_snapshots(episode / "raw.ltm", tmp_path / "r.ltm", [IMG])


# --- a bag with every supported type, as ROS 1 and ROS 2 -----------------------------------


def _time(store: Any, ns: int) -> Any:
    return store.types["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)


def _tf(store: Any, ns: int, parent: str, child: str, xyz: tuple[float, float, float],
        yaw: float) -> Any:
    pose = {"pose": np.array([xyz[0], xyz[1], yaw])}
    msg = C.tf_msg(store, ns, parent, child, pose)
    msg.transforms[0].transform.translation.z = xyz[2]
    return msg


def make_sensor_bag(path: Path, n: int = 12) -> Path:
    """A bag with every supported message type, an unknown type and a TF chain."""
    rng = np.random.default_rng(3)
    with BagWriter(path) as w:
        s = w.typestore
        conns = {name: w.add_topic(topic, msgtype) for name, topic, msgtype in [
            ("bgr", "/xtion/rgb/image_raw", T.IMAGE),
            ("mono", "/xtion/ir/image", T.IMAGE),
            ("depth", "/xtion/depth/image_raw", T.IMAGE),
            ("jpeg", "/wrist/image/compressed", T.COMPRESSED_IMAGE),
            ("joints", "/joint_states", T.JOINT_STATE),
            ("pose", "/amcl_pose", T.POSE_COV_STAMPED),
            ("odom", "/mobile_base/odom", T.ODOMETRY),
            ("tf", "/tf", T.TF_MESSAGE),
            ("int", "/battery_level", "std_msgs/msg/Int32"),
            ("led", "/led", "std_msgs/msg/ColorRGBA"),
        ]}
        for i in range(n):
            t = T0 + i * 50_000_000
            rgb = rng.integers(0, 256, (16, 20, 3), dtype=np.uint8)
            w.write_msg(conns["bgr"], t, C.image_msg(s, t, "xtion", rgb, "bgr8"))
            w.write_msg(conns["mono"], t, C.image_msg(s, t, "xtion", rgb[:, :, 0]))
            depth = (rng.integers(0, 5000, (16, 20))).astype(np.uint16)
            w.write_msg(conns["depth"], t, C.image_msg(s, t, "xtion", depth))
            ok, png = cv2.imencode(".png", rgb[:, :, ::-1])
            w.write_msg(conns["jpeg"], t, s.types[T.COMPRESSED_IMAGE](
                header=C.header(s, t, "wrist"), format="png", data=png.reshape(-1)))
            # joints arrive in a changing order: stored in the first message's order
            names = ["b", "a", "c"] if i % 2 else ["a", "b", "c"]
            pos = {"a": 0.1 * i, "b": -0.2 * i, "c": 1.0}
            w.write_msg(conns["joints"], t, s.types[T.JOINT_STATE](
                header=C.header(s, t, ""), name=names,
                position=np.array([pos[k] for k in names]),
                velocity=np.array([1.0, 2.0, 3.0]), effort=np.zeros(0)))
            stamped = C.pose_stamped_msg(s, t, "map", {"pose": np.array([i, 2.0, 0.1])})
            w.write_msg(conns["pose"], t, s.types[T.POSE_COV_STAMPED](
                header=stamped.header, pose=s.types["geometry_msgs/msg/PoseWithCovariance"](
                    pose=stamped.pose, covariance=np.zeros(36))))
            w.write_msg(conns["odom"], t, C.odometry_msg(
                s, t, "odom", "base_link", {"pose": np.array([0.5 * i, 0.0, 0.0]),
                                            "twist": np.array([0.5, 0.0, 0.1])}))
            # map → odom drifts slowly, odom → base_link moves: composed for map → base_link
            w.write_msg(conns["tf"], t, _tf(s, t, "map", "odom", (1.0, 0.0, 0.0), np.pi / 2))
            w.write_msg(conns["tf"], t + 1, _tf(s, t + 1, "odom", "base_link",
                                                (0.1 * i, 0.0, 0.2), 0.0))
            w.write_msg(conns["int"], t, s.types["std_msgs/msg/Int32"](data=100 - i))
            w.write_msg(conns["led"], t, s.types["std_msgs/msg/ColorRGBA"](
                r=0.1 * i, g=0.5, b=1.0, a=1.0))
    return path


@pytest.mark.parametrize("name", ["sensors.bag", "sensors.mcap", "sensors_dir"])
def test_every_supported_type_ingests_from_ros1_and_ros2(tmp_path: Path, name: str) -> None:
    bag = make_sensor_bag(tmp_path / name)
    report = ingest([bag], tmp_path / "s.ltm")
    with open_ltm(tmp_path / "s.ltm") as store:
        entities = {str(e): store.schema(e) for e in store.entities()}
        first = {e: next(store.iter_forward(e)) for e in entities}
        # both edges update at every step: one pose per TF message once the chain is complete
        assert store.count("RobotState/Localization/tf/base_link_in_map") == 2 * 12 - 1
        tf_last = store.latest("RobotState/Localization/tf/base_link_in_map")
    assert set(entities) == {
        "Vision/ImageRGB/xtion_rgb/image_raw", "Vision/ImageMono/xtion_ir/image",
        "Vision/ImageDepth/xtion_depth/image_raw", "Vision/ImageRGB/wrist/image",
        "RobotState/Proprioception/ros/joint_states", "RobotState/Localization/ros/amcl_pose",
        "RobotState/Odometry/mobile_base/odom", "RobotState/Localization/tf/base_link_in_map",
        "RobotState/TF/map/odom", "RobotState/TF/odom/base_link",
        "Signal/Int32/ros/battery_level"}
    rng = np.random.default_rng(3)
    rgb = rng.integers(0, 256, (16, 20, 3), dtype=np.uint8)
    np.testing.assert_array_equal(first["Vision/ImageRGB/xtion_rgb/image_raw"]["image"], rgb)
    np.testing.assert_array_equal(first["Vision/ImageRGB/wrist/image"]["image"], rgb)
    np.testing.assert_array_equal(first["Vision/ImageMono/xtion_ir/image"]["image"], rgb[:, :, 0])
    assert entities["Vision/ImageDepth/xtion_depth/image_raw"]["image"].dtype == "<u2"
    joints = snapshots(tmp_path / "s.ltm", "RobotState/Proprioception/ros/joint_states")
    assert set(joints[0].fields) == {"positions", "velocities", "ros"}  # efforts were empty
    np.testing.assert_allclose(joints[3]["positions"], [0.3, -0.6, 1.0])  # reordered a, b, c
    np.testing.assert_allclose(joints[3]["velocities"], [2.0, 1.0, 3.0])
    assert set(entities["RobotState/Odometry/mobile_base/odom"]) == {
        "position", "orientation", "linear", "angular", "ros"}
    # map→odom (1, 0, 0) rotated 90°, then odom→base_link (1.1, 0, 0.2): (1, 1.1, 0.2)
    np.testing.assert_allclose(tf_last["position"], [1.0, 1.1, 0.2], atol=1e-12)
    np.testing.assert_allclose(C.yaw_of(*tf_last["orientation"]), np.pi / 2)
    assert first["Signal/Int32/ros/battery_level"]["data"] == 100
    assert "unsupported type std_msgs/msg/ColorRGBA" in report.topics["/led"].note
    assert all(st.skipped == {} for st in report.topics.values())


def test_ingested_bag_exports_to_its_topics_and_ingests_back_the_same(tmp_path: Path) -> None:
    bag = make_sensor_bag(tmp_path / "s.mcap", n=6)
    ingest([bag], tmp_path / "a.ltm")
    report = export(tmp_path / "a.ltm", tmp_path / "a.mcap")
    assert {t: m for t, (_, m, _) in report.topics.items()} == {
        "/xtion/rgb/image_raw": T.IMAGE, "/xtion/ir/image": T.IMAGE,
        "/xtion/depth/image_raw": T.IMAGE, "/wrist/image/compressed": T.COMPRESSED_IMAGE,
        "/joint_states": T.JOINT_STATE, "/amcl_pose": T.POSE_COV_STAMPED,
        "/mobile_base/odom": T.ODOMETRY, "/tf": T.TF_MESSAGE,
        "/battery_level": "std_msgs/msg/Int32"}
    checked = {"/xtion/rgb/image_raw": 0, "/joint_states": 0}
    with BagReader(tmp_path / "a.mcap") as b:
        for conn, _, data in b.messages():
            if conn.topic == "/xtion/rgb/image_raw":
                assert b.deserialize(data, conn).encoding == "bgr8"  # as recorded
            if conn.topic == "/joint_states":
                assert list(b.deserialize(data, conn).name) == ["a", "b", "c"]
            checked[conn.topic] = checked.get(conn.topic, 0) + 1
    assert checked["/xtion/rgb/image_raw"] == checked["/joint_states"] == 6
    ingest([tmp_path / "a.mcap"], tmp_path / "b.ltm")
    with open_ltm(tmp_path / "a.ltm") as store:
        entities = [str(e) for e in store.entities()]
    assert len(entities) == 11  # 8 topics, the frame pair and the tree's two edges
    assert_same_snapshots(tmp_path / "a.ltm", tmp_path / "b.ltm", entities)


def test_unknown_types_stored_raw_export_byte_identical(tmp_path: Path) -> None:
    bag = make_sensor_bag(tmp_path / "s.mcap", n=5)
    ingest([bag], tmp_path / "s.ltm", unknown="raw")
    with open_ltm(tmp_path / "s.ltm") as store:
        assert store.count("Raw/ColorRGBA/ros/led") == 5
    export(tmp_path / "s.ltm", tmp_path / "back.mcap", entities=["Raw"])
    with BagReader(bag) as a, BagReader(tmp_path / "back.mcap") as b:
        want = [(t, d) for c, t, d in a.messages() if c.topic == "/led"]
        got = [(t, d) for c, t, d in b.messages() if c.topic == "/led"]
    assert got == want


def test_map_file_names_entities_layouts_joints_and_time(tmp_path: Path) -> None:
    bag = make_sensor_bag(tmp_path / "s.bag", n=6)
    (tmp_path / "map.toml").write_text("""
defaults = false
time = "receive"
[[topic]]
topic = "/amcl_pose"
entity = "RobotState/Localization/tiago/global_pose"
layout = "planar"
time = "header"
[[topic]]
topic = "/joint_states"
entity = "RobotState/Proprioception/tiago/joints"
joints = ["c", "a"]
[[tf]]
parent = "map"
child = "odom"
layout = "planar"
""")
    ingest([bag], tmp_path / "m.ltm", topic_map=tmp_path / "map.toml")
    with open_ltm(tmp_path / "m.ltm") as store:
        assert sorted(map(str, store.entities())) == [
            "RobotState/Localization/tf/odom_in_map", POSE, JOINTS]
        pose = store.latest(POSE)
        joints = store.latest(JOINTS)
        assert store.times(JOINTS)[1] == T0 + 50_000_000  # receive time
        tf = store.latest("RobotState/Localization/tf/odom_in_map")
    np.testing.assert_allclose(pose["pose"], [5.0, 2.0, 0.1])
    np.testing.assert_allclose(joints["positions"], [1.0, 0.5])
    np.testing.assert_allclose(tf["pose"], [1.0, 0.0, np.pi / 2])


def test_out_of_order_stamps_are_dropped_and_counted(tmp_path: Path) -> None:
    with BagWriter(tmp_path / "o.mcap") as w:
        conn = w.add_topic("/arm/joints", T.JOINT_STATE)
        for i, stamp in enumerate([10, 20, 15, 30, 30]):
            w.write_msg(conn, T0 + i, C.joint_state_msg(w.typestore, T0 + stamp, ["j"],
                                                        {"positions": np.array([i * 1.0])}))
    report = ingest([tmp_path / "o.mcap"], tmp_path / "o.ltm")
    assert report.out_of_order == {"RobotState/Proprioception/arm/joints": 2}
    with open_ltm(tmp_path / "o.ltm") as store:
        assert list(store.times("RobotState/Proprioception/arm/joints") - T0) == [10, 20, 30]
    with pytest.raises(BagError, match="not newer"):
        filter_bag(tmp_path / "o.mcap", tmp_path / "f.mcap", "none", on_out_of_order="raise")
    assert not (tmp_path / "f.mcap").exists() and no_leftovers(tmp_path)


# --- filter ------------------------------------------------------------------------------


@pytest.mark.parametrize("policy", ["table1-6", "table1-2"])
def test_filter_keeps_exactly_what_the_policy_keeps(episode_bag: Path, tmp_path: Path,
                                                    policy: str) -> None:
    out = tmp_path / "small.mcap"
    report = filter_bag(episode_bag, out, policy)
    ingest([episode_bag], tmp_path / "i.ltm", policy=policy)
    with BagReader(episode_bag) as a, BagReader(out) as b:
        original = {(c.topic, t): d for c, t, d in a.messages()}
        kept: dict[str, list[int]] = {}
        for conn, t, data in b.messages():
            assert original[(conn.topic, t)] == data  # byte-identical
            kept.setdefault(conn.topic, []).append(t)
    with open_ltm(tmp_path / "i.ltm") as store:
        for entity, topic in ((IMG, "/head_camera/rgb"), (POSE, "/tiago/global_pose"),
                              (JOINTS, "/tiago/joints")):
            assert kept[topic] == list(store.times(entity)), topic
            ltm_ledger = [(r.time_ns, r.mechanism, r.kept) for r in store.ledger(entity)]
            with ledger_path(out).open() as handle:
                rows = [(int(r["time_ns"]), r["mechanism"], bool(int(r["kept"])))
                        for r in csv.DictReader(handle) if r["entity"] == entity]
            assert rows == ltm_ledger
    assert 0 < len(kept["/head_camera/rgb"]) < 24
    # untouched: /tf (carries other transforms too) and the embedded map
    assert len(kept["/tf"]) == 80 and len(kept["/robolethe/map"]) == 1
    assert report.messages_out == sum(len(v) for v in kept.values())


def test_filter_only_named_topics_and_ros1_kind(tmp_path: Path) -> None:
    bag = make_sensor_bag(tmp_path / "s.bag")
    out = tmp_path / "f.bag"
    report = filter_bag(bag, out, "table1-6", topics=["/xtion/*/image_raw"])
    judged = {t for t, c in report.topics.items() if c.judged}
    assert judged == {"/xtion/rgb/image_raw", "/xtion/depth/image_raw"}
    for topic, counts in report.topics.items():
        if topic not in judged:
            assert counts.written == counts.read == (24 if topic == "/tf" else 12), topic
    assert report.topics["/xtion/rgb/image_raw"].written == 3  # every 200 ms of 50 ms frames
    with BagReader(out) as b:
        assert b.is_ros1
    with pytest.raises(BagError, match="no such topic"):
        filter_bag(bag, tmp_path / "g.bag", "table1-6", topics=["/nope"])
    with pytest.raises(BagError, match="ROS 1"):
        filter_bag(bag, tmp_path / "g.mcap", "table1-6")
    assert not (tmp_path / "g.mcap").exists() and no_leftovers(tmp_path)


# --- damaged input, all-or-nothing output ---------------------------------------------------


def _damage(src: Path, dst: Path, how: str) -> Path:
    data = bytearray(src.read_bytes())
    if how == "truncated":
        data = data[: len(data) * 2 // 3]
    else:
        # 4 KB of garbage a third in: more than one image, so record headers and lengths
        # are hit (flipped pixels alone cannot be detected: ROS 1 bags have no checksums),
        # and in a compressed MCAP the chunks (its second half is the index and summary).
        mid = len(data) // 3
        data[mid:mid + 4096] = b"\xff" * 4096
    dst.write_bytes(bytes(data))
    return dst


@pytest.mark.parametrize("how", ["truncated", "corrupt"])
@pytest.mark.parametrize("suffix", [".mcap", ".bag"])
def test_damaged_bag_clear_error_and_no_output(episode: Path, tmp_path: Path, how: str,
                                               suffix: str) -> None:
    good = tmp_path / f"good{suffix}"
    export(episode, good)
    bad = _damage(good, tmp_path / f"bad{suffix}", how)
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    with pytest.raises(BagError, match="truncated|corrupt|does not decode") as err:
        ingest([bad], out_dir / "x.ltm", policy="table1-6")
    assert str(bad) in str(err.value)
    with pytest.raises(BagError, match="truncated|corrupt|does not decode"):
        filter_bag(bad, out_dir / f"f{suffix}", "table1-6")
    assert os.listdir(out_dir) == []  # no LTM, no bag, no ledger, no temporary folder


def test_truncated_bag_leaves_existing_outputs_alone(episode_bag: Path, tmp_path: Path) -> None:
    bad = _damage(episode_bag, tmp_path / "bad.mcap", "truncated")
    ltm = tmp_path / "kept.ltm"
    ingest([episode_bag], ltm, policy="table1-6")
    before = snapshots(ltm, IMG)
    with pytest.raises(BagError):
        ingest([bad], ltm, append=True)
    assert [s.time_ns for s in snapshots(ltm, IMG)] == [s.time_ns for s in before]
    with pytest.raises(BagError, match="exists"):
        ingest([episode_bag], ltm)
    with pytest.raises(BagError, match="no such bag"):
        ingest([tmp_path / "missing.mcap"], tmp_path / "y.ltm")
    (tmp_path / "not-an-episode").mkdir()
    with pytest.raises(BagError, match="not an episode"):
        export(tmp_path / "not-an-episode", tmp_path / "z.mcap")
    with pytest.raises(BagError, match="inside the input folder"):
        export(tmp_path, tmp_path / "z.mcap")
    assert not (tmp_path / "y.ltm").exists() and not (tmp_path / "z.mcap").exists()
    assert no_leftovers(tmp_path)


# --- maps and CLI ---------------------------------------------------------------------------


def test_topic_map_round_trips_and_rejects_mistakes() -> None:
    text = """
time = "receive"
unknown = "raw"
exclude = ["/debug/*"]
[[topic]]
topic = "/cam/*"
layout = "planar"
[[tf]]
parent = "map"
child = "base_footprint"
"""
    tmap = TopicMap.from_toml(text)
    assert TopicMap.from_toml(tmap.to_toml()) == tmap
    assert TopicMap.from_toml(TopicMap.default().to_toml()) == TopicMap.default()
    route = tmap.route("/cam/left", T.POSE_STAMPED)
    assert route is not None and route.layout == "planar" and route.time == "receive"
    assert str(route.entity) == "RobotState/Localization/cam/left"
    assert tmap.route("/debug/x", T.IMAGE) is None
    assert tmap.route("/x", "std_msgs/ColorRGBA").raw  # ROS 1 spelling is normalised
    for bad, why in [("tme = 'auto'", "unknown keys"), ("time = 'later'", "must be one of"),
                     ("[[topic]]\nentity = 'A/B/C/d'", "missing `topic`"),
                     ("[[topic]]\ntopic = '/a'\nentity = 'A/B'", "entity"),
                     ("[[tf]]\nparent = 'map'", "parent"), ("x = [", "not valid TOML")]:
        with pytest.raises(MapError, match=why):
            TopicMap.from_toml(bad)
    strict = TopicMap.from_toml("[[topic]]\ntopic = '/a'\ntype = 'sensor_msgs/msg/Image'")
    with pytest.raises(MapError, match="bag records it as"):
        strict.route("/a", T.JOINT_STATE)


def test_cli_ingest_export_filter(episode: Path, tmp_path: Path) -> None:
    runner = CliRunner()
    bag = tmp_path / "ep.mcap"
    result = runner.invoke(cli, ["export", str(episode), "-o", str(bag)])
    assert result.exit_code == 0, result.output
    assert "/head_camera/rgb [sensor_msgs/msg/Image]" in result.output
    result = runner.invoke(cli, ["ingest", str(bag), "-o", str(tmp_path / "a.ltm"),
                                 "--policy", "table1-6", "--json"])
    assert result.exit_code == 0, result.output
    assert json.loads(result.output)["kept"][IMG] < 24
    result = runner.invoke(cli, ["filter", str(bag), str(tmp_path / "f.mcap"), "-p", "table1-6",
                                 "--topics", "/head_camera/rgb,/tiago/joints"])
    assert result.exit_code == 0, result.output
    assert ledger_path(tmp_path / "f.mcap").is_file()
    dry = tmp_path / "x.ltm"
    result = runner.invoke(cli, ["ingest", str(bag), "-o", str(dry), "--dry-run", "--map",
                                 "default"])
    assert result.exit_code == 0 and "RobotState/Localization/tiago/global_pose" in result.output
    assert not dry.exists()  # a dry run writes nothing
    result = runner.invoke(cli, ["ingest", str(tmp_path / "nope.bag"), "-o",
                                 str(tmp_path / "n.ltm")])
    assert result.exit_code == 2 and "error: " in result.output and "no such bag" in result.output
    assert not (tmp_path / "n.ltm").exists()
    for command in ("ingest", "export", "filter"):
        assert runner.invoke(cli, [command, "--help"]).exit_code == 0
