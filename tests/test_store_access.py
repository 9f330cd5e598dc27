"""Who may touch an LTM file: one writer (locked), any number of readers, no leftovers lost."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from robolethe import Memory, StoreError, Timeline, open_ltm
from robolethe.server.client import RemoteMemory
from robolethe.store import (
    SQLiteReader,
    SQLiteWriter,
    copy_ltm,
    exclusive,
    remove_ltm,
    settle,
)
from robolethe.store import open_ltm as open_bare

E = "RobotState/Proprioception/arm/joints"
IMG = "Vision/ImageRGB/cam/rgb"
BAG_E = "RobotState/Proprioception/leg/joints"
MUTATORS = ("write", "delete", "register", "set_sleep_mark", "record_uses", "add_encoder",
            "write_latents", "drop_raw", "reclaim", "checkpoint", "pack_ledger")


def _fill(path: Path, n: int = 20) -> None:
    with Memory(path, capacity=0) as mem:
        for i in range(n):
            mem.commit(E, 1_000 + i, {"q": np.full(3, float(i))})


def _holder(path: Path, n: int, then: str) -> subprocess.Popen[str]:
    """A separate process that opens ``path`` as a Memory, flushes ``n`` snapshots, prints
    "ready" and then waits (to be killed) or exits."""
    code = textwrap.dedent(f"""
        import sys, time
        import numpy as np
        from robolethe import Memory
        mem = Memory({str(path)!r}, capacity=0)
        for i in range({n}):
            mem.commit({E!r}, 1_000 + i, {{"q": np.full(3, float(i))}})
        mem.flush()
        print("ready", flush=True)
        if {then!r} == "wait":
            time.sleep(120)
        """)
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    line = proc.stdout.readline()
    assert line.strip() == "ready", line
    return proc


def test_reader_has_no_mutating_method(tmp_path: Path) -> None:
    path = tmp_path / "a.ltm"
    _fill(path)
    with open_ltm(path) as ltm:
        assert isinstance(ltm, SQLiteReader) and not isinstance(ltm, SQLiteWriter)
        assert ltm.readonly
        for name in MUTATORS:
            assert not hasattr(ltm, name), name
        assert ltm.count(E) == 20
    for name in MUTATORS:
        assert callable(getattr(SQLiteWriter, name)), name


def test_every_memory_is_a_timeline(tmp_path: Path) -> None:
    path = tmp_path / "a.ltm"
    _fill(path)
    with open_ltm(path) as ltm:
        assert isinstance(ltm, Timeline)
        near = ltm.nearest(E, 1_004)
        assert near is not None and near.time_ns == 1_004
    with Memory(path) as mem:
        assert isinstance(mem, Timeline)
        assert isinstance(mem.store, Timeline)
    for name in ("entities", "latest", "at_or_before", "at_or_after", "nearest", "range",
                 "iter_backward"):
        assert callable(getattr(RemoteMemory, name)), name


def test_second_writer_in_this_process_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "a.ltm"
    with Memory(path) as mem:
        mem.commit(E, 1, {"q": np.zeros(3)})
        with pytest.raises(StoreError, match="this process") as err:
            Memory(path)
        assert str(path) in str(err.value)
        with pytest.raises(StoreError, match="open for writing"):
            SQLiteWriter(path)
        with pytest.raises(StoreError, match="open for writing"):
            remove_ltm(path)
        with open_ltm(path) as reader:  # readers stay concurrent
            assert reader.entities() == [] or reader.count(E) >= 0
    with Memory(path) as again:  # released on close
        assert again.latest(E) is not None
    assert not Path(str(path) + "-lock").exists()


def test_second_writer_in_another_process_is_refused_with_its_pid(tmp_path: Path) -> None:
    path = tmp_path / "a.ltm"
    proc = _holder(path, 50, "wait")
    try:
        with pytest.raises(StoreError, match=f"process {proc.pid}"):
            Memory(path)
        with pytest.raises(StoreError, match="open for writing"):
            settle(path)
        with open_ltm(path) as ltm:
            assert ltm.count(E) == 50
    finally:
        proc.kill()
        proc.wait()
    # The kernel drops a killed holder's lock: the next writer opens and sees everything.
    with Memory(path) as mem:
        assert mem.store.count(E) == 50


def test_killed_writers_log_is_folded_before_copy_or_replace(tmp_path: Path) -> None:
    path = tmp_path / "live.ltm"
    proc = _holder(path, 400, "wait")
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    wal = Path(str(path) + "-wal")
    assert wal.exists() and wal.stat().st_size > 0  # the acknowledged snapshots are in it
    with exclusive(path):
        assert not wal.exists() or wal.stat().st_size == 0
        copy_ltm(path, tmp_path / "copy.ltm")
    for p in (path, tmp_path / "copy.ltm"):
        with open_ltm(p) as ltm:
            assert ltm.count(E) == 400


def test_creating_one_new_ltm_from_two_processes(tmp_path: Path) -> None:
    path = tmp_path / "new.ltm"
    code = textwrap.dedent(f"""
        import sys
        import numpy as np
        from robolethe import Memory, StoreError
        try:
            with Memory({str(path)!r}, capacity=0, on_out_of_order="drop") as mem:
                for i in range(200):
                    mem.commit({E!r}, 1_000 + i, {{"q": np.zeros(3)}})
        except StoreError as err:
            print("refused:", err)
            sys.exit(3)
        """)
    procs = [subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
             for _ in range(2)]
    outs = [(p.wait(), p.stdout.read() if p.stdout else "") for p in procs]
    codes = sorted(c for c, _ in outs)
    assert codes in ([0, 0], [0, 3]), outs  # both in turn, or one refused clearly
    for c, out in outs:
        if c == 3:
            assert "open for writing" in out and "not a robolethe LTM" not in out
    with open_ltm(path) as ltm:
        assert ltm.count(E) == 200


def test_latent_only_images_need_a_decoder(tmp_path: Path) -> None:
    path = tmp_path / "a.ltm"
    img = np.full((8, 8, 3), 100, np.uint8)
    with Memory(path, capacity=0) as mem:
        for i in range(3):
            mem.commit(IMG, 1_000 + i, {"image": img})
    with SQLiteWriter(path) as w:
        enc = w.add_encoder("fake", "hash0", {}, b"weights")
        w.write_latents(IMG, "image", enc, [1_000, 1_001, 1_002], np.ones((3, 4), np.float32))
        assert w.drop_raw(IMG, "image") == 3
    with open_bare(path) as ltm:
        with pytest.raises(StoreError, match="only as latent"):
            ltm.latest(IMG)
        assert ltm.latest(IMG, with_data=False) is not None

    calls: list[tuple[str, bytes]] = []

    class Flat:
        def decode(self, latents: np.ndarray, size: tuple[int, int]) -> np.ndarray:
            return np.full((len(latents), *size, 3), 7, np.uint8)

    def factory(kind: str, weights: bytes) -> Flat:
        calls.append((kind, weights))
        return Flat()

    with open_bare(path, decoder=factory) as ltm:
        snaps = ltm.range(IMG, 0, 10_000)
        assert [s.reconstructed for s in snaps] == [frozenset({"image"})] * 3
        assert all(int(s.fields["image"].max()) == 7 for s in snaps if s.fields)
        ltm.latest(IMG)
    assert calls == [("fake", b"weights")]  # built once per encoder, cached
    with open_ltm(path) as ltm, pytest.raises(StoreError, match="kind 'fake'"):
        ltm.latest(IMG)


def test_nan_float_fields_round_trip(tmp_path: Path) -> None:
    path = tmp_path / "a.ltm"
    with Memory(path, capacity=0) as mem:
        mem.commit("RobotState/Battery/base/level", 1, {"v": float("nan"), "ok": 1.5})
    with open_ltm(path) as ltm:
        snap = ltm.latest("RobotState/Battery/base/level")
        assert snap is not None and snap.fields is not None
        assert np.isnan(snap.fields["v"]) and snap.fields["ok"] == 1.5


def test_max_bytes_below_the_file_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "a.ltm"
    _fill(path, 200)
    size = os.path.getsize(path)
    with pytest.raises(StoreError, match="more than max_bytes"):
        Memory(path, max_bytes=size // 2)
    with Memory(path, max_bytes=size * 10) as mem:
        assert mem.store.count(E) == 200


def test_sleep_refuses_to_turn_a_file_into_an_ltm(tmp_path: Path) -> None:
    from robolethe.offline.sleep import sleep

    empty = tmp_path / "empty.ltm"
    empty.touch()
    with pytest.raises(StoreError, match="empty file"):
        sleep(empty, "table1-4", progress=False)
    assert empty.stat().st_size == 0
    with pytest.raises(StoreError, match="missing"):
        sleep(tmp_path / "none.ltm", "table1-4", progress=False)
    assert not (tmp_path / "none.ltm").exists()


def test_lock_released_even_when_open_fails(tmp_path: Path) -> None:
    path = tmp_path / "not.ltm"
    path.write_bytes(b"hello, not a database" * 100)
    for _ in range(2):
        with pytest.raises(StoreError):
            SQLiteWriter(path)
    assert path.read_bytes().startswith(b"hello")
    assert not Path(str(path) + "-lock").exists()


# --- tools that replace or extend a file: ingest ----------------------------------------------

@pytest.fixture(scope="module")
def small_bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from robolethe.io import export

    folder = tmp_path_factory.mktemp("bag")
    src = folder / "src.ltm"
    with Memory(src, capacity=0) as mem:
        for i in range(30):
            mem.commit(BAG_E, 5_000 + i,
                       {"positions": np.full(3, float(i))})
    out = folder / "small.mcap"
    export(src, out)
    return out


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "robolethe.cli", *args], capture_output=True,
                          text=True, timeout=120)


@pytest.mark.parametrize("mode", ["--append", "--overwrite"])
def test_ingest_into_a_live_ltm_is_refused(tmp_path: Path, small_bag: Path, mode: str) -> None:
    path = tmp_path / "live.ltm"
    proc = _holder(path, 100, "wait")
    try:
        done = _cli("ingest", str(small_bag), "-o", str(path), mode)
        assert done.returncode == 2, done.stderr
        lines = done.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("error:") and "open for writing" in lines[0]
        assert "Traceback" not in done.stderr
    finally:
        proc.kill()
        proc.wait()
    with open_ltm(path) as ltm:
        assert ltm.count(E) == 100 and ltm.integrity_check() == []


@pytest.mark.parametrize("mode", ["--append", "--overwrite"])
def test_ingest_after_a_killed_writer_loses_nothing(tmp_path: Path, small_bag: Path,
                                                    mode: str) -> None:
    path = tmp_path / "crashed.ltm"
    proc = _holder(path, 400, "wait")
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert Path(str(path) + "-wal").exists()
    done = _cli("ingest", str(small_bag), "-o", str(path), mode)
    assert done.returncode == 0, done.stderr
    with open_ltm(path) as ltm:
        counts = {str(e): ltm.count(e) for e in ltm.entities()}
    assert counts.get(BAG_E) == 30
    if mode == "--append":
        assert counts[E] == 400  # the killed writer's acknowledged snapshots are kept
    else:
        assert E not in counts  # replaced, and the old log was not replayed onto the new file
    assert f"the LTM now holds {sum(counts.values())} snapshots" in done.stdout + done.stderr
    assert not Path(str(path) + "-wal").exists() or Path(str(path) + "-wal").stat().st_size == 0


def test_leftovers_of_a_killed_run_are_removed(tmp_path: Path, small_bag: Path) -> None:
    from robolethe.io.atomic import TEMP_PREFIX

    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    stale = tmp_path / f"{TEMP_PREFIX}{dead.pid}-abc"
    stale.mkdir()
    (stale / "x.ltm").write_bytes(b"partial")
    done = _cli("ingest", str(small_bag), "-o", str(tmp_path / "new.ltm"))
    assert done.returncode == 0, done.stderr
    assert not stale.exists()
    assert "interrupted" in done.stderr


# --- one bad snapshot must not poison a memory ------------------------------------------------

def test_unstorable_text_is_refused_at_commit(tmp_path: Path) -> None:
    from robolethe import SnapshotError

    with Memory(tmp_path / "a.ltm", capacity=0) as mem:
        with pytest.raises(SnapshotError, match="not storable text"):
            mem.commit("Speech/Text/mic/words", 1, {"s": "bad\udc80"})
        mem.commit("Speech/Text/mic/words", 2, {"s": "good"})
    with open_ltm(tmp_path / "a.ltm") as ltm:
        assert ltm.count("Speech/Text/mic/words") == 1


def test_oversized_field_is_refused_at_commit(tmp_path: Path,
                                               monkeypatch: pytest.MonkeyPatch) -> None:
    from robolethe import SnapshotError, snapshot

    monkeypatch.setattr(snapshot, "MAX_FIELD_BYTES", 1000)
    with Memory(tmp_path / "a.ltm", capacity=0) as mem:
        with pytest.raises(SnapshotError, match="more than a snapshot field may"):
            mem.commit(E, 1, {"q": np.zeros(1000)})
        mem.commit(E, 2, {"q": np.zeros(3)})


def test_a_snapshot_the_store_refuses_does_not_block_the_others(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from robolethe.store import codec

    real = codec.encode

    def picky(spec: object, value: object) -> object:
        if isinstance(value, np.ndarray) and value.size == 3 and float(value[0]) == 13.0:
            raise ValueError("cannot encode this one")
        return real(spec, value)  # type: ignore[arg-type]

    monkeypatch.setattr(codec, "encode", picky)
    path = tmp_path / "a.ltm"
    mem = Memory(path, capacity=0)
    for i in range(30):
        mem.commit(E, 1_000 + i, {"q": np.full(3, float(i))})
    with pytest.raises(StoreError, match=r"1 kept snapshot\(s\) could not be stored") as err:
        mem.flush()
    assert f"{E}@1013" in str(err.value)
    for i in range(30, 40):  # the memory goes on working
        mem.commit(E, 1_000 + i, {"q": np.full(3, float(i))})
    mem.close()
    with open_ltm(path) as ltm:
        assert ltm.count(E) == 39
        assert 1013 not in ltm.times(E).tolist()


# --- outputs that would destroy inputs ------------------------------------------------------

def _one_error_line(done: subprocess.CompletedProcess[str], *words: str) -> None:
    assert done.returncode == 2, (done.returncode, done.stderr)
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error:"), done.stderr
    assert "Traceback" not in done.stderr
    for w in words:
        assert w in lines[0], lines[0]


def test_export_onto_its_own_ltm_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "g.ltm"
    _fill(path)
    before = path.read_bytes()
    _one_error_line(_cli("export", str(path), "-o", str(path), "--overwrite"), "input")
    assert path.read_bytes() == before
    with open_ltm(path) as ltm:
        assert ltm.count(E) == 20


def test_filter_and_ingest_onto_their_own_bag_are_refused(small_bag: Path,
                                                          tmp_path: Path) -> None:
    before = small_bag.read_bytes()
    _one_error_line(_cli("filter", str(small_bag), str(small_bag), "--policy", "table1-1",
                         "--overwrite"), "input")
    _one_error_line(_cli("ingest", str(small_bag), "-o", str(small_bag), "--overwrite"),
                    "input")
    assert small_bag.read_bytes() == before


@pytest.mark.parametrize("damage", [
    "UPDATE entities SET schema = '{not json'",
    "UPDATE entities SET name = 'not an id!'",
    "UPDATE meta SET value = 'x1' WHERE key = 'version'",
    "DELETE FROM meta WHERE key = 'version'",
])
def test_a_damaged_ltm_is_named_damaged_not_a_traceback(tmp_path: Path, damage: str) -> None:
    import sqlite3

    path = tmp_path / "d.ltm"
    _fill(path)
    conn = sqlite3.connect(path)
    conn.execute(damage)
    conn.commit()
    conn.close()
    before = path.read_bytes()
    for args in (["info", str(path)], ["query", str(path), E], ["export", str(path), "-o",
                                                               str(tmp_path / "o.mcap")]):
        done = _cli(*args)
        _one_error_line(done)
        assert "damaged" in done.stderr or "not a robolethe LTM" in done.stderr, done.stderr
    assert path.read_bytes() == before


def test_recalled_16_bit_images_come_back_in_16_bit_range(tmp_path: Path) -> None:
    path = tmp_path / "depth.ltm"
    depth = "Vision/Depth/cam/depth"
    with Memory(path, capacity=0) as mem:
        mem.commit(depth, 1, {"image": np.full((8, 8), 40_000, np.uint16)})
    with SQLiteWriter(path) as w:
        enc = w.add_encoder("fake", "h", {}, b"w")
        w.write_latents(depth, "image", enc, [1], np.ones((1, 4), np.float32))
        w.drop_raw(depth, "image")

    class Grey:
        def decode(self, latents: np.ndarray, size: tuple[int, int]) -> np.ndarray:
            return np.full((len(latents), *size, 3), 156, np.uint8)  # 156 * 257 = 40092

    with open_bare(path, decoder=lambda kind, weights: Grey()) as ltm:
        snap = ltm.latest(depth)
        assert snap is not None and snap.fields is not None
        img = snap.fields["image"]
        assert img.dtype == np.uint16 and img.shape == (8, 8)
        assert int(img.min()) == 156 * 257


def test_two_servers_on_one_ltm_with_different_registries(tmp_path: Path) -> None:
    path = tmp_path / "vision.ltm"
    token = tmp_path / "token"
    token.write_text("s3cret-token-for-tests\n")
    token.chmod(0o600)
    regs = [tmp_path / "reg1", tmp_path / "reg2"]
    for r in regs:
        r.mkdir(mode=0o700)

    def serve(registry: Path) -> subprocess.Popen[str]:
        return subprocess.Popen(
            [sys.executable, "-m", "robolethe.cli", "serve", "--memory", "Vision", "--ltm",
             str(path), "--registry", str(registry), "--token-file", str(token)],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)

    first = serve(regs[0])
    try:
        deadline = time.monotonic() + 60
        while not list(regs[0].glob("*.json")):
            assert first.poll() is None, first.stderr.read() if first.stderr else ""
            assert time.monotonic() < deadline
            time.sleep(0.1)
        second = serve(regs[1])
        _, err = second.communicate(timeout=60)
        assert second.returncode == 2, err
        assert "open for writing" in err and f"process {first.pid}" in err
        assert "Traceback" not in err
        assert not list(regs[1].glob("*.json"))
    finally:
        first.terminate()
        first.wait(30)


def test_an_image_whose_step_is_too_short_is_skipped_not_a_traceback(tmp_path: Path) -> None:
    from robolethe.io import BagWriter
    from robolethe.io import convert as C
    from robolethe.io import types as T

    bag = tmp_path / "short_step.mcap"
    with BagWriter(bag) as w:
        conn = w.add_topic("/head_camera/rgb", T.IMAGE)
        for i in range(3):
            msg = C.image_msg(w.typestore, 1_000 + i, "cam", np.zeros((4, 6, 3), np.uint8))
            if i == 1:
                msg.step = 6  # smaller than width × 3 bytes per pixel
                msg.data = np.zeros(4 * 6, np.uint8)
            w.write(conn, 1_000 + i, w.typestore.serialize_cdr(msg, T.IMAGE))
    before = bag.read_bytes()
    for args in (["ingest", str(bag), "-o", str(tmp_path / "x.ltm")],
                 ["filter", str(bag), str(tmp_path / "f.mcap"), "--policy", "table1-1"]):
        done = _cli(*args)
        assert done.returncode == 0, done.stderr
        assert "Traceback" not in done.stderr
    assert bag.read_bytes() == before
    with open_ltm(tmp_path / "x.ltm") as ltm:
        assert sum(ltm.count(e) for e in ltm.entities()) == 2


def test_a_missing_folder_is_named(tmp_path: Path) -> None:
    with pytest.raises(StoreError, match="folder .* does not exist"):
        Memory(tmp_path / "nope" / "x.ltm")
    with pytest.raises(StoreError, match="folder .* does not exist"):
        settle(tmp_path / "nope" / "x.ltm")
