"""Sightings: the names a robot's perception gave its frames keep the newest view of each,
online (a frame naming something not kept recently passes the filters' veto) and from the
budget (robolethe.filters.sightings, robolethe.offline.evict.sighting_guards)."""

from __future__ import annotations

import numpy as np
import pytest

from robolethe import Memory, Policy, PolicyError, open_ltm
from robolethe.filters.sightings import (
    Sightings,
    format_labels,
    labels_of,
    newest_sightings,
    poses_before,
)
from robolethe.offline.evict import sighting_guards
from robolethe.offline.sleep import sleep

CAM = "Vision/ImageRGB/head_camera/rgb"
POSE = "RobotState/Localization/tiago/global_pose"
S = 1_000_000_000


def test_labels_parse_and_format_round_trip():
    assert labels_of("cup, plate,,") == {"cup", "plate"}
    assert labels_of("") == frozenset() and labels_of(None) == frozenset()
    assert format_labels(["plate", "cup", "cup"]) == "cup,plate"
    assert labels_of(format_labels(["a", "b"])) == {"a", "b"}
    with pytest.raises(ValueError, match="without commas"):
        format_labels(["a,b"])
    with pytest.raises(TypeError, match="as text"):
        labels_of(3)


def test_newest_sightings_marks_the_newest_frames_of_each_name():
    labels = ["cup", "cup,plate", None, "plate", "cup", ""]
    assert newest_sightings(range(6), labels).tolist() == [False, False, False, True, True,
                                                            False]
    assert newest_sightings(range(6), labels, protect=2).tolist() == [
        False, True, False, True, True, False]


def test_poses_before_picks_the_newest_at_or_before_each_frame():
    poses = np.array([10, 20, 30, 40])
    assert poses_before(poses, np.array([25, 30, 5])).tolist() == [True, True, True, False]
    assert not poses_before(poses[:0], np.array([1])).any()


@pytest.mark.parametrize("table,message", [
    ("min_interval_s = 0", "min_interval_s"),
    ("min_interval_s = nan", "min_interval_s"),
    ("protect = 0", "protect"),
    ("protect = true", "protect"),
    ('pose = "RobotState"', "one entity"),
    ('field = ""', "field"),
    ("colour = 1", "unknown keys"),
])
def test_bad_sightings_tables_are_refused_naming_the_key(table, message):
    text = f'name = "x"\n[[rule]]\nmatch = "Vision"\n[rule.sightings]\n{table}\n'
    with pytest.raises(PolicyError, match=message):
        Policy.from_toml(text)


def _chain(interval_s: float = 0.5):
    pol = Policy.from_toml('name = "x"\n[[rule]]\nmatch = "Vision"\n'
                           '[rule.online.frequency]\ndelta_wait_ms = 1000\n'
                           f'[rule.sightings]\nmin_interval_s = {interval_s}\n')
    return pol.chain_for(CAM)


def test_a_name_not_kept_recently_passes_the_filters_veto():
    chain = _chain()
    ms = 1_000_000
    kept = []
    for t_ms, labels in [(0, ""), (100, "cup"), (200, "cup"), (700, "cup"), (750, "cup,plate"),
                         (800, ""), (1300, "plate"), (1400, "plate")]:
        ok, decisions = chain.decide(t_ms * ms, {"image": 1.0, "labels": labels})
        kept.append(ok)
        if ok and decisions[-1].mechanism == "sightings":
            # the veto's row is replaced: every row of a kept snapshot says kept
            assert all(d.kept for d in decisions)
            assert decisions[-1].threshold == 500.0
    # 0 ms: the frequency filter's first; 100: cup never kept; 200: cup kept 100 ms ago;
    # 700: cup 600 ms old; 750: plate new; 1300: plate 550 ms old; 1400: plate 100 ms old
    assert kept == [True, True, False, True, True, False, True, False]


def test_sightings_keep_nothing_more_than_the_filters_without_names():
    chain = _chain()
    verdicts = [chain.decide(t * 100_000_000, {"image": 1.0})[0] for t in range(30)]
    assert verdicts == [t % 10 == 0 for t in range(30)]  # 1 s frequency filter alone


def _memory_with_sightings(path, policy):
    """40 frames at 10 Hz of a changing 48×48 noise image (a lossy codec makes it smaller);
    'cup' seen only at frames 3 and 4, 'plate' at 20..25; a pose at 20 Hz."""
    rng = np.random.default_rng(0)
    with Memory(path, policy=policy, ledger=True) as mem:
        for i in range(80):
            mem.commit(POSE, i * S // 20, {"pose": np.array([i * 0.01, 0.0, 0.0])})
            if i % 2 == 0:
                k = i // 2
                labels = "cup" if k in (3, 4) else "plate" if 20 <= k <= 25 else ""
                mem.commit(CAM, k * S // 10, {
                    "image": rng.integers(0, 255, (48, 48, 3), dtype=np.uint8),
                    "labels": labels})


BUDGET = '''name = "b"
[[rule]]
match = "Vision"
[rule.budget]
bytes = 30000
{extra}
[[rule]]
match = "RobotState"
[rule.budget]
bytes = 400
'''


@pytest.mark.parametrize("pose", [POSE, "auto"])
def test_a_budget_never_evicts_the_newest_sighting_of_a_name_nor_its_pose(tmp_path, pose):
    extra = f'[rule.sightings]\npose = "{pose}"'
    path = tmp_path / "s.ltm"
    _memory_with_sightings(path, Policy.from_toml(BUDGET.format(extra=extra)))
    with open_ltm(path) as ltm:
        assert ltm.count(CAM) == 40
        guards = sighting_guards(ltm, Policy.from_toml(BUDGET.format(extra=extra)))
    assert guards[_id(CAM)].tolist() == [4 * S // 10, 25 * S // 10]
    assert guards[_id(POSE)].tolist() == [8 * S // 20, 50 * S // 20]
    report = sleep(path, Policy.from_toml(BUDGET.format(extra=extra)), now_ns=4 * S)
    assert report.budget is not None
    with open_ltm(path) as ltm:
        cam = ltm.times(CAM).tolist()
        pose = ltm.times(POSE).tolist()
        assert ltm.count(CAM) < 40 and ltm.count(POSE) < 80  # the budgets bit
        assert 4 * S // 10 in cam and 25 * S // 10 in cam
        assert 8 * S // 20 in pose and 50 * S // 20 in pose
        assert ltm.at_or_before(CAM, 4 * S // 10)["labels"] == "cup"
    # without sightings the same budget forgets the lone cup frame
    plain = tmp_path / "p.ltm"
    _memory_with_sightings(plain, Policy.from_toml(BUDGET.format(extra="")))
    sleep(plain, Policy.from_toml(BUDGET.format(extra="")), now_ns=4 * S)
    with open_ltm(plain) as ltm:
        assert not {3 * S // 10, 4 * S // 10} <= set(ltm.times(CAM).tolist())


def _id(text):
    from robolethe.ids import entity_id

    return entity_id(text)


def test_sightings_keep_their_frames_lossless_under_a_lossy_tier(tmp_path):
    policy = Policy.from_toml('name = "t"\n[[rule]]\nmatch = "Vision"\n'
                              '[rule.offline.tiers]\nlossy_after = 0.5\ncodec = "jpeg"\n'
                              '[rule.sightings]\n')
    path = tmp_path / "t.ltm"
    _memory_with_sightings(path, policy)
    sleep(path, policy, now_ns=10 * S)
    with open_ltm(path) as ltm:
        codecs = dict(ltm.field_codecs(CAM, "image"))
    assert codecs[4 * S // 10] != "jpeg" and codecs[25 * S // 10] != "jpeg"
    assert codecs[3 * S // 10] == "jpeg" and codecs[24 * S // 10] == "jpeg"


def test_sightings_policy_replay_needs_the_detections():
    from robolethe.eval import queries as Q

    with pytest.raises(ValueError, match="sightings="):
        Q.policy_lifetimes(_raw_stub(), "sightings-budget-1pct", stream=[])


def _raw_stub():
    from robolethe.eval import queries as Q

    times = {CAM: np.array([0], np.int64), POSE: np.array([0], np.int64)}
    return Q.RawEpisode(path=None, times=times, nbytes={CAM: 1, POSE: 1},
                        pose_xy=np.zeros((1, 2)), vision_id=CAM, pose_id=POSE)


def test_sightings_preset_describes_itself():
    pol = Policy.preset("sightings-budget-1pct")
    assert pol.rule_for(CAM).sightings == Sightings(pose="auto", detections="auto")
    assert "sightings in 'labels'" in pol.describe()
    assert pol.rule_for(POSE).sightings is None


def test_the_viewer_says_why_a_sighting_was_kept():
    from robolethe.viewer.app import reason
    from robolethe.viewer.index import MECHANISMS, LedgerEntry

    assert "sightings" in MECHANISMS
    text = reason(LedgerEntry("sightings", True, 620.0, 500.0, False, None))
    assert "last kept 620 ms before" in text and "min_interval = 500 ms" in text
    assert "no kept snapshot" in reason(LedgerEntry("sightings", True, None, 500.0, False, None))


def test_ground_truth_names_are_the_objects_showing_enough_pixels(tmp_path):
    from robolethe.errors import RoboletheError
    from robolethe.eval.evaluate import NAMES_MIN_PIXELS, ground_truth_names, run_evaluation

    raw = _raw_stub()
    with pytest.raises(RoboletheError, match="no ground_truth.npz"):
        ground_truth_names(tmp_path, raw)
    np.savez(tmp_path / "ground_truth.npz", frame_times_ns=np.array([0], np.int64),
             object_names=np.array(["cup", "box"]),
             visible_pixels=np.array([[NAMES_MIN_PIXELS, NAMES_MIN_PIXELS - 1]], np.int32))
    got = ground_truth_names(tmp_path, raw)
    assert got.objects == ("cup", "box") and got.found.tolist() == [[True, False]]
    np.savez(tmp_path / "ground_truth.npz", frame_times_ns=np.array([5], np.int64),
             object_names=np.array(["cup"]), visible_pixels=np.array([[99]], np.int32))
    with pytest.raises(RoboletheError, match="not those of the raw recording"):
        ground_truth_names(tmp_path, raw)
    with pytest.raises(ValueError, match="names must be one of"):
        run_evaluation(tmp_path, "sightings-budget-1pct", names="oracle")
