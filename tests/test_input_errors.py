"""Bad input gets a clear error naming the field and the value, before any compile."""

import copy
import re

import pytest

import jdem
from jdem import SceneError

BASE = {
    "duration": 0.01,
    "domain": {"length": 0.1, "width": 0.05, "height": 0.1},
    "particles": [
        {
            "kind": "gravel",
            "diameter": 0.01,
            "count": 4,
            "region": {"min": [0.0, 0.0, 0.0], "max": [0.05, 0.05, 0.02]},
        },
        {
            "kind": "water",
            "diameter": 0.006,
            "count": 4,
            "region": {"min": [0.06, 0.0, 0.0], "max": [0.1, 0.05, 0.02]},
        },
    ],
    "contact": {"gravel-gravel": {"kn": 1e4, "mu": 0.5}},
    "water": {"eta_w": 1e3, "eta_g": 1.0, "s_E": 0.01},
}


def scene_with(**changes):
    d = copy.deepcopy(BASE)
    for dotted, value in changes.items():
        node, parts = d, dotted.split("__")
        for part in parts[:-1]:
            node = node[int(part)] if part.isdigit() else node[part]
        if value is None:
            del node[parts[-1]]
        else:
            node[parts[-1]] = value
    return d


CASES = [
    # (changes, regex the message must match: field and value named)
    ({"duraton": 0.1}, r"duraton: unknown key \(did you mean 'duration'\?\)"),
    ({"duration": None}, r"duration: required key is missing"),
    ({"water__eta_x": 1.0}, r"water\.eta_x: unknown key"),
    ({"particles__0__diameter": -0.01}, r"particles\[0\]\.diameter = -0\.01: must be > 0"),
    ({"particles__0__density": 0.0}, r"particles\[0\]\.density = 0\.0: must be > 0"),
    ({"dt": -1e-6}, r"dt = -1e-06: must be > 0"),
    ({"dt": 0.01}, r"dt = 0\.01: above the stable limit [0-9.e-]+ s of the .* contact"),
    ({"particles__0__count": 500}, r"particles\[0\]\.region = .*holds \d+ lattice sites"),
    (
        {"particles__0__packing": "random", "particles__0__count": 400},
        r"particles\[0\]\.region = .*could place only \d+ of 400",
    ),
    (
        {"particles__0__region": {"min": [-0.02, 0.0, 0.0], "max": [0.03, 0.05, 0.02]}},
        r"particle \d+ at .* is outside or through the 'upstream' wall",
    ),
    (
        {"particles__1__region": {"min": [0.0, 0.0, 0.0], "max": [0.05, 0.05, 0.02]}},
        r"particles \d+ and \d+ overlap by [0-9.e-]+ m at start",
    ),
    ({"water": None}, r"water: a \[water\] table .* is required"),
    ({"contact": {}}, r"contact\.gravel-gravel: required"),
    ({"precision": "float16"}, r"precision = 'float16': must be one of 'float32', 'float64'"),
    ({"particles__0__kind": "sand"}, r"particles\[0\]\.kind = 'sand': must be one of"),
    ({"pillars": [{"diameter": 0.01, "x": 0.055}]}, r"pillars\[0\]: give either y"),
    (
        {"pillars": [{"diameter": 0.01, "x": 0.02, "y": [0.005]}]},
        r"particle \d+ .* overlaps pillar 0",
    ),
    (
        {"particles": []},
        r"particles = \[\], logs = \[\]: a scene needs at least one \[\[particles\]\] or "
        r"\[\[logs\]\] block",
    ),
    (
        {"pillars": [{"diameter": 0.01, "x": 0.9, "y": [0.02]}]},
        r"pillars\[0\]\.x = 0\.9: outside the flume length 0\.\.0\.1 m",
    ),
    (
        {"pillars": [{"diameter": 0.01, "x": 0.055, "y": [0.02], "z0": -1.0}]},
        r"pillars\[0\]\.z0 = -1\.0: the pillar foot must lie in the domain height",
    ),
    (
        {"particles__0__region": {"min": [0.0, 0.0, 0.12], "max": [0.05, 0.05, 0.2]}},
        r"particle \d+ at .* is outside or through the open top face of the domain",
    ),
    ({"particles__0__count": 10**9}, r"particles: 1000000004 particles in all, more than"),
    (
        {"particles__0__packing": "random", "particles__0__count": 10**5},
        r"particles\[0\]: 100000 particles with packing = 'random'",
    ),
    ({"particles__0__seed": -1}, r"particles\[0\]\.seed = -1: must be >= 0"),
    ({"neighbor": {"min_capacity": 10**9}}, r"neighbor\.min_capacity = 1000000000: more slots"),
    ({"observe": {"deposit_bin": 1e-30}}, r"observe\.deposit_bin = 1e-30: 1e\+29 bins"),
    ({"dt_safety": 2.0}, r"dt_safety = 2\.0: must be <= 1"),
    (
        {"contact__gravel-gravel__rolling_friction": 1e39},
        r"contact\.gravel-gravel\.mu_roll = inf: must be finite in float32: out of the",
    ),
]


@pytest.mark.parametrize("changes,message", CASES, ids=[next(iter(c)) for c, _ in CASES])
def test_bad_scene_is_refused_with_a_message_naming_field_and_value(changes, message):
    with pytest.raises(SceneError, match=message):
        jdem.load_scene(scene_with(**changes))


def test_the_base_scene_itself_is_valid():
    scene = jdem.load_scene(scene_with())
    assert scene.system.n_gravel == 4 and scene.system.n_water == 4


def test_bad_override_names_the_key():
    with pytest.raises(SceneError, match=r"particles\.7\.count: particles\.7 is not an index"):
        jdem.load_scene(scene_with(), {"particles.7.count": 3})
    with pytest.raises(SceneError, match=r"--set 'duration': expected KEY=VALUE"):
        from jdem.scene import parse_override

        parse_override("duration")


@pytest.mark.parametrize(
    "override,message",
    [
        ({"pillars.0.x": 0.05}, r"override pillars\.0\.x: the scene has no pillars list"),
        ({"particles.0": 5}, r"override particles\.0: particles\.0 is a whole table; set one"),
        ({"particles.0.region.min.1": 0.01}, None),  # one number of a list: allowed
    ],
)
def test_overrides_into_lists_name_what_is_wrong(override, message):
    if message is None:
        assert jdem.load_scene(scene_with(), override).system.n_gravel == 4
        return
    with pytest.raises(SceneError, match=message):
        jdem.load_scene(scene_with(), override)


def test_unknown_scene_name_lists_the_shipped_ones():
    with pytest.raises(SceneError, match=re.escape("shipped: ")):
        jdem.load_scene("sabo_dam_sed")


def test_extreme_impact_warns_about_overlap():
    scene = jdem.load_scene(scene_with(particles__0__velocity=[10.0, 0.0, 0.0]))
    assert any("overlaps" in w and "raise k_n" in w for w in scene.warnings)
    assert not jdem.load_scene(scene_with()).warnings


@pytest.mark.parametrize(
    "argv",
    [
        ["synth", "sabo_dam_seed", "-o", "x.h5", "--members", "0"],
        ["synth", "sabo_dam_seed", "-o", "x.h5", "--every", "-0.1"],
        ["calibrate", "no-such-fit.toml", "--devices", "0"],
    ],
)
def test_counts_and_durations_not_above_zero_are_refused_before_any_work(argv, capsys):
    """The command line names the option and the value (argparse's exit status 2)."""
    from jdem import cli

    with pytest.raises(SystemExit) as exit_:
        cli.main(argv)
    assert exit_.value.code == 2
    value = argv[-1].split(",")[-1]
    assert f"argument {argv[-2]}: {value}: must be > 0" in capsys.readouterr().err


def test_a_negative_noise_is_refused(capsys):
    from jdem import cli

    with pytest.raises(SystemExit) as exit_:
        cli.main(["synth", "sabo_dam_seed", "-o", "x.h5", "--noise", "-1"])
    assert exit_.value.code == 2
    assert "argument --noise: -1: must be >= 0" in capsys.readouterr().err
