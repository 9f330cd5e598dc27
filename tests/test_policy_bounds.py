"""Bounds of every numeric policy key: a value either loads and the policy then runs, or it is
refused at load with one PolicyError line naming the key; never another exception.

The table below lists each key with its documented range (docs/ARCHITECTURE.md §Policy keys
and their limits). Each key is tried at and just past each bound and with the values that
broke loaders before (0, negatives, NaN, infinities, 1e308, 2**64, a 401-digit integer,
booleans, text); whether it loads must agree with the range. What loads is run through a
:class:`~robolethe.Memory` on snapshots at both ends of the time range (0 ns and just below
2**63 ns), then ``sleep``. The same values reach the Python constructors, ``policy show`` and
``sweep --param``.
"""

from __future__ import annotations

import math
import re
import tomllib
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from click.testing import CliRunner

from robolethe import Memory, Policy, PolicyError
from robolethe.budget import (
    MAX_SIZE,
    MAX_SNAPSHOTS_PER_HOUR,
    MIN_SHARE,
    MIN_SNAPSHOTS_PER_HOUR,
    Budget,
)
from robolethe.cli import cli
from robolethe.filters import FrequencyFilter, SimilarityFilter
from robolethe.filters.adaptive import WINDOW_CAPACITY, AdaptiveSimilarityFilter
from robolethe.filters.base import MAX_COUNT, MAX_REFERENCES
from robolethe.filters.sightings import Sightings
from robolethe.io.errors import MapError
from robolethe.io.topicmap import TopicMap
from robolethe.judge.sweep import parse_param
from robolethe.offline.decay import DecayFilter
from robolethe.offline.evict import BudgetError
from robolethe.offline.latent import LatentFilter
from robolethe.offline.sleep import sleep
from robolethe.offline.tiers import TierStep

CAMERA = "Vision/ImageRGB/cam/rgb"
JOINTS = "RobotState/Joints/arm/q"
#: Snapshot times at both ends of what the store holds, so durations meet the extremes.
TIMES = (0, 1, 2, 10**6, 10**9, 10**12, 2**62, 2**63 - 2)
#: 2**63 ns in ms and s: the longest duration.
MAX_MS, MAX_S = 2.0**63 / 1e6, 2.0**63 / 1e9

# --- what each kind of key accepts (the documented contract) -------------------------------


def _real(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _float(v: Any) -> float:
    try:
        return float(v)
    except OverflowError:
        return math.inf


def number(lo: float | None = None, hi: float | None = None, *, lo_open: bool = False,
           hi_open: bool = False) -> Callable[[Any], bool]:
    """A finite number in the range."""
    def ok(v: Any) -> bool:
        if not _real(v) or not math.isfinite(x := _float(v)):
            return False
        return ((lo is None or (x > lo if lo_open else x >= lo))
                and (hi is None or (x < hi if hi_open else x <= hi)))
    return ok


def count(hi: int) -> Callable[[Any], bool]:
    """An integer from 1 to ``hi``."""
    return lambda v: isinstance(v, int) and not isinstance(v, bool) and 1 <= v <= hi


def duration(per_ns: float, *, positive: bool, text: bool = False) -> Callable[[Any], bool]:
    """A duration whose integer ns fit 2**63 (at least 1 ns with ``positive``); with ``text``
    also a unitless number as text (the budget and tiers read "30 s", "5")."""
    def ok(v: Any) -> bool:
        if text and isinstance(v, str) and re.fullmatch(r"\s*[0-9]*\.?[0-9]+\s*", v):
            v = float(v)
        if not number(0, lo_open=positive)(v):
            return False
        ns = _float(v) * per_ns
        return ns < 2.0**63 and (not positive or round(ns) >= 1)
    return ok


def size(lo: int) -> Callable[[Any], bool]:
    """Bytes: a whole number (or a unitless number as text) from ``lo`` to 2**63 − 1."""
    def ok(v: Any) -> bool:
        if isinstance(v, str) and re.fullmatch(r"\s*[0-9]+\s*", v):
            v = int(v)
        if isinstance(v, int) and not isinstance(v, bool):
            return lo <= v <= MAX_SIZE
        return (_real(v) and math.isfinite(x := _float(v)) and x.is_integer()
                and lo <= x < 2.0**63)
    return ok


def floor_value(v: Any) -> bool:
    """A budget floor: a float share in [0, 1], else bytes."""
    return (isinstance(v, float) and 0 <= v <= 1) or size(0)(v)


@dataclass(frozen=True)
class Key:
    """A numeric policy key, how a policy must set up around it, and its range."""

    table: str  # the TOML table, as written: "rule.online.frequency"
    key: str
    ok: Callable[[Any], bool]
    edges: tuple[str, ...]  # TOML values at and just past each bound
    context: str = ""  # the table's other keys
    known: tuple[tuple[str, bool], ...] = ()  # edges ``ok`` does not judge (units, shares)
    extra: str = ""  # the rule's other tables
    match: str = "*"
    build: Callable[..., Any] | None = None  # the Python constructor, for the same bounds

    @property
    def id(self) -> str:
        label = self.context.split("\n")[-1].replace(" ", "") if self.context else ""
        return f"{self.table}.{self.key}" + (f"[{label}]" if label else "")

    @property
    def where(self) -> str:
        """How the message names the table (``online.frequency``, ``budget``)."""
        return self.table.removeprefix("rule.")

    @property
    def literals(self) -> tuple[str, ...]:
        """Every value tried: the edges, the known ones, then the common ones."""
        return tuple(dict.fromkeys((*self.edges, *dict(self.known), *COMMON)))

    def expect(self, literal: str) -> bool:
        """Whether ``literal`` is in range (the documented contract)."""
        known = dict(self.known)
        return known[literal] if literal in known else self.ok(_value(literal))

    def text(self, literal: str) -> str:
        """A policy with this key set to ``literal`` (the table last, after the others)."""
        return (f'name = "fuzz"\n[[rule]]\nmatch = "{self.match}"\n{self.extra}\n'
                f"[{self.table}]\n{self.context}\n{self.key} = {literal}\n")


AUTO = '[rule.online.similarity]\nd_min = "auto"\n'
RATE = "[rule.budget]\nsnapshots_per_hour = 3600\n"
AGE_EXP = 'mode = "age"\nfunction = "exponential"\ntau_s = 10'
ACTR = 'mode = "age"\nfunction = "actr"'


def _decay(context: str) -> Callable[..., Any]:
    kw = dict(line.split(" = ") for line in context.splitlines())
    base = {k: tomllib.loads(f"v = {v}")["v"] for k, v in kw.items()}
    return lambda **given: DecayFilter(**{"a_min": 0.5, **base, **given})


KEYS = [
    Key("rule.online.frequency", "delta_wait_ms", duration(1e6, positive=False),
        (f"{MAX_MS * (1 - 1e-12)!r}", f"{MAX_MS * (1 + 1e-12)!r}", "9223372036854775807"),
        build=FrequencyFilter),
    Key("rule.online.similarity", "d_min", number(0), ("1e300",), "n = 2",
        build=SimilarityFilter),
    Key("rule.online.similarity", "n", count(MAX_REFERENCES), ("64", "65", "2"),
        "d_min = 0.0", build=lambda **kw: SimilarityFilter(0.0, **kw)),
    Key("rule.online.similarity", "n", count(MAX_REFERENCES), ("64", "65"), 'd_min = "auto"',
        extra=RATE, build=lambda **kw: AdaptiveSimilarityFilter(snapshots_per_hour=3600, **kw)),
    *(Key("rule.online.similarity", k, duration(1e9, positive=True),
          ("1e-9", "4e-10", f"{MAX_S * (1 - 1e-12)!r}", f"{MAX_S * (1 + 1e-12)!r}"),
          'd_min = "auto"', extra=RATE,
          build=lambda **kw: AdaptiveSimilarityFilter(snapshots_per_hour=3600, **kw))
      for k in ("window_s", "horizon_s")),
    Key("rule.online.similarity", "gap_exponent", number(0, 10), ("10", "10.000001"),
        'd_min = "auto"', extra=RATE,
        build=lambda **kw: AdaptiveSimilarityFilter(snapshots_per_hour=3600, **kw)),
    Key("rule.online.similarity", "min_gap", number(0, 1, hi_open=True),
        ("0.999999", "1", "1.0"), 'd_min = "auto"', extra=RATE,
        build=lambda **kw: AdaptiveSimilarityFilter(snapshots_per_hour=3600, **kw)),
    *(Key("rule.offline.decay", "a_min", number(0), ("1.679", "-1e-300", "2.718281828"), ctx,
          build=_decay(ctx))
      for ctx in ("", 'function = "ebbinghaus"', AGE_EXP)),
    Key("rule.offline.decay", "a_min", number(), ("-2", "-1e300"), ACTR, build=_decay(ACTR)),
    Key("rule.offline.decay", "tau_s", duration(1e9, positive=True),
        ("1e-9", "4e-10", f"{MAX_S * (1 - 1e-12)!r}", f"{MAX_S * (1 + 1e-12)!r}"),
        'a_min = 0.5\nmode = "age"\nfunction = "exponential"',
        build=_decay('mode = "age"\nfunction = "exponential"')),
    Key("rule.offline.decay", "d", number(0, 10, lo_open=True), ("1e-300", "10", "10.000001"),
        "a_min = -1\n" + ACTR, build=_decay("a_min = -1\n" + ACTR)),
    Key("rule.offline.latent", "a_min_latent", number(0), ("2", "2.5"), match="RobotState",
        build=LatentFilter),
    Key("rule.offline.latent", "n", count(MAX_COUNT), (str(MAX_COUNT), str(MAX_COUNT + 1)),
        "a_min_latent = 0.1", match="RobotState", build=lambda **kw: LatentFilter(0.1, **kw)),
    Key("rule.offline.tiers", "lossy_after", duration(1e9, positive=False, text=True),
        (f"{MAX_S * (1 - 1e-12)!r}", f"{MAX_S * (1 + 1e-12)!r}"),
        known=(('"106751 d"', True), ('"106752 d"', False), ('"1 h"', True),
               ('"-1 h"', False)), build=TierStep),
    Key("rule.offline.tiers", "latent_after", duration(1e9, positive=False, text=True),
        (f"{MAX_S * (1 - 1e-12)!r}", f"{MAX_S * (1 + 1e-12)!r}"),
        extra="[rule.offline.encoding]\n", build=TierStep),
    Key("rule.offline.tiers", "quality", count(100), ("100", "101", "1"), build=TierStep),
    Key("rule.sightings", "min_interval_s", duration(1e9, positive=True),
        ("1e-9", "4e-10", f"{MAX_S * (1 - 1e-12)!r}", f"{MAX_S * (1 + 1e-12)!r}"),
        build=Sightings),
    Key("rule.sightings", "protect", count(MAX_COUNT), (str(MAX_COUNT), str(MAX_COUNT + 1)),
        build=Sightings),
    Key("rule.budget", "bytes", size(1),
        (str(MAX_SIZE), str(MAX_SIZE + 1), "9.2e18", "9.3e18", "1"),
        known=(('"20 GB"', True), ('"9223 PB"', False),
               # a share of the raw bytes: 2**-63 is the smallest
               (f'"{MIN_SHARE * 100 * (1 + 1e-9)!r}%"', True),
               (f'"{MIN_SHARE * 100 * (1 - 1e-9)!r}%"', False), ('"100%"', True),
               ('"100.1%"', False), ('"0%"', False))),
    Key("budget", "bytes", size(1), (str(MAX_SIZE), str(MAX_SIZE + 1), "1")),
    Key("rule.budget", "bytes_per_hour", size(1), (str(MAX_SIZE), str(MAX_SIZE + 1), "1"),
        extra=AUTO),
    Key("rule.budget", "snapshots_per_hour",
        number(MIN_SNAPSHOTS_PER_HOUR, MAX_SNAPSHOTS_PER_HOUR),
        (f"{MIN_SNAPSHOTS_PER_HOUR * (1 + 1e-9)!r}", f"{MIN_SNAPSHOTS_PER_HOUR * (1 - 1e-9)!r}",
         "3.6e12", "3.6000001e12"), extra=AUTO),
    Key("rule.budget", "protect_recent", duration(1e9, positive=False, text=True),
        (f"{MAX_S * (1 - 1e-12)!r}", f"{MAX_S * (1 + 1e-12)!r}"), 'bytes = "1 kB"',
        known=(('"106751 d"', True), ('"106752 d"', False))),
    Key("rule.budget", "floor", floor_value, ("1.0", "1.5", "2.0", str(MAX_SIZE),
                                              str(MAX_SIZE + 1)), 'bytes = "1%"'),
    Key("rule.budget", "fill", number(1), ("1", "0.999", "1e300"), 'bytes = "1%"', extra=AUTO),
]
#: Values that broke loaders before, tried for every key.
COMMON = ("0", "-1", "0.5", "3", "nan", "inf", "-inf", "1e308", "-1e308",
          str(2**64), "1" + "0" * 400, "true", '"5"', "[1]", "-0.0")


def _value(literal: str) -> Any:
    return tomllib.loads(f"v = {literal}")["v"]


@cache
def _encoder() -> Any:
    from robolethe.encoders.wae import TrainedEncoder, WAEConfig

    return TrainedEncoder.untrained(WAEConfig(image_size=16, latent_dim=4, base_channels=4))


def _run(policy: Policy, folder: Path) -> None:
    """Commit a few frames and vectors at the extremes of the time range, flush, then sleep;
    overflow warnings count as failures."""
    path = folder / "m.ltm"
    rng = np.random.default_rng(0)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        warnings.simplefilter("ignore", UserWarning)  # unmet budgets, unmatched rules
        with Memory(path, policy=policy, capacity=2, background=False) as mem:
            for i, t in enumerate(TIMES):
                mem.commit(CAMERA, t, {"image": rng.integers(0, 255, (8, 8, 3), np.uint8),
                                       "labels": "cup,plate" if i % 3 else "cup"})
                mem.commit(JOINTS, t, {"q": rng.normal(size=4)})
            mem.flush()
        if policy.has_offline:
            encodes = any(r.offline.encoding is not None for r in policy.rules)
            try:
                sleep(path, policy, encoder=_encoder() if encodes else None, progress=False,
                      reclaim=False)
            except BudgetError as err:  # a budget below one snapshot: refused on purpose
                assert "smaller than" in str(err)


def _load(k: Key, literal: str) -> Policy | PolicyError:
    try:
        return Policy.from_toml(k.text(literal), origin="fuzz.toml")
    except PolicyError as err:
        return err


@pytest.mark.parametrize("k", KEYS, ids=lambda k: k.id)
def test_every_numeric_key_loads_and_runs_or_is_refused_naming_it(k: Key,
                                                                  tmp_path: Path) -> None:
    ran = 0
    for i, literal in enumerate(k.literals):
        loaded = _load(k, literal)
        want = k.expect(literal)
        if isinstance(loaded, PolicyError):
            text = str(loaded)
            assert not want, f"{k.key} = {literal} refused: {text}"
            assert text.startswith("fuzz.toml") and k.where in text and k.key in text, text
            assert "\n" not in text
        else:
            assert want, f"{k.key} = {literal} loaded, but is out of range"
            folder = tmp_path / str(i)
            folder.mkdir()
            _run(loaded, folder)
            ran += 1
    assert ran >= 2  # a bound and a common value at least


@pytest.mark.parametrize("k", [k for k in KEYS if k.build is not None], ids=lambda k: k.id)
def test_the_python_constructors_hold_the_same_bounds(k: Key) -> None:
    assert k.build is not None
    for literal in k.literals:
        try:
            k.build(**{k.key: _value(literal)})
        except ValueError as err:
            assert not k.expect(literal), f"{k.key}={literal}: {err}"
            assert f"`{k.key}`" in str(err) and "\n" not in str(err)
        else:
            assert k.expect(literal), f"{k.key}={literal} accepted"


def test_a_negative_a_min_is_refused_where_it_would_forget_nothing() -> None:
    for function in ("exponential", "ebbinghaus"):
        with pytest.raises(ValueError, match="forgets nothing"):
            DecayFilter(a_min=-0.5, function=function)
    with pytest.raises(PolicyError, match=r"offline.decay: `a_min` must be >= 0"):
        Policy.from_toml('name = "d"\n[[rule]]\n[rule.offline.decay]\na_min = -1\n')
    # ACT-R's activation is a logarithm: below 0 once a snapshot is used less than once a
    # second; a negative threshold forgets the long unused and keeps the recent.
    actr = DecayFilter(a_min=-2.0, mode="age", function="actr")
    kept, activation = actr.judge(np.array([0, 10**15, 10**15 + 10**9], np.int64))
    assert kept.tolist() == [False, True, True] and activation[0] < -2 < activation[1]
    # The paper's normalised preset keeps a threshold above 1.
    assert DecayFilter(a_min=1.679).a_min == 1.679


def test_eq1_compares_with_at_most_64_references_on_frames(tmp_path: Path) -> None:
    """n = 64 keeps 64 references of 8-bit frames (the kernels' most); 65 is refused."""
    text = 'name = "n"\n[[rule]]\n[rule.online.similarity]\nd_min = 0.0\nn = {}\n'
    with pytest.raises(PolicyError, match=r"`n` must be an integer from 1 to 64, got 65"):
        Policy.from_toml(text.format(65))
    policy = Policy.from_toml(text.format(64))
    rng = np.random.default_rng(1)
    with Memory(tmp_path / "n.ltm", policy=policy, background=False) as mem:
        for i in range(70):
            mem.commit(CAMERA, i + 1, {"image": rng.integers(0, 255, (4, 4, 3), np.uint8)})
        mem.flush()
        assert len(mem.range(CAMERA, 0, 100, with_data=False)) == 70


def test_the_adaptive_controller_bounds_its_other_parameters() -> None:
    """``every`` is not a policy key (it cannot exceed what the window holds), and a share
    or rate needs a target in range."""
    AdaptiveSimilarityFilter(keep_share=0.5, every=WINDOW_CAPACITY)
    for kw, key in (({"every": WINDOW_CAPACITY + 1}, "every"),
                    ({"keep_share": MIN_SHARE / 2}, "keep_share"),
                    ({"keep_share": 1.5}, "keep_share"),
                    ({"snapshots_per_hour": 1e13}, "snapshots_per_hour"),
                    ({"snapshots_per_hour": 1e-9}, "snapshots_per_hour"),
                    ({"bytes_per_hour": 2.0**63}, "bytes_per_hour"),
                    ({"bytes_per_hour": 0.5}, "bytes_per_hour")):
        with pytest.raises(ValueError, match=f"`{key}`"):
            AdaptiveSimilarityFilter(**{"keep_share": 0.5, **kw})
    AdaptiveSimilarityFilter(keep_share=MIN_SHARE)


def test_a_budget_built_in_python_holds_the_same_bounds() -> None:
    Budget(bytes=MAX_SIZE, protect_recent_s=MAX_S * (1 - 1e-12))
    for kw, key in (({"bytes": MAX_SIZE + 1}, "bytes"), ({"floor_bytes": 2**64}, "floor"),
                    ({"bytes_per_hour": MAX_SIZE + 1}, "bytes_per_hour"),
                    ({"protect_recent_s": MAX_S}, "protect_recent"),
                    ({"snapshots_per_hour": 1e13}, "snapshots_per_hour"),
                    ({"bytes_share": MIN_SHARE / 2}, "share")):
        with pytest.raises(ValueError, match=key):
            Budget(**kw)


# --- the command line ----------------------------------------------------------------------


def _one_error_line(result: Any, *words: str) -> None:
    assert result.exit_code == 2, result.output
    assert isinstance(result.exception, SystemExit)
    assert result.output.startswith("error:") and result.output.count("\n") == 1, result.output
    for word in words:
        assert word in result.output, result.output


def test_policy_show_refuses_each_out_of_range_value_in_one_line(tmp_path: Path) -> None:
    runner = CliRunner()
    for i, k in enumerate(KEYS):
        bad = next(lit for lit in k.literals if not k.expect(lit))
        good = next(lit for lit in k.literals if k.expect(lit))
        path = tmp_path / f"p{i}.toml"
        path.write_text(k.text(bad))
        _one_error_line(runner.invoke(cli, ["policy", "show", str(path)]), str(path), k.key)
        path.write_text(k.text(good))
        shown = runner.invoke(cli, ["policy", "show", str(path)])
        assert shown.exit_code == 0 and shown.exception is None, shown.output


@pytest.fixture(scope="module")
def tiny_ltm(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("ltm") / "raw.ltm"
    rng = np.random.default_rng(2)
    with Memory(path, background=False) as mem:
        for i in range(6):
            mem.commit(CAMERA, (i + 1) * 10**8, {"image": rng.integers(0, 255, (8, 8, 3),
                                                                       np.uint8)})
    return path


@pytest.mark.parametrize("params, key", [
    (["frequency.delta_wait_ms=1e308"], "delta_wait_ms"),
    (["frequency.delta_wait_ms=9223372036855"], "delta_wait_ms"),
    (["frequency.delta_wait_ms=" + "9" * 400], "delta_wait_ms"),
    (["similarity.d_min=inf"], "d_min"),
    (["similarity.d_min=1", "similarity.n=65"], "n"),
    (["similarity.d_min=true"], "d_min"),
    (["decay.a_min=-1"], "a_min"),
    (["decay.a_min=nan"], "a_min"),
    (["decay.a_min=0.5", "decay.tau_s=1e308"], "tau_s"),
    (["decay.a_min=0.5", "decay.d=11"], "d"),
    (["frequency._wait_ns=5"], "_wait_ns"),
])
def test_sweep_refuses_an_out_of_range_value_naming_the_key(tiny_ltm: Path, tmp_path: Path,
                                                            params: list[str], key: str) -> None:
    args = [a for p in params for a in ("--param", p)]
    result = CliRunner().invoke(cli, ["sweep", str(tiny_ltm), *args, "-q", "-o",
                                      str(tmp_path / "o")])
    _one_error_line(result, f"`{key}`" if not key.startswith("_") else key)
    assert not (tmp_path / "o").exists()


def test_sweep_runs_at_the_bounds(tiny_ltm: Path, tmp_path: Path) -> None:
    result = CliRunner().invoke(cli, [
        "sweep", str(tiny_ltm), "--param", f"frequency.delta_wait_ms=0,{MAX_MS * (1 - 1e-12)!r}",
        "--param", "similarity.d_min=0,1e300", "--param", "similarity.n=1,64", "-q", "-o",
        str(tmp_path / "o"), "--json"])
    assert result.exit_code == 0 and result.exception is None, result.output
    assert parse_param("frequency.delta_wait_ms=1e308").values == (1e308,)  # checked later


# --- TOML the parser cannot read -----------------------------------------------------------


@pytest.mark.parametrize("value", ["[" * 500 + "]" * 500, "[" * 5000 + "]" * 5000,
                                   "{a = " * 500 + "1" + "}" * 500])
def test_deeply_nested_toml_is_one_error_line(value: str, tmp_path: Path) -> None:
    with pytest.raises(PolicyError) as err:
        Policy.from_toml(f'name = "deep"\nx = {value}\n', origin="deep.toml")
    assert str(err.value).startswith("deep.toml: ") and "\n" not in str(err.value)
    path = tmp_path / "deep.toml"
    path.write_text(f"x = {value}\n")
    _one_error_line(CliRunner().invoke(cli, ["policy", "show", str(path)]), str(path))
    with pytest.raises(MapError) as map_err:
        TopicMap.load(path)
    assert str(map_err.value).startswith(f"{path}: ") and "\n" not in str(map_err.value)


def test_nesting_too_deep_is_named_as_such() -> None:
    with pytest.raises(PolicyError, match=r"^p: nested too deeply"):
        Policy.from_toml("x = " + "[" * 5000 + "]" * 5000, origin="p")
    with pytest.raises(MapError, match=r"^m: nested too deeply"):
        TopicMap.from_toml("x = " + "[" * 5000 + "]" * 5000, origin="m")


def test_a_nested_value_where_a_number_is_wanted_is_named_in_one_short_line() -> None:
    text = ('name = "n"\n[[rule]]\n[rule.online.frequency]\ndelta_wait_ms = '
            + "[" * 100 + "]" * 100 + "\n")
    with pytest.raises(PolicyError, match=r"`delta_wait_ms` must be a number") as err:
        Policy.from_toml(text)
    assert len(str(err.value)) < 200


def test_an_integer_beyond_the_parser_is_refused_in_one_line() -> None:
    for parse, error in ((Policy.from_toml, PolicyError), (TopicMap.from_toml, MapError)):
        with pytest.raises(error, match=r"^f: not valid TOML: .*4300 digits") as err:
            parse("x = " + "9" * 5000, origin="f")
        assert "\n" not in str(err.value)
