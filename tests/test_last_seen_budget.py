"""Eviction by what a frame last shows (``last_seen`` budgets): the colour words, the loss, the
budget key, and a sleep that keeps the last view of each thing at each place."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from robolethe.budget import Budget
from robolethe.errors import PolicyError
from robolethe.memory import Memory
from robolethe.offline.lastseen import (
    COLOUR_NAMES,
    N_WORDS,
    LastSeen,
    colour_words,
    name_words,
    word_names,
)
from robolethe.offline.sleep import sleep
from robolethe.policy import Policy
from robolethe.recall import open_ltm

S = 1_000_000_000
CAMERA = "Vision/ImageRGB/head_camera/rgb"
POSE = "RobotState/Localization/robot/global_pose"
RED, BLUE, GREEN, YELLOW = (230, 23, 23), (23, 75, 230), (23, 230, 23), (230, 219, 23)


def _frame(colours: tuple[tuple[int, int, int], ...] = (), noise: int = 0,
           seed: int = 0) -> np.ndarray:
    """A grey 64×48 view with touching 10×10 squares of ``colours`` side by side."""
    rng = np.random.default_rng(seed)
    img = np.full((48, 64, 3), 128, np.uint8)
    img[..., 0] = 135  # a tinted grey, as walls are: neither a colour nor white
    if noise:
        img = np.clip(img.astype(int) + rng.integers(-noise, noise + 1, img.shape), 0,
                      255).astype(np.uint8)
    for k, c in enumerate(colours):
        img[20:30, 10 + 10 * k:20 + 10 * k] = c
    return img


def _names(row: np.ndarray) -> set[str]:
    names = word_names()
    return {names[i] for i in np.flatnonzero(row)}


def test_colour_words_name_the_colours_and_which_touch() -> None:
    assert len(word_names()) == N_WORDS == len(COLOUR_NAMES) * (len(COLOUR_NAMES) + 1) // 2
    assert _names(colour_words(_frame((RED, BLUE)))) == {"red", "blue", "red+blue"}
    apart = _frame()
    apart[5:15, 5:15] = RED
    apart[30:40, 40:50] = BLUE
    assert _names(colour_words(apart)) == {"red", "blue"}  # not touching: no pair
    assert _names(colour_words(_frame((GREEN, (242, 242, 242))))) == {"green", "white",
                                                                      "green+white"}


def test_a_grey_view_or_a_non_rgb_image_has_no_words() -> None:
    assert not colour_words(_frame(noise=3)).any()
    assert not colour_words(np.zeros((48, 64), np.uint8)).any()
    assert not colour_words(np.zeros((48, 64, 3), np.float32)).any()


def test_name_words_one_column_per_name() -> None:
    w = name_words(["cup,plate", None, "plate", ""])
    assert w.shape == (4, 2)
    assert w.sum(axis=0).tolist() == [1, 2] or w.sum(axis=0).tolist() == [2, 1]
    assert not w[1].any() and not w[3].any()


def _one_word(n: int) -> np.ndarray:
    w = np.zeros((n, N_WORDS), bool)
    w[:, 0] = True
    return w


def test_the_loss_is_the_history_a_frame_alone_places() -> None:
    # a thing seen at t = 0, 1 (place A), 2 (place B, 3 m away), 3 (A again); now = 4 s
    xy = np.array([[0.0, 0.0], [0.2, 0.0], [3.0, 0.0], [0.1, 0.0]])
    ls = LastSeen(np.arange(4) * S, _one_word(4), xy, 0.5, 4 * S)
    assert [ls.loss(i) for i in range(4)] == [1.0, 0.0, 1.0, 1.0]
    # frame 1 repeats frame 0's place: forgetting it hands t in [1, 2) to frame 0, the same
    assert ls.remove(1) == {0, 2}
    assert ls.loss(0) == 2.0  # frame 0 now answers until frame 2
    assert ls.loss(2) == 1.0  # its previous is frame 0, still another place
    # the scale L is the mean loss when the pass began
    assert ls.scale == pytest.approx(0.75)
    assert ls.value(0, 0.0) == pytest.approx(2.0 / 0.75)


def test_without_a_pose_every_older_answer_is_another_place() -> None:
    ls = LastSeen(np.arange(3) * S, _one_word(3), None, 0.5, 5 * S)
    assert [ls.loss(i) for i in range(3)] == [1.0, 1.0, 3.0]


def test_a_frame_without_words_loses_nothing_and_ties_order_it() -> None:
    w = _one_word(3)
    w[1] = False
    ls = LastSeen(np.arange(3) * S, w, np.zeros((3, 2)), 0.5, 3 * S)
    assert ls.loss(1) == 0.0
    assert 0 < ls.value(1, 5.0) < ls.value(1, float("inf")) < 1e-3


@pytest.mark.parametrize("bad", [0, -1, 1e6, float("nan"), True, "0.5"])
def test_a_bad_place_size_is_one_line_naming_the_key(bad: object) -> None:
    with pytest.raises(PolicyError, match="last_seen"):
        Budget.from_table({"bytes": "1%", "last_seen": bad}, "[rule.budget]")


def test_false_turns_it_off_and_policy_show_says_it() -> None:
    assert Budget.from_table({"bytes": "1%", "last_seen": False}, "b").last_seen_m is None
    on = Budget.from_table({"bytes": "1%", "last_seen": 0.5}, "b")
    assert on.last_seen_m == 0.5
    assert "what they last show" in on.describe() and "0.5 m" in on.describe()


@pytest.mark.parametrize("preset", ["budget-1pct", "budget-0.1pct", "tiers-budget-1pct",
                                    "sightings-budget-1pct"])
def test_the_budget_presets_evict_camera_frames_by_what_they_last_show(preset: str) -> None:
    pol = Policy.load(preset)
    assert pol.budget_for(CAMERA).last_seen_m == 0.5
    assert pol.budget_for(POSE).last_seen_m is None


def test_of_a_run_at_one_place_the_oldest_answers_most() -> None:
    ls = LastSeen(np.arange(5) * S, _one_word(5), np.zeros((5, 2)), 0.5, 5 * S)
    order = []
    while len(order) < 4:
        alive = [i for i in range(5) if i not in order]
        order.append(min(alive, key=lambda i: (ls.loss(i), -i)))
        ls.remove(order[-1])
    assert order == [4, 3, 2, 1]  # the oldest frame is left: it answers [0, now)
    assert ls.loss(0) == 5.0


def _policy(last_seen: str) -> Policy:
    return Policy.from_toml(f"""
name = "camera-budget"
[[rule]]
match = "Vision"
[rule.budget]
bytes = 20000
{last_seen}
[[rule]]
match = "RobotState"
""", origin="test")


def _record(path: Path, policy: Policy) -> None:
    """40 s at 1 Hz: a red-blue thing seen from (0, 0) for 10 s, a green-yellow one from
    (5, 0) for 10 s, then 20 s of bare walls from (10, 0); the pose at every frame."""
    with Memory(path, policy=policy, capacity=0) as mem:
        for i in range(40):
            place, colours = ((0.0, (RED, BLUE)) if i < 10 else (5.0, (GREEN, YELLOW))
                              if i < 20 else (10.0, ()))
            mem.commit(POSE, i * S, {"pose": np.array([place, 0.0, 0.0])})
            mem.commit(CAMERA, i * S, {"image": _frame(colours, noise=2 + i % 5, seed=i)})


def test_sleep_keeps_the_last_view_of_each_thing_at_each_place(tmp_path: Path) -> None:
    pol = _policy("last_seen = 0.5")
    _record(tmp_path / "m.ltm", pol)
    report = sleep(tmp_path / "m.ltm", pol, progress=False)
    with open_ltm(tmp_path / "m.ltm") as ltm:
        kept = (ltm.times(CAMERA) // S).tolist()
        ledger = [(r.time_ns // S, r.mechanism, r.kept) for r in ltm.ledger(CAMERA)]
        stored = ltm.info(CAMERA).stored_nbytes
    assert report.budget is not None and stored <= 20000
    assert 3 <= len(kept) <= 4
    # each thing keeps a view from its place (the oldest of the run: it answers the most
    # history), the bare walls only the newest frame (never evicted)
    assert set(kept) & set(range(10)) and set(kept) & set(range(10, 20)) and 39 in kept
    evicted = {t for t, m, k in ledger if m == "budget" and not k}
    assert evicted == set(range(40)) - set(kept)  # the ledger names every eviction


def test_the_pose_at_each_kept_frame_is_kept_with_it(tmp_path: Path) -> None:
    pol = Policy.from_toml("""
name = "camera-and-pose-budget"
[[rule]]
match = "Vision"
[rule.budget]
bytes = 20000
last_seen = 0.5
[[rule]]
match = "RobotState"
[rule.budget]
bytes = 120
""", origin="test")
    _record(tmp_path / "m.ltm", pol)
    sleep(tmp_path / "m.ltm", pol, progress=False)
    with open_ltm(tmp_path / "m.ltm") as ltm:
        frames, poses = ltm.times(CAMERA).tolist(), ltm.times(POSE).tolist()
        pose_bytes = ltm.info(POSE).stored_nbytes
    assert 3 <= len(frames) <= 4 and pose_bytes <= 120  # five poses of 24 bytes
    # the pose at every kept frame (recorded together), though a run's first pose repeats
    # the next one and the value alone would evict it first
    assert set(frames) <= set(poses)


def test_policy_show_explains_last_seen() -> None:
    from click.testing import CliRunner

    from robolethe.cli import cli

    result = CliRunner().invoke(cli, ["policy", "show", "budget-1pct"])
    assert result.exception is None, result.output
    assert result.exit_code == 0
    assert "last_seen: a camera frame's value is instead" in result.output
    assert "camera frames evicted by what they last show" in result.output
    plain = CliRunner().invoke(cli, ["policy", "show", "table1-6"])
    assert plain.exception is None and "last_seen:" not in plain.output
