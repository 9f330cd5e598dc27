from __future__ import annotations

import numpy as np
import pytest

from robolethe import Memory, Policy, open_ltm
from robolethe.offline.decay import DecayFilter, ebbinghaus
from robolethe.offline.latent import LatentFilter
from robolethe.offline.sleep import SleepError, sleep
from robolethe.testing.synthetic import IMAGE_ID, JOINTS_ID, StreamConfig, generate

POSE = "RobotState/Localization/robot/pose"


def _uniform_ltm(path, n=1000):
    with Memory(path, ledger=False) as mem:
        for i in range(n):
            mem.commit(POSE, i * 10_000_000, {"pose": np.array([i * 0.01, 0.0, 0.0])})


def _policy(offline: str) -> Policy:
    return Policy.from_toml(f'name = "t"\n[[rule]]\nmatch = "*"\n{offline}')


def test_paper_decay_forgets_the_first_51_8_percent(tmp_path):
    path = tmp_path / "m.ltm"
    _uniform_ltm(path, 1001)
    report = sleep(path, "table1-4", progress=False)
    with open_ltm(path) as ltm:
        times = ltm.times(POSE)
    cut = np.log(1.679)  # = 0.5182
    expected = [i * 10_000_000 for i in range(1001) if i / 1000 >= cut]
    assert times.tolist() == expected
    assert report.entities[0].forgotten["decay"] == 1001 - len(expected)
    assert abs(len(expected) / 1001 - (1 - 0.518)) < 0.002


def test_decay_functions():
    f = DecayFilter(a_min=1.0)
    assert f.activation(np.array([0, 5, 10])) == pytest.approx([1, np.exp(0.5), np.e])
    assert ebbinghaus(np.array([1.0, 20.0, 60 * 24.0])) == pytest.approx(
        [1.0, 1.84 / (np.log10(20) ** 1.25 + 1.84), 1.84 / (np.log10(1440) ** 1.25 + 1.84)])
    age = DecayFilter(a_min=0.5, mode="age", function="exponential", tau_s=10.0)
    kept, a = age.judge(np.array([0, 5 * 10**9, 10 * 10**9]), now_ns=10 * 10**9)
    assert a == pytest.approx([np.exp(-1), np.exp(-0.5), 1.0])
    assert kept.tolist() == [False, True, True]
    actr = DecayFilter(a_min=0.0, mode="age", function="actr")
    now = 100 * 10**9
    base = actr.activation(np.array([0]), now_ns=now)
    used = actr.activation(np.array([0]), now_ns=now, uses={0: [90 * 10**9]})
    assert base[0] == pytest.approx(np.log(100 ** -0.5))
    assert used[0] == pytest.approx(np.log(100 ** -0.5 + 10 ** -0.5)) and used[0] > base[0]
    with pytest.raises(ValueError):
        DecayFilter(a_min=1, mode="age", function="exponential")


def test_every_kept_latent_satisfies_eq3_and_every_forgotten_fails():
    rng = np.random.default_rng(0)
    z = np.cumsum(rng.normal(size=(300, 8)), axis=0) * rng.random((300, 1))
    for n in (1, 2, 3):
        f = LatentFilter(a_min_latent=0.05, n=n)
        kept, scores = f.judge(z)
        refs: list[np.ndarray] = []
        for i, v in enumerate(z):
            if refs:
                d = np.mean([1 - v @ r / (np.linalg.norm(v) * np.linalg.norm(r))
                             for r in refs[-n:]])
                assert scores[i] == pytest.approx(d, abs=1e-9)
                assert kept[i] == (0.05 <= d)
            else:
                assert kept[i]
            if kept[i]:
                refs.append(v)
        assert 0 < kept.sum() < len(z)


def test_sleep_with_encoder_latent_filter_and_keep_raw_off(tmp_path, small_encoder):
    path = tmp_path / "m.ltm"
    with Memory(path, ledger=False) as mem:
        for e, t, f in generate(StreamConfig(duration_s=6, seed=2)):
            mem.commit(e, t, f)
    enc = small_encoder  # untrained, 32 px, 16-d
    policy = Policy.from_toml("""
name = "enc"
[[rule]]
match = "Vision"
[rule.offline]
keep_raw = false
[rule.offline.encoding]
encoder = "wae"
[rule.offline.latent]
a_min_latent = 0.0005
[[rule]]
match = "RobotState"
[rule.offline.latent]
a_min_latent = 0.001
""")
    with open_ltm(path) as ltm:
        n_img, n_joint = ltm.count(IMAGE_ID), ltm.count(JOINTS_ID)
    report = sleep(path, policy, encoder=enc, progress=False)
    assert report.encoder_hash == enc.content_hash
    assert report.bytes_after < report.bytes_before
    with open_ltm(path) as ltm:
        kept_img = ltm.count(IMAGE_ID)
        assert 0 < kept_img < n_img
        assert 0 < ltm.count(JOINTS_ID) < n_joint
        assert ltm.encoders()[0].hash == enc.content_hash
        snap = ltm.latest(IMAGE_ID)
        # Raw image gone, recall decodes the latent and says so.
        assert snap.is_reconstruction and snap.reconstructed == {"image"}
        assert snap["image"].shape == (120, 160, 3) and snap["image"].dtype == np.uint8
        assert not ltm.latest(JOINTS_ID).is_reconstruction
        rows = [r for r in ltm.ledger(IMAGE_ID) if r.mechanism == "latent"]
        assert len(rows) == n_img and sum(r.kept for r in rows) == kept_img
    # A second sleep with the same policy has nothing new to judge: nothing changes.
    again = sleep(path, policy, progress=False)
    assert all(not any(e.forgotten.values()) and e.encoded == 0 for e in again.entities)
    with open_ltm(path) as ltm:
        assert ltm.count(IMAGE_ID) == kept_img


def test_second_sleep_judges_only_the_new_stretch(tmp_path):
    path = tmp_path / "m.ltm"
    _uniform_ltm(path, 1000)
    sleep(path, "table1-4", progress=False)
    with open_ltm(path) as ltm:
        after_first = ltm.count(POSE)
    assert sleep(path, "table1-4", progress=False).entities[0].forgotten["decay"] == 0
    with Memory(path, ledger=False) as mem:  # a second episode arrives
        for i in range(1000, 2000):
            mem.commit(POSE, i * 10_000_000, {"pose": np.array([i * 0.01, 0.0, 0.0])})
    sleep(path, "table1-4", progress=False)
    with open_ltm(path) as ltm:
        times = ltm.times(POSE)
    assert (times < 10_000_000_000).sum() == after_first
    assert abs((times >= 10_000_000_000).sum() / 1000 - 0.482) < 0.003


def test_encoding_policy_without_encoder_is_a_clear_error(tmp_path):
    path = tmp_path / "m.ltm"
    with Memory(path, ledger=False) as mem:
        mem.commit(IMAGE_ID, 0, {"image": np.zeros((16, 16, 3), np.uint8)})
    with pytest.raises(SleepError, match="train-encoder"):
        sleep(path, "table1-5", progress=False)
    with open_ltm(path) as ltm:
        assert ltm.count(IMAGE_ID) == 1
