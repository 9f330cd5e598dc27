"""The memory viewer's JSON API (through Starlette's test client) and `robolethe view`.

The memory is helpers.build_episode's: a head camera that sees coloured two-tone objects (so
the episode's "where did I last see X?" has answers), a hand camera kept only as latents,
robot poses, online forgetting (frequency, similarity) and two sleeps (decay, encoding).
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

pytest.importorskip("starlette")
from starlette.testclient import TestClient as StarletteClient  # noqa: E402

from helpers import (  # noqa: E402
    FRAME_NS,
    HAND,
    HEAD,
    N_FRAMES,
    OBJECTS,
    POSE,
    Built,
    expected_counts,
    head_frame,
    pose,
)
from robolethe import Memory, open_ltm  # noqa: E402
from robolethe.cli import cli  # noqa: E402
from robolethe.policy import Policy  # noqa: E402
from robolethe.viewer import open_viewer  # noqa: E402
from robolethe.viewer.app import create_app  # noqa: E402


class TestClient(StarletteClient):
    """Starlette's test client, addressing the viewer as a browser on this machine does
    (``Host: 127.0.0.1``): the viewer refuses the client's default name, ``testserver``."""

    def __init__(self, app: Any, **kwargs: Any) -> None:
        kwargs.setdefault("base_url", "http://127.0.0.1")
        super().__init__(app, **kwargs)


def ns(text: Any) -> int | None:
    """A time of the API's answers (decimal text, never a JSON number) as an int."""
    if text is None:
        return None
    assert isinstance(text, str), f"a time in JSON must be text, got {text!r}"
    return int(text)


@pytest.fixture(scope="module")
def episode_ltm(viewer_memory: Built, tmp_path_factory: pytest.TempPathFactory) -> Path:
    return viewer_memory(tmp_path_factory.mktemp("viewer") / "ep")


@pytest.fixture(scope="module")
def client(episode_ltm: Path) -> Any:
    viewer = open_viewer(episode_ltm)
    with TestClient(create_app(viewer)) as c:
        yield c
    viewer.reader.close()


def digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_summary_counts_match_the_ledger(client: Any, episode_ltm: Path) -> None:
    got = client.get("/api/summary").json()
    want = expected_counts(episode_ltm)
    assert {e["id"]: (e["stored"], e["forgotten"]) for e in got["entities"]} == want
    by_id = {e["id"]: e for e in got["entities"]}
    head = by_id[HEAD]
    assert head["forgotten_by"].keys() <= {"frequency", "similarity"}
    assert head["forgotten_by"].get("frequency", 0) > 0
    assert head["forgotten_by"].get("similarity", 0) > 0
    assert by_id[POSE]["forgotten_by"].get("decay", 0) > 0
    assert by_id[HAND]["latent_only"] == by_id[HAND]["stored"] > 0
    assert [r["number"] for r in got["sleep_runs"]] == [1, 2]
    # the second sleep ran after the first session's snapshots had been offered
    assert ns(got["sleep_runs"][1]["after_ns"]) >= (N_FRAMES - 1) * FRAME_NS
    assert got["clock"] == "relative" and ns(got["start_ns"]) == 0
    assert got["episode"]["objects"] == [n for n, _, _ in OBJECTS]


def test_timeline_bins_add_up_to_the_counts(client: Any, episode_ltm: Path) -> None:
    s = client.get("/api/summary").json()
    got = client.get("/api/timeline", params={"start": s["start_ns"], "end": s["end_ns"],
                                               "bins": 37}).json()
    for name, (stored, forgotten) in expected_counts(episode_ltm).items():
        e = got["entities"][name]
        assert len(e["stored"]) == 37
        assert sum(e["stored"]) == stored
        assert sum(sum(v) for v in e["forgotten"].values()) == forgotten
    assert got["bytes_held"] == sorted(got["bytes_held"])  # cumulative by time
    # a window: only what lies in it
    half = client.get("/api/timeline", params={"start": 0, "end": 1_000_000_000,
                                                "bins": 10}).json()
    assert sum(half["entities"][HEAD]["stored"]) < sum(got["entities"][HEAD]["stored"])


def test_a_forgotten_snapshot_says_why_and_what_stands_in(client: Any,
                                                          episode_ltm: Path) -> None:
    with open_ltm(episode_ltm) as r:
        gone = next(row for row in r.ledger(HEAD) if not row.kept
                    and row.mechanism == "similarity")
        stand_in = r.at_or_before(HEAD, gone.time_ns, with_data=False)
    picked = client.get("/api/pick", params={"entity": HEAD, "t": gone.time_ns + 1,
                                              "kind": "forgotten"}).json()
    assert ns(picked["t"]) == gone.time_ns
    s = client.get("/api/snapshot", params={"entity": HEAD, "t": gone.time_ns}).json()
    assert s["state"] == "forgotten"
    why = s["forgotten"]
    assert why["mechanism"] == "similarity"
    assert why["score"] == pytest.approx(gone.score)
    assert why["threshold"] == pytest.approx(gone.threshold)
    assert "d_min = 2" in why["reason"] and "forgotten" in why["reason"]
    assert why["decided"].startswith("online")
    assert stand_in is not None and ns(why["stand_in"]) == stand_in.time_ns
    # decay: decided in a sleep run
    with open_ltm(episode_ltm) as r:
        decayed = next(row for row in r.ledger(POSE) if row.mechanism == "decay"
                       and not row.kept)
    d = client.get("/api/snapshot", params={"entity": POSE, "t": decayed.time_ns}).json()
    assert d["forgotten"]["offline"] and "sleep run" in d["forgotten"]["decided"]


def test_a_stored_snapshot_shows_its_fields(client: Any, episode_ltm: Path) -> None:
    with open_ltm(episode_ltm) as r:
        snap = r.latest(POSE)
        head = r.latest(HEAD)
    assert snap is not None and head is not None
    s = client.get("/api/snapshot", params={"entity": POSE, "t": snap.time_ns}).json()
    assert s["state"] == "stored"
    assert s["fields"]["pose"]["values"] == pytest.approx(list(snap["pose"]))
    assert s["fields"]["pose"]["fidelity"] == "raw"
    img = client.get("/api/image", params={"entity": HEAD, "t": head.time_ns})
    assert img.status_code == 200 and img.headers["content-type"] == "image/png"
    decoded = cv2.imdecode(np.frombuffer(img.content, np.uint8), cv2.IMREAD_COLOR)
    assert np.array_equal(decoded[:, :, ::-1], head["image"])  # full size, lossless
    thumb = client.get("/api/image", params={"entity": HEAD, "t": head.time_ns,
                                             "size": "thumb"})
    assert thumb.headers["content-type"] == "image/jpeg" and thumb.content[:2] == b"\xff\xd8"
    again = client.get("/api/image", params={"entity": HEAD, "t": head.time_ns,
                                             "size": "thumb"})
    assert again.content == thumb.content
    assert client.app.state.viewer.images.hits >= 1  # the second came from the cache


def test_latent_only_images_are_recalled(client: Any, episode_ltm: Path) -> None:
    with open_ltm(episode_ltm) as r:
        snap = r.latest(HAND)
    assert snap is not None and snap.reconstructed == frozenset({"image"})
    s = client.get("/api/snapshot", params={"entity": HAND, "t": snap.time_ns}).json()
    assert s["fields"]["image"]["fidelity"] == "latent" and s["has_latent"]
    img = client.get("/api/image", params={"entity": HAND, "t": snap.time_ns})
    decoded = cv2.imdecode(np.frombuffer(img.content, np.uint8), cv2.IMREAD_COLOR)
    assert decoded.shape == (32, 32, 3)
    assert np.array_equal(decoded[:, :, ::-1], snap["image"])
    rec = client.get("/api/image", params={"entity": HAND, "t": snap.time_ns,
                                           "source": "latent"})
    assert rec.status_code == 200
    # the head camera was never encoded: nothing to recall from
    with open_ltm(episode_ltm) as r:
        head = r.latest(HEAD, with_data=False)
    assert head is not None
    missing = client.get("/api/image", params={"entity": HEAD, "t": head.time_ns,
                                               "source": "latent"})
    assert missing.status_code == 404 and "no latent" in missing.json()["error"]


def test_strip_and_as_of(client: Any, episode_ltm: Path) -> None:
    with open_ltm(episode_ltm) as r:
        times = r.times(HEAD)
        t = int(times[len(times) // 2]) + 1
        newest = r.at_or_before(HEAD, t, with_data=False)
    f = client.get("/api/frames", params={"entity": HEAD, "t": t, "n": 6}).json()
    got = [ns(x["t"]) for x in f["frames"]]
    assert len(got) == 6 and got == sorted(got) and newest is not None
    assert newest.time_ns in got and sum(x <= t for x in got) == 3
    a = client.get("/api/asof", params={"t": t}).json()
    assert ns(a["entities"][HEAD]["t"]) == newest.time_ns
    assert a["entities"][HEAD]["stored_up_to_t"] == int(np.searchsorted(times, t, "right"))


def test_where_did_i_last_see(client: Any) -> None:
    end = (N_FRAMES - 1) * FRAME_NS
    blue = client.get("/api/where", params={"object": "blue_toy", "t": end}).json()
    assert blue["complete"] and blue["time_ns"] is not None
    assert ns(blue["ground_truth"]["time_ns"]) == end
    cup = client.get("/api/where", params={"object": "red_cup", "t": end}).json()
    cup_t = ns(cup["time_ns"])
    assert cup_t is not None and cup_t <= 29 * FRAME_NS
    assert ns(cup["ground_truth"]["time_ns"]) == 29 * FRAME_NS
    assert cup["position"] == pytest.approx(list(pose(cup_t // FRAME_NS)[:2]))
    assert "error_m" in cup and cup["compared_with"] == "ground_truth"
    # as of a time before the box appeared, it was never seen
    box = client.get("/api/where", params={"object": "red_box", "t": 5 * FRAME_NS}).json()
    assert box["time_ns"] is None and box["ground_truth"]["time_ns"] is None
    m = client.get("/api/map").json()
    assert m["poses"]["total"] > 0 and m["room"]["x_m"] == [-4.0, 4.0]
    assert len(m["true_path"]) == N_FRAMES


def test_bad_requests_are_json_errors(client: Any, episode_ltm: Path) -> None:
    cases = [
        ("/api/snapshot", {"entity": HEAD, "t": 123}, 404, "no such snapshot"),
        ("/api/snapshot", {"entity": "Vision/Nope/x/y", "t": 0}, 404, "no entity"),
        ("/api/snapshot", {"entity": HEAD, "t": "abc"}, 400, "integer nanoseconds"),
        ("/api/snapshot", {"entity": HEAD}, 400, "missing parameter"),
        ("/api/snapshot", {"entity": HEAD, "t": str(2**63)}, 400, "2**63"),
        ("/api/image", {"entity": HEAD, "t": 123}, 404, "not stored"),
        ("/api/image", {"entity": POSE, "t": 0}, 404, "no image field"),
        ("/api/timeline", {"start": 10, "end": 5}, 400, "must be after"),
        ("/api/timeline", {"bins": 10**6}, 400, "bins"),
        ("/api/where", {"object": "unicorn"}, 404, "no object"),
        ("/api/nothing", {}, 404, "no such API route"),
    ]
    for path, params, status, text in cases:
        r = client.get(path, params=params)
        assert r.status_code == status, (path, params, r.text)
        assert text in r.json()["error"], (path, params, r.text)
    page = client.get("/")
    assert page.status_code == 200 and "robolethe" in page.text
    for asset in re.findall(r'(?:src|href)="(static/[^"]+)"', page.text):
        assert client.get("/" + asset).status_code == 200, asset
    assert "http" not in " ".join(re.findall(r'(?:src|href)="([^"]+)"', page.text))


def test_the_viewer_never_writes(episode_ltm: Path, tmp_path: Path) -> None:
    copy = tmp_path / "copy.ltm"
    copy.write_bytes(episode_ltm.read_bytes())
    os.chmod(copy, 0o444)
    before = digest(copy)
    viewer = open_viewer(copy)
    try:
        with TestClient(create_app(viewer)) as c:
            s = c.get("/api/summary").json()
            for e in s["entities"]:
                c.get("/api/timeline")
                if e["stored"]:
                    c.get("/api/snapshot", params={"entity": e["id"], "t": e["last_ns"]})
    finally:
        viewer.reader.close()
    assert digest(copy) == before


def test_only_requests_addressed_to_a_loopback_name_are_answered(client: Any) -> None:
    assert client.get("/api/summary", headers={"Host": "localhost:8765"}).status_code == 200
    for host in ("testserver", "evil.example.com", "127.0.0.1.evil.example.com"):
        refused = client.get("/api/summary", headers={"Host": host})
        assert refused.status_code == 403 and "Host header" in refused.text, host
        assert "entities" not in refused.text


def test_a_token_guards_a_remote_viewer(episode_ltm: Path) -> None:
    viewer = open_viewer(episode_ltm)
    token = "t" * 32
    try:
        with TestClient(create_app(viewer, token=token)) as c:
            refused = c.get("/api/summary")
            assert refused.status_code == 401 and "token" in refused.json()["error"]
            assert c.get("/api/summary", headers={"Authorization": "Bearer " + token}
                         ).status_code == 200
            first = c.get("/", params={"token": token})
            assert first.status_code == 200 and "robolethe_token" in first.headers["set-cookie"]
            assert c.get("/api/summary").status_code == 200  # the cookie carries it now
    finally:
        viewer.reader.close()


# --- the command ----------------------------------------------------------------------------


def run_cli(args: list[str]) -> Any:
    result = CliRunner().invoke(cli, args, catch_exceptions=True,
                                env={"ROBOLETHE_TOKEN": None, "ROBOLETHE_TOKEN_FILE": None})
    assert isinstance(result.exception, SystemExit), result.exc_info
    return result


def test_view_refuses_bad_input(episode_ltm: Path, tmp_path: Path) -> None:
    junk = tmp_path / "junk.ltm"
    junk.write_bytes(b"not an sqlite file at all" * 10)
    folder = tmp_path / "empty-folder"
    folder.mkdir()
    shifted = tmp_path / "other.ltm"  # another recording: its frames at other times
    with Memory(shifted, policy="none") as mem:
        for i in range(3):
            mem.commit(HEAD, i * FRAME_NS + 1, {"image": head_frame(i)})
    cases = [
        ([str(tmp_path / "missing.ltm")], "no such LTM"),
        ([str(junk)], "not a robolethe LTM"),
        ([str(folder)], "without raw.ltm"),
        ([], "either an LTM"),
        ([str(episode_ltm), "--host", "0.0.0.0"], "--allow-remote"),
        ([str(episode_ltm), "--host", "0.0.0.0", "--allow-remote"], "needs a token"),
        ([str(episode_ltm), "--episode", str(folder)], "not an episode folder"),
        ([str(shifted), "--episode", str(episode_ltm.parent)], "does not come from the episode"),
    ]
    for args, text in cases:
        result = run_cli(["view", *args])
        assert result.exit_code == 2, (args, result.output)
        lines = [line for line in result.output.splitlines() if line.strip()]
        assert lines[-1].startswith("error: ") and text in lines[-1], (args, result.output)
    assert not junk.with_name("junk.ltm-wal").exists()


def test_view_says_when_the_port_is_in_use(episode_ltm: Path) -> None:
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen(1)
        port = busy.getsockname()[1]
        result = run_cli(["view", str(episode_ltm), "--port", str(port)])
    assert result.exit_code == 2
    assert result.output.strip().splitlines()[-1] == (
        f"error: port {port} on 127.0.0.1 is in use (another viewer?): pick another with "
        "--port, or --port 0 for a free one")


def start_view(args: list[str]) -> tuple[subprocess.Popen[str], str]:
    """`robolethe view ARGS --port 0` in a subprocess; its URL once it listens."""
    proc = subprocess.Popen([sys.executable, "-m", "robolethe.cli", "view", *args, "--port",
                             "0", "-q"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    assert proc.stdout is not None
    line = proc.stdout.readline()
    m = re.search(r"(http://127\.0\.0\.1:\d+/)", line)
    if not m:
        proc.kill()
        raise AssertionError(f"no URL in {line!r}; stderr: {proc.communicate()[1]}")
    return proc, m.group(1)


def test_view_serves_an_episode_folder(episode_ltm: Path, tmp_path: Path) -> None:
    import httpx

    folder = tmp_path / "episode"
    folder.mkdir()
    for name in ("episode.json", "ground_truth.npz"):
        (folder / name).write_bytes((episode_ltm.parent / name).read_bytes())
    (folder / "raw.ltm").write_bytes(episode_ltm.read_bytes())
    proc, url = start_view([str(folder)])
    try:
        deadline = time.monotonic() + 30
        while True:
            try:
                s = httpx.get(url + "api/summary", timeout=5).json()
                break
            except httpx.TransportError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.1)
        assert s["path"].endswith("raw.ltm") and s["episode"]["objects"]
        assert {e["id"]: (e["stored"], e["forgotten"]) for e in s["entities"]} == \
            expected_counts(folder / "raw.ltm")
    finally:
        proc.terminate()
        proc.wait(timeout=20)
    assert proc.returncode == 0, proc.stderr.read() if proc.stderr else ""


def test_view_connects_to_a_served_memory_and_follows_it(tmp_path: Path,
                                                         monkeypatch: pytest.MonkeyPatch
                                                         ) -> None:
    from robolethe.server import MemoryServer, Registry
    from robolethe.viewer import app as viewer_app
    from robolethe.viewer.server import ViewerOptions

    token = "viewer-test-token-0123456789"
    monkeypatch.setenv("ROBOLETHE_TOKEN", token)
    monkeypatch.setattr(viewer_app, "REFRESH_S", 0.0)
    registry = tmp_path / "registry"
    memory = Memory(tmp_path / "served.ltm", policy="none", capacity=0)
    server = MemoryServer("Vision", memory, token, registry=Registry(registry))
    server.start()
    try:
        for i in range(5):
            memory.commit(POSE, i * FRAME_NS, {"pose": pose(i)})
        memory.flush()
        prepared = ViewerOptions(connect="Vision", registry=str(registry), port=0).prepare()
        try:
            with TestClient(prepared.app) as c:
                first = c.get("/api/summary").json()
                assert first["live"] and first["title"].startswith("Vision")
                assert [e["stored"] for e in first["entities"]] == [5]
                for i in range(5, 9):
                    memory.commit(POSE, i * FRAME_NS, {"pose": pose(i)})
                memory.flush()
                time.sleep(0.05)  # a new modification time for the file
                later = c.get("/api/summary").json()
                assert [e["stored"] for e in later["entities"]] == [9]
        finally:
            prepared.sock.close()
            prepared.reader.close()
        wrong = run_cli(["view", "--connect", "Nope", "--registry", str(registry)])
        assert wrong.exit_code == 2 and "Nope" in wrong.output.strip().splitlines()[-1]
    finally:
        server.stop(grace=0)


def test_a_policy_s_budgets_are_drawn_against_the_bytes_held(episode_ltm: Path) -> None:
    from robolethe.viewer.app import Viewer

    policy = Policy.from_toml("""
name = "budgeted"
[budget]
bytes = "1 MB"
[[rule]]
match = "RobotState"
[rule.budget]
bytes_per_hour = "50 MB"
[rule.online.similarity]
distance = "mse"
d_min = "auto"
n = 2
""")
    with open_ltm(episode_ltm) as reader:
        with TestClient(create_app(Viewer(reader, policy=policy))) as c:
            s = c.get("/api/summary").json()
    assert s["policy"] == "budgeted"
    assert s["budget"]["target_bytes"] == 1_000_000 and not s["budget"]["estimated"]
    pose_budget = s["budget"]["entities"][POSE]
    assert pose_budget["bytes_per_hour"] == 50_000_000
    stored = next(e for e in s["entities"] if e["id"] == POSE)
    span_h = (ns(stored["last_ns"]) - ns(stored["first_ns"])) / 3.6e12
    assert pose_budget["kept_bytes_per_hour"] == pytest.approx(stored["stored_bytes"] / span_h)
    assert HEAD not in s["budget"]["entities"]
    bad = run_cli(["view", str(episode_ltm), "--policy", "no-such-policy"])
    assert bad.exit_code == 2 and "no-such-policy" in bad.output.strip().splitlines()[-1]


def test_where_agrees_with_the_localization_task_on_a_rendered_episode(
        tmp_path: Path) -> None:
    """On an episode `robolethe simulate` wrote, the viewer's answers are those of
    eval.localization.last_seen (the project's task), and the ground truth is read."""
    from robolethe.eval.detector import ColourPairDetector, ObjectModel
    from robolethe.eval.localization import last_seen
    from robolethe.sim import simulate

    folder = simulate(1.0, 3, 40, tmp_path / "ep", resolution=(160, 120), progress=False,
                      workers=1, contact_sheet=False)
    meta = json.loads((folder / "episode.json").read_text())
    models = [ObjectModel.from_json(o) for o in meta["objects"]]
    with open_ltm(folder / "raw.ltm") as r:
        want = last_seen(r, ColourPairDetector(models), [m.name for m in models])
    viewer = open_viewer(folder / "raw.ltm")
    try:
        with TestClient(create_app(viewer)) as c:
            s = c.get("/api/summary").json()
            assert s["episode"]["objects"] == [m.name for m in models]
            assert s["episode"]["ground_truth"] and not s["episode"]["detection_cache"]
            found = 0
            for m in models:
                a = c.get("/api/where", params={"object": m.name}).json()
                sighting = want[m.name]
                assert ns(a["time_ns"]) == (sighting.time_ns if sighting else None), m.name
                if sighting is not None:
                    found += 1
                    assert a["position"] == pytest.approx(list(sighting.position))
                assert a["ground_truth"] is not None and "object_position" in a["ground_truth"]
            m = c.get("/api/map").json()
            assert len(m["true_path"]) == 30 and m["places"]
    finally:
        viewer.reader.close()
    assert found > 0  # the camera saw something in a second, so the test compares answers


def test_a_search_cut_by_its_time_limit_says_so_and_goes_on_when_asked_again(
        episode_ltm: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from robolethe.viewer import episode as viewer_episode

    viewer = open_viewer(episode_ltm)
    try:
        with TestClient(create_app(viewer)) as c:
            monkeypatch.setattr(viewer_episode, "SEARCH_BUDGET_S", 0.0)
            cut = c.get("/api/where", params={"object": "red_cup"}).json()
            assert not cut["complete"] and cut["time_ns"] is None
            monkeypatch.setattr(viewer_episode, "SEARCH_BUDGET_S", 20.0)
            done = c.get("/api/where", params={"object": "red_cup"}).json()
            assert done["complete"] and done["time_ns"] is not None
            again = c.get("/api/where", params={"object": "red_cup"}).json()
            assert again["time_ns"] == done["time_ns"] and again["frames_detected"] == 0
    finally:
        viewer.reader.close()


def test_a_remote_viewer_is_bound_only_with_the_flag_and_the_token(
        episode_ltm: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from robolethe.viewer.server import ViewerOptions

    token = "remote-viewer-token-0123456789"
    monkeypatch.setenv("ROBOLETHE_TOKEN", token)
    prepared = ViewerOptions(memory=episode_ltm, host="0.0.0.0", port=0,
                             allow_remote=True).prepare()
    try:
        assert prepared.sock.getsockname()[0] == "0.0.0.0"
        assert "token" in prepared.banner()
        with TestClient(prepared.app) as c:
            assert c.get("/api/summary").status_code == 401
            assert c.get("/api/summary", headers={"Authorization": f"Bearer {token}"}
                         ).status_code == 200
        # bound to every interface: any address names it, a DNS name only if given
        auth = {"Authorization": f"Bearer {token}"}
        for base, status in (("http://10.1.2.3:8765", 200), ("http://192.168.0.7", 200),
                             ("http://evil.example.com", 403), ("http://testserver", 403)):
            with TestClient(prepared.app, base_url=base) as c:
                assert c.get("/api/summary", headers=auth).status_code == status, base
    finally:
        prepared.sock.close()
        prepared.reader.close()


def test_a_version_1_file_is_read_as_it_is(episode_ltm: Path, tmp_path: Path) -> None:
    """An LTM of the first format version (no ledger.detail, ...): the viewer reads it through
    the store's compatibility views, except the ledger's own table for the order of rows."""
    import sqlite3

    from robolethe.store import schema

    old = tmp_path / "v1.ltm"
    old.write_bytes(episode_ltm.read_bytes())
    with sqlite3.connect(old) as conn:
        for version, added in schema.ADDED_COLUMNS.items():
            assert version in (2, 4)  # the versions that added columns
            for table, column, _, _ in added:
                conn.execute(f"ALTER TABLE {table} DROP COLUMN {column}")
        conn.execute("UPDATE meta SET value = '1' WHERE key = 'version'")
    conn.close()
    before = digest(old)
    viewer = open_viewer(old)
    try:
        with TestClient(create_app(viewer)) as c:
            s = c.get("/api/summary").json()
            assert {e["id"]: (e["stored"], e["forgotten"]) for e in s["entities"]} == \
                expected_counts(episode_ltm)
            assert [r["number"] for r in s["sleep_runs"]] == [1, 2]
            with open_ltm(old) as r:
                decayed = next(row for row in r.ledger(POSE) if not row.kept)
            d = c.get("/api/snapshot", params={"entity": POSE, "t": decayed.time_ns}).json()
            assert d["state"] == "forgotten" and d["ledger"][-1]["detail"] is None
    finally:
        viewer.reader.close()
    assert digest(old) == before


def test_bytes_held_over_time_count_what_a_sleep_deleted_until_it_ran(client: Any) -> None:
    s = client.get("/api/summary").json()
    got = client.get("/api/timeline", params={"start": s["start_ns"], "end": s["end_ns"],
                                               "bins": 59}).json()
    now, then = got["bytes_held"], got["bytes_held_then"]
    assert now[-1] == sum(e["stored_bytes"] for e in s["entities"])
    assert then[-1] == now[-1]  # at the end, what it held is what it holds
    assert all(t >= n for t, n in zip(then, now, strict=True))
    # just before the first sleep ran, the snapshots it was going to delete were still held
    first_sleep = ns(s["sleep_runs"][0]["after_ns"])
    ends = np.linspace(ns(s["start_ns"]), ns(s["end_ns"]), 60)[1:]
    i = int(np.flatnonzero(ends < first_sleep)[-1])
    assert then[i] > now[i]


def test_the_listening_socket_lets_asyncio_turn_nagle_off(episode_ltm: Path) -> None:
    """Accepted sockets inherit the listener's proto; asyncio sets TCP_NODELAY only on
    IPPROTO_TCP ones (otherwise each keep-alive request waited ~40 ms for a delayed ACK)."""
    from robolethe.viewer.server import ViewerOptions

    prepared = ViewerOptions(memory=episode_ltm, port=0).prepare()
    try:
        assert prepared.sock.proto == socket.IPPROTO_TCP
    finally:
        prepared.sock.close()
        prepared.reader.close()
