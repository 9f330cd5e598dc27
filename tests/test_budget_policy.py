"""Budgets in policies: ``[budget]`` and ``[rule.budget]`` parsed, checked and explained."""

from __future__ import annotations

import pytest

from robolethe import Policy, PolicyError
from robolethe.budget import Budget
from robolethe.filters import AdaptiveSimilarityFilter

HEAD = "Vision/ImageRGB/head_camera/rgb"
HAND = "Vision/ImageRGB/hand_camera/rgb"


def _policy(top: str = "", vision: str = "", head: str = "") -> str:
    text = "name = 'b'\n"
    if top:
        text += f"[budget]\n{top}\n"
    text += "[[rule]]\nmatch = '*'\n"
    text += "[[rule]]\nmatch = 'Vision'\n"
    if vision:
        text += f"[rule.budget]\n{vision}\n"
    text += "[[rule]]\nmatch = 'Vision/ImageRGB/head_camera'\n"
    if head:
        text += f"[rule.budget]\n{head}\n"
    return text


def test_budgets_parse_into_typed_budgets_at_the_top_and_per_rule():
    p = Policy.from_toml(_policy(top='bytes = "20 GB"\nprotect_recent = "10 min"',
                                 vision='bytes = "15 GiB"\nfloor = "200 MB"'))
    assert p.budget == Budget(bytes=20 * 1000**3, protect_recent_s=600.0)
    vision = p.rule_for("Vision/ImageRGB/x/y")
    assert vision.budget == Budget(bytes=15 * 1024**3, floor_bytes=200 * 1000**2)
    assert p.rule_for("Other/A/b/c").budget is None
    assert p.has_budget


def test_shares_are_allowed_at_the_top_and_in_rules():
    p = Policy.from_toml(_policy(top='bytes = "1%"', vision='bytes = "0.5 %"\nfloor = 0.1'))
    assert p.budget == Budget(bytes_share=0.01)
    assert p.budget_for(HEAD) == Budget(bytes_share=0.005, floor_share=0.1)


def test_a_policy_without_budgets_has_none():
    p = Policy.from_toml(_policy())
    assert p.budget is None and not p.has_budget and p.budget_for(HEAD) is None
    assert not Policy.preset("table1-6").has_budget
    only_rule = Policy.from_toml(_policy(vision='bytes = "1 GB"'))
    assert only_rule.budget is None and only_rule.has_budget


def test_the_most_specific_rule_with_a_budget_wins():
    p = Policy.from_toml(_policy(top='bytes = "20 GB"', vision='bytes = "10 GB"',
                                 head='bytes = "2 GB"'))
    assert p.budget_for(HEAD) == Budget(bytes=2 * 1000**3)
    assert p.budget_for(HAND) == Budget(bytes=10 * 1000**3)
    # The top-level budget caps the whole memory; it is not any rule's.
    assert p.budget_for("Other/A/b/c") is None


def test_a_more_specific_rule_without_a_budget_falls_back_to_the_next_that_has_one():
    p = Policy.from_toml(_policy(vision='bytes = "10 GB"'))
    assert p.rule_for(HEAD).budget is None  # its filters come from the head rule ...
    assert p.budget_for(HEAD) == Budget(bytes=10 * 1000**3)  # ... its budget from Vision


def test_a_catch_all_rule_budget_covers_every_entity():
    text = "name = 'b'\n[[rule]]\nmatch = '*'\n[rule.budget]\nbytes = 1000\n"
    p = Policy.from_toml(text)
    assert p.budget_for("Any/Thing/at/all") == Budget(bytes=1000)


@pytest.mark.parametrize("where,body,key,message", [
    ("top", 'bytes = "20 GBB"', "`bytes`", "unknown size unit 'GBB'"),
    ("vision", 'bytes = "20 gigs"', "`bytes`", "unknown size unit 'gigs'"),
    ("vision", 'protect_recent = "5 mins"', "`protect_recent`", "unknown time unit 'mins'"),
    ("vision", 'bytes_per_hour = "50 MBs"', "`bytes_per_hour`", "unknown size unit 'MBs'"),
    ("top", "bytes = -5", "`bytes`", "not negative"),
    ("vision", 'floor = "-1 MB"', "`floor`", "must be a size"),
    ("vision", "protect_recent = -3", "`protect_recent`", "not negative"),
    ("vision", "snapshots_per_hour = -10", "", "snapshots_per_hour must be > 0"),
    ("vision", "snapshots_per_hour = 'many'", "`snapshots_per_hour`", "must be a number"),
    ("top", 'bytes = "150%"', "`bytes`", "percentage in (0, 100]"),
    ("vision", "bytes = nan", "`bytes`", "must be finite"),
    ("vision", "bytes = true", "`bytes`", "must be a size"),
    ("vision", 'bytes = 0', "", "at least 1 byte"),
])
def test_bad_values_are_refused_naming_the_rule_and_the_key(where, body, key, message):
    text = _policy(top=body) if where == "top" else _policy(vision=body)
    with pytest.raises(PolicyError) as err:
        Policy.from_toml(text, origin="p.toml")
    prefix = "p.toml, budget" if where == "top" else "p.toml, rule 2, budget"
    assert str(err.value).startswith(prefix)
    assert key in str(err.value) and message in str(err.value)


def test_a_floor_above_the_budget_is_refused():
    with pytest.raises(PolicyError, match=r"p.toml, rule 2, budget: the floor .* is above the "
                                          r"budget"):
        Policy.from_toml(_policy(vision='bytes = "1 GB"\nfloor = "2 GB"'), origin="p.toml")


@pytest.mark.parametrize("where", ["top", "vision"])
def test_unknown_budget_keys_are_refused_naming_the_key(where):
    body = 'byte = "1 GB"'
    text = _policy(top=body) if where == "top" else _policy(vision=body)
    with pytest.raises(PolicyError,
                       match=r"budget: unknown keys \['byte'\] \(allowed: age_decay, bytes,"):
        Policy.from_toml(text)


def test_a_budget_that_is_not_a_table_is_refused():
    with pytest.raises(PolicyError, match="budget: `budget` must be a table"):
        Policy.from_toml("name = 'b'\nbudget = '20 GB'\n")
    with pytest.raises(PolicyError, match="rule 1, budget: `budget` must be a table"):
        Policy.from_toml("name = 'b'\n[[rule]]\nmatch = '*'\nbudget = 5\n")


@pytest.mark.parametrize("where", ["top", "vision"])
@pytest.mark.parametrize("rate", ['bytes_per_hour = "50 MB"', "snapshots_per_hour = 600"])
def test_a_rate_no_adaptive_filter_follows_is_refused(where, rate):
    text = _policy(top=rate) if where == "top" else _policy(vision=rate)
    key = rate.split(" ")[0]
    with pytest.raises(PolicyError, match=rf"`{key}` is an online rate, which only an adaptive "
                                          r"similarity filter follows \(`d_min = \"auto\"`"):
        Policy.from_toml(text)


def test_describe_explains_budgets_in_words():
    p = Policy.from_toml(_policy(top='bytes = "20 GB"\nprotect_recent = "10 min"',
                                 vision='bytes = "1%"\nfloor = 0.1'))
    lines = p.describe().splitlines()
    assert lines[0] == "whole memory: budget at most 20 GB stored; the newest 600 s never forgotten"
    assert lines[1] == "*: keep everything"
    assert lines[2] == ("Vision: budget at most 0.01 of the raw data's bytes stored (1 %); no "
                        "entity below 10% of the budget (sizes for its entities together)")
    assert lines[3] == "Vision/ImageRGB/head_camera: keep everything"
    # Without budgets the text is what it always was.
    assert Policy.from_toml(_policy()).describe().splitlines()[0] == "*: keep everything"


# --- d_min = "auto": which budget the adaptive threshold follows --------------------------

AUTO = "[rule.online.similarity]\nd_min = 'auto'\nn = 2\nfields = ['image']\n"


def _auto(top: str = "", vision: str = "", head: str = "", head_auto: bool = True) -> str:
    text = "name = 'a'\n" + (f"[budget]\n{top}\n" if top else "")
    text += "[[rule]]\nmatch = 'Vision'\n" + AUTO + (f"[rule.budget]\n{vision}\n" if vision else "")
    text += "[[rule]]\nmatch = 'Vision/ImageRGB/head_camera'\n" + (AUTO if head_auto else "")
    text += f"[rule.budget]\n{head}\n" if head else ""
    return text


def test_auto_builds_an_adaptive_filter_with_the_rules_targets():
    p = Policy.from_toml(_auto(vision='bytes_per_hour = "50 MB"\nsnapshots_per_hour = 600'))
    (f,) = p.rule_for(HAND).online
    assert f == AdaptiveSimilarityFilter(n=2, fields=("image",), snapshots_per_hour=600.0,
                                         bytes_per_hour=50e6)
    assert f.mechanism == "similarity" and f.wants_sizes


def test_auto_follows_the_most_specific_budget_with_a_target():
    p = Policy.from_toml(_auto(top='bytes = "2%"', vision="snapshots_per_hour = 600",
                               head='bytes = "1 GB"'))
    # The head rule's budget has no rate: its filter follows Vision's, not the top level's.
    (head,) = p.rule_for(HEAD).online
    assert isinstance(head, AdaptiveSimilarityFilter) and head.snapshots_per_hour == 600
    assert head.keep_share is None
    # A top-level rate that every rule's own rate shadows is followed by nothing: refused.
    with pytest.raises(PolicyError, match=r"a.toml, budget: `snapshots_per_hour` is an online "
                                          r"rate.*no rule has one that follows it"):
        Policy.from_toml(_auto(top="snapshots_per_hour = 100",
                               vision="snapshots_per_hour = 600"), origin="a.toml")
    shares = Policy.from_toml(_auto(top='bytes = "2%"', vision='bytes = "1 GB"'))
    (vision,) = shares.rule_for(HAND).online
    assert isinstance(vision, AdaptiveSimilarityFilter) and vision.keep_share == 0.02
    assert vision.snapshots_per_hour is None and not vision.wants_sizes


def test_a_top_level_rate_is_fine_when_an_auto_filter_follows_it():
    p = Policy.from_toml(_auto(top="snapshots_per_hour = 100"))
    assert p.budget is not None and p.budget.snapshots_per_hour == 100


def test_a_rule_rate_needs_an_auto_filter_in_that_rule():
    with pytest.raises(PolicyError, match=r"p.toml, rule 2, budget: `snapshots_per_hour` is an "
                                          r"online rate"):
        Policy.from_toml(_auto(vision="snapshots_per_hour = 600",
                               head="snapshots_per_hour = 60", head_auto=False), origin="p.toml")


@pytest.mark.parametrize("body,message", [
    ("d_min = 'automatic'", r"`d_min` must be a number or \"auto\", got 'automatic'"),
    ("d_min = 'auto'\nsnapshots_per_hour = 5",
     r"unknown keys \['snapshots_per_hour'\] with d_min = \"auto\""),
    ("d_min = 'auto'\nwindow_s = 0", r"`window_s` must be a finite number > 0, got 0"),
    ("d_min = 'auto'\nn = 0", r"`n` must be an integer >= 1"),
    ("d_min = 'auto'\nhorizon_s = nan", r"`horizon_s` must be a finite number"),
])
def test_bad_auto_tables_are_refused_naming_the_key(body, message):
    text = ("name = 'a'\n[[rule]]\nmatch = 'Vision'\n[rule.online.similarity]\n" + body
            + "\n[rule.budget]\nsnapshots_per_hour = 60\n")
    with pytest.raises(PolicyError, match=r"p.toml, rule 1, online.similarity: " + message):
        Policy.from_toml(text, origin="p.toml")


def test_describe_explains_the_adaptive_threshold():
    p = Policy.from_toml("name = 'a'\n[[rule]]\nmatch = 'Vision'\n"
                         "[rule.online.frequency]\ndelta_wait_ms = 100\n" + AUTO
                         + "[rule.budget]\nbytes = '15 GiB'\nbytes_per_hour = '50 MB'\n")
    assert p.describe() == (
        "Vision: frequency δ_wait=100 ms; similarity mse d_min=auto n=2 on image (θ keeps "
        "50 MB per hour per entity; the quantile of 30 s of novelties, surplus repaid over "
        "30 s); budget at most 16.1 GB stored; online at most 50 MB per hour of data (sizes "
        "for its entities together, rates per entity)")


def test_fill_keeps_more_online_than_the_share_and_sleep_evicts_to_it():
    p = Policy.from_toml(_auto(top='bytes = "1%"\nfill = 4'))
    assert p.budget is not None and p.budget.fill == 4 and p.budget.online_share == 0.04
    (f,) = p.rule_for(HAND).online
    assert isinstance(f, AdaptiveSimilarityFilter) and f.keep_share == 0.04
    assert "online keeps 4× that (4 % of the snapshots)" in p.budget.describe()
    # capped at every snapshot
    assert Budget(bytes_share=0.5, fill=3).online_share == 1.0
    # without fill: the share itself (the default)
    plain = Policy.from_toml(_auto(top='bytes = "1%"'))
    assert plain.budget is not None and plain.budget.fill == 1
    (g,) = plain.rule_for(HAND).online
    assert isinstance(g, AdaptiveSimilarityFilter) and g.keep_share == 0.01


@pytest.mark.parametrize("body,message", [
    ('bytes = "1%"\nfill = 0.5', r"fill must be a number >= 1, got 0.5"),
    ('bytes = "1%"\nfill = nan', r"fill must be a number >= 1, got nan"),
    ('bytes = "1%"\nfill = true', r"`fill` must be a number >= 1, got True"),
    ('bytes = "1%"\nfill = "4x"', r"`fill` must be a number >= 1, got '4x'"),
    ('bytes = "1 GB"\nfill = 4', r"fill needs a byte budget given as a share"),
])
def test_bad_fills_are_refused_naming_the_key(body, message):
    with pytest.raises(PolicyError, match=r"p.toml, budget: " + message):
        Policy.from_toml(_auto(top=body), origin="p.toml")
