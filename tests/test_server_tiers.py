"""Storage tiers over the wire: a served memory's snapshots say the same fidelity as local ones,
``info(entity)`` gives the same bytes per tier as the LTM reader, and older peers still work."""

from __future__ import annotations

import json
from collections.abc import Iterator
from concurrent import futures
from pathlib import Path
from typing import Any

import grpc
import numpy as np
import pytest

from robolethe import (
    InvalidIDError,
    Memory,
    MemoryID,
    SnapshotError,
    UnknownEntityError,
    open_ltm,
)
from robolethe.offline.sleep import sleep
from robolethe.policy import Policy
from robolethe.server import MemoryServer, RemoteError, connect, wire
from robolethe.server.auth import TokenInterceptor
from robolethe.server.service import MemoryService, SubscriptionHub
from robolethe.snapshot import FieldSpec
from robolethe.store.base import EntityInfo
from robolethe.store.writer import copy_ltm

TOKEN = "test-token-0123456789abcdef"
CAM = "Vision/ImageRGB/cam/rgb"
POSE = "RobotState/Localization/bot/pose"
S = 10**9
#: What the sleep below leaves of the 8 camera frames (t = 0 … 7 s; the newest is 7 s old at
#: most): older than 5 s latent only, older than 2 s lossy, the rest raw.
LADDER = ["latent"] * 3 + ["lossy"] * 3 + ["raw"] * 2


def _frame(i: int) -> np.ndarray:
    """A textured, noisy 48×64 RGB frame, different per i."""
    y, x = np.mgrid[0:48, 0:64]
    img = np.stack([(x * 4 + i * 7) % 256, (y * 5 + i * 3) % 256, (x + y + i) % 256], axis=-1)
    noise = np.random.default_rng(i).integers(-6, 7, img.shape)
    return np.clip(img + noise, 0, 255).astype(np.uint8)


@pytest.fixture(scope="module")
def tiered(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """An LTM slept with a tiers step: camera frames raw, lossy (JPEG) and latent only."""
    from robolethe.encoders.wae import TrainedEncoder, WAEConfig

    folder = tmp_path_factory.mktemp("tiers")
    path = folder / "m.ltm"
    with Memory(path, policy="none", capacity=0, background=False) as mem:
        for i in range(8):
            mem.commit(CAM, i * S, {"image": _frame(i), "seq": i})
            mem.commit(POSE, i * S, {"pose": np.array([i, 0.5, 0.0])})
    model = folder / "tiny.model"
    TrainedEncoder.untrained(WAEConfig(image_size=16, latent_dim=8)).save(model)
    policy = Policy.from_toml('name = "t"\n[[rule]]\nmatch = "Vision"\n'
                              "[rule.offline.encoding]\n[rule.offline.tiers]\n"
                              'lossy_after = 2\nlatent_after = 5\ncodec = "jpeg"\n')
    sleep(path, policy, encoder=model, progress=False)
    with open_ltm(path) as ltm:  # the ladder this file is about
        assert [s.fidelity("image") for s in ltm.range(CAM, 0, 7 * S)] == LADDER
    return path


@pytest.fixture()
def ltm(tiered: Path, tmp_path: Path) -> Path:
    """A copy of the tiered LTM for one test (serving it writes what is committed)."""
    copy_ltm(tiered, tmp_path / "m.ltm")
    return tmp_path / "m.ltm"


@pytest.fixture()
def served(ltm: Path, tmp_path: Path) -> Iterator[tuple[MemoryServer, Any]]:
    """The tiered LTM served (policy none) on loopback, and a client of it."""
    server = MemoryServer("Vision", Memory(ltm, policy="none", capacity=4), TOKEN,
                          registry=tmp_path / "registry")
    server.start()
    client = connect("Vision", registry=tmp_path / "registry", token=TOKEN)
    yield server, client
    client.close()
    server.stop(grace=0)


def _same(local: Any, remote: Any) -> None:
    """Equal snapshots: every attribute of the dataclass, arrays bit for bit."""
    if local is None or remote is None:
        assert local is None and remote is None
        return
    assert (remote.id, remote.time_ns, remote.reconstructed, remote.source) == (
        local.id, local.time_ns, local.reconstructed, local.source)
    assert dict(remote.tiers) == dict(local.tiers)
    if local.fields is None or remote.fields is None:
        assert local.fields is None and remote.fields is None
        return
    assert remote.fields.keys() == local.fields.keys()
    for name, value in local.fields.items():
        got = remote.fields[name]
        if isinstance(value, np.ndarray):
            assert got.dtype == value.dtype and got.shape == value.shape
            np.testing.assert_array_equal(got, value)
        else:
            assert type(got) is type(value) and got == value
        assert remote.fidelity(name) == local.fidelity(name)


def _compare(local: Any, remote: Any) -> None:
    for e in (CAM, POSE):
        for with_data in (True, False):
            _same(local.latest(e, with_data), remote.latest(e, with_data))
            for t in (0, 1, S - 1, 2 * S, 4 * S + 1, 7 * S, 10 * S):
                _same(local.at_or_before(e, t, with_data), remote.at_or_before(e, t, with_data))
                _same(local.at_or_after(e, t, with_data), remote.at_or_after(e, t, with_data))
                _same(local.nearest(e, t, with_data), remote.nearest(e, t, with_data))
            got, want = remote.range(e, 0, 10 * S, with_data), local.range(e, 0, 10 * S, with_data)
            assert len(got) == len(want) > 0
            for g, w in zip(got, want, strict=True):
                _same(w, g)
            got, want = list(remote.iter_backward(e, with_data)), list(
                local.iter_backward(e, with_data))
            assert len(got) == len(want) > 0
            for g, w in zip(got, want, strict=True):
                _same(w, g)


def test_remote_snapshots_carry_each_fields_tier_as_local(ltm, served):
    server, remote = served
    frames = remote.range(CAM, 0, 7 * S)
    assert [s.fidelity("image") for s in frames] == LADDER
    assert [dict(s.tiers) for s in frames] == [{"image": "latent"}] * 3 + [
        {"image": "lossy"}] * 3 + [{}] * 2
    assert frames[0].reconstructed == {"image"} and not frames[3].reconstructed
    assert all(s.fidelity("seq") == "raw" for s in frames)  # other fields stay as recorded
    np.testing.assert_array_equal(frames[-1]["image"], _frame(7))  # raw is exact
    assert not np.array_equal(frames[3]["image"], _frame(3))  # lossy is not
    with open_ltm(ltm) as reader:
        _compare(reader, remote)  # the file read beside the server
    _compare(server.memory, remote)  # the served Memory in-process
    # A snapshot still in the server's working memory is as recorded, and said so.
    remote.commit(CAM, 8 * S, {"image": _frame(8), "seq": 8})
    newest = remote.latest(CAM)
    assert newest.source == "wm" and newest.tiers == {} and newest.fidelity("image") == "raw"
    _compare(server.memory, remote)  # iter_backward: WM first, then the tiered LTM


def test_remote_entity_info_is_the_readers(ltm, served):
    server, remote = served
    with open_ltm(ltm) as reader:
        for e in (CAM, POSE):
            local = reader.info(e)
            got = remote.info(e)
            assert isinstance(got, EntityInfo) and got == local
            # the same order too, so `robolethe info --json` of either prints the same
            assert json.dumps(got.to_json()) == json.dumps(local.to_json())
        cam = remote.info(CAM)
    assert cam.field_tiers["image"] == {"raw": 2, "lossy": 3, "latent": 3}
    assert cam.lossy_fields == ["image"] and cam.codecs["image"]["jpeg"] == 3
    assert cam.bytes_per_tier["lossy"] > 0 and cam.bytes_per_tier["latent"] > 0
    assert cam.schema["image"] == FieldSpec("array", "|u1", (48, 64, 3))
    assert (cam.first_ns, cam.last_ns, cam.stored) == (0, 7 * S, 8)
    about = remote.info()
    assert about["name"] == "Vision" and about["file_bytes"] == server.memory.store.file_size()
    with pytest.raises(UnknownEntityError):
        remote.info("Vision/ImageRGB/cam/nothing")
    with pytest.raises(InvalidIDError):
        remote.info("Vision/ImageRGB/cam/rgb@not-a-time")
    # An entity only in working memory is not in the LTM yet, as for the reader.
    remote.commit("Vision/ImageRGB/other/rgb", 1, {"image": _frame(1)})
    with pytest.raises(UnknownEntityError):
        remote.info("Vision/ImageRGB/other/rgb")


def test_entity_info_without_snapshots_round_trips():
    empty = EntityInfo(MemoryID.parse(CAM), {"image": FieldSpec("array", "|u1", (8, 8))},
                       offered=5, kept_online=2, forgotten_offline=2, stored=0,
                       stored_nbytes=0, offered_nbytes=320, first_ns=None, last_ns=None,
                       bytes_per_tier={"raw": 0, "lossy": 0, "latent": 0})
    assert wire.get_entity_info(wire.entity_info_reply(empty)) == empty
    at_zero = EntityInfo(empty.id, {}, 1, 1, 0, 1, 10, 10, 0, 0)
    assert wire.get_entity_info(wire.entity_info_reply(at_zero)).first_ns == 0  # not None


# --- older peers ---------------------------------------------------------------------------

#: The protocol before tiers travelled: what an older client or server knows.
_OLD_SCHEMA = {
    name: [f for f in fields if (name, f[0]) not in {("Snapshot", "tiers"),
                                                     ("InfoReply", "file_bytes")}]
    for name, fields in wire.SCHEMA.items()
    if name not in ("FieldTier", "FieldSpec", "Count", "FieldCounts", "EntityInfoReply")}
_OLD_METHODS = {m: v for m, v in wire.METHODS.items() if m != "EntityInfo"}
_OLD = wire.message_classes(wire.file_descriptor(_OLD_SCHEMA, _OLD_METHODS))


def test_an_old_client_reads_a_new_reply_and_sees_latent_fields_only(served):
    server, _ = served
    snaps = server.memory.range(CAM, 0, 7 * S)
    old = _OLD["SnapshotsReply"].FromString(wire.snapshots_reply(snaps))
    assert "tiers" not in old.DESCRIPTOR.fields_by_name["snapshots"].message_type.fields_by_name
    # It reads every snapshot and its data; the latent ones are marked as before, and the
    # lossy ones look raw to it (it has no word for them).
    assert [list(m.reconstructed) for m in old.snapshots] == [["image"]] * 3 + [[]] * 5
    assert [m.time_ns for m in old.snapshots] == [i * S for i in range(8)]
    assert len(old.blobs) == 8 and all(m.has_data for m in old.snapshots)


def test_a_new_client_reads_an_old_servers_reply():
    old = _OLD["SnapshotsReply"]()
    for i, rebuilt in enumerate((["image"], [])):
        msg = old.snapshots.add(entity=CAM, time_ns=i, has_data=False, source="ltm")
        msg.reconstructed.extend(rebuilt)
    snaps = wire.get_snapshots(old.SerializeToString())
    assert [dict(s.tiers) for s in snaps] == [{"image": "latent"}, {}]
    assert [s.fidelity("image") for s in snaps] == ["latent", "raw"]


def test_a_new_client_of_an_old_server(served, tmp_path):
    """An old server: no EntityInfo method, no file_bytes. The client says so clearly."""
    server, _ = served
    service = MemoryService("Vision", server.memory, SubscriptionHub())

    def old_info(request: bytes, context: grpc.ServicerContext) -> bytes:
        return _OLD["InfoReply"](name="Vision", policy="none", ltm="x.ltm", version="0.9",
                                 pid=1).SerializeToString()

    handlers = {"Info": grpc.unary_unary_rpc_method_handler(old_info),
                "Latest": grpc.unary_unary_rpc_method_handler(service.latest)}
    old_server = grpc.server(futures.ThreadPoolExecutor(2),
                             interceptors=[TokenInterceptor(TOKEN)])
    old_server.add_generic_rpc_handlers(
        (grpc.method_handlers_generic_handler(f"{wire.PACKAGE}.{wire.SERVICE}", handlers),))
    port = old_server.add_insecure_port("127.0.0.1:0")
    old_server.start()
    try:
        with connect("Vision", address=f"127.0.0.1:{port}", token=TOKEN) as client:
            assert client.info()["file_bytes"] is None
            with pytest.raises(RemoteError, match="older robolethe than this client"):
                client.info(CAM)
            latest = client.latest(CAM)  # the calls it has still answer
            assert latest is not None and latest.time_ns == 7 * S
    finally:
        old_server.stop(0)


@pytest.mark.parametrize(("tiers", "rebuilt", "error"), [
    ([("image", "lossy"), ("image", "latent")], [], "two tiers"),
    ([("image", "lossy")], ["image"], "reconstructed but its tier is 'lossy'"),
    ([("image", "")], [], "empty tier"),
])
def test_malformed_tiers_are_refused(tiers, rebuilt, error):
    reply = wire.MESSAGES["SnapshotsReply"]()
    msg: Any = reply.snapshots.add(entity=CAM, time_ns=1, source="ltm")
    msg.reconstructed.extend(rebuilt)
    for name, tier in tiers:
        msg.tiers.add(field=name, tier=tier)
    with pytest.raises(SnapshotError, match=error):
        wire.get_snapshots(reply.SerializeToString())


def test_tiers_this_release_does_not_know_pass_through():
    reply = wire.MESSAGES["SnapshotsReply"]()
    msg: Any = reply.snapshots.add(entity=CAM, time_ns=1, source="ltm")
    msg.tiers.add(field="image", tier="thumbnail")
    msg.tiers.add(field="depth", tier="raw")
    (snap,) = wire.get_snapshots(reply.SerializeToString())
    assert snap.tiers == {"image": "thumbnail"} and snap.fidelity("depth") == "raw"
