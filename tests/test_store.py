from __future__ import annotations

import sqlite3

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from robolethe import Memory, NotAnLTMError, OutOfOrderError, StoreError, open_ltm
from robolethe.snapshot import spec_of
from robolethe.store import codec

E = "Vision/ImageRGB/cam/rgb"

dtypes = st.sampled_from([np.uint8, np.int8, np.uint16, ">u2", np.int32, np.int64, np.uint64,
                          np.float16, np.float32, np.float64, ">f8", np.bool_])


@given(hnp.arrays(dtypes, hnp.array_shapes(min_dims=1, max_dims=4, max_side=12)))
def test_arbitrary_arrays_round_trip_losslessly(arr):
    spec = spec_of(arr)
    c, data = codec.encode(spec, arr)
    back = codec.decode(spec, c, data)
    assert back.dtype == arr.dtype and back.shape == arr.shape
    assert back.tobytes() == np.ascontiguousarray(arr).tobytes()  # bit-exact, NaN payloads too


@pytest.mark.parametrize("shape,dtype", [((48, 64, 3), np.uint8), ((48, 64), np.uint8),
                                         ((48, 64, 1), np.uint8), ((48, 64, 4), np.uint8),
                                         ((48, 64), np.uint16), ((48, 64), ">u2")])
def test_images_are_png_and_lossless(shape, dtype):
    arr = np.random.default_rng(0).integers(0, 255, shape).astype(dtype)
    spec = spec_of(arr)
    assert spec.is_image
    c, data = codec.encode(spec, arr)
    assert c == "png" and data[:4] == b"\x89PNG"
    np.testing.assert_array_equal(codec.decode(spec, c, data), arr)


def test_stored_png_is_a_true_rgb_png():
    import cv2
    arr = np.zeros((16, 16, 3), np.uint8)
    arr[..., 0] = 200  # red
    _, data = codec.encode(spec_of(arr), arr)
    bgr = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    assert bgr[0, 0, 2] == 200 and bgr[0, 0, 0] == 0


def test_reopen_continues_writing_and_reports_bytes(tmp_path):
    path = tmp_path / "m.ltm"
    img = np.random.default_rng(1).integers(0, 255, (32, 32, 3), dtype=np.uint8)
    with Memory(path, capacity=2) as mem:
        for i in range(5):
            mem.commit(E, i, {"image": img, "label": f"frame {i}", "exposure": 0.5, "n": i})
    with Memory(path, capacity=2) as mem:
        with pytest.raises(OutOfOrderError):  # order holds across sessions
            mem.commit(E, 3, {"image": img, "label": "x", "exposure": 0.5, "n": 3})
        mem.commit(E, 10, {"image": img, "label": "later", "exposure": 0.25, "n": 10})
    with open_ltm(path) as ltm:
        info = ltm.info(E)
        assert info.stored == 6 and info.offered == 6
        assert info.stored_nbytes > 0
        snaps = list(ltm.iter_forward(E))
        assert [s.time_ns for s in snaps] == [0, 1, 2, 3, 4, 10]
        last = snaps[-1]
        assert last["label"] == "later" and last["exposure"] == 0.25 and last["n"] == 10
        np.testing.assert_array_equal(last["image"], img)
        assert ltm.integrity_check() == []


def test_a_file_that_is_not_an_ltm_is_refused_and_untouched(tmp_path):
    junk = tmp_path / "junk.ltm"
    junk.write_bytes(b"this is not sqlite" * 100)
    before = junk.read_bytes()
    with pytest.raises(NotAnLTMError):
        Memory(junk)
    with pytest.raises(NotAnLTMError):
        open_ltm(junk)
    assert junk.read_bytes() == before

    other = tmp_path / "other.db"
    con = sqlite3.connect(other)
    con.execute("CREATE TABLE t (x)")
    con.commit()
    con.close()
    with pytest.raises(NotAnLTMError, match="not a robolethe LTM"):
        Memory(other)
    con = sqlite3.connect(other)
    assert [r[0] for r in con.execute("SELECT name FROM sqlite_master")] == ["t"]
    con.close()


def test_missing_ltm_and_missing_folder(tmp_path):
    with pytest.raises(StoreError):
        open_ltm(tmp_path / "nope.ltm")
    with pytest.raises(StoreError, match="does not exist"):
        Memory(tmp_path / "no" / "such" / "dir.ltm")


def test_wal_mode_and_delete_reclaims_space(tmp_path):
    path = tmp_path / "m.ltm"
    rng = np.random.default_rng(2)
    with Memory(path) as mem:
        for i in range(60):
            mem.commit(E, i, {"image": rng.integers(0, 255, (64, 64, 3), dtype=np.uint8)})
    con = sqlite3.connect(path)  # the journal mode is a property of the file
    try:
        assert con.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    finally:
        con.close()
    with Memory(path) as mem:
        store = mem.store
        store.reclaim()
        before = store.file_size()
        assert store.delete(E, range(0, 50)) == 50
        store.reclaim()
        assert store.file_size() < before * 0.4
        assert store.count(E) == 10 and store.info(E).forgotten_offline == 50


def test_a_decision_about_an_entity_never_stored_is_recorded_not_dropped(tmp_path):
    from robolethe.errors import InvalidIDError
    from robolethe.store import LedgerRow, open_writer

    path = tmp_path / "w.ltm"
    with open_writer(path) as w:
        # given as text, for an entity with no snapshot and no counters in this batch
        w.write(ledger=[LedgerRow("RobotState/Localization/robot/pose", 5, "frequency", 0.01,
                                  0.1, False)])
        with pytest.raises(InvalidIDError):
            w.write(ledger=[LedgerRow("RobotState", 6, "frequency", 0.0, 0.1, False)])
    with open_ltm(path) as ltm:
        rows = list(ltm.ledger())
    assert [(str(r.entity), r.time_ns, r.mechanism, r.kept) for r in rows] == [
        ("RobotState/Localization/robot/pose", 5, "frequency", False)]


def test_a_field_that_fails_to_encode_mid_batch_stores_nothing_of_the_batch(tmp_path,
                                                                            monkeypatch):
    """Images are inserted as their encodings finish (the SQLite work overlaps the pool's);
    a failure at the fifth of eight frames still leaves nothing of the batch, and the writer
    registers the entity afresh on the next write (its caches were rolled back too)."""
    from robolethe.ids import entity_id
    from robolethe.store import open_writer
    from robolethe.store.base import PendingWrite

    rng = np.random.default_rng(0)
    frames = [rng.integers(0, 255, (24, 32, 3), dtype=np.uint8) for _ in range(8)]
    real = codec.encode

    def failing(spec, value):
        if value is frames[4]:
            raise StoreError("disk codec broke")
        return real(spec, value)

    path = tmp_path / "w.ltm"
    eid = entity_id(E)
    with open_writer(path) as w:
        monkeypatch.setattr(codec, "encode", failing)
        with pytest.raises(StoreError, match="codec broke"):
            w.write([PendingWrite(eid, i, {"image": f}) for i, f in enumerate(frames)])
        monkeypatch.setattr(codec, "encode", real)
        with open_ltm(path) as ltm:
            assert E not in {str(e) for e in ltm.entities()}
        assert len(w.write([PendingWrite(eid, 100 + i, {"image": f})
                            for i, f in enumerate(frames)])) == 8
    with open_ltm(path) as ltm:
        assert ltm.count(E) == 8
        for i, img in ltm.data_arrays(E, "image", [100, 104, 107]):
            np.testing.assert_array_equal(img, frames[i - 100])


def test_a_version_3_file_is_read_as_it_is_and_migrated_by_a_writer(tmp_path):
    """Format 4 added the size sample's columns: a reader sees 0 in a version-3 file without
    changing it; a writer adds them and counts from then on."""
    from robolethe.store import schema

    path = tmp_path / "v3.ltm"
    with Memory(path) as mem:
        for i in range(20):
            mem.commit(E, i, {"image": np.full((8, 8, 3), i, np.uint8)})
    con = sqlite3.connect(path)
    for column in ("sampled", "sampled_nbytes"):
        con.execute(f"ALTER TABLE entities DROP COLUMN {column}")
    con.execute("UPDATE meta SET value = '3' WHERE key = 'version'")
    con.commit()
    con.close()
    with open_ltm(path) as ltm:
        info = ltm.info(E)
        assert (info.sampled, info.sampled_nbytes, info.raw_nbytes_sampled) == (0, 0, None)
    con = sqlite3.connect(path)
    assert con.execute("SELECT value FROM meta WHERE key = 'version'").fetchone() == ("3",)
    con.close()
    with Memory(path) as mem:
        for i in range(20, 36):
            mem.commit(E, i, {"image": np.full((8, 8, 3), i, np.uint8)})
    with open_ltm(path) as ltm:
        info = ltm.info(E)
        assert info.sampled == 1 and info.sampled_nbytes > 0  # the 16 new: one sampled
    con = sqlite3.connect(path)
    assert con.execute("SELECT value FROM meta WHERE key = 'version'").fetchone() == (
        str(schema.VERSION),)
    con.close()
