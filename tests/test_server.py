"""Memory servers on loopback: same answers as in-process, errors, auth, producers, restarts."""

from __future__ import annotations

import json
import multiprocessing
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import grpc
import numpy as np
import pytest
from click.testing import CliRunner

from robolethe import (
    InvalidIDError,
    Memory,
    MemoryID,
    OutOfOrderError,
    SnapshotError,
    UnknownEntityError,
    open_ltm,
)
from robolethe.server import (
    AuthenticationError,
    MemoryServer,
    Registry,
    RegistryError,
    ServerError,
    ServerUnavailableError,
    SubscriptionOverflowError,
    UnknownMemoryError,
    connect,
    wire,
)
from robolethe.server.cli import names_cmd
from robolethe.server.errors import ERROR_KEY
from robolethe.server.registry import Entry
from robolethe.server.service import SubscriptionHub

TOKEN = "test-token-0123456789abcdef"
IMG = "Vision/ImageRGB/head/rgb"
JOINTS = "RobotState/Proprioception/robot/joints"
MS = 1_000_000


@pytest.fixture()
def registry(tmp_path: Path) -> Path:
    return tmp_path / "registry"


def _serve(tmp_path: Path, registry: Path, name: str = "Vision", **memory_kw) -> MemoryServer:
    memory = Memory(tmp_path / f"{name}.ltm", **{"policy": "none", **memory_kw})
    server = MemoryServer(name, memory, TOKEN, registry=registry)
    server.start()
    return server


@pytest.fixture()
def served(tmp_path, registry):
    """An in-process server (policy none) and a client of it."""
    server = _serve(tmp_path, registry, capacity=5)
    client = connect("Vision", registry=registry, token=TOKEN)
    yield server, client
    client.close()
    server.stop(grace=0)


def _image(i: int) -> np.ndarray:
    rng = np.random.default_rng(i // 3)  # runs of similar frames, so similarity forgets some
    return np.clip(rng.integers(0, 256, (48, 64, 3)) + (i % 3), 0, 255).astype(np.uint8)


def _stream(mem) -> None:
    for i in range(40):
        mem.commit(IMG, i * 40 * MS, {"image": _image(i), "seq": i, "exposure": 0.5 * i,
                                      "ok": i % 2 == 0, "label": f"frame{i}"})
        mem.commit(JOINTS, i * 10 * MS + 1, {"q": np.arange(7, dtype=np.float64) * i,
                                             "mode": "walk"})


def _same(a, b) -> None:
    if a is None or b is None:
        assert a is None and b is None
        return
    assert (a.id, a.time_ns, a.reconstructed, a.source) == (b.id, b.time_ns, b.reconstructed,
                                                             b.source)
    assert dict(a.tiers) == dict(b.tiers)  # tiered memories: tests/test_server_tiers.py
    if a.fields is None or b.fields is None:
        assert a.fields is None and b.fields is None
        return
    assert a.fields.keys() == b.fields.keys()
    for name, value in a.fields.items():
        other = b.fields[name]
        if isinstance(value, np.ndarray):
            assert other.dtype == value.dtype and other.shape == value.shape
            assert np.array_equal(other, value)
        else:
            assert type(other) is type(value) and other == value


def _compare(local, remote) -> None:
    assert remote.entities() == local.entities()
    for e in (IMG, JOINTS):
        for with_data in (True, False):
            _same(local.latest(e, with_data), remote.latest(e, with_data))
            for t in (0, 1, 5 * MS, 79 * MS, 80 * MS, 81 * MS, 395 * MS, 10**12, 2**63 - 1):
                _same(local.at_or_before(e, t, with_data), remote.at_or_before(e, t, with_data))
                _same(local.at_or_after(e, t, with_data), remote.at_or_after(e, t, with_data))
                _same(local.nearest(e, t, with_data), remote.nearest(e, t, with_data))
            _same(local.nearest(e, 20.4 * MS, with_data), remote.nearest(e, 20.4 * MS, with_data))
            for start, end in ((0, 2**63 - 1), (100 * MS, 900 * MS), (5, 4), (-(2**63), 2**63 - 1)):
                got, want = remote.range(e, start, end, with_data), local.range(e, start, end,
                                                                                with_data)
                assert len(got) == len(want)
                for g, w in zip(got, want, strict=True):
                    _same(w, g)
            got, want = list(remote.iter_backward(e, with_data)), list(local.iter_backward(
                e, with_data))
            assert len(got) == len(want) > 0
            for g, w in zip(got, want, strict=True):
                _same(w, g)


def test_remote_answers_as_in_process(tmp_path, registry):
    """The same commits through a forgetting policy give the same answers, in WM and LTM."""
    kw = {"policy": "table1-6", "capacity": 4, "background": False}
    server = _serve(tmp_path, registry, **kw)
    try:
        with Memory(tmp_path / "local.ltm", **kw) as local, \
                connect("Vision", registry=registry, token=TOKEN) as remote:
            _stream(local)
            _stream(remote)
            _compare(local, remote)  # partly in WM
            local.flush()
            remote.flush()
            _compare(local, remote)
            assert local.store.count(IMG) < 40  # the policy did forget
            snap = remote.latest(IMG)
            assert not snap["image"].flags.writeable  # a view of the received bytes
            remote.commit(IMG, 10**12, {"image": _image(0), "seq": 0, "exposure": 0.0,
                                        "ok": True, "label": ""})
            held = server.memory.latest(IMG)
            assert held.source == "wm" and not held["image"].flags.owndata  # no copy on commit
            assert not held["image"].flags.writeable
    finally:
        server.stop(grace=0)


def test_same_error_classes_as_local_and_nothing_changes(tmp_path, served):
    _, remote = served
    local = Memory(tmp_path / "local.ltm", capacity=5)
    img = np.zeros((16, 16, 3), np.uint8)
    for mem in (local, remote):
        mem.commit(IMG, 10, {"image": img, "n": 1})
    cases = [
        (lambda m: m.commit("Vision//x", 20, {"n": 1}), InvalidIDError),
        (lambda m: m.commit("Vision/ImageRGB", 20, {"n": 1}), InvalidIDError),
        (lambda m: m.commit(IMG, 5, {"image": img, "n": 1}), OutOfOrderError),
        (lambda m: m.commit(IMG, 20, {"image": img[:8], "n": 1}), SnapshotError),
        (lambda m: m.commit(IMG, 20, {"image": img.astype(np.float32), "n": 1}), SnapshotError),
        (lambda m: m.commit(IMG, 20, {"image": img, "n": 1, "extra": 2}), SnapshotError),
        (lambda m: m.commit(IMG, 20, {"image": img}), SnapshotError),
        (lambda m: m.commit(IMG, 20, {"image": img, "n": "one"}), SnapshotError),
        (lambda m: m.commit(JOINTS, 20, {"q": object()}), SnapshotError),
        (lambda m: m.commit(JOINTS, 20, {}), SnapshotError),
        (lambda m: m.commit(JOINTS, 20, {"bad name": 1}), SnapshotError),
        (lambda m: m.commit(JOINTS, 20, {"q": np.zeros(0)}), SnapshotError),
        (lambda m: m.commit(JOINTS, 2.5, {"q": 1}), SnapshotError),
        (lambda m: m.commit(JOINTS, -1, {"q": 1}), SnapshotError),
        (lambda m: m.commit(JOINTS, 2**64, {"q": 1}), SnapshotError),
        (lambda m: m.commit(JOINTS, 1, {"q": 2**70}), SnapshotError),
        (lambda m: m.latest(JOINTS), UnknownEntityError),
        (lambda m: m.range(JOINTS, 0, 10), UnknownEntityError),
        (lambda m: next(m.iter_backward(JOINTS)), UnknownEntityError),
        (lambda m: m.at_or_before("not an id!", 0), InvalidIDError),
    ]
    for call, expected in cases:
        for mem in (local, remote):
            with pytest.raises(expected):
                call(mem)
    assert remote.entities() == local.entities() == [MemoryID.parse(IMG)]
    assert [s.time_ns for s in remote.iter_backward(IMG)] == [10]
    local.close()


def test_authentication_refused_and_nothing_changes(served, registry):
    server, client = served
    with pytest.raises(AuthenticationError, match="no token"):
        connect("Vision", registry=registry, token=None)
    with pytest.raises(AuthenticationError, match="wrong token"):
        connect("Vision", registry=registry, token=TOKEN + "x")
    # Bypass the client: a raw commit without the token is refused before the memory.
    request = wire.MESSAGES["CommitRequest"](entity=JOINTS, time_ns=1)
    wire.put_fields(request.fields, {"q": 1.0}, [])
    with grpc.insecure_channel(server.address) as channel:
        commit = channel.unary_unary(wire.method_path("Commit"))
        for metadata in ((), (("authorization", "Bearer nope"),), (("authorization", TOKEN),)):
            with pytest.raises(grpc.RpcError) as info:
                commit(wire.encode(request), metadata=metadata, timeout=5)
            assert info.value.code() == grpc.StatusCode.UNAUTHENTICATED
        subscribe = channel.unary_stream(wire.method_path("Subscribe"))
        with pytest.raises(grpc.RpcError) as info:
            next(subscribe(wire.MESSAGES["EntityRequest"](entity=JOINTS).SerializeToString()))
        assert info.value.code() == grpc.StatusCode.UNAUTHENTICATED
    assert client.entities() == []
    assert server.memory.entities() == []


def test_a_browser_s_request_gets_no_http_answer(served):
    """What a web page can send to the server's port (HTTP/1.1, as a DNS rebinding page
    would: its own name in Host) is answered only with HTTP/2 framing the browser cannot read,
    and reaches no handler; gRPC itself needs the token, which such a page does not have."""
    import socket

    server, client = served
    client.commit(JOINTS, 1, {"q": 1.0})
    port = int(server.address.rsplit(":", 1)[1])
    requests = [b"GET / HTTP/1.1\r\nHost: evil.example.com\r\n\r\n",
                (f"POST {wire.method_path('Latest')} HTTP/1.1\r\nHost: evil.example.com\r\n"
                 "Content-Type: application/grpc-web+proto\r\nContent-Length: 0\r\n\r\n"
                 ).encode()]
    for request in requests:
        with socket.create_connection(("127.0.0.1", port), timeout=30) as sock:
            sock.sendall(request)
            answer = b""
            while chunk := sock.recv(65536):
                answer += chunk
        assert not answer.startswith(b"HTTP/"), answer[:100]
        assert JOINTS.encode() not in answer
    latest = client.latest(JOINTS)
    assert latest is not None and latest.time_ns == 1


def test_malformed_requests_are_refused_clearly(served):
    server, client = served
    metadata = (("authorization", f"Bearer {TOKEN}"),)
    good = wire.MESSAGES["CommitRequest"](entity=IMG, time_ns=1)
    wire.put_fields(good.fields, {"image": np.zeros((8, 8), np.uint8)}, [])
    wrong_shape = wire.encode(good, [np.zeros(10, np.uint8)])  # 64 bytes promised, 10 sent
    bad_dtype = wire.MESSAGES["CommitRequest"](entity=IMG, time_ns=1)
    bad_dtype.fields.add(name="x").value.array.dtype = "O"
    with grpc.insecure_channel(server.address) as channel:
        commit = channel.unary_unary(wire.method_path("Commit"))
        for request in (b"\xff\xff\xff", wrong_shape, wire.encode(good),
                        bad_dtype.SerializeToString()):
            with pytest.raises(grpc.RpcError) as info:
                commit(request, metadata=metadata, timeout=5)
            assert info.value.code() == grpc.StatusCode.INVALID_ARGUMENT
            assert dict(info.value.trailing_metadata())[ERROR_KEY] == "SnapshotError"
    assert client.entities() == []


def test_subscription_streams_commits_in_order(served):
    server, client = served
    with client.subscribe(IMG) as sub, client.subscribe(IMG, with_data=False) as times:
        for i in range(12):
            client.commit(IMG, i, {"image": np.full((16, 16), i, np.uint8)})
        got = [next(sub) for _ in range(12)]
        assert [s.time_ns for s in got] == list(range(12))
        assert all(np.all(s["image"] == s.time_ns) and s.source == "wm" for s in got)
        assert [next(times).time_ns for _ in range(12)] == list(range(12))
    # A reader that does not read: once gRPC's flow-control window is full (a few MB), the
    # server's queue for it grows, and past the limit the subscription is ended.
    server.hub.limit = 3
    big = "Vision/ImageRGB/head/rgb_vga"
    lagging = client.subscribe(big)
    frame = np.zeros((480, 640, 3), np.uint8)
    for i in range(12, 40):
        client.commit(big, i, {"image": frame})
    with pytest.raises(SubscriptionOverflowError, match="fell 3 snapshots behind"):
        for snap in lagging:
            assert snap.time_ns < 40
    live = client.subscribe(JOINTS)
    server.stop(grace=0)
    with pytest.raises(ServerUnavailableError):
        next(live)


def test_hub_cuts_off_a_lagging_subscriber_only():
    hub = SubscriptionHub(limit=2)
    eid = MemoryID.parse(JOINTS)
    slow, other = hub.subscribe(eid, True), hub.subscribe(MemoryID.parse(IMG), True)
    for t in range(4):
        hub.publish(eid, t, {"q": 1.0})
    items = [slow.queue.get_nowait() for _ in range(slow.queue.qsize())]
    assert len(items) == 3 and slow.overflowed and not isinstance(items[-1], bytes)
    assert other.queue.qsize() == 0


def test_server_binds_loopback_and_needs_a_token(tmp_path):
    memory = Memory(tmp_path / "m.ltm")
    try:
        with pytest.raises(ServerError, match="allow-remote"):
            MemoryServer("Vision", memory, TOKEN, host="0.0.0.0")
        with pytest.raises(AuthenticationError):
            MemoryServer("Vision", memory, None)
        with pytest.raises(AuthenticationError):
            MemoryServer("Vision", memory, "short")
        with pytest.raises(ServerError):
            MemoryServer("Vision/ImageRGB", memory, TOKEN)
    finally:
        memory.close()


def test_registry_names_dead_servers_and_duplicates(tmp_path, registry, served):
    server, _ = served
    reg = Registry(registry)
    assert [e.name for e in reg.entries()] == ["Vision"]
    assert reg.resolve("Vision").address == server.address
    other = MemoryServer("Vision", Memory(tmp_path / "other.ltm"), TOKEN, registry=registry)
    with pytest.raises(RegistryError, match="already served"):
        other.start()
    other.memory.close()
    with pytest.raises(UnknownMemoryError, match="registered: Vision"):
        connect("RobotState", registry=registry, token=TOKEN)
    here = Entry.for_this_process("RobotState", "127.0.0.1:1", "/nowhere.ltm", "none")
    dead = Entry(**{**here.__dict__, "pid": here.pid, "started": here.started - 1000.0})
    (registry / "RobotState.json").write_text(json.dumps(dead.__dict__))
    with pytest.raises(UnknownMemoryError, match="has died"):
        reg.resolve("RobotState")
    result = CliRunner().invoke(names_cmd, ["--registry", str(registry)])
    assert result.exit_code == 0 and "Vision" in result.output and "RobotState" not in result.output
    assert not (registry / "RobotState.json").exists()  # the dead entry was pruned
    server.stop(grace=0)
    assert reg.entries() == []  # unregistered on a graceful stop


def test_proto_file_is_the_runtime_schema():
    proto = Path(wire.__file__).with_name("memory.proto").read_text()
    assert proto == wire.render_proto()


# --- many producers in other processes ----------------------------------------------------


def _produce(kind: str, registry: str, count: int, rate_hz: float) -> None:
    """A producer process: ``count`` snapshots at ``rate_hz`` into Vision or RobotState."""
    name = "Vision" if kind == "image" else "RobotState"
    mem = connect(name, registry=registry, token=TOKEN, wait=30)
    start = time.monotonic()
    for i in range(count):
        if kind == "image":
            mem.commit(IMG, (i + 1) * 33 * MS, {"image": np.full((240, 320, 3), i % 256,
                                                                 np.uint8), "seq": i})
        else:
            mem.commit(JOINTS, (i + 1) * 10 * MS, {"q": np.full(7, float(i)), "seq": i})
        delay = start + (i + 1) / rate_hz - time.monotonic()
        if delay > 0:
            time.sleep(delay)
    mem.close()


def test_concurrent_producers_and_queries_lose_nothing(tmp_path, registry):
    vision = _serve(tmp_path, registry, "Vision", capacity=10)
    state = _serve(tmp_path, registry, "RobotState", capacity=10)
    n_img, n_joint = 60, 200  # two seconds at 30 Hz and 100 Hz
    ctx = multiprocessing.get_context("spawn")  # no fork: gRPC threads do not survive it
    producers = [ctx.Process(target=_produce, args=("image", str(registry), n_img, 30.0)),
                 ctx.Process(target=_produce, args=("joint", str(registry), n_joint, 100.0))]
    try:
        for p in producers:
            p.start()
        seen: list[int] = []
        errors: list[BaseException] = []

        def query() -> None:
            try:
                with connect("Vision", registry=registry, token=TOKEN) as v, \
                        connect("RobotState", registry=registry, token=TOKEN) as r:
                    while any(p.is_alive() for p in producers):
                        for mem, e in ((v, IMG), (r, JOINTS)):
                            if e in map(str, mem.entities()):
                                snap = mem.latest(e)
                                assert snap is not None and snap["seq"] == snap.time_ns // (
                                    33 * MS if mem is v else 10 * MS) - 1
                                seen.append(len(mem.range(e, 0, 2**63 - 1, with_data=False)))
                        time.sleep(0.02)
            except BaseException as err:  # noqa: BLE001 - reported below
                errors.append(err)

        queriers = [threading.Thread(target=query) for _ in range(2)]
        for q in queriers:
            q.start()
        for p in producers:
            p.join(60)
            assert p.exitcode == 0
        for q in queriers:
            q.join(30)
        assert not errors, errors
        assert seen  # the queries really ran alongside the producers
        with connect("Vision", registry=registry, token=TOKEN) as v, \
                connect("RobotState", registry=registry, token=TOKEN) as r:
            v.flush()
            r.flush()
            images = v.range(IMG, 0, 2**63 - 1)
            joints = r.range(JOINTS, 0, 2**63 - 1, with_data=False)
        assert [s.time_ns for s in images] == [(i + 1) * 33 * MS for i in range(n_img)]
        assert all(np.all(s["image"] == s["seq"] % 256) for s in images)
        assert [s.time_ns for s in joints] == [(i + 1) * 10 * MS for i in range(n_joint)]
        assert vision.memory.store.count(IMG) == n_img
        assert state.memory.store.count(JOINTS) == n_joint
    finally:
        for p in producers:
            if p.is_alive():
                p.kill()
        vision.stop(grace=0)
        state.stop(grace=0)


# --- a server process: kill, restart, graceful stop ---------------------------------------


def _start_process(ltm: Path, registry: Path, token_file: Path) -> subprocess.Popen:
    env = {k: v for k, v in os.environ.items() if k != "ROBOLETHE_TOKEN"}
    return subprocess.Popen(
        [sys.executable, "-m", "robolethe.server", "serve", "--memory", "Vision", "--ltm",
         str(ltm), "--registry", str(registry), "--token-file", str(token_file),
         "--capacity", "50", "--grace", "1"],
        env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)


def test_kill_restart_and_graceful_stop(tmp_path, registry):
    ltm, token_file = tmp_path / "vision.ltm", tmp_path / "token"
    token_file.write_text(TOKEN + "\n")
    token_file.chmod(0o600)
    proc = _start_process(ltm, registry, token_file)
    try:
        client = connect("Vision", registry=registry, token_file=token_file, wait=30)
        for i in range(20):
            client.commit(JOINTS, i, {"q": np.full(3, float(i))})
        client.flush()  # on disk: survives kill -9
        proc.kill()
        proc.wait(10)
        with pytest.raises(ServerUnavailableError):
            client.latest(JOINTS)
        with pytest.raises(ServerUnavailableError):
            client.commit(JOINTS, 20, {"q": np.zeros(3)})
        assert Registry(registry).entries() == []  # the dead server's entry is recognised

        proc = _start_process(ltm, registry, token_file)
        Registry(registry).resolve("Vision", wait=30)  # the new server is up (new port)
        # No reconnect() needed: the next call looks the name up again.
        assert [s.time_ns for s in client.range(JOINTS, 0, 100)] == list(range(20))
        with pytest.raises(OutOfOrderError):
            client.commit(JOINTS, 5, {"q": np.zeros(3)})  # the LTM continues
        for i in range(20, 30):  # these stay in WM (capacity 50) until the graceful stop
            client.commit(JOINTS, i, {"q": np.full(3, float(i))})
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(30) == 0, proc.stderr.read().decode() if proc.stderr else ""
        assert Registry(registry).entries() == []
        with pytest.raises(ServerUnavailableError):
            client.latest(JOINTS)
        client.close()
        with open_ltm(ltm) as store:
            assert store.count(JOINTS) == 30
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)


def test_an_id_with_non_ascii_digits_is_invalid_argument(served):
    server, _ = served
    metadata = (("authorization", f"Bearer {TOKEN}"),)
    with grpc.insecure_channel(server.address) as channel:
        latest = channel.unary_unary(wire.method_path("Latest"))
        commit = channel.unary_unary(wire.method_path("Commit"))
        bad_find = wire.MESSAGES["FindRequest"](entity=f"{JOINTS}@١٢٣", time_ns=0)
        bad_commit = wire.MESSAGES["CommitRequest"](entity=f"{JOINTS}@١٢٣", time_ns=1)
        wire.put_fields(bad_commit.fields, {"q": np.zeros(3)}, [])
        for call, request in ((latest, bad_find.SerializeToString()),
                              (commit, wire.encode(bad_commit))):
            with pytest.raises(grpc.RpcError) as info:
                call(request, metadata=metadata, timeout=5)
            assert info.value.code() == grpc.StatusCode.INVALID_ARGUMENT
