"""The online stage under a budget: Eq. 1's novelty against a threshold that follows a rate."""

from __future__ import annotations

from functools import cache

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from robolethe import Memory, Policy, PolicyError
from robolethe.filters import AdaptiveSimilarityFilter, FilterChain, SimilarityFilter
from robolethe.testing.synthetic import IMAGE_ID, StreamConfig, generate

NS = 1_000_000_000


def _auto_policy(budget: str, online: str = "", similarity: str = "") -> Policy:
    return Policy.from_toml(
        "name = 'auto'\n[[rule]]\nmatch = 'Vision'\n" + online
        + f"[rule.online.similarity]\nd_min = 'auto'\nn = 2\nfields = ['image']\n{similarity}\n"
        + f"[rule.budget]\n{budget}\n", origin="auto.toml")


@cache
def _frames(cfg: StreamConfig, offset_s: float = 0.0) -> tuple[tuple[int, np.ndarray], ...]:
    """The camera frames of a generated stream (no joint states), shifted by ``offset_s``."""
    shift = round(offset_s * NS)
    return tuple((t + shift, f["image"]) for e, t, f in generate(cfg) if e == IMAGE_ID)


def _run(chain: FilterChain, frames: tuple[tuple[int, np.ndarray], ...]
         ) -> tuple[np.ndarray, list[tuple[bool, float | None, float | None]]]:
    """Times kept (s) and, per frame, the similarity decision (kept, score, threshold)."""
    kept, decisions = [], []
    for t, image in frames:
        ok, ds = chain.decide(t, {"image": image})
        if ok:
            kept.append(t / NS)
        decisions.append((ds[-1].kept, ds[-1].score, ds[-1].threshold))
    return np.array(kept), decisions


def _count(kept_s: np.ndarray, start_s: float, end_s: float) -> int:
    return int(((kept_s >= start_s) & (kept_s < end_s)).sum())


# A room where the robot looks around: still and panning phases of about a second, 30 Hz.
STATIONARY = StreamConfig(duration_s=300, width=32, height=24, camera_hz=30, joints_hz=0.01,
                          phase_s=1.0)


@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.parametrize("per_hour", [3600.0, 18000.0])
def test_a_stationary_stream_keeps_the_target_rate_after_one_minute(seed, per_hour):
    frames = _frames(StreamConfig(**{**STATIONARY.__dict__, "seed": seed}))
    policy = _auto_policy(f"snapshots_per_hour = {per_hour}")
    kept, _ = _run(policy.chain_for(IMAGE_ID), frames)
    per_s = per_hour / 3600
    # 30 frames per second offered, 1 or 5 kept: within 10 % over the first minute, from the
    # second minute on, and over the five minutes as a whole.
    assert _count(kept, 0, 60) == pytest.approx(per_s * 60, rel=0.10)
    assert _count(kept, 60, 300) == pytest.approx(per_s * 240, rel=0.10)
    assert len(kept) == pytest.approx(per_s * 300, rel=0.10)
    # A single minute varies with how much the robot happened to look around in it.
    assert _count(kept, 60, 120) == pytest.approx(per_s * 60, rel=0.15)


def _new_room() -> tuple[tuple[int, np.ndarray], ...]:
    """Half an hour in a calm room, then half an hour in a new, busier one (three times the
    objects, faster head motion, a noisier camera): the novelty distribution shifts up at
    1800 s."""
    calm = StreamConfig(duration_s=1800, width=16, height=12, camera_hz=10, joints_hz=0.001,
                        seed=0, phase_s=2.0, noise=2.0)
    busy = StreamConfig(duration_s=1800, width=16, height=12, camera_hz=10, joints_hz=0.001,
                        seed=5, phase_s=0.5, noise=8.0, n_objects=120)
    return _frames(calm) + _frames(busy, offset_s=1800)


def test_a_new_room_keeps_more_right_after_the_change_and_the_hour_stays_in_budget():
    frames = _new_room()
    # The stream does what it says: frame-to-frame novelty is far higher in the new room.
    everything, decisions = _run(FilterChain([SimilarityFilter(0.0, fields=("image",))]), frames)
    novelty = np.array([d[1] or 0.0 for d in decisions])
    half = len(novelty) // 2
    assert np.median(novelty[half:]) > 10 * np.median(novelty[:half])

    per_hour = 3600.0
    kept, decisions = _run(_auto_policy(f"snapshots_per_hour = {per_hour}").chain_for(IMAGE_ID),
                           frames)
    per_10s = per_hour / 360
    right_after = _count(kept, 1800, 1810)
    # At least 1.5× the target rate (min_gap = 0.25 caps a burst at 4× it).
    assert right_after >= 1.5 * per_10s
    assert right_after >= 1.5 * _count(kept, 1770, 1800) / 3  # the 10 s before, on average
    assert len(kept) == pytest.approx(per_hour, rel=0.10)
    # Each half hour on its own stays within budget too: the surplus is paid back.
    assert _count(kept, 0, 1800) == pytest.approx(per_hour / 2, rel=0.10)
    assert _count(kept, 1800, 3600) == pytest.approx(per_hour / 2, rel=0.10)
    # The cut-off rose with the room's novelty.
    thetas = np.array([d[2] for d in decisions])
    assert np.median(thetas[half + 600:]) > 1.5 * np.median(thetas[half - 600:half])


def test_the_threshold_in_force_is_in_the_ledger_for_every_decision(tmp_path):
    policy = _auto_policy("snapshots_per_hour = 7200")
    frames = _frames(StreamConfig(duration_s=30, width=32, height=24, joints_hz=0.01))
    with Memory(tmp_path / "m.ltm", policy=policy, capacity=5) as mem:
        for t, image in frames:
            mem.commit(IMAGE_ID, t, {"image": image})
        mem.flush()
        rows = [r for r in mem.store.ledger(IMAGE_ID) if r.mechanism == "similarity"]
        stored = set(mem.store.times(IMAGE_ID).tolist())
    assert len(rows) == len(frames)
    assert all(r.threshold is not None and r.threshold >= 0 for r in rows)
    assert all(r.kept == (r.score is None or r.score >= r.threshold) for r in rows)  # type: ignore[operator]
    assert {r.time_ns for r in rows if r.kept} == stored
    assert len({r.threshold for r in rows}) > 10  # it moves
    assert 60 * 0.5 < len(stored) < 60 * 1.5  # 2 per second for 30 s


def test_a_byte_rate_follows_the_sizes_the_writer_stored(tmp_path):
    policy = _auto_policy('bytes_per_hour = "2 MB"')
    frames = _frames(StreamConfig(duration_s=600, width=32, height=24, camera_hz=10,
                                  joints_hz=0.01, phase_s=1.0))
    with Memory(tmp_path / "m.ltm", policy=policy, capacity=2) as mem:
        for t, image in frames:
            mem.commit(IMAGE_ID, t, {"image": image})
        mem.flush()
        info = mem.store.info(IMAGE_ID)
        chain = mem._states[mem._ids[IMAGE_ID]].chain
    state = chain.states[0]
    raw = frames[0][1].nbytes
    # The writer's reports replaced the uncompressed first guess (PNG stores less) ...
    assert state.reported and state.bytes_per_kept < raw
    assert state.bytes_per_kept == pytest.approx(info.stored_nbytes / info.stored, rel=0.15)
    # ... so the ten minutes stored about a sixth of 2 MB, not a sixth of 2 MB of raw frames.
    assert info.stored_nbytes == pytest.approx(2e6 / 6, rel=0.10)
    assert info.stored > 2e6 / 6 / raw * 1.1


def test_the_frequency_filter_stays_a_hard_ceiling():
    # The budget would allow 10 per second; the frequency filter allows 2.
    policy = _auto_policy("snapshots_per_hour = 36000",
                          online="[rule.online.frequency]\ndelta_wait_ms = 500\n")
    kept, _ = _run(policy.chain_for(IMAGE_ID), _frames(STATIONARY))
    assert np.diff(kept).min() >= 0.5 - 1e-9
    # Budget left unused is not banked: the surplus never goes below one horizon's target.
    assert len(kept) <= 2 * 300


def test_a_share_budget_keeps_that_share_of_the_snapshots_offered():
    policy = _auto_policy('bytes = "5%"')
    frames = _frames(STATIONARY)
    kept, _ = _run(policy.chain_for(IMAGE_ID), frames)
    assert len(kept) == pytest.approx(0.05 * len(frames), rel=0.10)


def test_primed_references_do_not_count_as_kept():
    f = AdaptiveSimilarityFilter(snapshots_per_hour=100)
    chain = FilterChain([f])
    chain.prime(0, {"x": np.zeros(3)})
    state = chain.states[0]
    assert state.kept == 0 and state.surplus == 0 and len(state.similarity.references) == 1
    kept, ds = chain.decide(NS, {"x": np.ones(3)})
    assert kept and ds[0].score == pytest.approx(1.0) and state.kept == 1


@settings(max_examples=30, deadline=None)
@given(st.lists(st.floats(0, 100), min_size=1, max_size=300),
       st.floats(10, 100_000), st.sampled_from(["mse", "mae", "cosine"]))
def test_every_decision_is_novelty_against_the_threshold_it_records(steps, per_hour, kind):
    chain = FilterChain([AdaptiveSimilarityFilter(n=2, distance=kind,
                                                  snapshots_per_hour=per_hour)])
    x = np.ones(4)
    for i, step in enumerate(steps):
        x = x + np.array([step, -step / 2, 1.0, 0.0])
        kept, (d,) = chain.decide(i * NS // 10, {"x": x})
        assert d.mechanism == "similarity" and d.threshold is not None and d.threshold >= 0
        assert kept == d.kept == (d.score is None or d.score >= d.threshold)


def test_a_fixed_d_min_is_the_fixed_filter_as_before():
    p = Policy.from_toml("name = 'f'\n[[rule]]\nmatch = 'Vision'\n[rule.online.similarity]\n"
                         "d_min = 50.0\nn = 2\nfields = ['image']\n")
    (f,) = p.rule_for(IMAGE_ID).online
    assert type(f) is SimilarityFilter and f == SimilarityFilter(50.0, 2, "mse", ("image",))
    frames = _frames(StreamConfig(duration_s=20, width=32, height=24, joints_hz=0.01))
    by_policy, _ = _run(p.chain_for(IMAGE_ID), frames)
    direct, _ = _run(FilterChain([SimilarityFilter(50.0, 2, "mse", ("image",))]), frames)
    assert by_policy.tolist() == direct.tolist()


@pytest.mark.parametrize("budget", ["", "[rule.budget]\nbytes = '1 GB'\nfloor = '1 MB'\n",
                                    "[budget]\nprotect_recent = '5 min'\n"])
def test_auto_without_a_budget_to_follow_is_refused_at_load(budget):
    text = ("name = 'a'\n" + (budget if budget.startswith("[budget]") else "")
            + "[[rule]]\nmatch = 'Vision'\n[rule.online.similarity]\nd_min = 'auto'\n"
            + (budget if budget.startswith("[rule") else ""))
    with pytest.raises(PolicyError, match=r"a.toml, rule 1, online.similarity: d_min = \"auto\" "
                                          r"needs a budget to follow: `snapshots_per_hour`"):
        Policy.from_toml(text, origin="a.toml")


@settings(max_examples=50, deadline=None)
@given(st.lists(st.integers(1, 50), min_size=1, max_size=400), st.integers(1, 300),
       st.integers(1, 40))
def test_the_window_holds_the_newest_novelties_in_time_order(gaps, window, every):
    import robolethe.filters.adaptive as adaptive

    capacity = 64
    old = adaptive.WINDOW_CAPACITY
    adaptive.WINDOW_CAPACITY = capacity  # a small ring, so that it wraps often
    try:
        f = AdaptiveSimilarityFilter(snapshots_per_hour=3600, window_s=window, every=every)
        chain = FilterChain([f])
        times = np.cumsum(gaps) * NS
        offered: list[tuple[int, float]] = []
        for i, t in enumerate(times.tolist()):
            _, (d,) = chain.decide(t, {"x": np.array([float(i % 7), 1.0])})
            if d.score is not None:
                offered.append((t, d.score))
        state = chain.states[0]
        cutoff = int(times[-1]) - window * NS
        values, oldest = f._window(state, cutoff)
        expected = [s for t, s in offered[-capacity:] if t >= cutoff]
        assert values.tolist() == expected
        if expected:
            assert oldest == next(t for t, _ in offered[-capacity:] if t >= cutoff)
    finally:
        adaptive.WINDOW_CAPACITY = old
