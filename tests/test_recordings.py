"""Real robot recordings (issue 18): every camera kind through the encoder, unknown types from
ROS 1 / ROS 2 / MCAP bags stored raw, tiny images exported as images.

The bags are written here with rosbags from real frames that Debian ships in
``visp-images-data`` (the ViSP ``mbt-depth/Castle-simu`` sequence: 640×480 grey frames and
their 16-bit depth maps; ``make test`` installs the package). Without the package, the tests
that need its frames skip and say so.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from click.testing import CliRunner, Result

from robolethe import open_ltm
from robolethe.cli import cli
from robolethe.io import BagReader, BagWriter, export, ingest
from robolethe.io import convert as C
from robolethe.io import types as T

VISP = Path("/usr/share/visp-images-data/ViSP-images")
CASTLE = VISP / "mbt-depth" / "Castle-simu"
T0 = 1_700_000_000_000_000_000
MONO = "Vision/ImageMono/camera/image_raw"
DEPTH = "Vision/ImageDepth/camera/depth"
IMU = "sensor_msgs/msg/MagneticField"  # a type robolethe does not read (the topic: /imu/data)
RAW_IMU = "Raw/MagneticField/imu/data"

needs_visp = pytest.mark.skipif(
    not (CASTLE / "Images").is_dir(),
    reason="needs Debian's visp-images-data (apt-get install visp-images-data; `make test` "
           "installs it where apt can)")


def castle_frames(n: int) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """The first ``n`` grey frames (uint8 480×640) and depth maps (uint16 480×640) of ViSP's
    Castle-simu sequence. A depth file is two uint32 (height, width), then uint16 pixels."""
    grey, depth = [], []
    for i in range(1, n + 1):
        img = cv2.imread(str(CASTLE / "Images" / f"Image_{i:04d}.pgm"), cv2.IMREAD_UNCHANGED)
        raw = (CASTLE / "Depth" / f"Depth_{i:04d}.bin").read_bytes()
        h, w = np.frombuffer(raw[:8], "<u4")
        grey.append(img)
        depth.append(np.frombuffer(raw[8:], "<u2").reshape(int(h), int(w)).copy())
    return grey, depth


def imu_msg(store: Any, t: int, i: int) -> Any:
    """A sensor_msgs/MagneticField of the IMU (a type robolethe does not understand: stored
    raw or skipped)."""
    vec = store.types["geometry_msgs/msg/Vector3"]
    return store.types[IMU](
        header=C.header(store, t, "imu_link"), magnetic_field=vec(x=0.01 * i, y=0.1 * i, z=-0.5),
        magnetic_field_covariance=np.zeros(9))


def write_camera_bag(path: Path, grey: list[np.ndarray], depth: list[np.ndarray] | None = None,
                     imu: bool = True, storage: str = "mcap") -> Path:
    """A camera recording: grey Image (mono8) and 16UC1 depth Image at 10 Hz, Imu at 50 Hz
    (``path``'s suffix picks ROS 1 .bag, .mcap, .db3 or a ROS 2 folder of ``storage``)."""
    with BagWriter(path, storage=storage) as w:
        s = w.typestore
        cam = w.add_topic("/camera/image_raw", T.IMAGE)
        dep = w.add_topic("/camera/depth", T.IMAGE) if depth is not None else None
        acc = w.add_topic("/imu/data", IMU) if imu else None
        for i, frame in enumerate(grey):
            t = T0 + i * 100_000_000
            w.write_msg(cam, t, C.image_msg(s, t, "camera", frame, "mono8"))
            if dep is not None and depth is not None:
                w.write_msg(dep, t, C.image_msg(s, t, "camera", depth[i], "16UC1"))
            if acc is not None:
                for k in range(5):
                    w.write_msg(acc, t + k * 20_000_000, imu_msg(s, t + k * 20_000_000, 5 * i + k))
    return path


def ok(result: Result) -> Result:
    assert result.exception is None, result.output
    assert result.exit_code == 0, result.output
    return result


def refused(result: Result) -> str:
    """A one-line `error:` and exit 2, no traceback."""
    assert isinstance(result.exception, SystemExit) and result.exit_code == 2, \
        (repr(result.exception), result.output)
    lines = [line for line in result.output.strip().splitlines()
             if not line.startswith("usage: robolethe")]  # a usage error's hint line
    assert lines[-1].startswith("error: "), result.output
    assert "Traceback" not in result.output
    return result.output


@pytest.fixture(scope="module")
def castle() -> tuple[list[np.ndarray], list[np.ndarray]]:
    if not (CASTLE / "Images").is_dir():
        pytest.skip("needs Debian's visp-images-data (apt-get install visp-images-data)")
    return castle_frames(24)


@pytest.fixture(scope="module")
def castle_ltm(castle: tuple[list[np.ndarray], list[np.ndarray]],
               tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The Castle-simu recording (grey + depth + Imu), as MCAP, ingested with policy none."""
    folder = tmp_path_factory.mktemp("castle")
    bag = write_camera_bag(folder / "castle.mcap", *castle)
    ingest([bag], folder / "castle.ltm")
    return folder / "castle.ltm"


# --- item 1: every image kind through the encoder ------------------------------------------

TRAIN = ["--steps", "4", "--max-frames", "20", "--image-size", "16", "--latent-dim", "4",
         "--batch-size", "8", "--threads", "1", "-q"]


@needs_visp
def test_train_encoder_finds_the_entity_or_lists_the_candidates(castle_ltm: Path,
                                                                tmp_path: Path) -> None:
    runner = CliRunner()
    out = tmp_path / "m.model"
    # Grey and depth cameras: which one is the user's choice, and the error says which exist.
    text = refused(runner.invoke(cli, ["train-encoder", str(castle_ltm), "-o", str(out), *TRAIN]))
    assert MONO in text and DEPTH in text and "--entity" in text
    assert not out.exists()
    # One camera: found without --entity (head_camera/rgb exists only in the simulator).
    bag = write_camera_bag(tmp_path / "grey.bag", castle_frames(6)[0], imu=False)
    ingest([bag], tmp_path / "grey.ltm")
    result = ok(runner.invoke(cli, ["train-encoder", str(tmp_path / "grey.ltm"), "-o", str(out),
                                    *TRAIN]))
    assert MONO in result.output and "mono8" in result.output
    from robolethe.encoders.wae import TrainedEncoder

    model = TrainedEncoder.load(out)
    assert model.pixel_kind == "mono8" and model.in_channels == 1
    assert model.train_info["entity"] == MONO
    # A named entity that is not an image is refused with the image entities listed.
    text = refused(runner.invoke(cli, ["train-encoder", str(castle_ltm), "-o", str(out),
                                       "--entity", RAW_IMU, "--overwrite", *TRAIN]))
    assert "no image entity Raw/MagneticField/imu/data" in text and MONO in text


@needs_visp
def test_mono_camera_trains_sleeps_and_recalls_as_mono(castle_ltm: Path, tmp_path: Path) -> None:
    """The issue's wall: a grey camera could not be trained on. Now: trained, slept with a
    policy that encodes and drops raw images, and recalled as grey frames of the same size."""
    runner = CliRunner()
    model = tmp_path / "mono.model"
    ok(runner.invoke(cli, ["train-encoder", str(castle_ltm), "-o", str(model), "--entity", MONO,
                           *TRAIN]))
    policy = tmp_path / "p.toml"
    policy.write_text(f'name = "grey"\n[[rule]]\nmatch = "{MONO}"\n'
                      "[rule.offline.encoding]\nencoder = \"wae\"\n"
                      "[rule.offline]\nkeep_raw = false\n")
    ltm = tmp_path / "c.ltm"
    ltm.write_bytes(castle_ltm.read_bytes())
    ok(runner.invoke(cli, ["sleep", str(ltm), "--policy", str(policy), "--encoder", str(model),
                           "-q"]))
    with open_ltm(ltm) as store:
        times, vectors, _ = store.latents(MONO)
        assert len(times) == 24 and vectors.shape == (24, 4)
        snap = store.latest(MONO)
        assert snap is not None and snap.reconstructed == {"image"}
        assert snap["image"].shape == (480, 640) and snap["image"].dtype == np.uint8
        # depth was not encoded (its rule has no encoding step) and is untouched
        assert store.latest(DEPTH)["image"].dtype == np.uint16


@needs_visp
def test_a_model_of_another_kind_is_refused_with_both_kinds_named(castle_ltm: Path,
                                                                  tmp_path: Path) -> None:
    from robolethe.encoders.wae import TrainedEncoder, WAEConfig, train_wae

    rgb = train_wae(np.random.default_rng(0).integers(0, 256, (8, 24, 32, 3), np.uint8),
                    WAEConfig(image_size=16, latent_dim=4, steps=2, batch_size=4),
                    num_threads=1)
    rgb.save(tmp_path / "rgb.model")
    policy = tmp_path / "p.toml"
    policy.write_text(f'name = "grey"\n[[rule]]\nmatch = "{MONO}"\n'
                      "[rule.offline.encoding]\nencoder = \"wae\"\n")
    ltm = tmp_path / "c.ltm"
    ltm.write_bytes(castle_ltm.read_bytes())
    text = refused(CliRunner().invoke(cli, ["sleep", str(ltm), "--policy", str(policy),
                                            "--encoder", str(tmp_path / "rgb.model"), "-q"]))
    assert MONO in text and "mono8" in text and "rgb8" in text and "train-encoder" in text
    with open_ltm(ltm) as store:
        assert len(store.latents(MONO)[0]) == 0  # nothing encoded with the wrong model
    grey = castle_frames(2)[0]
    with pytest.raises(Exception, match="rgb8"):
        rgb.encode(grey)
    assert isinstance(rgb, TrainedEncoder)


@needs_visp
def test_depth_trains_with_its_own_normalisation(castle: tuple[list[np.ndarray], list[np.ndarray]],
                                                 tmp_path: Path) -> None:
    from robolethe.encoders.wae import DEPTH_QUANTILE, EncoderError, TrainedEncoder, train_wae
    from robolethe.encoders.wae import WAEConfig as Cfg

    depth = np.stack(castle[1])[..., None]  # N×480×640×1 uint16
    model = train_wae(depth[:16], Cfg(image_size=16, latent_dim=4, steps=40, batch_size=8),
                      num_threads=1, val_images=depth[16:])
    assert model.pixel_kind == "depth16" and model.in_channels == 1
    small = np.stack([cv2.resize(d[:, :, 0], (16, 16), interpolation=cv2.INTER_AREA)
                      for d in depth[:16]])
    want = np.quantile(small[small > 0], DEPTH_QUANTILE)
    assert model.config.depth_scale == pytest.approx(want)
    assert np.isfinite(model.train_info["val_psnr"])
    back = TrainedEncoder.from_bytes(model.to_bytes())  # kind and scale travel with the model
    assert back.config == model.config and back.content_hash == model.content_hash
    out = back.reconstruct(depth[16:18])
    assert out.shape == (2, 480, 640, 1) and out.dtype == np.uint16
    assert out.max() <= model.config.depth_scale + 1  # decoded back into the depth range
    with pytest.raises(EncoderError, match="depth16"):
        model.encode(castle[0][:2])  # grey frames into a depth model
    # An explicit scale is used as given, and recorded.
    fixed = train_wae(depth[:4], Cfg(image_size=16, latent_dim=4, steps=1, batch_size=4,
                                     depth_scale=30000.0), num_threads=1)
    assert fixed.config.depth_scale == 30000.0 and "30000" in fixed.describe_input()


def test_every_kind_encodes_at_any_resolution() -> None:
    from robolethe.encoders.wae import PIXEL_KINDS, EncoderError, WAEConfig, train_wae

    rng = np.random.default_rng(1)
    frames = {
        "rgb8": rng.integers(0, 256, (6, 30, 44, 3), np.uint8),
        "mono8": rng.integers(0, 256, (6, 7, 9, 1), np.uint8),
        "depth16": rng.integers(0, 9000, (6, 50, 20, 1)).astype(np.uint16),
        "depth32f": rng.uniform(0.2, 4.0, (6, 12, 12, 1)).astype(np.float32),
    }
    assert set(frames) == set(PIXEL_KINDS)
    for kind, batch in frames.items():
        model = train_wae(batch, WAEConfig(image_size=8, latent_dim=3, steps=1, batch_size=3),
                          num_threads=1)
        assert model.pixel_kind == kind
        assert model.encode(batch).shape == (6, 3)
        as_frames = [f[:, :, 0] if f.shape[2] == 1 else f for f in batch]  # H×W frames too
        np.testing.assert_allclose(model.encode(as_frames), model.encode(batch), atol=1e-5)
        rec = model.reconstruct(batch)
        assert rec.shape == batch.shape and rec.dtype == batch.dtype
        for other, wrong in frames.items():
            if other != kind:
                with pytest.raises(EncoderError, match=f"{other}.*{kind}"):
                    model.encode(wrong)
    with pytest.raises(EncoderError, match="mixed|mono8"):
        train_wae([frames["rgb8"][0], frames["mono8"][0]],
                  WAEConfig(image_size=8, latent_dim=3, steps=1, batch_size=2))


# --- item 2: unknown types stored raw, from ROS 1, ROS 2 and MCAP -------------------------


@pytest.mark.parametrize(("name", "storage"), [("imu.bag", "mcap"), ("imu.mcap", "mcap"),
                                               ("imu.db3", "sqlite3"), ("imu_ros2", "sqlite3")])
def test_unknown_types_ingest_and_filter_raw_from_every_bag_kind(tmp_path: Path, name: str,
                                                                 storage: str) -> None:
    grey = [np.full((12, 16), 10 * i, np.uint8) for i in range(4)]
    bag = write_camera_bag(tmp_path / name, grey, storage=storage)
    with BagReader(bag) as b:
        assert b.storage == {"imu.bag": "ros1", "imu.mcap": "mcap"}.get(name, "sqlite3")
    runner = CliRunner()
    ltm = tmp_path / "raw.ltm"
    ok(runner.invoke(cli, ["ingest", str(bag), "-o", str(ltm), "--unknown", "raw",
                           "--no-progress"]))
    with open_ltm(ltm) as store:
        assert store.count(RAW_IMU) == 20
    # The raw CDR bytes export as the same messages (ROS 1 bytes were converted to CDR).
    export(ltm, tmp_path / "back.mcap", entities=["Raw"])
    with BagReader(bag) as a, BagReader(tmp_path / "back.mcap") as b:
        want = [(t, a.deserialize(d, c)) for c, t, d in a.messages() if c.topic == "/imu/data"]
        got = [(t, b.deserialize(d, c)) for c, t, d in b.messages() if c.topic == "/imu/data"]
        schema = next(c for c in b.connections if c.topic == "/imu/data").msgdef.data
    assert [t for t, _ in got] == [t for t, _ in want]
    for (_, x), (_, y) in zip(want, got, strict=True):
        assert x.header.stamp.nanosec == y.header.stamp.nanosec
        assert x.header.frame_id == y.header.frame_id == "imu_link"
        assert (x.magnetic_field.x, x.magnetic_field.y) == \
            (y.magnetic_field.x, y.magnetic_field.y)
    assert "seq" not in schema  # a ROS 2 schema, not ROS 1's Header
    # filter judges the unknown topic by time (frequency) and copies kept messages' bytes.
    policy = tmp_path / "f.toml"
    policy.write_text('name = "f"\n[[rule]]\nmatch = "Raw"\n'
                      "[rule.online.frequency]\ndelta_wait_ms = 100\n")
    out = tmp_path / ("out.bag" if name.endswith(".bag") else "out.mcap")
    ok(runner.invoke(cli, ["filter", str(bag), str(out), "--policy", str(policy),
                           "--unknown", "raw", "--no-progress"]))
    with BagReader(bag) as a, BagReader(out) as b:
        src = {t: d for c, t, d in a.messages() if c.topic == "/imu/data"}
        kept = [(t, d) for c, t, d in b.messages() if c.topic == "/imu/data"]
    assert [t for t, _ in kept] == sorted(src)[::5]  # one per 100 ms of 20 ms messages
    assert all(bytes(d) == bytes(src[t]) for t, d in kept)


# --- item 4: tiny images export as images --------------------------------------------------


@pytest.mark.parametrize("suffix", [".mcap", ".bag"])
def test_tiny_images_export_as_images(tmp_path: Path, suffix: str) -> None:
    rng = np.random.default_rng(5)
    frames = {"rgb8": rng.integers(0, 256, (6, 8, 3), np.uint8),
              "mono8": rng.integers(0, 256, (6, 8), np.uint8),
              "16UC1": rng.integers(0, 60000, (6, 8)).astype(np.uint16),
              "32FC1": rng.uniform(0, 3, (6, 8)).astype(np.float32)}
    bag = tmp_path / f"tiny{suffix}"
    with BagWriter(bag) as w:
        s = w.typestore
        conns = {k: w.add_topic(f"/tiny/{k.lower()}", T.IMAGE) for k in frames}
        comp = w.add_topic("/tiny/compressed", T.COMPRESSED_IMAGE)
        for i in range(3):
            t = T0 + i * 10**8
            for k, img in frames.items():
                w.write_msg(conns[k], t, C.image_msg(s, t, "cam", img + i if k != "32FC1"
                                                     else img, k))
            png = cv2.imencode(".png", frames["rgb8"][:, :, ::-1])[1].reshape(-1)
            w.write_msg(comp, t, s.types[T.COMPRESSED_IMAGE](header=C.header(s, t, "cam"),
                                                             format="png", data=png))
    ingest([bag], tmp_path / "tiny.ltm")
    report = export(tmp_path / "tiny.ltm", tmp_path / "tiny_out.mcap")
    types = {topic: msgtype for topic, (_, msgtype, _) in report.topics.items()}
    assert types == {**{f"/tiny/{k.lower()}": T.IMAGE for k in frames},
                     "/tiny/compressed": T.COMPRESSED_IMAGE}
    with BagReader(tmp_path / "tiny_out.mcap") as b:
        seen = 0
        for conn, _, data in b.messages():
            msg = b.deserialize(data, conn)
            if conn.msgtype == T.IMAGE:
                kind = next(k for k in frames if conn.topic.endswith(k.lower()))
                assert (msg.height, msg.width, msg.encoding) == (6, 8, kind)
                got = C.decode_image(msg)
                want = frames[kind] if kind == "32FC1" else frames[kind] + 0  # first frame
                if msg.header.stamp.sec == T0 // 10**9 and msg.header.stamp.nanosec == 0:
                    np.testing.assert_array_equal(got, want)
                seen += 1
            elif conn.msgtype == T.COMPRESSED_IMAGE:
                np.testing.assert_array_equal(C.decode_compressed(msg), frames["rgb8"])
                seen += 1
    assert seen == 15


# --- item 6: the smaller defects -----------------------------------------------------------


@pytest.fixture(scope="module")
def small_ltm(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A bag-recorded LTM (absolute times from 2023): 6 grey frames at 10 Hz, 30 Imu raw."""
    folder = tmp_path_factory.mktemp("small")
    grey = [np.full((12, 16), 20 * i, np.uint8) for i in range(6)]
    bag = write_camera_bag(folder / "small.mcap", grey)
    ingest([bag], folder / "small.ltm", unknown="raw")
    return folder / "small.ltm"


def test_query_times_relative_wall_clock_and_out_of_range(small_ltm: Path) -> None:
    runner = CliRunner()

    def times(*args: str) -> list[int]:
        out = ok(runner.invoke(cli, ["query", str(small_ltm), MONO, "--no-data", "--json",
                                     *args])).output
        import json

        return [json.loads(line)["time_ns"] for line in out.splitlines()]

    assert times("--at", "+300ms") == [T0 + 300_000_000]
    assert times("--before", "+0.25s") == [T0 + 200_000_000]
    # T0 is 2023-11-14T22:13:20Z; a wall-clock time without an offset is UTC
    assert times("--at", "2023-11-14T22:13:20.4Z") == [T0 + 400_000_000]
    assert times("--at", "2023-11-14T23:13:20.4+01:00") == [T0 + 400_000_000]
    assert times("--range", "+100ms", "2023-11-14T22:13:20.3") == [
        T0 + k * 100_000_000 for k in (1, 2, 3)]
    assert times("--at", str(T0 + 100_000_000)) == [T0 + 100_000_000]  # absolute ns as before
    for bad in (["--range", "0", "99999999999999999999"], ["--at", "+99999999999999999999"],
                ["--at", "2023-13-45T00:00"], ["--at", "-3s"]):
        refused(runner.invoke(cli, ["query", str(small_ltm), MONO, *bad]))
    text = refused(runner.invoke(cli, ["query", str(small_ltm), MONO, "--at",
                                       f"+{2**63 - 1 - T0 + 1}"]))
    assert "after the store's last time" in text


def test_ledger_prefix_limit_and_cut(small_ltm: Path) -> None:
    runner = CliRunner()
    result = ok(runner.invoke(cli, ["ledger", str(small_ltm), "--entity", "Vision"]))
    rows = result.output.strip().splitlines()
    assert len(rows) == 6 and all(r.startswith(MONO + "@") for r in rows)
    all_rows = ok(runner.invoke(cli, ["ledger", str(small_ltm), "--limit", "36"]))
    assert len(all_rows.stdout.strip().splitlines()) == 36  # 6 frames + 30 Imu, all kept
    assert "showed" not in all_rows.stderr  # nothing was cut
    cut = runner.invoke(cli, ["ledger", str(small_ltm)])  # the default 50 cuts nothing here
    assert "showed" not in ok(cut).stderr
    cut = runner.invoke(cli, ["ledger", str(small_ltm), "--limit", "5"])
    assert ok(cut).stdout.count("\n") == 5
    assert "showed 5 of 36 decisions" in cut.stderr and "raise --limit" in cut.stderr
    assert "--limit" in refused(runner.invoke(cli, ["ledger", str(small_ltm), "--limit", "0"]))
    one = ok(runner.invoke(cli, ["ledger", str(small_ltm), "--entity", MONO, "--at", "+0.2s"]))
    assert one.stdout.strip().splitlines() == [
        line for line in rows if line.startswith(f"{MONO}@{T0 + 200_000_000} ")]
    text = refused(runner.invoke(cli, ["ledger", str(small_ltm), "--entity", "Vison"]))
    assert "no entity under Vison" in text and MONO in text


def test_detector_check_and_preview_on_a_bag_recording(small_ltm: Path, tmp_path: Path) -> None:
    runner = CliRunner()
    folder = tmp_path / "not_an_episode"
    folder.mkdir()
    (folder / "raw.ltm").write_bytes(small_ltm.read_bytes())
    assert "episode.json" in refused(runner.invoke(cli, ["detector-check", str(folder)]))
    out = tmp_path / "sheet.png"
    result = ok(runner.invoke(cli, ["preview", str(small_ltm), "-n", "4", "-o", str(out)]))
    assert str(out) in result.output
    sheet = cv2.imread(str(out))
    assert sheet is not None and sheet.shape[1] == 6 * 16  # six columns of 16-pixel frames
    text = refused(runner.invoke(cli, ["preview", str(small_ltm), "--entity", RAW_IMU]))
    assert "no image entity" in text and MONO in text


def test_policy_mistakes_are_said(small_ltm: Path, tmp_path: Path) -> None:
    from robolethe import Memory
    from robolethe.policy import PolicyWarning

    runner = CliRunner()
    age = tmp_path / "age.toml"
    age.write_text('name = "age"\n[[rule]]\nmatch = "*"\n[rule.offline.decay]\nmode = "age"\n'
                   'function = "exponential"\na_min = 0.5\n')
    assert "tau_s" in refused(runner.invoke(cli, ["policy", "show", str(age)]))
    ltm = tmp_path / "s.ltm"
    ltm.write_bytes(small_ltm.read_bytes())
    assert "tau_s" in refused(runner.invoke(cli, ["sleep", str(ltm), "--policy", str(age)]))
    typo = tmp_path / "typo.toml"
    typo.write_text('name = "typo"\n[[rule]]\nmatch = "Vison"\n'
                    "[rule.online.frequency]\ndelta_wait_ms = 200\n")
    result = ok(runner.invoke(cli, ["sleep", str(ltm), "--policy", str(typo), "-q"]))
    assert "warning: policy typo: rule match = 'Vison' matches no entity" in result.stderr
    bag = write_camera_bag(tmp_path / "b.mcap", [np.zeros((8, 8), np.uint8)] * 3, imu=False)
    result = ok(runner.invoke(cli, ["ingest", str(bag), "-o", str(tmp_path / "i.ltm"),
                                    "--policy", str(typo), "--no-progress"]))
    assert "'Vison' matches no entity" in result.output
    result = ok(runner.invoke(cli, ["filter", str(bag), str(tmp_path / "f.mcap"), "--policy",
                                    str(typo), "--no-progress"]))
    assert "'Vison' matches no entity" in result.output
    with pytest.warns(PolicyWarning, match="Vison"):
        with Memory(tmp_path / "m.ltm", policy=typo) as mem:
            mem.commit(MONO, T0, {"image": np.zeros((8, 8), np.uint8)})
    with warnings_as_errors():  # a preset's rules need not all match (no warning)
        with Memory(tmp_path / "p.ltm", policy="table1-6") as mem:
            mem.commit(MONO, T0, {"image": np.zeros((8, 8), np.uint8)})


def warnings_as_errors() -> Any:
    import warnings

    from robolethe.policy import PolicyWarning

    ctx = warnings.catch_warnings()
    ctx.__enter__()
    warnings.simplefilter("error", PolicyWarning)

    class _Exit:
        def __enter__(self) -> None:
            return None

        def __exit__(self, *exc: Any) -> None:
            ctx.__exit__(*exc)

    return _Exit()


def test_append_of_the_same_bag_reports_every_dropped_duplicate(tmp_path: Path) -> None:
    bag = write_camera_bag(tmp_path / "b.bag", [np.full((8, 8), i, np.uint8) for i in range(4)])
    ingest([bag], tmp_path / "a.ltm", unknown="raw")
    report = ingest([bag], tmp_path / "a.ltm", unknown="raw", append=True)
    assert report.out_of_order == {MONO: 4, RAW_IMU: 20}
    assert report.stored == {MONO: 4, RAW_IMU: 20}
    assert "dropped 4 snapshots not newer" in report.summary()


def test_max_bytes_stores_what_fits_then_raises(tmp_path: Path) -> None:
    from robolethe import Memory
    from robolethe.errors import StoreError

    rng = np.random.default_rng(0)
    frames = rng.integers(0, 256, (100, 100, 100), np.uint8)  # 10 kB each, incompressible
    ltm = tmp_path / "capped.ltm"
    mem = Memory(ltm, policy="none", capacity=100, max_bytes=1_000_000)
    for i, f in enumerate(frames):
        mem.commit(MONO, T0 + i, {"image": f})
    with pytest.raises(StoreError, match="not stored") as caught:
        mem.flush()  # one batch of 100 that does not fit
    with pytest.raises(StoreError):
        mem.close()
    with open_ltm(ltm) as store:
        stored = store.count(MONO)
        kept = list(store.iter_forward(MONO))
    unstored = int(str(caught.value).split(" kept snapshots")[0].rsplit(" ", 1)[-1])
    assert 50 < stored < 100 and stored + unstored == 100  # what fits, not 0 of 100
    assert ltm.stat().st_size <= 1_000_000
    for snap, want in zip(kept, frames, strict=False):  # the first ones, in order, intact
        np.testing.assert_array_equal(snap["image"], want)


def test_dry_run_prints_a_map_that_ingests_the_same(tmp_path: Path) -> None:
    grey = [np.full((12, 16), 10 * i, np.uint8) for i in range(3)]
    depth = [np.full((12, 16), 1000 + i, np.uint16) for i in range(3)]
    bag = write_camera_bag(tmp_path / "b.bag", grey, depth)
    runner = CliRunner()
    text = ok(runner.invoke(cli, ["ingest", str(bag), "-o", str(tmp_path / "x.ltm"),
                                  "--dry-run"])).output
    assert "<" not in text and "…" not in text  # no placeholder names
    from robolethe.io import TopicMap

    tmap = TopicMap.from_toml(text)
    assert {r.topic: str(r.entity) for r in tmap.topics} == {
        "/camera/image_raw": MONO, "/camera/depth": DEPTH, "/imu/data": RAW_IMU}
    edited = tmp_path / "map.toml"
    edited.write_text(text.replace(f'entity = "{DEPTH}"',
                                   'entity = "Vision/ImageDepth/castle/depth"'))
    ok(runner.invoke(cli, ["ingest", str(bag), "-o", str(tmp_path / "m.ltm"), "--map",
                           str(edited), "--unknown", "raw", "--no-progress"]))
    with open_ltm(tmp_path / "m.ltm") as store:
        assert sorted(map(str, store.entities())) == [
            RAW_IMU, "Vision/ImageDepth/castle/depth", MONO]


def test_quiet_experiment_demo_policy_and_serve_help(monkeypatch: pytest.MonkeyPatch) -> None:
    from robolethe.errors import RoboletheError
    from robolethe.eval import cli as eval_cli

    seen: dict[str, Any] = {}

    def episodes(dirs: Any, duration: float, *args: Any, progress: bool = True,
                 **kw: Any) -> list[Path]:
        seen["episodes"] = progress
        return [Path("ep")]

    def encoder(eps: Any, path: Path, steps: Any, *args: Any, progress: bool = True,
                **kw: Any) -> Any:
        seen["encoder"] = progress
        raise RoboletheError("stop here")  # the rest is the experiment itself

    monkeypatch.setattr(eval_cli, "ensure_episodes", episodes)
    monkeypatch.setattr(eval_cli, "ensure_encoder", encoder)
    runner = CliRunner()
    assert "stop here" in refused(runner.invoke(cli, ["experiment", "--quick", "-q"]))
    assert seen == {"episodes": False, "encoder": False}
    monkeypatch.undo()
    help_text = ok(runner.invoke(cli, ["demo", "--help"])).output
    assert "table1-16" in help_text and "--synthetic table1-6" in " ".join(help_text.split())
    serve = ok(runner.invoke(cli, ["serve", "--help"])).output.splitlines()
    assert any(line.strip().startswith("robolethe serve --memory Vision") for line in serve)
    assert any(line.strip() == "robolethe names" for line in serve)


def test_a_custom_ros1_type_with_a_header_is_stored_raw_and_exports_as_ros2(
        tmp_path: Path) -> None:
    """A type only the bag defines (ROS 1 definition with a Header): converted to CDR with
    the ROS 2 Header and the bag's own definition of the rest."""
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC)
    store.register(get_types_from_msg(
        "std_msgs/Header header\nstring label\nfloat64[] values\ngeometry_msgs/Point where\n",
        "my_msgs/msg/Status"))
    types = store.types
    bag = tmp_path / "custom.bag"
    with Writer(bag) as w:
        conn = w.add_connection("/status", "my_msgs/msg/Status", typestore=store)
        for i in range(3):
            msg = types["my_msgs/msg/Status"](
                header=types["std_msgs/msg/Header"](
                    seq=i, stamp=types["builtin_interfaces/msg/Time"](sec=5 + i, nanosec=7),
                    frame_id="base"),
                label=f"ok{i}", values=np.arange(i, dtype=np.float64),
                where=types["geometry_msgs/msg/Point"](x=1.0 * i, y=2.0, z=3.0))
            w.write(conn, (5 + i) * 10**9, store.serialize_ros1(msg, "my_msgs/msg/Status"))
    ingest([bag], tmp_path / "c.ltm", unknown="raw")
    export(tmp_path / "c.ltm", tmp_path / "c.mcap")
    with BagReader(tmp_path / "c.mcap") as b:
        got = [b.deserialize(d, c) for c, _, d in b.messages() if c.topic == "/status"]
    assert [(m.label, list(m.values), m.where.x, m.header.frame_id, m.header.stamp.nanosec)
            for m in got] == [(f"ok{i}", list(range(i)), float(i), "base", 7) for i in range(3)]


@needs_visp
def test_a_grey_and_a_depth_camera_sleep_with_one_encoder_each(castle_ltm: Path,
                                                               tmp_path: Path) -> None:
    from robolethe.encoders.episodes import train_on_episodes
    from robolethe.encoders.wae import TrainedEncoder, WAEConfig
    from robolethe.store import SQLiteWriter

    config = WAEConfig(image_size=16, latent_dim=4, steps=2, batch_size=4, max_frames=8)
    models = {}
    for entity in (MONO, DEPTH):
        models[entity] = train_on_episodes([castle_ltm], config, entity=entity, num_threads=1)
        models[entity].save(tmp_path / f"{entity.split('/')[1]}.model")
    assert {m.pixel_kind for m in models.values()} == {"mono8", "depth16"}
    policy = tmp_path / "vision.toml"
    policy.write_text('name = "vision"\n[[rule]]\nmatch = "Vision"\n'
                      "[rule.offline.encoding]\nencoder = \"wae\"\n")
    runner = CliRunner()
    ltm = tmp_path / "both.ltm"
    ltm.write_bytes(castle_ltm.read_bytes())
    grey_only = ["sleep", str(ltm), "--policy", str(policy), "-q",
                 "--encoder", str(tmp_path / "ImageMono.model")]
    text = refused(runner.invoke(cli, grey_only))
    assert DEPTH in text and "depth16" in text and "mono8" in text
    ok(runner.invoke(cli, [*grey_only, "--encoder", str(tmp_path / "ImageDepth.model")]))
    with open_ltm(ltm) as store:
        for entity, model in models.items():
            times, vectors, encoder_id = store.latents(entity)
            assert len(times) == 24
            assert next(e for e in store.encoders() if e.id == encoder_id).hash == \
                model.content_hash
    # Without --encoder, each entity gets the stored encoder of its kind.
    again = tmp_path / "stored.ltm"
    again.write_bytes(castle_ltm.read_bytes())
    with SQLiteWriter(again, create=False) as w:
        for model in models.values():
            w.add_encoder("wae", model.content_hash, model.config.to_json(), model.to_bytes())
    ok(runner.invoke(cli, ["sleep", str(again), "--policy", str(policy), "-q"]))
    with open_ltm(again) as store:
        assert all(len(store.latents(e)[0]) == 24 for e in models)
    assert isinstance(models[MONO], TrainedEncoder)
