from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from robolethe import InvalidIDError, MemoryID
from robolethe.ids import entity_id

names = st.from_regex(r"[A-Za-z0-9_.\-]{1,12}", fullmatch=True)


@given(st.lists(names, min_size=1, max_size=4), st.one_of(st.none(), st.integers(0, 2**63 - 1)))
def test_text_form_round_trips(parts, time_ns):
    if len(parts) < 4:
        time_ns = None
    mid = MemoryID(*parts, time_ns=time_ns)
    assert MemoryID.parse(str(mid)) == mid


def test_levels_and_navigation():
    snap = MemoryID.parse("Vision/ImageRGB/head_camera/rgb@1700000000000000000")
    assert snap.level == "snapshot"
    assert snap.entity_id() == MemoryID.parse("Vision/ImageRGB/head_camera/rgb")
    assert snap.entity_id().level == "entity"
    assert MemoryID.parse("Vision/ImageRGB").level == "core_segment"
    assert MemoryID.parse("Vision/ImageRGB/head_camera").level == "provider_segment"
    assert MemoryID.parse("Vision").level == "memory"
    assert MemoryID.parse("Vision").contains(snap)
    assert not MemoryID.parse("RobotState").contains(snap)
    assert snap.entity_id().with_time(5) == MemoryID.parse("Vision/ImageRGB/head_camera/rgb@5")


@pytest.mark.parametrize("text", [
    "", "/", "Vision/", "Vision//rgb", "a/b/c/d/e", "Vision/Image RGB", "Vision@5",
    "Vision/ImageRGB/head/rgb@", "Vision/ImageRGB/head/rgb@-5", "Vision/ImageRGB/head/rgb@1.5",
    "Vision/ImageRGB/head/rgb@5@6", "Vïsion",
])
def test_malformed_ids_are_rejected_clearly(text):
    with pytest.raises(InvalidIDError) as err:
        MemoryID.parse(text)
    assert str(err.value)


def test_wrong_types_and_levels():
    with pytest.raises(InvalidIDError):
        MemoryID.parse(42)  # type: ignore[arg-type]
    with pytest.raises(InvalidIDError, match="entity is needed"):
        entity_id("Vision/ImageRGB")
    with pytest.raises(InvalidIDError):
        MemoryID("Vision", None, "head")
