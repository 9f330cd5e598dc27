"""Budgeted forgetting offline: ``sleep`` evicts the least valuable snapshots until the memory
fits its budgets (robolethe.offline.evict, robolethe.offline.value)."""

from __future__ import annotations

import shutil
import warnings
from pathlib import Path

import numpy as np
import pytest

from robolethe import Memory, Policy, open_ltm
from robolethe.offline.evict import BudgetError, BudgetWarning, Delete
from robolethe.offline.sleep import sleep
from robolethe.offline.value import EPSILON, EntityValues, age_weights, thumbnail
from robolethe.store import SQLiteWriter
from robolethe.store.check import check_ltm
from robolethe.testing.synthetic import IMAGE_ID, JOINTS_ID, StreamConfig, generate

POSE = "RobotState/Localization/robot/pose"
ARM = "RobotState/Proprioception/robot/arm"
CAM = "Vision/ImageRGB/head_camera/rgb"
MS = 1_000_000


@pytest.fixture(autouse=True)
def _budget_warnings_are_errors():
    """A BudgetWarning a test does not expect fails it."""
    with warnings.catch_warnings():
        warnings.simplefilter("error", BudgetWarning)
        yield


@pytest.fixture(scope="module")
def stream_ltm(tmp_path_factory):
    """Ten seconds of the generated camera (64×48) and joints, everything kept."""
    path = tmp_path_factory.mktemp("stream") / "stream.ltm"
    with Memory(path, ledger=False) as mem:
        for e, t, f in generate(StreamConfig(duration_s=10, width=64, height=48, seed=4)):
            mem.commit(e, t, f)
    return path


@pytest.fixture
def ltm(stream_ltm, tmp_path):
    path = tmp_path / "m.ltm"
    shutil.copy(stream_ltm, path)
    return path


def _policy(top: str = "", rules: str = "") -> Policy:
    text = 'name = "budget"\n'
    if top:
        text += f"[budget]\n{top}\n"
    text += '[[rule]]\nmatch = "*"\n' + rules
    return Policy.from_toml(text)


def _stored(path, entity=None) -> int:
    with open_ltm(path) as ltm:
        ents = ltm.entities() if entity is None else [entity]
        return sum(ltm.info(e).stored_nbytes for e in ents)


def _sizes(path, entity):
    with open_ltm(path) as ltm:
        return ltm.sizes(entity)


def _budget_rows(path, entity=None):
    with open_ltm(path) as ltm:
        return [r for r in ltm.ledger(entity) if r.mechanism == "budget"]


def _vectors_ltm(path, entity, vectors, dt_ms=100):
    with Memory(path, ledger=False) as mem:
        for i, v in enumerate(vectors):
            mem.commit(entity, i * dt_ms * MS, {"v": np.asarray(v, dtype=np.float64)})


# --- the budget is met, and no more than met ----------------------------------------------


def test_a_global_budget_is_met_without_over_evicting(ltm):
    before = _stored(ltm)
    budget = before // 5
    report = sleep(ltm, _policy(f"bytes = {budget}"), progress=False)
    after = _stored(ltm)
    with open_ltm(ltm) as m:
        largest = max(int(m.sizes(e)[1].max()) for e in m.entities())
    assert budget - largest <= after <= budget
    [b] = report.budget
    assert (b.name, b.target_bytes, b.bytes_before, b.bytes_after) == (
        "whole memory", budget, before, after)
    assert b.met and b.evicted == sum(e.forgotten.get("budget", 0) for e in report.entities)
    assert b.raw_bytes_estimate is None  # an absolute budget estimates nothing
    assert report.to_json()["budget"]["budgets"][0]["target_bytes"] == budget
    assert report.seconds["budget"] > 0
    assert check_ltm(ltm).ok, check_ltm(ltm).problems


def test_every_eviction_is_a_ledger_row_with_its_value_and_the_cut_off(ltm):
    report = sleep(ltm, _policy(f"bytes = {_stored(ltm) // 4}"), progress=False)
    rows = _budget_rows(ltm)
    assert len(rows) == report.budget[0].evicted > 0
    assert all(not r.kept and r.score is not None and r.score >= 0 for r in rows)
    assert {r.threshold for r in rows} == {report.budget_cutoff}
    assert max(r.score for r in rows) == pytest.approx(report.budget_cutoff)
    with open_ltm(ltm) as m:
        for r in rows:  # evicted for good
            assert m.at_or_after(r.entity, r.time_ns, with_data=False).time_ns != r.time_ns
    assert check_ltm(ltm).ok


def test_rule_budgets_and_the_global_budget_both_hold(ltm):
    total = _stored(ltm)
    cam = _stored(ltm, IMAGE_ID)
    vision = cam // 10
    # The global budget binds the joints too: it is below what the capped camera plus all
    # joints would hold.
    top = vision + (total - cam) // 2
    policy = _policy(f"bytes = {top}",
                     f'[[rule]]\nmatch = "Vision"\n[rule.budget]\nbytes = {vision}\n')
    report = sleep(ltm, policy, progress=False)
    whole, rule = report.budget
    assert rule.name == "Vision" and [str(e) for e in rule.entities] == [IMAGE_ID]
    largest_img = int(_sizes(ltm, IMAGE_ID)[1].max())
    assert _stored(ltm, IMAGE_ID) <= vision
    assert _stored(ltm) <= top
    assert whole.met and rule.met
    # The global budget is what binds at the end: within one snapshot of its target.
    assert top - largest_img <= _stored(ltm)
    assert report.entities[0].forgotten.get("budget", 0) > 0  # joints paid too
    assert check_ltm(ltm).ok


def _estimate(path) -> int:
    """The raw bytes' estimate, summed over the entities: from the size sample (offered ×
    mean sampled bytes) where it holds enough, else offered × mean stored bytes."""
    from robolethe.offline.evict import MIN_SAMPLED

    total = 0
    with open_ltm(path) as m:
        for e in m.entities():
            i = m.info(e)
            total += (i.raw_nbytes_sampled if i.sampled >= MIN_SAMPLED
                      else round(i.offered * i.stored_nbytes / i.stored))
    return total


def test_the_size_sample_estimates_the_raw_bytes_where_the_kept_ones_would_not(tmp_path):
    """A filter that keeps the frames that compress worst (noise among flat frames): the mean
    of the kept ones says the recording is several times bigger than it is; the size sample
    (every 16th offered frame, kept or not, encoded) is within 20 % of what policy none stores."""
    rng = np.random.default_rng(3)
    noisy = rng.random(800) < 0.2
    flat = np.full((32, 32, 3), 90, np.uint8)

    def frames():
        for i, n in enumerate(noisy):
            img = rng.integers(0, 255, (32, 32, 3), dtype=np.uint8) if n else flat
            yield i * 33 * MS, {"image": img}

    keep_noise = Policy.from_toml('name = "n"\n[[rule]]\nmatch = "*"\n'
                                  '[rule.online.similarity]\nd_min = 100.0\nn = 1\n')
    paths = {}
    for name, pol in (("none", "none"), ("filtered", keep_noise)):
        paths[name] = tmp_path / f"{name}.ltm"
        with Memory(paths[name], policy=pol, ledger=False) as mem:
            for t, f in frames():
                mem.commit(CAM, t, f)
    with open_ltm(paths["none"]) as m:
        truth = m.info(CAM).stored_nbytes
    with open_ltm(paths["filtered"]) as m:
        info = m.info(CAM)
    assert info.sampled == 50 and info.offered == 800
    kept_mean = info.offered * info.stored_nbytes / info.stored
    assert kept_mean > 2 * truth  # the kept ones are the worst-compressing
    assert abs(info.raw_nbytes_sampled - truth) < 0.2 * truth


def test_a_share_of_the_raw_bytes_is_estimated_and_reported(ltm):
    first = _estimate(ltm)
    policy = _policy('bytes = "10%"')
    report = sleep(ltm, policy, progress=False)
    [b] = report.budget
    assert b.raw_bytes_first == first
    # The size sample's estimate does not move with what is kept: the next sleep makes the
    # same one, so it evicts nothing more.
    assert b.raw_bytes_estimate == _estimate(ltm) == first
    assert b.target_bytes == int(0.1 * b.raw_bytes_estimate)
    largest = int(_sizes(ltm, IMAGE_ID)[1].max())
    assert b.target_bytes - largest <= _stored(ltm) <= b.target_bytes
    json_b = report.to_json()["budget"]["budgets"][0]
    assert (json_b["raw_bytes_first"], json_b["raw_bytes_estimate"]) == (
        first, b.raw_bytes_estimate)
    again = sleep(ltm, policy, progress=False)
    assert again.budget[0].evicted == 0
    assert again.budget[0].target_bytes == b.target_bytes


def test_a_second_sleep_with_the_same_budget_evicts_nothing(ltm):
    policy = _policy(f"bytes = {_stored(ltm) // 3}")
    sleep(ltm, policy, progress=False)
    after = _stored(ltm)
    rows = len(_budget_rows(ltm))
    again = sleep(ltm, policy, progress=False)
    assert again.budget[0].evicted == 0 and again.budget_cutoff is None
    assert _stored(ltm) == after and len(_budget_rows(ltm)) == rows
    assert all("budget" not in e.forgotten for e in again.entities)


# --- hard constraints ---------------------------------------------------------------------


def test_protect_recent_is_never_touched(ltm):
    with open_ltm(ltm) as m:
        newest = {e: int(m.times(e)[-1]) for e in m.entities()}
        recent = {e: m.times(e)[m.times(e) >= newest[e] - 3_000 * MS].tolist()
                  for e in m.entities()}
    with pytest.warns(BudgetWarning, match="not met"):
        report = sleep(ltm, _policy('bytes = 1000\nprotect_recent = "3 s"'), progress=False)
    with open_ltm(ltm) as m:
        for e, times in recent.items():
            kept = set(m.times(e).tolist())
            assert set(times) <= kept
            assert kept == set(times)  # the budget took everything else
    [b] = report.budget
    assert not b.met and "protect_recent" in b.warning
    assert b.protected_bytes == b.bytes_after > 1000
    assert check_ltm(ltm).ok


def test_the_newest_snapshot_of_each_entity_is_always_kept(ltm):
    with pytest.warns(BudgetWarning, match="not met"):
        sleep(ltm, _policy("bytes = 2000"), progress=False)
    with open_ltm(ltm) as m:
        assert [m.count(e) for e in m.entities()] == [1, 1]


def test_floors_are_respected(tmp_path):
    path = tmp_path / "m.ltm"
    rng = np.random.default_rng(0)
    _vectors_ltm(path, POSE, rng.normal(size=(200, 3)))
    # The arm is very redundant (identical states): without a floor it would go first.
    with Memory(path, ledger=False) as mem:
        for i in range(200):
            mem.commit(ARM, i * 100 * MS, {"v": np.zeros(3)})
    per = int(_sizes(path, ARM)[1][0])
    floor = 60 * per  # each entity of the rule keeps at least this
    total = _stored(path)
    policy = _policy(rules=f'[[rule]]\nmatch = "RobotState"\n[rule.budget]\n'
                           f'bytes = {total // 2}\nfloor = {floor}\n')
    sleep(path, policy, progress=False)
    assert _stored(path) <= total // 2
    assert _stored(path, ARM) == floor  # evicted first, down to the floor and no further
    assert _stored(path, POSE) >= floor
    with open_ltm(path) as m:
        assert m.count(ARM) == 60 and m.count(POSE) < 200  # the pose paid the rest


# --- the least valuable go first ----------------------------------------------------------


def test_a_run_of_identical_states_is_evicted_before_distinct_ones(tmp_path):
    path = tmp_path / "m.ltm"
    rng = np.random.default_rng(1)
    distinct = rng.normal(size=(30, 4)) * 3
    run = np.repeat(distinct[10:11], 20, axis=0)  # the 11th state held for 20 samples
    vectors = np.concatenate([distinct[:11], run, distinct[11:]])
    _vectors_ltm(path, POSE, vectors)
    sizes = _sizes(path, POSE)[1]
    n = len(vectors)
    sleep(path, _policy(f"bytes = {sizes.sum() - sizes[10:30].sum()}"), progress=False)
    with open_ltm(path) as m:
        kept = (m.times(POSE) // (100 * MS)).tolist()
    # The run of 21 equal states (10 … 30) lost 20; every distinct state stays. The newest of
    # the run stays: redundancy is measured against the newer kept neighbour, and only the
    # run's last state differs from the one after it (the newest view answers "last seen").
    run_kept = [t for t in kept if 10 <= t <= 30]
    assert run_kept == [30]
    assert [t for t in kept if not 10 <= t <= 30] == [*range(10), *range(31, n)]


def test_identical_frames_are_evicted_before_distinct_ones(tmp_path):
    path = tmp_path / "m.ltm"
    rng = np.random.default_rng(2)
    scenes = [rng.integers(0, 256, (24, 32, 3), dtype=np.uint8) for _ in range(12)]
    frames = [*scenes[:6], *([scenes[6]] * 15), *scenes[7:]]
    with Memory(path, ledger=False) as mem:
        for i, f in enumerate(frames):
            mem.commit(CAM, i * 33 * MS, {"image": f})
    times, sizes = _sizes(path, CAM)
    # The run is frames 6 … 20; 14 of them must go (equal frames: which one stays is the gap
    # weight's choice), every distinct scene stays.
    run = set(times[6:21].tolist())
    budget = int(sizes.sum() - sizes[6:20].sum())
    report = sleep(path, _policy(f"bytes = {budget}"), progress=False)
    with open_ltm(path) as m:
        kept = set(m.times(CAM).tolist())
    assert len(kept & run) == 1
    assert kept - run == set(times.tolist()) - run
    assert report.budget[0].evicted == 14
    # Identical frames had no redundancy but ε: their values are tiny (times the gap weight:
    # the hole of the 15-frame run, in units of the mean spacing).
    assert report.budget_cutoff < 15 * 10 * EPSILON


def test_recalled_snapshots_survive_over_equal_unrecalled_ones(tmp_path):
    path = tmp_path / "m.ltm"
    rng = np.random.default_rng(3)
    states = rng.normal(size=(20, 3)) * 2
    _vectors_ltm(path, POSE, np.repeat(states, 3, axis=0))  # each state three times
    times, sizes = _sizes(path, POSE)
    # In each triple the newest differs from what follows and stays; the two older ones are
    # equally redundant (a newer equal one is kept). Recall the oldest (the lower age weight).
    recalled = times[0::3]
    with SQLiteWriter(path, create=False) as store:
        store.record_uses([(store.entities()[0], int(t), int(times[-1])) for t in recalled])
    # Ten to go: with the power-law age weight the oldest go first, and a recall doubles a
    # snapshot's value, so among the early triples the middle ones go and not the recalled.
    per = int(sizes.max())
    assert (sizes == per).all()
    sleep(path, _policy(f"bytes = {(len(times) - 10) * per}"), progress=False)
    with open_ltm(path) as m:
        kept = set(m.times(POSE).tolist())
    assert set(recalled.tolist()) <= kept
    assert set(times[2::3].tolist()) <= kept  # the newest of each triple
    assert set(times) - kept == set(times[1::3][:10].tolist())  # the ten oldest middle ones


def test_value_is_redundancy_times_age_times_use():
    times = np.array([0, 10, 20, 30, 40]) * MS
    feats = np.array([[0.0], [0.0], [1.0], [3.0], [3.0]])
    v = EntityValues(times, feats, "mse", uses={20 * MS: [50 * MS, 60 * MS]})
    d = v.consecutive()
    assert d.tolist() == [0.0, 1.0, 4.0, 0.0]
    m = d.mean()
    assert v.scale == m
    age = age_weights(times)
    # ACT-R's power law, ages from the newest plus one spacing (10 ms), the oldest 1
    assert age.tolist() == pytest.approx([(50 / (50 - 10 * i)) ** 0.5 for i in range(5)])
    assert age[0] == 1.0 and age[-1] == pytest.approx(5 ** 0.5)
    # x_2 sits between distances 1 (before) and 4 (after): the newer side counts; used twice.
    assert v.value(2, 1.0, 4.0) == pytest.approx((EPSILON + 4 / m) * age[2] * 3)
    assert v.value(0, None, 0.0) == pytest.approx(EPSILON * 1.0)
    assert v.value(4, 0.0, None) == pytest.approx(EPSILON * age[4])  # the newest: the older side
    assert v.value(4, None, None) == float("inf")  # the last one left
    assert v.terms(2, 1.0, 4.0)["use_weight"] == 3.0
    assert v.terms(2, 1.0, 4.0)["redundancy"] == pytest.approx(EPSILON + 4 / m)
    cos = EntityValues(times[:3], np.array([[1.0, 0], [1.0, 0], [0, 1.0]]), "cosine")
    assert cos.consecutive() == pytest.approx([0.0, 1.0])
    assert cos.distance(0, 2) == pytest.approx(1.0)


def test_thumbnails_are_small_grey_and_normalised():
    img = np.zeros((120, 160, 3), np.uint8)
    img[:, 80:] = 255
    t = thumbnail(img)
    assert t.shape == (16 * 12,) and t.dtype == np.float32
    assert t.min() == 0.0 and t.max() == pytest.approx(1.0)
    grey16 = np.full((48, 64), 65535, np.uint16)
    assert thumbnail(grey16) == pytest.approx(np.ones(192))


# --- encoded entities, keep_raw off -------------------------------------------------------


def test_with_latents_and_keep_raw_off_the_budget_counts_what_stays(tmp_path, small_encoder):
    path = tmp_path / "m.ltm"
    with Memory(path, ledger=False) as mem:
        for e, t, f in generate(StreamConfig(duration_s=4, width=64, height=48, seed=5)):
            if e == IMAGE_ID:
                mem.commit(e, t, f)
    enc = small_encoder  # untrained, 32 px, 16-d
    budget = 6000
    policy = _policy(f"bytes = {budget}",
                     '[[rule]]\nmatch = "Vision"\n[rule.offline]\nkeep_raw = false\n'
                     '[rule.offline.encoding]\nencoder = "wae"\n')
    report = sleep(path, policy, encoder=enc, progress=False)
    times, sizes = _sizes(path, IMAGE_ID)
    assert budget - sizes.max() <= sizes.sum() <= budget  # latents only: 64 bytes each
    assert report.entities[0].raw_dropped > 0 and report.budget[0].evicted > 0
    assert check_ltm(path).ok


# --- what cannot be met is said -----------------------------------------------------------


def test_a_budget_smaller_than_one_snapshot_is_refused_before_anything_is_forgotten(ltm):
    with open_ltm(ltm) as m:
        counts = {e: m.count(e) for e in m.entities()}
    policy = _policy("bytes = 10", "[rule.offline.decay]\na_min = 2.0\n")
    with pytest.raises(BudgetError, match="smaller than the smallest snapshot"):
        sleep(ltm, policy, progress=False)
    with open_ltm(ltm) as m:  # not even the decay ran
        assert {e: m.count(e) for e in m.entities()} == counts


def test_a_share_smaller_than_one_snapshot_warns_and_evicts_nothing(tmp_path):
    path = tmp_path / "m.ltm"
    _vectors_ltm(path, POSE, np.arange(20.0)[:, None])
    with pytest.warns(BudgetWarning, match="too little for the share"):
        report = sleep(path, _policy('bytes = "1%"'), progress=False)
    assert not report.budget[0].met and report.budget[0].evicted == 0
    with open_ltm(path) as m:
        assert m.count(POSE) == 20


def test_a_rule_budget_for_an_entity_that_never_appears_warns(ltm):
    policy = _policy(rules='[[rule]]\nmatch = "Vision/Depth"\n[rule.budget]\nbytes = "1 MB"\n')
    with pytest.warns(BudgetWarning, match="covers no entity"):
        report = sleep(ltm, policy, progress=False)
    [b] = report.budget
    assert b.entities == [] and b.evicted == 0
    with open_ltm(ltm) as m:
        assert m.count(IMAGE_ID) == 300 and m.count(JOINTS_ID) == 1000


# --- transactions -------------------------------------------------------------------------


def test_a_failure_mid_pass_leaves_each_entity_whole(ltm, monkeypatch):
    calls = []
    real = Delete.commit

    def dies_on_the_second(self, store, entity, chosen, ledger):
        calls.append(entity)
        if len(calls) == 2:
            raise KeyboardInterrupt  # as a kill between two entities' transactions
        return real(self, store, entity, chosen, ledger)

    with open_ltm(ltm) as m:
        before = {e: m.count(e) for e in m.entities()}
    policy = _policy(f"bytes = {_stored(ltm) // 5}")
    monkeypatch.setattr(Delete, "commit", dies_on_the_second)
    with pytest.raises(KeyboardInterrupt):
        sleep(ltm, policy, progress=False)
    monkeypatch.undo()
    first, second = calls
    with open_ltm(ltm) as m:
        assert m.count(second) == before[second]  # untouched
        assert m.count(first) < before[first]  # done, with its rows
        assert len([r for r in m.ledger(first) if r.mechanism == "budget"]) == (
            before[first] - m.count(first))
    assert check_ltm(ltm).ok
    report = sleep(ltm, policy, progress=False)  # the next sleep finishes the job
    assert report.budget[0].met and _stored(ltm) <= policy.budget.bytes
    assert check_ltm(ltm).ok


# --- the step interface: a demotion goes before the deletion ------------------------------


def test_a_demotion_step_goes_before_deletion(tmp_path):
    from robolethe.offline.evict import evict_to_budget

    class HalveOnce:
        """A stand-in demotion: saves 90 % of a snapshot's bytes, keeps it (records only)."""

        mechanism = "budget_demote"
        removes = False

        def __init__(self):
            self.done: list[int] = []

        def evict(self, candidate):
            return candidate.nbytes * 9 // 10

        def commit(self, store, entity, chosen, ledger):
            self.done += [c.time_ns for c in chosen]
            assert all(r.mechanism == "budget_demote" and not r.kept for r in ledger)
            return len(chosen)

    path = tmp_path / "m.ltm"
    rng = np.random.default_rng(5)
    _vectors_ltm(path, POSE, rng.normal(size=(100, 4)))
    total = _stored(path)
    demote = HalveOnce()
    with SQLiteWriter(path, create=False) as store:
        done = evict_to_budget(store, _policy(f"bytes = {total // 20}"),
                               steps=(demote, Delete()))
    deleted = [r.time_ns for r in _budget_rows(path)]
    # Deleting a demoted snapshot saves a tenth of what demoting another does: every
    # snapshot (but the newest, protected) is demoted first, then the least valuable go.
    assert len(demote.done) == 99
    assert 0 < len(deleted) < 99 and set(deleted) <= set(demote.done)
    [b] = done.budgets
    assert b.met and b.bytes_after <= total // 20


def test_sleep_prints_what_each_budget_did(tmp_path: Path) -> None:
    import subprocess
    import sys

    from robolethe import Memory
    from robolethe.testing.synthetic import StreamConfig, generate

    ltm = tmp_path / "b.ltm"
    with Memory(ltm, policy="table1-1") as mem:
        for entity, t, fields in generate(StreamConfig(duration_s=20, width=32, height=24)):
            mem.commit(entity, t, fields)
    policy = tmp_path / "b.toml"
    policy.write_text('name = "tiny"\n[budget]\nbytes = "20 kB"\n')
    done = subprocess.run([sys.executable, "-m", "robolethe.cli", "sleep", str(ltm),
                           "--policy", str(policy)], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    line = next(x for x in done.stdout.splitlines() if x.startswith("budget whole memory"))
    assert "of 20 kB" in line and "evicted" in line


def test_without_a_size_sample_the_share_follows_the_stored_mean_as_before(ltm):
    """A file written before format 4 has no size sample: the estimate is offered × mean
    stored bytes, re-estimated over what the pass keeps."""
    import sqlite3

    con = sqlite3.connect(ltm)
    con.execute("UPDATE entities SET sampled = 0, sampled_nbytes = 0")
    con.commit()
    con.close()
    first = _estimate(ltm)
    with open_ltm(ltm) as m:
        assert all(m.info(e).raw_nbytes_sampled is None for e in m.entities())
    report = sleep(ltm, _policy('bytes = "10%"'), progress=False)
    [b] = report.budget
    assert b.raw_bytes_first == first
    assert b.raw_bytes_estimate == _estimate(ltm) != first  # the mean moved with evictions
