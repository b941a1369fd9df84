"""The gravel column collapse: its observables (gravel_front, gravel_top) on hand-computable
arrangements, their smooth forms, the shipped data set against the published laws and its
build command, and the scene's aspect ratios as overrides."""

import re
import shlex
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

from jdem import cli, observe
from jdem.calibrate.fit import check_names
from jdem.calibrate.spec import FitError, load_fit
from jdem.data import OBSERVABLES, read_measured
from jdem.scene import load_scene
from jdem.system import GRAVEL, WATER

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "calibration/data/lube_2005_collapse.h5"
CSV = ROOT / "calibration/data/lube_2005_collapse.csv"

# five gravel spheres and two water particles (which neither observable may see)
KIND = jnp.array([GRAVEL, GRAVEL, WATER, GRAVEL, GRAVEL, WATER, GRAVEL])
X = jnp.array([0.00, 0.01, 0.50, 0.02, 0.03, 0.60, 0.04])
Z = jnp.array([0.010, 0.050, 0.900, 0.0475, 0.020, 0.800, 0.005])
R = jnp.array([0.005, 0.004, 0.003, 0.006, 0.005, 0.003, 0.005])
POS = jnp.stack([X, jnp.zeros_like(X), Z], axis=1)
TOP = 0.054  # the sphere at z = 0.050 with r = 0.004 (the next is 0.5 mm lower); not the water


def test_gravel_front_is_the_quantile_of_the_gravel_x():
    # gravel x = 0, 0.01, 0.02, 0.03, 0.04: the 0.75 quantile is the fourth, 0.03; the 0.9
    # quantile lies 60 % of the way from 0.03 to 0.04
    assert float(observe.gravel_front(POS, KIND, 0.75)) == pytest.approx(0.03, abs=1e-7)
    assert float(observe.gravel_front(POS, KIND, 0.9)) == pytest.approx(0.036, abs=1e-7)
    assert float(observe.gravel_front(POS, KIND, 1.0)) == pytest.approx(0.04, abs=1e-7)
    assert float(observe.water_front(POS, KIND, 1.0)) == pytest.approx(0.60, abs=1e-7)


def test_gravel_top_exact_and_its_smooth_form_converge():
    assert float(observe.gravel_top(POS, R, KIND)) == pytest.approx(TOP, abs=1e-7)
    errors = [abs(float(observe.gravel_top(POS, R, KIND, w)) - TOP) for w in (1e-2, 1e-3, 1e-4)]
    assert errors[0] > errors[1] > errors[2]  # closer as the width shrinks ...
    assert errors[2] < 1e-5  # ... and at 0.1 mm within 10 um of the exact height
    assert float(observe.gravel_top(POS, R, KIND, 1e-2)) <= TOP  # never above the highest top


def test_the_scene_gives_both_profiles_exact_and_smooth():
    scene = load_scene("gravel_column_collapse")
    assert {"gravel_front", "gravel_top"} <= set(observe.available_profiles(scene))
    state = scene.state
    exact = observe.make_profiles_fn(scene, names=["gravel_front", "gravel_top"])(state)
    smooth = observe.make_profiles_fn(scene, 1e-5, ["gravel_front", "gravel_top"])(state)
    x = np.asarray(state.position)[:, 0]
    top = np.asarray(state.position[:, 2] + state.particles.radius)
    assert float(exact["gravel_front"]) == pytest.approx(np.quantile(x, 0.98), rel=1e-6)
    assert float(exact["gravel_top"]) == pytest.approx(top.max(), rel=1e-6)
    assert float(smooth["gravel_front"]) == float(exact["gravel_front"])
    assert float(smooth["gravel_top"]) == pytest.approx(top.max(), abs=2e-4)
    for name in ("gravel_front", "gravel_top"):
        assert OBSERVABLES[name].units == observe.PROFILE_UNITS[name] == "m"


@pytest.mark.parametrize(("height", "count"), [(0.05, 195), (0.2, 878), (0.3, 1333)])
def test_the_aspect_ratios_are_overrides_of_the_column(height, count):
    over = {"particles.0.region.max.2": height, "particles.0.count": count}
    scene = load_scene("gravel_column_collapse", over)
    top = np.asarray(scene.state.position[:, 2] + scene.state.particles.radius)
    assert scene.system.n_gravel == count
    assert height - 0.005 < top.max() <= height  # the box is full to within half a grain
    with pytest.raises(Exception, match="lattice sites"):  # one more does not fit
        load_scene("gravel_column_collapse", {**over, "particles.0.count": count + 1})


def _law(a):
    """Lube et al. (2005): (L_inf/L0, H_inf/L0) at aspect ratio a."""
    runout = 1.2 * a if a < 2.3 else 1.9 * a ** (2 / 3)
    return 1.0 + runout, (a if a < 1.15 else a**0.4)


def test_shipped_collapse_data_are_the_published_laws():
    data = read_measured(DATA)
    assert not data.synthetic and "Lube" in data.source and "041301" in data.source
    for a in (0.5, 1, 2, 3):
        front, top = data.series[f"front_a{a:g}"], data.series[f"top_a{a:g}"]
        assert (front.observable, top.observable) == ("gravel_front", "gravel_top")
        assert front.value_scale == top.value_scale == "L0"
        assert front.coordinate_scale == "sqrt(H0/g)"
        np.testing.assert_allclose([front.value[0], top.value[0]], _law(a), atol=6e-5)
        si = front.dimensional(L0=0.1, H0=0.1 * a, g=9.81)
        assert si.coordinate[0] == pytest.approx(8 * np.sqrt(0.1 * a / 9.81))
        assert si.value[0] == pytest.approx(0.1 * _law(a)[0], rel=1e-4)


def test_shipped_collapse_data_are_rebuilt_by_the_readme_command(tmp_path):
    readme = (ROOT / "calibration/data/README.md").read_text()
    blocks = re.findall(r"```sh\n(jdem data import .*?)```", readme, re.S)
    (block,) = [b for b in blocks if "lube_2005_collapse.csv" in b]
    args = shlex.split(block.replace("\\\n", " "))[1:]
    assert args[2] == str(CSV.relative_to(ROOT))
    args[2], args[args.index("-o") + 1] = str(CSV), str(tmp_path / "lube.h5")
    assert cli.main(args) == 0
    assert read_measured(tmp_path / "lube.h5") == read_measured(DATA)


def test_the_shipped_joint_fit_gives_each_scene_its_own_coefficients():
    spec = load_fit(ROOT / "calibration/fits/joint_seed.toml")
    assert spec.space.size >= 5 and len(spec.experiments) == 5
    names = check_names(spec.experiments, spec.space)
    have = {e.name: n for e, n in zip(spec.experiments, names, strict=True)}
    gravel = {n for n in spec.space.names if n.startswith("contact.")}
    water = {n for n in spec.space.names if n.startswith("water.")}
    assert set(have["koshizuka_oka"]) == water  # no gravel in the dam break
    assert set(have["collapse_a1"]) == gravel  # no water in the collapse
    assert set(have["seed"]) == gravel | water
    for e in spec.experiments:  # every collapse reads the deposit at rest: T = 8 sqrt(H0/g)
        if e.name.startswith("collapse"):
            (front, _) = [read_measured(e.data).series[s] for s in e.series]
            t = front.dimensional(**e.scale).coordinate[-1]
            assert e.overrides["duration"] == pytest.approx(t, abs=0.01)


def test_a_coefficient_no_scene_has_is_refused(tmp_path):
    text = (ROOT / "calibration/fits/joint_seed.toml").read_text()
    text = text.replace('"water.eta_g" =', '"contact.gravel-pillar.mu_r" =')
    (tmp_path / "bad.toml").write_text(text.replace("../data/", f"{ROOT}/calibration/data/"))
    spec = load_fit(tmp_path / "bad.toml")
    with pytest.raises(FitError, match="contact.gravel-pillar.mu_r: no experiment's scene has it"):
        check_names(spec.experiments, spec.space)
