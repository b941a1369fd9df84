"""A reduced joint twin: one fit file with two experiments that share three coefficients, a
tiny gravel column collapse (rolling resistance and friction) and the 40-particle water column
(s_E), each on synthetic data at known coefficients. Each scene has only its own coefficients
(the water column has no gravel, the collapse no water); the fit reports what each experiment
tells about each coefficient (``contributions``) and lands near the truth."""

import json
import types

import numpy as np
import pytest
from helpers.columns import COLUMN

from jdem import cli
from jdem.calibrate import fit

COLLAPSE = """
precision = "float64"
duration = 0.10
output_interval = 0.01
[domain]
length = 0.2
width = 0.025
height = 0.08
[[particles]]
kind = "gravel"
diameter = 0.010
count = 53
region = { min = [0.0, 0.0, 0.0], max = [0.04, 0.025, 0.06] }
packing = "fcc"
spacing = 1.02
jitter = 0.005
seed = 1
[contact.gravel-gravel]
kn = 1.0e4
zeta_n = 0.3
mu = 0.5
rolling_friction = 0.1
[contact.gravel-wall]
kn = 1.0e4
zeta_n = 0.3
mu = 0.4
rolling_friction = 0.1
"""

TRUTH = {
    "contact.gravel-gravel.rolling_friction": 0.1,
    "water.s_E": 3e-3,
    "water.eta_w": 300.0,
}

METHOD = """
optimizer = "cma-es"
sigma0 = 0.5
members = 1
budget = 120
width = 1e-5
uncertainty = "ensemble"
uncertainty_members = 3
"""

FIT = """
title = "reduced joint twin"
[parameters]
"contact.gravel-gravel.rolling_friction" = { lower = 0.01, upper = 1.0, start = 0.2 }
"water.s_E" = { lower = 1e-4, upper = 1e-2, start = 1e-3 }
"water.eta_w" = { lower = 30.0, upper = 3000.0, start = 600.0 }
[method]
{method}
[[experiments]]
name = "collapse"
scene = "collapse.toml"
data = "collapse.h5"
[[experiments]]
name = "column"
scene = "column.toml"
data = "column.h5"
"""


def _synth(folder, scene, out, observables, every, truth):
    sets = [arg for k, v in truth.items() for arg in ("--set", f"{k}={v}")]
    args = ["synth", str(folder / scene), "-o", str(folder / out), *sets]
    args += ["--observables", observables, "--every", str(every)]
    args += ["--members", "2", "--packing", "0", "--noise", "0"]  # the fit's own packing
    assert cli.main(args) == 0


@pytest.fixture(scope="module")
def joint(tmp_path_factory):
    d = tmp_path_factory.mktemp("joint")
    (d / "collapse.toml").write_text(COLLAPSE)
    (d / "column.toml").write_text(COLUMN)
    gravel = {k: v for k, v in TRUTH.items() if k.startswith("contact.")}
    _synth(d, "collapse.toml", "collapse.h5", "gravel_front,gravel_top", 0.01, gravel)
    water = {k: v for k, v in TRUTH.items() if k.startswith("water.")}
    _synth(d, "column.toml", "column.h5", "water_front", 0.003, water)
    (d / "fit.toml").write_text(FIT.replace("{method}", METHOD))
    assert cli.main(["calibrate", str(d / "fit.toml"), "-o", str(d / "fit.h5")]) == 0
    return json.loads((d / "fit.json").read_text())


def test_each_experiment_informs_its_own_coefficients(joint):
    contributions = joint["contributions"]
    assert set(contributions) == {"collapse", "column"}
    for name in TRUTH:
        own = "column" if name.startswith("water.") else "collapse"
        other = "collapse" if own == "column" else "column"
        # the other scene does not have the coefficient: its runs ignore it. A coefficient that
        # no experiment informs at the fit's end has no shares (None); which end a fit reaches
        # depends on its budget in timed forward-run equivalents, so on the machine's load
        assert contributions[other][name]["information"] == 0.0
        informed = contributions[own][name]["information"] > 0
        assert contributions[other][name]["share"] == (0.0 if informed else None)
        assert contributions[own][name]["share"] == (1.0 if informed else None)
    for name in ("contact.gravel-gravel.rolling_friction", "water.s_E"):
        own = "column" if name.startswith("water.") else "collapse"
        assert contributions[own][name]["information"] > 0


def test_the_joint_fit_lands_near_the_truth(joint):
    assert joint["truth"] == pytest.approx(TRUTH)
    # on 3 fresh packings the intervals are +- t_{0.975, 2} = 4.30 sigma: s_E alone is wider
    # than its box, but the direction it leads is identified, and its interval holds the truth
    top = joint["directions"][0]
    assert top["status"] == "identified" and top["combination"]["water.s_E"] > 0.9
    along = sum(c * np.log(TRUTH[n]) for n, c in top["combination"].items())
    assert top["interval_95"][0] <= along <= top["interval_95"][1]
    assert all(joint["covered_95"].values())  # every identified coefficient covers its truth
    # the collapse's data are its own packing's: CMA-ES finds the rolling resistance, whatever
    # the fresh packings say of its uncertainty
    assert abs(joint["error_log"]["contact.gravel-gravel.rolling_friction"]) < 0.15


def test_a_truth_is_reported_only_where_every_experiment_that_has_the_coefficient_knows_it():
    """A joint fit of real and synthetic data: the synthetic set's truth of a coefficient that
    a real experiment also informs (mu from a real collapse) is no truth of the fit, nor is a
    coefficient whose synthetic sets were made at two values."""
    mu, eta_w, eta_g = "contact.gravel-gravel.mu", "water.eta_w", "water.eta_g"
    seed = types.SimpleNamespace(synthetic=True, truth={mu: 0.5, eta_w: 2.0, eta_g: 0.3})
    details = {
        "names": {"collapse": (mu,), "seed": (mu, eta_w, eta_g), "dam": (eta_w,)},
        "data": {
            "collapse": types.SimpleNamespace(synthetic=False, truth=None),
            "seed": seed,
            "dam": types.SimpleNamespace(synthetic=True, truth={eta_w: 3.0}),
        },
    }
    assert fit.known_truth(details) == {eta_g: 0.3}
    details["data"]["collapse"] = types.SimpleNamespace(synthetic=True, truth={mu: 0.5})
    details["data"]["dam"] = types.SimpleNamespace(synthetic=True, truth={eta_w: 2.0})
    assert fit.known_truth(details) == {mu: 0.5, eta_w: 2.0, eta_g: 0.3}
