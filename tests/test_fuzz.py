"""Bad input, fuzzed: every bad input gets a clear error, never a crash, never a damaged LTM."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from robolethe import (
    InvalidIDError,
    Memory,
    MemoryID,
    OutOfOrderError,
    Policy,
    PolicyError,
    SnapshotError,
    open_ltm,
)
from robolethe.store.check import check_ltm

EXPECTED = (InvalidIDError, SnapshotError, OutOfOrderError)


@given(st.text(max_size=60))
def test_memory_id_parsing_never_crashes(text):
    try:
        mid = MemoryID.parse(text)
    except InvalidIDError as err:
        assert str(err)
    else:
        assert MemoryID.parse(str(mid)) == mid


toml_values = st.recursive(
    st.one_of(st.integers(-5, 5), st.floats(allow_nan=True), st.booleans(), st.text(max_size=8),
              st.sampled_from(["mse", "cosine", "mae", "*", "Vision", "normalized", "age",
                               "actr", "exponential", "image"])),
    lambda children: st.one_of(st.lists(children, max_size=3),
                               st.dictionaries(st.sampled_from(
                                   ["d_min", "n", "distance", "fields", "delta_wait_ms", "a_min",
                                    "mode", "function", "tau_s", "a_min_latent", "keep_raw",
                                    "frequency", "similarity", "decay", "latent", "encoding",
                                    "online", "offline", "match", "x"]), children, max_size=4)),
    max_leaves=12)


def _to_toml(value, key="v"):
    import json
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k} = {_to_toml(v)}" for k, v in value.items()) + "}"
    if isinstance(value, list):
        return "[" + ", ".join(_to_toml(v) for v in value) + "]"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return "nan" if value != value else ("inf" if value == float("inf") else
                                             "-inf" if value == float("-inf") else repr(value))
    if isinstance(value, int):
        return str(value)
    return json.dumps(value)


@given(st.lists(toml_values, max_size=3), st.text(max_size=30))
def test_policy_toml_never_crashes(rules, junk):
    text = 'name = "fuzz"\n' + "".join("[[rule]]\n" + "".join(
        f"{k} = {_to_toml(v)}\n"
        for k, v in (r.items() if isinstance(r, dict) else {"x": r}.items()))
        for r in rules)
    for candidate in (text, junk, text + junk):
        try:
            Policy.from_toml(candidate)
        except PolicyError as err:
            assert str(err)


field_values = st.one_of(
    hnp.arrays(st.sampled_from([np.uint8, np.float32, np.float64, np.int16, np.bool_, np.complex64,
                                np.dtype("U3"), np.dtype("O")]),
               hnp.array_shapes(min_dims=0, max_dims=3, min_side=0, max_side=4)),
    st.integers(-(2**70), 2**70), st.floats(allow_nan=True), st.booleans(), st.text(max_size=5),
    st.none(), st.lists(st.integers(), max_size=3), st.binary(max_size=4))


random_commit = st.tuples(
    st.sampled_from(["RobotState/P/r/q", "Vision/I/c/rgb", "Vision/I", "bad id", "A/B/C/D/E"]),
    st.one_of(st.integers(-3, 40), st.floats(0, 40), st.none()),
    st.one_of(st.dictionaries(st.sampled_from(["q", "image", "bad name", "9x"]), field_values,
                              max_size=2), st.none(), st.integers()))
# Mostly well-formed commits (with the odd NaN, shape change or old time) so that the bad ones
# land on an entity that already holds data.
plausible_commit = st.tuples(
    st.just("RobotState/P/r/q"), st.integers(0, 60),
    st.fixed_dictionaries({"q": hnp.arrays(np.float64, st.sampled_from([(3,), (3,), (3,), (4,)]),
                                           elements=st.floats(-10, 10) | st.just(float("nan")))}))


@settings(max_examples=40)
@given(st.lists(st.one_of(plausible_commit, plausible_commit, random_commit), min_size=1,
                max_size=30))
def test_commit_api_never_crashes_or_damages(tmp_path_factory, commits):
    path = tmp_path_factory.mktemp("fuzz") / "m.ltm"
    policy = Policy.from_toml('name = "f"\n[[rule]]\n[rule.online.similarity]\nd_min = 1.0\n')
    accepted: dict[str, int] = {}
    with Memory(path, policy=policy, capacity=2) as mem:
        for entity, time_ns, fields in commits:
            try:
                mem.commit(entity, time_ns, fields)
            except EXPECTED as err:
                assert str(err)
            else:
                accepted[entity] = accepted.get(entity, 0) + 1
    report = check_ltm(path, deep=True)
    assert report.ok, report.problems
    # Nothing accepted is lost on the way: the policy judged each accepted commit once, and
    # no refused one left a trace.
    with open_ltm(path) as ltm:
        assert {str(e): ltm.info(e).offered for e in ltm.entities()} == accepted
