from __future__ import annotations

import pytest
from click.testing import CliRunner

from robolethe import Policy, PolicyError
from robolethe.cli import cli
from robolethe.filters import FrequencyFilter, SimilarityFilter
from robolethe.offline.decay import DecayFilter
from robolethe.offline.encoding import EncodingStep
from robolethe.offline.latent import LatentFilter
from robolethe.policies import preset_names
from robolethe.policy import OfflineSteps


def test_every_table1_row_and_none_ship_as_presets():
    names = preset_names()
    assert names[:17] == ["none"] + [f"table1-{i}" for i in range(1, 17)]
    assert all(n.startswith(("budget-", "tiers-", "sightings-")) for n in names[17:])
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
    assert vision.offline.decay == DecayFilter(a_min=1.679)
    assert vision.offline.latent == LatentFilter(a_min_latent=0.1, n=1)
    assert vision.offline.encoding == EncodingStep("wae", ("image",))
    assert vision.offline.keep_raw and row16.has_offline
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
            assert a.online == b.online and a.offline == b.offline, (number, eid)


def _rule(table: str, body: str) -> str:
    return f"name = 'p'\n[[rule]]\nmatch = '*'\n[[rule]]\nmatch = 'Vision'\n[{table}]\n{body}\n"


@pytest.mark.parametrize("table,body,message", [
    ("rule.offline.decay", "a_min = nan",
     "offline.decay: `a_min` must be a finite number, got nan"),
    ("rule.offline.decay", "a_min = inf", "offline.decay: `a_min` must be a finite number"),
    ("rule.offline.decay", "a_min = -inf", "offline.decay: `a_min` must be a finite number"),
    ("rule.offline.decay", "a_min = true", "offline.decay: `a_min` must be a number, got True"),
    ("rule.offline.decay", "mode = 'age'\nfunction = 'exponential'\na_min = 0.5",
     "offline.decay: age-mode exponential decay needs `tau_s`"),
    ("rule.offline.decay", "mode = 'age'\na_min = 0.5\ntau_s = 'abc'",
     "offline.decay: `tau_s` must be a number, got 'abc'"),
    ("rule.offline.decay", "mode = 'age'\na_min = 0.5\ntau_s = 0", "`tau_s` must be a finite"),
    ("rule.offline.decay", "mode = 'age'\nfunction = 'actr'\na_min = 0.5\nd = 'abc'",
     "offline.decay: `d` must be a number, got 'abc'"),
    ("rule.offline.decay", "mode = 'age'\nfunction = 'actr'\na_min = 0.5\nd = -1",
     "offline.decay: `d` must be a finite number > 0"),
    ("rule.offline.decay", "function = 'actr'\na_min = 0.5", "offline.decay: `function`"),
    ("rule.offline.latent", "a_min_latent = 0.1\nn = 'x'",
     "offline.latent: `n` must be an integer >= 1, got 'x'"),
    ("rule.offline.latent", "a_min_latent = 0.1\nn = 0", "offline.latent: `n` must be an integer"),
    ("rule.offline.latent", "a_min_latent = 0.1\nn = 1.5", "offline.latent: `n`"),
    ("rule.offline.latent", "a_min_latent = -1",
     "offline.latent: `a_min_latent` must be a finite number >= 0, got -1"),
    ("rule.offline.latent", "a_min_latent = nan", "offline.latent: `a_min_latent`"),
    ("rule.offline.latent", "distance = 'mse'\na_min_latent = 0.1\nn = 1",
     "offline.latent: `distance` must be \"cosine\""),
    ("rule.offline.encoding", "encoder = 'vae'", "offline.encoding: `encoder`"),
    ("rule.offline.encoding", "fields = 'image'", "offline.encoding: `fields`"),
    ("rule.offline.encoding", "fields = ['image', 'depth']", "offline.encoding: `fields`"),
    ("rule.offline", "keep_raw = 0", "offline: `keep_raw` must be true or false, got 0"),
    ("rule.online.similarity", "d_min = nan", "online.similarity: `d_min` must be a finite"),
    ("rule.online.similarity", "d_min = 1\nn = 0", "online.similarity: `n` must be an integer"),
    ("rule.online.similarity", "d_min = 1\nn = true", "online.similarity: `n`"),
    ("rule.online.similarity", "d_min = 1\nfields = [1]", "online.similarity: `fields`"),
    ("rule.online.frequency", "delta_wait_ms = inf",
     "online.frequency: `delta_wait_ms` must be a finite number >= 0, got inf"),
    ("rule.online.frequency", "delta_wait_ms = false", "online.frequency: `delta_wait_ms`"),
])
def test_bad_parameters_are_refused_at_load_naming_origin_rule_and_key(table, body, message):
    with pytest.raises(PolicyError) as err:
        Policy.from_toml(_rule(table, body), origin="my.toml")
    assert str(err.value).startswith("my.toml, rule 2, ")
    assert message in str(err.value)


def test_offline_steps_load_as_typed_objects_with_the_classes_defaults():
    p = Policy.from_toml(_rule("rule.offline.decay", "a_min = 1")
                         + "[rule.offline.latent]\na_min_latent = 0\n"
                           "[rule.offline.encoding]\n[rule.offline]\nkeep_raw = false\n")
    steps = p.rule_for("Vision/ImageRGB/cam/rgb").offline
    assert steps == OfflineSteps(DecayFilter(1.0), EncodingStep(), LatentFilter(0.0), False)
    assert isinstance(steps.decay.a_min, float) and steps.decay.d == 0.5  # type: ignore[union-attr]
    assert p.rule_for("Other/A/b/c").offline == OfflineSteps() and p.has_offline
    assert not OfflineSteps(keep_raw=False).has_steps
    lines = p.describe().splitlines()
    assert lines[0] == "*: keep everything"
    assert lines[1] == ("Vision: offline decay normalized exponential a_min=1; offline encoding "
                        "wae on the image field; offline latent cosine a_min_latent=0 n=1; "
                        "keep_raw=false (recall decodes latents)")
    age = Policy.from_toml(_rule("rule.offline.decay",
                                 "mode = 'age'\nfunction = 'actr'\na_min = -2\nd = 0.7"))
    assert "offline decay age actr a_min=-2 d=0.7" in age.describe()


@pytest.mark.parametrize("make", [
    lambda: DecayFilter(a_min=float("nan")),
    lambda: DecayFilter(a_min=1, tau_s=float("inf")),
    lambda: DecayFilter(a_min=1, mode="age", function="exponential"),
    lambda: DecayFilter(a_min=1, d=0),
    lambda: LatentFilter(a_min_latent=-0.1),
    lambda: LatentFilter(a_min_latent=0.1, n=0),
    lambda: LatentFilter(a_min_latent=0.1, distance="mse"),
    lambda: EncodingStep(encoder="pca"),
    lambda: SimilarityFilter(d_min=float("nan")),
    lambda: FrequencyFilter(delta_wait_ms=float("nan")),
    lambda: OfflineSteps(keep_raw=1),  # type: ignore[arg-type]
])
def test_programmatic_construction_is_validated_too(make):
    with pytest.raises(ValueError):
        make()


def test_policy_show_with_a_nan_parameter_is_a_clean_error(tmp_path):
    f = tmp_path / "bad.toml"
    f.write_text("name = 'bad'\n[[rule]]\n[rule.offline.decay]\na_min = nan\n")
    result = CliRunner().invoke(cli, ["policy", "show", str(f)])
    assert result.exit_code == 2
    assert isinstance(result.exception, SystemExit)
    lines = [line for line in result.output.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: ")
    assert "rule 1, offline.decay: `a_min` must be a finite number, got nan" in lines[0]
    assert "Traceback" not in result.output
