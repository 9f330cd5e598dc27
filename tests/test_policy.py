from __future__ import annotations

import pytest

from robolethe import Policy, PolicyError
from robolethe.filters import FrequencyFilter, SimilarityFilter
from robolethe.policy import preset_names


def test_every_table1_row_and_none_ship_as_presets():
    names = preset_names()
    assert names == ["none"] + [f"table1-{i}" for i in range(1, 17)]
    for name in names:
        p = Policy.preset(name)
        assert p.name == name and p.description


def test_table1_parameters_are_the_papers():
    row16 = Policy.preset("table1-16")
    vision = row16.rule_for("Vision/ImageRGB/head_camera/rgb")
    kinds = {type(f): f for f in vision.online}
    assert kinds[FrequencyFilter].delta_wait_ms == 200
    sim = kinds[SimilarityFilter]
    assert (sim.distance, sim.d_min, sim.n, sim.fields) == ("mse", 100.0, 2, ("image",))
    assert vision.offline["decay"]["a_min"] == 1.679
    assert vision.offline["latent"]["a_min_latent"] == 0.1
    row3 = Policy.preset("table1-3").rule_for("Vision/ImageRGB/head_camera/rgb")
    assert row3.online[0].distance == "cosine" and row3.online[0].d_min == 0.1
    assert Policy.preset("table1-1").rule_for("Anything/A/b/c").online[0].delta_wait_ms == 200
    assert not Policy.preset("none").has_online


def test_most_specific_rule_wins():
    p = Policy.from_toml("""
name = "p"
[[rule]]
match = "*"
[rule.online.frequency]
delta_wait_ms = 100
[[rule]]
match = "Vision/ImageRGB"
[rule.online.frequency]
delta_wait_ms = 5
""")
    assert p.rule_for("Vision/ImageRGB/cam/rgb").online[0].delta_wait_ms == 5
    assert p.rule_for("Vision/Depth/cam/d").online[0].delta_wait_ms == 100


@pytest.mark.parametrize("text,match", [
    ("name = ", "not valid TOML"),
    ("description = 'x'", "needs a `name`"),
    ("name='p'\ncolour = 3", "unknown top-level"),
    ("name='p'\n[[rule]]\n[rule.online.frequncy]\ndelta_wait_ms = 1", "unknown online filter"),
    ("name='p'\n[[rule]]\n[rule.online.frequency]\ndelta_wait = 1", "unknown keys"),
    ("name='p'\n[[rule]]\n[rule.online.frequency]\ndelta_wait_ms = -1", "delta_wait_ms"),
    ("name='p'\n[[rule]]\n[rule.online.similarity]\nd_min = 'high'", "must be a number"),
    ("name='p'\n[[rule]]\n[rule.online.similarity]\nd_min = 1\ndistance='l3'", "unknown distance"),
    ("name='p'\n[[rule]]\nmatch='Vi sion'", "bad match"),
    ("name='p'\n[[rule]]\n[rule.offline.decay]\nmode='weekly'\na_min=1", "mode"),
    ("name='p'\n[[rule]]\n[rule.offline.latent]\nn=1", "a_min_latent"),
    ("name='p'\n[[rule]]\nmatch='*'\n[[rule]]\nmatch='*'", "two rules"),
])
def test_bad_policies_are_refused_clearly(text, match):
    with pytest.raises(PolicyError, match=match):
        Policy.from_toml(text)


def test_load_by_name_path_and_unknown(tmp_path):
    f = tmp_path / "mine.toml"
    f.write_text("name = 'mine'\n[[rule]]\n[rule.online.frequency]\ndelta_wait_ms = 10\n")
    assert Policy.load(str(f)).name == "mine"
    assert Policy.load("table1-2").name == "table1-2"
    with pytest.raises(PolicyError, match="unknown policy"):
        Policy.load("table1-99")
    with pytest.raises(PolicyError, match="cannot read"):
        Policy.load(tmp_path / "missing.toml")


def test_experiment_rows_rebuild_the_presets_exactly():
    from robolethe.eval.rows import ROWS, policy_for

    ids = ["Vision/ImageRGB/head_camera/rgb", "RobotState/Localization/tiago/global_pose",
           "Other/A/b/c"]
    for number, row in ROWS.items():
        built, preset = policy_for(row), Policy.preset(f"table1-{number}")
        for eid in ids:
            a, b = built.rule_for(eid), preset.rule_for(eid)
            assert a.online == b.online and dict(a.offline) == dict(b.offline), (number, eid)
