"""Experiment design: the information of known sensitivities (as the fit's ensemble uncertainty
would measure it), the smallest added set on a toy whose answer is known, the bias guard, the
derivatives of a tiny water column (forward mode against central differences), the reduced
design check (the measurement that identifies the coefficient the front leaves flat, its
predicted information against the fit code's ensemble uncertainty on the same packings) and the
default lab measurements of the seed scene."""

import numpy as np
import pytest
from helpers.columns import COLUMN, column_toml

from jdem import observe
from jdem.calibrate import design, uncertainty
from jdem.calibrate.experiment import Experiment, member_scenes
from jdem.calibrate.problem import Problem
from jdem.calibrate.space import Coefficient, ParameterSpace
from jdem.data import Series
from jdem.system import GRAVEL

BOX3 = ParameterSpace(tuple(Coefficient(f"c{i}", 1e-2, 1e2, 1.0) for i in range(3)))
"""Three log coefficients over four decades; theta = 0 is the box's centre."""


def _z(columns, spread=0.0, sigma=0.1, t=10, seed=0, square=(0.0, 0.0, 0.0), m=6, step=0.3):
    """Residual block (1 + 2P, M, T) of a series with d y / d psi = ``columns`` (P,) times a
    ramp x (plus ``square`` times x^2), M packings each offset by its own ``spread`` x N(0, 1)
    over the whole series, instrument sigma ``sigma``: the runs at theta = 0 and +- step."""
    x = np.linspace(0.1, 1.0, t)
    s = np.outer(x, columns) + np.outer(x**2, square)  # (T, P)
    dpsi = BOX3.dpsi_dtheta(np.zeros(3))
    rng = np.random.default_rng(seed)
    y0 = np.broadcast_to(spread * rng.standard_normal((m, 1)), (m, t))
    up = [y0 + step * dpsi[q] * s[:, q] for q in range(3)]
    down = [y0 - step * dpsi[q] * s[:, q] for q in range(3)]
    return design.weighted(np.stack([y0, *up, *down]), np.full(t, sigma), fit_members=4)


def _measure(blocks):
    return design.assess(blocks, BOX3, np.zeros(3), 4, 0.3)


def test_the_information_of_known_sensitivities():
    """No packing spread: F = S^T S / sigma^2, as a fit's Gauss-Newton would give. A spread
    along the whole series (each packing offset by its own constant) is noise that no sample
    beats: the information is smaller; two series of different coefficients add."""
    x = np.linspace(0.1, 1.0, 10)
    s = np.outer(x, [1.0, 2.0, 0.0])
    u = _measure([_z([1.0, 2.0, 0.0])])
    np.testing.assert_allclose(u.information[:2, :2], (s.T @ s / 0.01)[:2, :2], rtol=1e-9)
    assert not u.identified(2)  # c2: no information at all
    noisy = _measure([_z([1.0, 2.0, 0.0], spread=0.3, m=40)])
    assert noisy.information[0, 0] < 0.5 * u.information[0, 0]
    two = _measure([_z([1.0, 2.0, 0.0]), _z([0.0, 0.0, 1.0])])
    assert two.information[2, 2] > 0 and abs(two.information[0, 2]) < 1e-9


def test_the_smallest_set_that_identifies_the_rest():
    """The current data see c0 only; A sees c1, B sees c2, C sees c2 too weakly to bound it,
    D sees c1 and c2 on its own: the smallest added set is D. Without D and B, c2 cannot be
    identified by any candidate, and the report says which."""
    current = {"front": _z([5.0, 0.0, 0.0], spread=0.02)}
    cands = {
        "A": _z([0.0, 5.0, 0.0], spread=0.02, seed=1),
        "B": _z([0.0, 0.0, 5.0], spread=0.02, seed=2),
        "C": _z([0.0, 0.0, 1e-3], spread=0.02, seed=3),
        "D": _z([0.0, 5.0, 0.0], spread=0.02, seed=4, square=(0.0, 0.0, -5.0)),
    }
    out = design.smallest_set(current, cands, _measure)
    assert list(out["identified_before"]) == [True, False, False]
    assert out["chosen"] == ["D"] and all(out["identified_after"])
    assert not out["unreachable"].any()
    weak = design.smallest_set(current, {k: cands[k] for k in "AC"}, _measure)
    assert weak["chosen"] == ["A"]
    assert list(weak["unreachable"]) == [False, False, True]
    assert list(weak["identified_after"]) == [True, True, False]


def _front(times):
    """A measured water front at ``times`` [s]: 30 mm with sigma 1 mm."""
    return Series(
        observable="water_front",
        coordinate=times,
        value=np.full(len(times), 0.03),
        sigma=1e-3,
        units="m",
        coordinate_units="s",
    )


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
    front = _front(times)
    scenes = member_scenes(str(path), {}, 3)
    exp = Experiment("column", scenes, {"front": front}, space, width=1e-3)
    problem = Problem([exp], space)
    problem.measure_unit(space.theta0)
    return problem, times


def test_design_of_a_water_column(column):
    """The design's runs of a depth gauge: each packing at theta and at +- the step along each
    coefficient, the water arriving at the gauge; the report names the coefficients, the
    candidate's information, the packings and the cost."""
    problem, times = column
    theta = problem.space.theta0
    gauge = design.Candidate("column", "water_depth", tuple(times), 5e-4, place=0.03)
    runs, cost = design.member_series(problem, theta, [gauge], step=0.3)
    z = runs[gauge.name]
    assert z.shape == (5, 3, len(times))
    assert z[0][:, -1].min() > z[0][:, 0].max()  # the water arrives at the gauge
    assert np.any(z[1] != z[3])  # the step changes the runs
    # the cost: the timed runs (compiles apart) in units of one timed forward run; a ratio of
    # wall times on a shared machine, so only its sign and finiteness are checked here
    assert np.isfinite(cost) and cost > 0
    report = design.design(problem, theta, [gauge])
    assert report["coefficients"] == ["water.s_E", "water.eta_w"]
    assert set(report["candidates"]) == {gauge.name}
    assert report["candidates"][gauge.name]["profiled"]["water.s_E"] >= 0
    assert isinstance(report["statement"], str) and report["cost_forward_runs"] > 0
    assert report["packings"] == 3 and report["fit_members"] == 3 and report["step"] == 0.3


def test_candidates_are_checked_before_any_run(column):
    problem, times = column
    with pytest.raises(ValueError, match="place = None"):
        design.Candidate("column", "water_depth", tuple(times), 1e-3)
    with pytest.raises(ValueError, match="unknown"):
        design.Candidate("column", "depth", tuple(times), 1e-3)
    with pytest.raises(ValueError, match="sigma"):
        design.Candidate("column", "water_front", tuple(times), 0.0)
    fast = design.Candidate("column", "water_front", tuple(np.arange(1, 30) * 1e-3), 1e-3)
    with pytest.raises(ValueError, match="coarser than the 0.001 s spacing"):
        design.member_series(problem, problem.space.theta0, [fast], None)
    elsewhere = design.Candidate("flume", "water_front", tuple(times), 1e-3)
    with pytest.raises(ValueError, match="experiment = 'flume': the fit has no such"):
        design.check(problem, [elsewhere])
    with pytest.raises(ValueError, match=r"profiles \['pillar_force'\] do not exist"):
        design.check(problem, [design.Candidate("column", "pillar_force_x", tuple(times), 1.0)])
    # no dam, but a downstream wall: the force on it is a default candidate
    (wall,) = [c for c in design.default_candidates(problem) if c.observable == "end_wall_force_x"]
    design.check(problem, [wall])
    # a candidate named as one of the fit's own series, but another measurement, is refused
    with pytest.raises(ValueError, match="'column:front': the fit's own series has this name"):
        design.check(
            problem, [design.Candidate("column", "water_front", times, 2e-3, label="column:front")]
        )
    # a fit that measures the end-wall force already: it is not offered again by default
    force = Series(
        observable="end_wall_force_x",
        coordinate=wall.times,
        value=np.zeros(len(wall.times)),
        sigma=1e-2,
        units="N",
        coordinate_units="s",
    )
    exp = problem.experiments[0]
    measured = Experiment("column", [exp.scene] * 3, {"end_wall_force_x": force}, problem.space)
    again = Problem([measured], problem.space)
    assert "column:end_wall_force_x" not in {c.name for c in design.default_candidates(again)}
    assert wall.name == "column:end_wall_force_x"
    with pytest.raises(ValueError, match="place = 0.03: water_front is not measured at a place"):
        design.Candidate("column", "water_front", tuple(times), 1e-3, place=0.03)
    with pytest.raises(ValueError, match=r"place = \(0.004, 0.002\): .*d_min < d_max"):
        design.Candidate("column", "captured_volume", tuple(times), 1e-6, place=(0.004, 0.002))
    with pytest.raises(ValueError, match="one number, or one per sample"):
        design.Candidate("column", "water_front", tuple(times), (1e-3, 2e-3))


SHORT_BOX = ParameterSpace(
    (
        Coefficient("water.s_E", 1e-4, 1e-2, 1e-3),
        Coefficient("water.eta_w", 250.0, 360.0, 300.0),
    )
)
"""s_E over two decades; eta_w asked to within about +-20 %: a 95 % interval of 0.36 in ln."""


@pytest.fixture(scope="module")
def longer(tmp_path_factory):
    """The column over 90 ms (3 packings): the front at every frame with sigma 1 mm as the
    current data, and the same packings with the surface velocity at x = 0.04 m added as a
    measured series (for the finite-difference check of its information)."""
    path = tmp_path_factory.mktemp("design") / "column.toml"
    path.write_text(column_toml(0.09))
    times = np.arange(1, 31) * 0.003
    front = _front(times)
    gauge = Series(
        observable="water_depth",
        coordinate=times,
        value=np.zeros(len(times)),
        sigma=1e-3,
        units="m",
        coordinate_units="s",
        at=0.04,
    )
    scenes = member_scenes(str(path), {}, 3)
    current = Problem([Experiment("column", scenes, {"front": front}, SHORT_BOX, 1e-3)], SHORT_BOX)
    both = {"front": front, "gauge": gauge}
    measured = Problem([Experiment("column", scenes, both, SHORT_BOX, 1e-3)], SHORT_BOX)
    current.measure_unit(SHORT_BOX.theta0)
    return current, measured, times


def test_the_design_predicts_what_the_fit_code_measures(longer):
    """The design's information of a set of series is the one a fit's ensemble uncertainty
    reports: on the same packings and step, the information about each coefficient of the front
    and a depth gauge at x = 0.04 m (reached at about 60 ms) equals that of the fit code
    (:func:`jdem.calibrate.uncertainty.ensemble` with the fit's residual weights, the gauge
    stored as measured data at its place ``at``), which records the same series. A dry gauge
    (x = 0.11 m, which the water does not reach in 90 ms) carries no information and is never
    chosen."""
    current, measured, times = longer
    theta = SHORT_BOX.theta0
    dry = design.Candidate("column", "water_depth", tuple(times), 1e-3, place=0.11)
    gauge = design.Candidate("column", "water_depth", tuple(times), 1e-3, place=0.04)
    (front,) = design.candidates_of(current)
    runs, _ = design.member_series(current, theta, [front, gauge, dry])
    blocks = [design.weighted(runs[c.name], c.sigmas(), 3) for c in (front, gauge)]
    predicted = design.assess(blocks, SHORT_BOX, theta, 3, 0.3)

    uncertainty.weigh_by_packing_spread(measured, theta)
    fit = uncertainty.ensemble(measured, theta, fit_members=3, fit_chi2=0.0, step=0.3)
    target = measured.experiments[0].target
    cut = target.slices["gauge"]
    recorded = fit.member_residuals[:, :, cut] * target.sigma[cut] + target.value[cut]
    np.testing.assert_allclose(recorded, runs[gauge.name], rtol=1e-9, atol=1e-12)
    assert np.ptp(runs[gauge.name][0]) > 1e-3  # the water reaches the gauge
    np.testing.assert_allclose(
        predicted.coefficient_information, fit.coefficient_information, rtol=1e-6
    )
    np.testing.assert_allclose(predicted.eigenvalues, fit.eigenvalues, rtol=1e-6, atol=1e-9)

    report = design.design(current, theta, [dry, gauge])
    assert report["candidates"][dry.name]["information"]["water.eta_w"] < 1e-6
    assert dry.name not in report["chosen"]


def test_the_default_lab_measurements_of_the_seed_scene():
    """Gravel, water, a dam and pillars: three depth gauges and a velocity section upstream of
    the dam line, the dam force, the deposit upstream of the dam at the horizon, and one
    captured-volume class per gravel size (the classes hold every grain); all measurable.
    Nothing is compiled."""
    space = ParameterSpace((Coefficient("water.eta_g", 0.1, 10.0, 1.0),))
    scenes = member_scenes("sabo_dam_seed", {"duration": 0.1}, 1)
    front = Series(
        observable="captured_fraction",
        coordinate=[0.05, 0.1],
        value=[0.0, 0.0],
        sigma=0.01,
        units="1",
        coordinate_units="s",
    )
    problem = Problem([Experiment("seed", scenes, {"cf": front}, space, 1e-3)], space)
    cands = design.default_candidates(problem)
    design.check(problem, cands)
    kinds = [c.observable for c in cands]
    assert kinds.count("water_depth") == 3 and kinds.count("surface_velocity") == 1
    assert kinds.count("pillar_force_x") == 1 and kinds.count("deposit_height") == 1
    assert kinds.count("end_wall_force_x") == 0  # the dam's force instead
    scene = scenes[0]
    dam_x = observe.dam_line(scene)
    assert all(0 < c.place < dam_x for c in cands if c.observable == "water_depth")
    deposit = next(c for c in cands if c.observable == "deposit_height")
    assert max(deposit.place) < dam_x
    classes = [c.place for c in cands if c.observable == "captured_volume"]
    d = 2 * np.asarray(scene.state.particles.radius)[np.asarray(scene.kind) == GRAVEL]
    sizes = np.unique(np.round(d, 9))
    assert len(classes) == min(len(sizes), 3)
    held = sum(((d >= lo) & (d < hi)).sum() for lo, hi in classes)
    assert held == len(d)
