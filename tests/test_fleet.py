"""The fleet store on a real S3-compatible server (moto on 127.0.0.1) and sleep on a real
local Ray instance: publish, retries, forgetting that really removes bytes, fleet queries
against the LTMs they came from, and Ray results identical to local ones."""

from __future__ import annotations

import json
import logging
import shutil
import tempfile
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("lance", reason="the fleet extra is not installed (pip install "
                                     "'robolethe[fleet]')")
pytest.importorskip("ray", reason="the fleet extra is not installed")
moto_server = pytest.importorskip("moto.server", reason="the fleet extra is not installed")
boto3 = pytest.importorskip("boto3", reason="the fleet extra is not installed")

from click.testing import CliRunner  # noqa: E402

from robolethe import Memory, MemoryID, open_ltm  # noqa: E402
from robolethe.cli import cli  # noqa: E402
from robolethe.fleet.compute import check_address, sleep_many  # noqa: E402
from robolethe.fleet.errors import FleetError  # noqa: E402
from robolethe.fleet.publish import publish  # noqa: E402
from robolethe.fleet.query import FleetTimeline, last_seen, parse_snapshot_ref, similar  # noqa: E402
from robolethe.fleet.store import FleetStore  # noqa: E402
from robolethe.testing.synthetic import IMAGE_ID, JOINTS_ID, StreamConfig, generate  # noqa: E402

# Ray starts its processes with fork + exec after lance is imported; lance warns at the fork.
pytestmark = pytest.mark.filterwarnings("ignore:lance is not fork-safe")

POSE = "RobotState/Localization/robot/global_pose"
BUCKET = "fleet"
KEYS = {"AWS_ACCESS_KEY_ID": "testing", "AWS_SECRET_ACCESS_KEY": "testing",
        "AWS_REGION": "us-east-1"}
CREDS = {"aws_access_key_id": "testing", "aws_secret_access_key": "testing"}
DECAY_ENCODE = '''name = "fleet-test"
[[rule]]
match = "Vision"
[rule.offline.decay]
a_min = 2.0
[rule.offline.encoding]
encoder = "wae"
[[rule]]
match = "RobotState"
[rule.offline.decay]
a_min = 2.0
'''


# --- engines and memories, started once for the module -----------------------------------


@pytest.fixture(scope="module")
def s3():
    logging.getLogger("werkzeug").setLevel(logging.ERROR)
    server = moto_server.ThreadedMotoServer(ip_address="127.0.0.1", port=0, verbose=False)
    server.start()
    host, port = server.get_host_and_port()
    endpoint = f"http://{host}:{port}"
    client = boto3.client("s3", endpoint_url=endpoint, region_name="us-east-1",
                          aws_access_key_id="testing", aws_secret_access_key="testing")
    client.create_bucket(Bucket=BUCKET)
    yield endpoint, client
    server.stop()


@pytest.fixture(scope="module")
def ray_local():
    import ray

    folder = tempfile.mkdtemp(prefix="rl-ray-", dir="/tmp")  # unix sockets: a short path
    ray.init(num_cpus=2, _temp_dir=folder, include_dashboard=False, configure_logging=False,
             object_store_memory=100 * 1024**2, log_to_driver=False)
    yield
    ray.shutdown()
    shutil.rmtree(folder, ignore_errors=True)


def _record(path: Path, seed: int, seconds: float = 5.0) -> Path:
    with Memory(path, policy="none") as mem:
        for eid, t, fields in generate(StreamConfig(duration_s=seconds, width=64, height=48,
                                                    joints_hz=20.0, seed=seed)):
            mem.commit(eid, t, fields)
        for i in range(int(seconds * 4)):
            mem.commit(POSE, i * 250_000_000, {"pose": np.array([seed, i * 0.1, 0.0])})
    return path


@pytest.fixture(scope="module")
def memories(tmp_path_factory):
    folder = tmp_path_factory.mktemp("robots")
    return [_record(folder / f"r{i}.ltm", seed=i) for i in range(3)]


@pytest.fixture(scope="module")
def encoder_file(tmp_path_factory, tiny_encoder):
    path = tmp_path_factory.mktemp("enc") / "tiny.model"
    path.write_bytes(tiny_encoder.to_bytes())  # untrained, 16 px, 8-d
    return path


def _store(endpoint: str, prefix: str, create: bool = True) -> FleetStore:
    return FleetStore(f"s3://{BUCKET}/{prefix}", endpoint=endpoint, storage_options=CREDS,
                      create=create)


def _objects(client, prefix: str) -> list[bytes]:
    out = []
    for page in client.get_paginator("list_objects_v2").paginate(Bucket=BUCKET, Prefix=prefix):
        for obj in page.get("Contents", []):
            out.append(client.get_object(Bucket=BUCKET, Key=obj["Key"])["Body"].read())
    return out


def _stored(ltm: Path) -> dict[str, list[int]]:
    with open_ltm(ltm) as m:
        return {str(e): m.times(e).tolist() for e in m.entities()}


def _published(store: FleetStore, robot: str) -> dict[str, list[int]]:
    table = store.scan("snapshots", ["entity", "t", "key"], f"robot = '{robot}'")
    keys = table.column("key").to_pylist()
    assert len(keys) == len(set(keys)), "a key is in the store twice"
    out: dict[str, list[int]] = {}
    for e, t in zip(table.column("entity").to_pylist(), table.column("t").to_pylist(),
                    strict=True):
        out.setdefault(e, []).append(t)
    return {e: sorted(ts) for e, ts in out.items()}


def _first_png(ltm: Path) -> bytes:
    with open_ltm(ltm) as m:
        first = int(m.times(IMAGE_ID)[0])
        (t, blob, c), = m._conn().execute(
            "SELECT s.t, b.data, b.codec FROM snapshots s JOIN blobs b ON b.snapshot = s.id "
            "WHERE s.t = ? AND b.field = 'image'", (first,)).fetchall()
    assert c == "png"
    return bytes(blob)


# --- publish ------------------------------------------------------------------------------


def test_publish_sends_what_the_ltm_keeps_once(s3, memories):
    endpoint, _ = s3
    store = _store(endpoint, "once")
    first = publish(memories[0], store, "r0")
    assert first.uploaded == sum(len(v) for v in _stored(memories[0]).values())
    assert first.uploaded_bytes > 0 and first.deleted == 0
    assert _published(store, "r0") == _stored(memories[0])
    again = publish(memories[0], store, "r0")
    assert (again.uploaded, again.updated, again.deleted) == (0, 0, 0)
    assert again.unchanged == first.uploaded
    assert _published(store, "r0") == _stored(memories[0])
    robots = {r["key"]: r for r in store.iter_rows("robots", ["key", "snapshots"])}
    assert robots["r0"]["snapshots"] == first.uploaded


def test_a_retry_after_a_crash_mid_publish_duplicates_nothing(s3, memories, monkeypatch):
    endpoint, _ = s3
    store = _store(endpoint, "crash")
    real = FleetStore.append
    calls = {"n": 0}

    def crashing(self, name, table, **kw):
        if name == "snapshots":
            calls["n"] += 1
            if calls["n"] == 3:
                raise FleetError("connection reset (simulated crash)")
        return real(self, name, table, **kw)

    monkeypatch.setattr(FleetStore, "append", crashing)
    with pytest.raises(FleetError, match="simulated crash"):
        publish(memories[1], store, "r1", batch_bytes=20_000)
    monkeypatch.setattr(FleetStore, "append", real)
    partial = sum(len(v) for v in _published(store, "r1").values())
    total = sum(len(v) for v in _stored(memories[1]).values())
    assert 0 < partial < total  # two commits landed before the crash
    retry = publish(memories[1], store, "r1", batch_bytes=20_000)
    assert retry.uploaded == total - partial and retry.unchanged == partial
    assert _published(store, "r1") == _stored(memories[1])


@pytest.mark.slow
def test_robots_publish_while_the_store_compacts(s3, memories):
    import threading

    endpoint, _ = s3
    failures: list[str] = []
    done = threading.Event()

    def robot(i: int) -> None:
        try:
            for k in range(2):
                publish(memories[i], _store(endpoint, "busy"), f"b{i}-{k}", batch_bytes=50_000,
                        compact=False)
        except Exception as err:  # noqa: BLE001 - the test reports any failure
            failures.append(f"robot {i}: {err}")

    def compactor() -> None:
        store = _store(endpoint, "busy")
        while not done.is_set():  # removes every old version while the robots commit
            try:
                store.compact()
            except Exception as err:  # noqa: BLE001
                failures.append(f"compact: {err}")
            done.wait(0.2)

    robots = [threading.Thread(target=robot, args=(i,)) for i in range(len(memories))]
    cleaner = threading.Thread(target=compactor)
    cleaner.start()
    for t in robots:
        t.start()
    for t in robots:
        t.join()
    done.set()
    cleaner.join()
    assert failures == []
    store = _store(endpoint, "busy", create=False)
    for i, ltm in enumerate(memories):
        for k in range(2):
            assert _published(store, f"b{i}-{k}") == _stored(ltm)


def test_a_robot_publishes_while_it_records(s3, tmp_path):
    endpoint, _ = s3
    store = _store(endpoint, "live")
    path = tmp_path / "live.ltm"
    stream = list(generate(StreamConfig(duration_s=4.0, width=64, height=48, joints_hz=20.0,
                                        seed=9)))
    with Memory(path, policy="none") as mem:  # the robot's writer stays open throughout
        for eid, t, fields in stream[:len(stream) // 2]:
            mem.commit(eid, t, fields)
        mem.flush()
        first = publish(path, store, "live")
        for eid, t, fields in stream[len(stream) // 2:]:
            mem.commit(eid, t, fields)
        mem.flush()
        second = publish(path, store, "live")
        assert _published(store, "live") == _stored(path)
    assert first.uploaded > 0 and second.uploaded > 0 and second.unchanged == first.uploaded


def test_rows_sent_twice_by_two_publishers_of_one_robot_are_repaired(s3, memories):
    endpoint, _ = s3
    store = _store(endpoint, "twice")
    publish(memories[0], store, "d0")
    # what two publishers of one robot, racing, could leave: the same rows appended twice
    ds = store.dataset("snapshots")
    store.append("snapshots", ds.to_table(filter=f"entity = '{JOINTS_ID}'", limit=30))
    table = store.scan("snapshots", ["key"])
    assert table.num_rows == len(set(table.column("key").to_pylist())) + 30
    again = publish(memories[0], store, "d0")
    assert again.uploaded == 30
    assert _published(store, "d0") == _stored(memories[0])  # every key once


def test_forgetting_propagates_and_its_bytes_leave_the_object_store(s3, memories, tmp_path,
                                                                     encoder_file):
    endpoint, client = s3
    ltm = Path(shutil.copy(memories[2], tmp_path / "r2.ltm"))
    store = _store(endpoint, "forget")
    publish(ltm, store, "r2")
    png = _first_png(ltm)
    probe = png[len(png) // 2:len(png) // 2 + 48]
    assert any(probe in body for body in _objects(client, "forget/")), \
        "the probe must be found before forgetting, or its absence proves nothing"

    from robolethe.offline.sleep import sleep

    policy = tmp_path / "p.toml"
    policy.write_text(DECAY_ENCODE)
    slept = sleep(ltm, policy, encoder=encoder_file, progress=False)
    assert sum(e.forgotten.get("decay", 0) for e in slept.entities) > 0
    report = publish(ltm, store, "r2")
    assert report.deleted == sum(e.before - e.after for e in slept.entities)
    assert report.updated > 0  # the kept images gained a latent: their rows were replaced
    assert report.latents_uploaded == len(_stored(ltm)[IMAGE_ID])
    assert report.compaction is not None and report.compaction.total_bytes_removed > 0
    assert _published(store, "r2") == _stored(ltm)
    assert not any(probe in body for body in _objects(client, "forget/"))
    stats = {s.name: s for s in store.stats()}
    assert stats["snapshots"].versions == 1 and stats["snapshots"].deletion_files == 0


def test_fleet_timeline_answers_as_the_ltm_does(s3, memories):
    endpoint, _ = s3
    store = _store(endpoint, "queries")
    for i, ltm in enumerate(memories):
        publish(ltm, store, f"r{i}")
    fleet = FleetTimeline(_store(endpoint, "queries", create=False), ["r1"])
    with open_ltm(memories[1]) as ltm:
        assert fleet.entities() == ltm.entities()
        for eid in (IMAGE_ID, JOINTS_ID, POSE):
            times = ltm.times(eid)
            mid = int(times[len(times) // 2]) + 1
            for name in ("latest",):
                assert getattr(fleet, name)(eid).time_ns == getattr(ltm, name)(eid).time_ns
            for name in ("at_or_before", "at_or_after", "nearest"):
                got, want = getattr(fleet, name)(eid, mid), getattr(ltm, name)(eid, mid)
                assert got.time_ns == want.time_ns and got.robot == "r1"
                for field, value in want.fields.items():
                    np.testing.assert_array_equal(got.fields[field], value)
            span = [s.time_ns for s in fleet.range(eid, int(times[3]), int(times[9]))]
            assert span == times[3:10].tolist()
            back = [s.time_ns for s in fleet.iter_backward(eid, with_data=False)]
            assert back == times[::-1].tolist()
    assert fleet.at_or_before(IMAGE_ID, 0).time_ns == 0  # the first frame is at 0
    assert fleet.at_or_after(IMAGE_ID, 10**18) is None


def test_last_seen_answers_per_robot_with_a_robot_filter(s3, memories):
    endpoint, _ = s3
    store = _store(endpoint, "queries", create=False)  # filled by the test above
    if store.dataset("snapshots") is None:
        for i, ltm in enumerate(memories):
            publish(ltm, _store(endpoint, "queries"), f"r{i}")
    newest = {}
    for i, ltm in enumerate(memories):
        with open_ltm(ltm) as m:
            newest[f"r{i}"] = m.latest(POSE).time_ns
    hits = last_seen(store, POSE)
    assert {h.robot: h.time_ns for h in hits} == newest
    cut = 2_000_000_000
    before = last_seen(store, POSE, before_ns=cut, robots=["r0", "r2"], with_data=True)
    assert [h.robot for h in before] == ["r0", "r2"]
    assert all(h.time_ns == cut for h in before)  # the pose runs at 4 Hz from 0
    assert before[0].fields["pose"][0] == 0.0 and before[1].fields["pose"][0] == 2.0
    assert last_seen(store, POSE, robots=["nobody"]) == []


def test_similar_finds_the_nearest_latents_across_robots_with_pose(s3, memories, tmp_path,
                                                                   encoder_file):
    from robolethe.encoders.wae import TrainedEncoder
    from robolethe.offline.sleep import sleep

    endpoint, _ = s3
    store = _store(endpoint, "knn")
    policy = tmp_path / "p.toml"
    policy.write_text(DECAY_ENCODE.replace("a_min = 2.0", "a_min = 0.5"))  # encode, keep all
    vectors = {}
    for i, src in enumerate(memories[:2]):
        ltm = Path(shutil.copy(src, tmp_path / f"k{i}.ltm"))
        sleep(ltm, policy, encoder=encoder_file, progress=False)
        publish(ltm, store, f"k{i}")
        with open_ltm(ltm) as m:
            times, vecs, _ = m.latents(IMAGE_ID)
            vectors[f"k{i}"] = (times, vecs)
    query_t = int(vectors["k0"][0][10])
    hits = similar(store, like=("k0", IMAGE_ID, query_t), k=5)
    assert len(hits) == 5
    assert ("k0", query_t) not in {(h.robot, h.time_ns) for h in hits}
    # the same answer by brute force over both robots' latents (cosine distance)
    q = vectors["k0"][1][10]
    cands = []
    for robot, (times, vecs) in vectors.items():
        d = 1 - vecs @ q / (np.linalg.norm(vecs, axis=1) * np.linalg.norm(q))
        cands += [(float(dist), robot, int(t)) for dist, t in zip(d, times, strict=True)
                  if (robot, int(t)) != ("k0", query_t)]
    cands.sort()
    assert [(h.robot, h.time_ns) for h in hits] == [(r, t) for _, r, t in cands[:5]]
    np.testing.assert_allclose([h.distance for h in hits], [d for d, _, _ in cands[:5]],
                               atol=1e-5)
    for h in hits:  # the pose is the robot's newest at or before the hit (4 Hz from 0)
        assert h.pose is not None and h.pose[0] == float(h.robot[1])
        assert h.pose[1] == pytest.approx((h.time_ns // 250_000_000) * 0.1)
    only = similar(store, like=("k0", IMAGE_ID, query_t), k=3, robots=["k1"])
    assert {h.robot for h in only} == {"k1"}
    enc = TrainedEncoder.load(encoder_file)
    with pytest.raises(FleetError, match="makes 8"):
        similar(store, vector=np.zeros(3, np.float32), encoder=enc.content_hash)


def test_an_image_kept_only_as_a_latent_is_reconstructed_from_the_fleet(s3, memories,
                                                                        tmp_path, encoder_file):
    from robolethe.offline.sleep import sleep

    endpoint, client = s3
    ltm = Path(shutil.copy(memories[0], tmp_path / "raw-off.ltm"))
    store = _store(endpoint, "tiers")
    publish(ltm, store, "t0")
    png = _first_png(ltm)
    probe = png[len(png) // 2:len(png) // 2 + 48]
    policy = tmp_path / "p.toml"
    policy.write_text('name = "latent-only"\n[[rule]]\nmatch = "Vision"\n[rule.offline]\n'
                      'keep_raw = false\n[rule.offline.encoding]\nencoder = "wae"\n')
    sleep(ltm, policy, encoder=encoder_file, progress=False)
    report = publish(ltm, store, "t0")
    assert report.updated == len(_stored(ltm)[IMAGE_ID]) and report.deleted == 0
    assert not any(probe in body for body in _objects(client, "tiers/"))
    snap = FleetTimeline(store, ["t0"]).latest(IMAGE_ID)
    with open_ltm(ltm) as m:
        want = m.latest(IMAGE_ID)
    assert snap.reconstructed == frozenset({"image"}) == want.reconstructed
    np.testing.assert_array_equal(snap.fields["image"], want.fields["image"])


def test_robots_publishing_their_first_time_at_once_lose_nothing(s3, memories):
    from concurrent.futures import ThreadPoolExecutor

    endpoint, _ = s3

    def go(i: int) -> int:
        store = _store(endpoint, "together")  # each robot its own client, as on a site
        return publish(memories[i], store, f"t{i}", batch_bytes=100_000).uploaded

    with ThreadPoolExecutor(len(memories)) as pool:
        sent = list(pool.map(go, range(len(memories))))
    store = _store(endpoint, "together", create=False)
    for i, ltm in enumerate(memories):
        assert _published(store, f"t{i}") == _stored(ltm)
        assert sent[i] == sum(len(v) for v in _stored(ltm).values())
    assert {r["key"] for r in store.iter_rows("robots", ["key"])} == {"t0", "t1", "t2"}


# --- Ray ----------------------------------------------------------------------------------


@pytest.mark.slow
def test_sleep_on_ray_gives_the_local_result(ray_local, memories, tmp_path, encoder_file):
    policy = tmp_path / "p.toml"
    policy.write_text(DECAY_ENCODE)
    local = [Path(shutil.copy(m, tmp_path / f"local-{m.name}")) for m in memories]
    remote = [Path(shutil.copy(m, tmp_path / f"ray-{m.name}")) for m in memories]
    here = sleep_many([str(p) for p in local], policy, encoder=str(encoder_file),
                      progress=False)
    there = sleep_many([str(p) for p in remote], policy, encoder=str(encoder_file),
                       progress=False, ray_address="local")
    for a, b, pa, pb in zip(here, there, local, remote, strict=True):
        assert [(str(e.id), e.before, e.after, e.forgotten, e.encoded) for e in a.entities] \
            == [(str(e.id), e.before, e.after, e.forgotten, e.encoded) for e in b.entities]
        assert _stored(pa) == _stored(pb)
        with open_ltm(pa) as ma, open_ltm(pb) as mb:
            assert list(ma.ledger()) == list(mb.ledger())
            np.testing.assert_array_equal(ma.latents(IMAGE_ID)[1], mb.latents(IMAGE_ID)[1])
    assert sum(e.forgotten.get("decay", 0) for r in there for e in r.entities) > 0


@pytest.mark.slow  # quick itself, but it starts the local Ray cluster (the slow Ray tests share it)
def test_a_failing_ray_task_raises_its_own_error(ray_local, memories, tmp_path):
    from robolethe.errors import StoreError

    junk = tmp_path / "junk.ltm"
    junk.write_bytes(b"not an sqlite file at all" * 10)
    with pytest.raises(StoreError):
        sleep_many([str(junk)], "table1-4", progress=False, ray_address="local")


def test_ray_addresses_are_checked_before_any_work():
    assert check_address("local") == "local"
    for bad in ("Vision", "", "http://x:1", "host:99999", "ray://"):
        with pytest.raises(FleetError, match="--ray"):
            check_address(bad)
    with pytest.raises(FleetError, match="no Ray cluster answers"):
        check_address("127.0.0.1:1")


# --- the command line ---------------------------------------------------------------------


def _run(args: list[str], endpoint: str):
    result = CliRunner().invoke(cli, args, env={**KEYS, "AWS_ENDPOINT_URL": endpoint})
    assert result.exception is None or (isinstance(result.exception, SystemExit)
                                        and result.exit_code == 2), result.output
    return result


@pytest.mark.slow
def test_cli_publish_and_fleet_queries(s3, memories, tmp_path, encoder_file):
    endpoint, _ = s3
    uri = f"s3://{BUCKET}/cli"
    ltm = Path(shutil.copy(memories[1], tmp_path / "c.ltm"))
    policy = tmp_path / "p.toml"
    policy.write_text(DECAY_ENCODE.replace("a_min = 2.0", "a_min = 0.5"))
    assert _run(["sleep", str(ltm), "-p", str(policy), "--encoder", str(encoder_file), "-q"],
                endpoint).exit_code == 0
    out = _run(["publish", str(ltm), "--store", uri, "--robot", "tiago-1", "-q"], endpoint)
    assert out.exit_code == 0 and "new" in out.output and "MB/s" in out.output
    again = _run(["publish", str(ltm), "-s", uri, "-r", "tiago-1", "-q", "--json"], endpoint)
    assert again.exit_code == 0 and '"uploaded": 0' in again.output
    robots = _run(["fleet", "robots", uri], endpoint)
    assert robots.exit_code == 0 and "tiago-1" in robots.output
    info = _run(["fleet", "info", uri], endpoint)
    assert info.exit_code == 0 and "snapshots" in info.output and "latents_d8" in info.output
    with open_ltm(ltm) as m:
        newest = m.latest(POSE).time_ns
        frame = int(m.times(IMAGE_ID)[5])
    seen = _run(["fleet", "last-seen", uri, POSE], endpoint)
    assert seen.exit_code == 0 and "tiago-1" in seen.output and f"@{newest}" in seen.output
    ref = f"tiago-1/{IMAGE_ID}@{frame}"
    assert parse_snapshot_ref(ref) == ("tiago-1", MemoryID.parse(IMAGE_ID), frame)
    near = _run(["fleet", "similar", uri, ref, "-k", "3"], endpoint)
    assert near.exit_code == 0 and len(near.output.strip().splitlines()) == 3
    assert "pose" in near.output
    with open_ltm(ltm) as m:
        want = m.at_or_before(POSE, 1_100_000_000)
        span = m.range(JOINTS_ID, 0, 1_000_000_000, with_data=False)
    q = _run(["fleet", "query", uri, POSE, "--before", "1.1s"], endpoint)
    assert q.exit_code == 0 and "tiago-1" in q.output
    assert f"{POSE}@{want.time_ns}" in q.output and "pose: [" in q.output
    r = _run(["fleet", "query", uri, JOINTS_ID, "--range", "0", "1s", "--no-data", "--json"],
             endpoint)
    assert r.exit_code == 0
    assert [json.loads(line)["time_ns"] for line in r.output.splitlines()] == \
        [s.time_ns for s in span]
    assert _run(["fleet", "query", uri, POSE, "--at", "1s", "--after", "2s"],
                endpoint).exit_code == 2
    compact = _run(["fleet", "compact", uri], endpoint)
    assert compact.exit_code == 0 and "removed" in compact.output


def test_cli_errors_are_one_line(s3, memories, tmp_path):
    endpoint, _ = s3
    cases = [
        (["publish", str(memories[0]), "--store", "/x", "--robot", "r"], "not a fleet store URI"),
        (["publish", str(memories[0]), "--store", f"s3://{BUCKET}/e", "--robot", "bad name"],
         "not a robot name"),
        (["fleet", "robots", f"s3://{BUCKET}/nothing-here"], "no fleet store here"),
        (["fleet", "similar", f"s3://{BUCKET}/cli", "junk"], "ROBOT/ENTITY@TIME"),
        (["sleep", str(memories[0]), "-p", "none", "--ray", "Vision"], "--ray"),
        (["publish", str(tmp_path / "missing.ltm"), "-s", f"s3://{BUCKET}/e", "-r", "r"],
         "does not exist"),
    ]
    for args, message in cases:
        result = _run(args, endpoint)
        assert result.exit_code == 2, (args, result.output)
        lines = result.output.strip().splitlines()
        if lines[-1].startswith("usage: "):  # a usage error says where the usage is explained
            lines.pop()
        last = lines[-1]
        assert last.lower().startswith("error") and message in last, (args, last)
    assert not _stored(memories[0]) == {}  # the LTM is intact


# --- evaluate and experiment on Ray: the local results -------------------------------------

#: What may differ between two runs of the same work: wall times, the mode line, and whether
#: a detection cache written by the first run was found by the second.
_RUN_FIELDS = {"mode", "detections_cache_found"}


def _without_timings(value):
    if isinstance(value, dict):
        return {k: _without_timings(v) for k, v in value.items()
                if not k.endswith("_s") and k not in _RUN_FIELDS}
    if isinstance(value, list):
        return [_without_timings(v) for v in value]
    return value


@pytest.fixture(scope="module")
def episodes(tmp_path_factory):
    from robolethe.sim import simulate

    folder = tmp_path_factory.mktemp("episodes")
    out = []
    for seed in (3, 4):
        simulate(3.0, seed, 23, folder / f"ep{seed}", resolution=(160, 120), progress=False,
                 workers=1, contact_sheet=False)
        out.append(folder / f"ep{seed}")
    return out


def _results(folder: Path) -> dict:
    return _without_timings(json.loads((folder / "results.json").read_text()))


@pytest.mark.slow
def test_evaluate_on_ray_gives_the_local_result(ray_local, episodes, tmp_path):
    local = CliRunner().invoke(cli, ["evaluate", str(episodes[0]), "-p", "table1-6", "--every",
                                     "0.5", "-o", str(tmp_path / "local"), "-q"])
    assert local.exception is None and local.exit_code == 0, local.output
    remote = CliRunner().invoke(cli, ["evaluate", str(episodes[0]), "-p", "table1-6",
                                      "--every", "0.5", "-o", str(tmp_path / "ray"), "-q",
                                      "--ray", "local"])
    assert remote.exception is None and remote.exit_code == 0, remote.output
    assert _results(tmp_path / "ray") == _results(tmp_path / "local")
    assert (tmp_path / "ray" / "report.md").stat().st_size > 0


@pytest.mark.slow
def test_experiment_on_ray_gives_the_local_result(ray_local, episodes, tmp_path):
    common = [*map(str, episodes), "--rows", "4", "--encoder-steps", "1", "-q"]
    local = CliRunner().invoke(cli, ["experiment", *common, "-o", str(tmp_path / "j"), "-j",
                                     "2"])
    assert local.exception is None and local.exit_code == 0, local.output
    remote = CliRunner().invoke(cli, ["experiment", *common, "-o", str(tmp_path / "ray"),
                                      "--encoder", str(tmp_path / "j" / "encoder.model"),
                                      "--ray", "local"])
    assert remote.exception is None and remote.exit_code == 0, remote.output
    got, want = _results(tmp_path / "ray"), _results(tmp_path / "j")
    assert got == want and len(got["final"]) == 2  # row 4 on each episode
    for ep in episodes:
        assert (tmp_path / "ray" / "parts" / ep.name / "run.log").exists()
