from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from robolethe.filters import FilterChain, FrequencyFilter, SimilarityFilter
from robolethe.filters.distance import Prepared, distance, reference_distance


@given(st.lists(st.integers(0, 10_000), min_size=1, max_size=80, unique=True),
       st.integers(0, 500))
def test_frequency_kept_times_are_delta_wait_apart(times_ms, delta_wait):
    times = [t * 1_000_000 for t in sorted(times_ms)]
    chain = FilterChain([FrequencyFilter(delta_wait_ms=delta_wait)])
    kept, last = [], None
    for t in times:
        ok, decisions = chain.decide(t, {"x": 1.0})
        if ok:
            kept.append(t)
            last = t
        else:
            # Every rejected snapshot lies within δ_wait of the last kept one.
            assert last is not None and t - last < delta_wait * 1_000_000
            assert decisions[0].mechanism == "frequency"
    assert kept[0] == times[0]
    assert all(b - a >= delta_wait * 1_000_000 for a, b in zip(kept, kept[1:], strict=False))


arrays = hnp.arrays(np.uint8, (4, 5, 3), elements=st.integers(0, 255))


@given(st.lists(arrays, min_size=1, max_size=25), st.sampled_from(["mse", "mae", "cosine"]),
       st.integers(1, 3), st.floats(0, 3000))
def test_similarity_keeps_exactly_what_eq1_keeps(frames, kind, n, d_min):
    if kind == "cosine":
        d_min = d_min / 3000.0
    chain = FilterChain([SimilarityFilter(d_min=d_min, n=n, distance=kind)])
    kept: list[np.ndarray] = []
    for frame in frames:
        ok, decisions = chain.decide(0, {"image": frame})
        refs = kept[-n:]
        if not refs:
            assert ok and decisions[0].score is None
        else:
            mean = sum(reference_distance(kind, frame, r) for r in refs) / len(refs)
            assert decisions[0].score == pytest.approx(mean, rel=1e-9, abs=1e-9)
            if abs(mean - d_min) > 1e-7 * max(1.0, d_min):
                assert ok == (d_min <= mean)
        if ok:
            kept.append(frame)


@given(hnp.arrays(st.sampled_from([np.uint8, np.int16, np.float32, np.float64, np.int64]),
                  hnp.array_shapes(min_dims=1, max_dims=3, max_side=6),
                  elements=st.integers(0, 100)),
       st.sampled_from(["mse", "mae", "cosine"]))
def test_fast_distances_match_plain_numpy(a, kind):
    b = (a[::-1] if a.ndim else a).copy()
    fast = distance(kind, Prepared.of({"v": a}, ["v"]), Prepared.of({"v": b}, ["v"]))
    assert fast == pytest.approx(reference_distance(kind, a, b), rel=1e-9, abs=1e-9)


def test_chain_runs_cheapest_first_and_stops_at_first_rejection():
    chain = FilterChain([SimilarityFilter(d_min=1.0), FrequencyFilter(delta_wait_ms=100)])
    assert [f.mechanism for f in chain.filters] == ["frequency", "similarity"]
    chain.decide(0, {"v": np.zeros(3)})
    ok, decisions = chain.decide(50_000_000, {"v": np.ones(3) * 10})
    assert not ok and [d.mechanism for d in decisions] == ["frequency"]


def test_frequency_state_moves_only_when_the_whole_chain_keeps():
    chain = FilterChain([FrequencyFilter(delta_wait_ms=100), SimilarityFilter(d_min=1.0)])
    assert chain.decide(0, {"v": np.zeros(3)})[0]
    # Passes frequency, fails similarity: "last kept" stays at 0 ...
    assert not chain.decide(150_000_000, {"v": np.zeros(3)})[0]
    # ... so a different snapshot 60 ms later is judged against t=0 and passes.
    assert chain.decide(210_000_000, {"v": np.ones(3) * 5})[0]


def test_similarity_compares_only_the_named_fields():
    f = SimilarityFilter(d_min=1.0, fields=("image",))
    chain = FilterChain([f])
    chain.decide(0, {"image": np.zeros(4), "other": np.zeros(4)})
    ok, _ = chain.decide(1, {"image": np.zeros(4), "other": np.ones(4) * 100})
    assert not ok


@pytest.mark.parametrize("kwargs", [dict(d_min=-1), dict(d_min=1, n=0),
                                    dict(d_min=1, distance="l7"),
                                    dict(d_min=float("nan")), dict(d_min=1, fields=())])
def test_bad_similarity_parameters(kwargs):
    with pytest.raises(ValueError):
        SimilarityFilter(**kwargs)


def test_bad_frequency_parameter():
    with pytest.raises(ValueError):
        FrequencyFilter(delta_wait_ms=-5)


def test_one_zero_vector_rule_for_every_cosine_distance():
    from robolethe.filters.distance import cosine_distance
    from robolethe.offline.latent import LatentFilter

    assert cosine_distance(0.0, 0.0, 0.0) == 0.0  # zero to zero: the same
    assert cosine_distance(0.0, 0.0, 4.0) == 1.0 == cosine_distance(0.0, 4.0, 0.0)
    assert cosine_distance(-4.0, 4.0, 4.0) == 2.0  # opposite
    zero, one = np.zeros(3), np.array([0.0, 3.0, 4.0])
    for a, b, want in ((zero, zero, 0.0), (zero, one, 1.0), (one, zero, 1.0), (one, one, 0.0)):
        assert reference_distance("cosine", a, b) == pytest.approx(want, abs=1e-12)
        assert distance("cosine", Prepared.of({"v": a}, ["v"]),
                        Prepared.of({"v": b}, ["v"])) == pytest.approx(want, abs=1e-12)
    kept, scores = LatentFilter(a_min_latent=0.5).judge(np.stack([zero, zero, one, zero]))
    assert kept.tolist() == [True, False, True, True]
    assert np.isnan(scores[0]) and scores[1:].tolist() == [0.0, 1.0, 1.0]
