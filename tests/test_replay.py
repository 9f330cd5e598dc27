"""`robolethe replay`: any recording (bag, LTM, episode) through a policy into a new LTM.

The bag is generated deterministically, the way a robot records one (helpers.make_robot_bag:
a mono camera panning over a textured wall with sensor noise at 30 Hz, a planar robot pose
that drives, stops and turns at 20 Hz, joint states at 50 Hz); test_sweep.py and
test_fidelity.py replay the same bag.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from helpers import CAMERA, POSE_TOPIC, T0, Built, make_robot_bag
from robolethe import Memory, open_ltm
from robolethe.cli import cli
from robolethe.io import BagError, BagWriter, ingest
from robolethe.io.atomic import TEMP_PREFIX
from robolethe.judge.replay import replay


def pose_entity(ltm: Path) -> str:
    with open_ltm(ltm) as store:
        return next(str(e) for e in store.entities() if "pose" in store.schema(e))


def digest(path: Path) -> str:
    if path.is_dir():
        return hashlib.sha256(b"".join(p.read_bytes() for p in sorted(path.rglob("*"))
                                       if p.is_file())).hexdigest()
    return hashlib.sha256(path.read_bytes()).hexdigest()


def stored_times(ltm: Path) -> dict[str, list[int]]:
    with open_ltm(ltm) as store:
        return {str(e): store.times(e).tolist() for e in store.entities()}


@pytest.fixture(scope="module")
def bag(robot_bag: Built, tmp_path_factory: pytest.TempPathFactory) -> Path:
    return robot_bag(tmp_path_factory.mktemp("bag") / "robot.mcap")


@pytest.fixture(scope="module")
def raw_ltm(robot_raw_ltm: Built, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The bag ingested with policy none."""
    return robot_raw_ltm(tmp_path_factory.mktemp("raw") / "raw.ltm")


def test_replay_of_a_bag_equals_ingest_with_the_policy_and_leaves_the_bag_alone(
        bag: Path, tmp_path: Path) -> None:
    before = digest(bag)
    report = replay(bag, tmp_path / "kept.ltm", "table1-6")
    ingest([bag], tmp_path / "ingested.ltm", policy="table1-6")
    assert digest(bag) == before
    assert stored_times(tmp_path / "kept.ltm") == stored_times(tmp_path / "ingested.ltm")
    cam = next(e for e in report.entities if e.entity == CAMERA)
    assert cam.recorded == 90 and 0 < cam.kept_online == cam.stored < 90
    with open_ltm(tmp_path / "kept.ltm") as store:
        info = store.info(CAMERA)
        assert (info.offered, info.stored, info.stored_nbytes) == (90, cam.stored,
                                                                   cam.stored_bytes)
        # the ledger says why each forgotten frame is gone
        forgotten = [r for r in store.ledger(CAMERA) if not r.kept]
        assert len({r.time_ns for r in forgotten}) == 90 - cam.stored


@pytest.mark.parametrize("name", ["robot.bag", "robot_ros2"])
def test_replay_reads_ros1_bags_and_ros2_folders(tmp_path: Path, name: str) -> None:
    bag = make_robot_bag(tmp_path / name)
    report = replay(bag, tmp_path / "kept.ltm", "table1-6", fidelity=True)
    ingest([bag], tmp_path / "ingested.ltm", policy="table1-6")
    assert stored_times(tmp_path / "kept.ltm") == stored_times(tmp_path / "ingested.ltm")
    assert {e.entity: e.recorded for e in report.entities} == {
        CAMERA: 90, "RobotState/Localization/ros/robot_pose": 60,
        "RobotState/Proprioception/ros/joint_states": 150}
    assert report.fidelity is not None and report.fidelity.entity(CAMERA).forgotten > 0
    # the temporary LTM the bag was decoded into is gone
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(TEMP_PREFIX)]
    if bag.is_dir():  # a ROS 2 folder is only read: nothing is written into it
        with pytest.raises(BagError, match="inside the input folder"):
            replay(bag, bag / "kept.ltm", "table1-6")


def test_replay_of_an_ltm_keeps_what_ingest_of_the_bag_keeps(bag: Path, raw_ltm: Path,
                                                             tmp_path: Path) -> None:
    before = digest(raw_ltm)
    report = replay(raw_ltm, tmp_path / "kept.ltm", "table1-6")
    ingest([bag], tmp_path / "ingested.ltm", policy="table1-6")
    assert digest(raw_ltm) == before
    assert stored_times(tmp_path / "kept.ltm") == stored_times(tmp_path / "ingested.ltm")
    # an LTM's recorded bytes are exact: what the raw LTM stores
    with open_ltm(raw_ltm) as store:
        assert {e.entity: e.recorded_bytes for e in report.entities} == {
            str(e): store.info(e).stored_nbytes for e in store.entities()}
    assert all(e.exact for e in report.entities)


def test_replay_sleeps_when_the_policy_has_offline_steps(raw_ltm: Path,
                                                         tmp_path: Path) -> None:
    decay = tmp_path / "decay.toml"
    decay.write_text('name = "decay-only"\n[[rule]]\nmatch = "*"\n'
                     '[rule.offline.decay]\nmode = "normalized"\na_min = 2.0\n')
    report = replay(raw_ltm, tmp_path / "kept.ltm", decay)
    assert report.sleep is not None
    cam = next(e for e in report.entities if e.entity == CAMERA)
    # online keeps all, decay forgets the oldest part: e^(Δ) >= 2 keeps t >= ln 2 of the span
    assert cam.kept_online == 90
    times = np.array(stored_times(raw_ltm)[CAMERA])
    rel = (times - times[0]) / (times[-1] - times[0])
    assert cam.stored == int((np.exp(rel) >= 2.0).sum())
    assert stored_times(tmp_path / "kept.ltm")[CAMERA] == times[np.exp(rel) >= 2.0].tolist()
    online = replay(raw_ltm, tmp_path / "online.ltm", decay, offline=False)
    assert online.sleep is None
    assert stored_times(tmp_path / "online.ltm") == stored_times(raw_ltm)


def test_replay_keeps_topics_so_the_output_exports_back_to_them(raw_ltm: Path,
                                                                tmp_path: Path) -> None:
    from robolethe.io import BagReader, export

    replay(raw_ltm, tmp_path / "kept.ltm", "table1-6")
    export(tmp_path / "kept.ltm", tmp_path / "kept.mcap")
    with BagReader(tmp_path / "kept.mcap") as reader:
        topics = {c.topic for c in reader.connections}
    assert {"/camera/image_raw", POSE_TOPIC, "/joint_states"} <= topics


def test_replay_refuses_to_overwrite_its_input_or_an_existing_output(raw_ltm: Path,
                                                                     tmp_path: Path) -> None:
    before = digest(raw_ltm)
    with pytest.raises(BagError, match="would replace the input"):
        replay(raw_ltm, raw_ltm, "table1-6", overwrite=True)
    (tmp_path / "there.ltm").write_bytes(b"keep me")
    with pytest.raises(BagError, match="exists already"):
        replay(raw_ltm, tmp_path / "there.ltm", "table1-6")
    assert (tmp_path / "there.ltm").read_bytes() == b"keep me"
    assert digest(raw_ltm) == before


def test_replay_of_an_episode_folder(tmp_path: Path) -> None:
    episode = tmp_path / "ep"
    episode.mkdir()
    rng = np.random.default_rng(1)
    with Memory(episode / "raw.ltm") as mem:
        for i in range(20):
            img = np.full((24, 32, 3), 40 if i < 10 else 200, np.uint8)
            img += rng.integers(0, 2, img.shape, dtype=np.uint8)
            mem.commit("Vision/ImageRGB/head_camera/rgb", T0 + i * 33_000_000, {"image": img})
    report = replay(episode, tmp_path / "kept.ltm", "table1-2")
    # MSE d_min 50, n 2 keeps the first frame, the first after the jump, and the one after
    # it (Eq. 1 averages over the last two kept, one of them from before the jump)
    assert [(e.recorded, e.stored) for e in report.entities] == [(20, 3)]
    assert stored_times(tmp_path / "kept.ltm")["Vision/ImageRGB/head_camera/rgb"] == [
        T0, T0 + 10 * 33_000_000, T0 + 11 * 33_000_000]


def test_cli_replay_prints_a_summary_and_writes_json(bag: Path, tmp_path: Path) -> None:
    runner = CliRunner()
    result = runner.invoke(cli, ["replay", str(bag), "--policy", "table1-6", "-o",
                                 str(tmp_path / "kept.ltm"), "--json",
                                 str(tmp_path / "r.json"), "-q"])
    assert result.exit_code == 0, result.output
    assert result.exception is None
    assert CAMERA in result.output and "kept share" in result.output
    doc = json.loads((tmp_path / "r.json").read_text())
    cam = next(e for e in doc["entities"] if e["entity"] == CAMERA)
    assert cam["recorded"] == 90 and cam["stored"] == cam["kept_online"]
    # a second run without --overwrite: one error line, exit 2, output untouched
    before = digest(tmp_path / "kept.ltm")
    again = runner.invoke(cli, ["replay", str(bag), "-p", "table1-6", "-o",
                                str(tmp_path / "kept.ltm"), "-q"])
    assert again.exit_code == 2 and isinstance(again.exception, SystemExit)
    assert again.output.startswith("error:") and "exists already" in again.output
    assert digest(tmp_path / "kept.ltm") == before


def test_cli_replay_bad_inputs_are_one_error_line(tmp_path: Path) -> None:
    runner = CliRunner()
    (tmp_path / "notes.txt").write_text("not a recording")
    for args in (["replay", str(tmp_path / "missing.mcap"), "-p", "none", "-o",
                  str(tmp_path / "a.ltm")],
                 ["replay", str(tmp_path / "notes.txt"), "-p", "none", "-o",
                  str(tmp_path / "b.ltm")],
                 ["replay", str(tmp_path / "notes.txt"), "-p", "no-such-policy", "-o",
                  str(tmp_path / "c.ltm")]):
        result = runner.invoke(cli, [*args, "-q"])
        assert result.exit_code == 2, result.output
        assert isinstance(result.exception, SystemExit)
        assert result.output.startswith("error:") and result.output.count("\n") == 1
    assert not any(p.suffix == ".ltm" for p in tmp_path.iterdir())


def test_a_recording_without_snapshots_is_refused(tmp_path: Path) -> None:
    with Memory(tmp_path / "empty.ltm"):
        pass
    with pytest.raises(BagError, match="no snapshot to replay"):
        replay(tmp_path / "empty.ltm", tmp_path / "out.ltm", "table1-6")
    with BagWriter(tmp_path / "battery.mcap") as w:
        conn = w.add_topic("/battery_level", "std_msgs/msg/ColorRGBA")  # a type not read
        for i in range(3):
            w.write_msg(conn, T0 + i, w.typestore.types["std_msgs/msg/ColorRGBA"](
                r=0.1 * i, g=0.0, b=0.0, a=1.0))
    with pytest.raises(BagError, match="/battery_level: unsupported type"):
        replay(tmp_path / "battery.mcap", tmp_path / "out.ltm", "table1-6")
    assert not (tmp_path / "out.ltm").exists()


def test_replay_encodes_with_the_given_encoder_then_with_the_one_it_stored(
        raw_ltm: Path, tmp_path: Path) -> None:
    from robolethe.encoders.wae import WAEConfig, train_wae
    from robolethe.offline.sleep import SleepError

    rng = np.random.default_rng(0)
    model = train_wae(rng.integers(0, 256, (6, 32, 32, 1), np.uint8),  # grey, as the camera
                      WAEConfig(image_size=8, latent_dim=3, steps=1, batch_size=3),
                      num_threads=1)
    policy = tmp_path / "latent.toml"
    policy.write_text('name = "latent"\n[[rule]]\nmatch = "Vision"\n'
                      '[rule.offline.encoding]\nencoder = "wae"\n'
                      "[rule.offline.latent]\na_min_latent = 0.0\n")
    with pytest.raises(SleepError, match="no encoder"):
        replay(raw_ltm, tmp_path / "none.ltm", policy)
    assert not (tmp_path / "none.ltm").exists()  # a failed sleep leaves no output
    first = replay(raw_ltm, tmp_path / "first.ltm", policy, encoder=model)
    assert first.sleep is not None
    encoded = {e.id.entity: e.encoded for e in first.sleep.entities}
    assert encoded["image_raw"] == 90
    # the output holds the encoder: replaying it again needs none
    second = replay(tmp_path / "first.ltm", tmp_path / "second.ltm", policy)
    assert second.sleep is not None and second.sleep.encoder_hash == model.content_hash


def test_a_recording_split_into_bags_is_replayed_as_one(bag: Path, tmp_path: Path) -> None:
    from robolethe.judge.sweep import sweep

    parts = [make_robot_bag(tmp_path / "run_0.bag", 1.5),
             make_robot_bag(tmp_path / "run_1.bag", 1.5, start_s=1.5)]
    report = replay(parts, tmp_path / "split.ltm", "table1-6", fidelity=True)
    replay(bag, tmp_path / "whole.ltm", "table1-6")
    assert stored_times(tmp_path / "split.ltm") == stored_times(tmp_path / "whole.ltm")
    assert report.source == f"{parts[0]}, {parts[1]}"
    assert sum(e.recorded for e in report.entities) == 300
    swept = sweep(parts, ["Vision:similarity.d_min=50"], "table1-6")
    assert swept.points[0].entities[CAMERA].kept == next(
        e.stored for e in report.entities if e.entity == CAMERA)
    with pytest.raises(BagError, match="only if all are bags"):
        replay([tmp_path / "whole.ltm", parts[0]], tmp_path / "mixed.ltm", "table1-6")
    with pytest.raises(BagError, match="--map.*is for bags"):
        replay(tmp_path / "whole.ltm", tmp_path / "mapped.ltm", "table1-6", topic_map="default")
