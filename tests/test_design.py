"""Experiment design: the shrunk packing covariance, the expected information of known
sensitivities, the smallest added set on a toy whose answer is known, and the sensitivities of
a tiny water column (forward mode against central differences)."""

import numpy as np
import pytest

from jdem.calibrate import design
from jdem.calibrate.experiment import Experiment, member_scenes
from jdem.calibrate.problem import Problem
from jdem.calibrate.space import Coefficient, ParameterSpace
from jdem.data import Series


def test_the_shrunk_covariance_keeps_the_variances_and_has_full_rank():
    rng = np.random.default_rng(0)
    t = 30
    chol = np.linalg.cholesky(np.exp(-np.abs(np.subtract.outer(range(t), range(t))) / 5.0))
    few = (chol @ rng.standard_normal((t, 8))).T  # K = 8 < T = 30: the sample one has rank 7
    cov = design.shrunk_covariance(few)
    np.testing.assert_allclose(np.diag(cov), few.var(0, ddof=1), rtol=1e-12)
    assert np.linalg.eigvalsh(cov).min() > 0
    assert np.linalg.matrix_rank(np.cov(few.T)) == 7
    # many packings: little shrinkage, close to the true covariance
    many = (chol @ rng.standard_normal((t, 4000))).T
    truth = chol @ chol.T
    assert np.max(np.abs(design.shrunk_covariance(many) - truth)) < 0.1
    assert np.all(design.shrunk_covariance(np.ones((1, 3))) == 0)


def _block(exp, columns, spread=0.0, sigma=0.1, t=10, seed=0, square=(0.0, 0.0, 0.0)):
    """A series of T samples with sensitivities ``columns`` (P,) times a ramp x (plus
    ``square`` times x^2), K = 6 members."""
    x = np.linspace(0.1, 1.0, t)
    s = np.outer(x, columns) + np.outer(x**2, square)
    members = spread * np.random.default_rng(seed).standard_normal((6, t))
    return (exp, s, members, np.full(t, sigma))


def test_the_information_of_known_sensitivities():
    """No packing spread: F = S^T S / sigma^2. With spread along the whole series the noise is
    sigma^2 I + (1 + 1/K) C and the information smaller."""
    b = _block("a", [1.0, 2.0, 0.0])
    f = design.information([b], fit_members=4)
    np.testing.assert_allclose(f, b[1].T @ b[1] / 0.01, rtol=1e-12)
    noisy = _block("a", [1.0, 2.0, 0.0], spread=0.3)
    assert design.information([noisy], 4)[0, 0] < 0.5 * f[0, 0]
    # two experiments: independent, their information adds
    two = design.information([b, _block("b", [0.0, 0.0, 1.0])], 4)
    np.testing.assert_allclose(two[:2, :2], f[:2, :2], rtol=1e-12)
    assert two[2, 2] > 0 and two[0, 2] == 0


def test_the_smallest_set_that_identifies_the_rest():
    """The current data see c0 only; A sees c1, B sees c2, C sees c2 too weakly to bound it,
    D sees c1 and c2 on its own: the smallest added set is D. Without D and B, c2 cannot be
    identified by any candidate, and the report says which."""
    box = np.full(3, np.log(1e4))
    current = {"front": _block("a", [5.0, 0.0, 0.0])}
    cands = {
        "A": _block("a", [0.0, 5.0, 0.0], seed=1),
        "B": _block("a", [0.0, 0.0, 5.0], seed=2),
        "C": _block("a", [0.0, 0.0, 1e-3], seed=3),
        "D": _block("a", [0.0, 5.0, 0.0], seed=4, square=(0.0, 0.0, -5.0)),
    }
    out = design.smallest_set(current, cands, box, fit_members=4)
    assert list(out["identified_before"]) == [True, False, False]
    assert out["chosen"] == ["D"] and all(out["identified_after"])
    assert not out["unreachable"].any()
    weak = design.smallest_set(current, {k: cands[k] for k in "AC"}, box, fit_members=4)
    assert weak["chosen"] == ["A"]
    assert list(weak["unreachable"]) == [False, False, True]
    assert list(weak["identified_after"]) == [True, True, False]


COLUMN = """
precision = "float64"
duration = 0.03
output_interval = 0.003
[domain]
length = 0.12
width = 0.0124
height = 0.06
[[particles]]
kind = "water"
diameter = 0.006
count = 40
region = { min = [0.0, 0.0, 0.0], max = [0.025, 0.0124, 0.040] }
packing = "fcc"
spacing = 1.0205
jitter = 0.005
seed = 1
[water]
eta_w = 300.0
eta_g = 1.0
s_E = 1e-3
[observe]
front_quantile = 0.9
"""


@pytest.fixture(scope="module")
def column(tmp_path_factory):
    path = tmp_path_factory.mktemp("design") / "column.toml"
    path.write_text(COLUMN)
    space = ParameterSpace(
        (
            Coefficient("water.s_E", 1e-4, 1e-2, 1e-3),
            Coefficient("water.eta_w", 10.0, 1e4, 300.0),
        )
    )
    times = np.arange(1, 10) * 0.003
    front = Series(
        observable="water_front",
        coordinate=times,
        value=np.full(len(times), 0.03),
        sigma=1e-3,
        units="m",
        coordinate_units="s",
    )
    scenes = member_scenes(str(path), {}, 2)
    exp = Experiment("column", scenes, {"front": front}, space, width=1e-3)
    problem = Problem([exp], space)
    problem.measure_unit(space.theta0)
    return problem, times


def test_design_of_a_water_column(column):
    """A 27 ms column collapse is smooth: forward-mode sensitivities of the depth at a gauge
    just downstream of the column agree with central differences of the two packings' mean
    (step 0.02 in theta) to 5 % of each coefficient's largest, and the report names the
    coefficients, the candidates' information and the cost."""
    problem, times = column
    theta = problem.space.theta0
    gauge = design.Candidate("column", "water_depth", tuple(times), 5e-4, place=0.03)
    fwd, cost = design.sensitivities(problem, theta, [gauge], {"column": 1.0}, step=0.02)
    cd, _ = design.sensitivities(problem, theta, [gauge], {"column": 0.0}, step=0.02)
    s_f, s_c = fwd[gauge.name][0], cd[gauge.name][0]
    scale = np.abs(s_c).max(0)
    assert np.all(scale > 0)
    np.testing.assert_allclose(s_f / scale, s_c / scale, atol=0.05)
    # the cost counts the runs, compiles apart: K forward runs, 2 P K differences, K tangent runs
    assert 2 + 8 <= cost < 60
    assert fwd[gauge.name][1].shape == (2, len(times))
    report = design.design(problem, theta, [gauge], {"column": 1.0}, step=0.02)
    assert report["coefficients"] == ["water.s_E", "water.eta_w"]
    assert set(report["candidates"]) == {gauge.name}
    assert report["candidates"][gauge.name]["information"]["water.s_E"] > 0
    assert isinstance(report["statement"], str) and report["cost_forward_runs"] > 0


def test_candidates_are_checked_before_any_run(column):
    problem, times = column
    with pytest.raises(ValueError, match="place = None"):
        design.Candidate("column", "water_depth", tuple(times), 1e-3)
    with pytest.raises(ValueError, match="unknown"):
        design.Candidate("column", "depth", tuple(times), 1e-3)
    with pytest.raises(ValueError, match="sigma"):
        design.Candidate("column", "water_front", tuple(times), 0.0)
    fast = design.Candidate("column", "water_front", tuple(np.arange(1, 30) * 1e-3), 1e-3)
    with pytest.raises(ValueError, match="finer than the run's output interval"):
        design.sensitivities(problem, problem.space.theta0, [fast], None)
