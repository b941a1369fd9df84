"""The calibration estimators on a small water dam break (float64, short and chaos-free):
forward mode against central differences of the ensemble residuals, reverse mode against
forward mode, windows, the smoothed estimate, ensembles of packings and the overflow replay."""

import dataclasses

import jax
import numpy as np
import pytest

from jdem import checked
from jdem.calibrate import estimators, synth
from jdem.calibrate.experiment import Experiment, member_scenes
from jdem.calibrate.problem import Problem
from jdem.calibrate.space import Coefficient, ParameterSpace

COLUMN = {
    "precision": "float64",
    "duration": 0.04,
    "output_interval": 0.004,
    "domain": {"length": 0.12, "width": 0.0124, "height": 0.06},
    "particles": [
        {
            "kind": "water",
            "diameter": 0.006,
            "count": 40,
            "region": {"min": [0.0, 0.0, 0.0], "max": [0.025, 0.0124, 0.040]},
            "packing": "fcc",
            "spacing": 1.0205,
            "jitter": 0.005,
            "seed": 1,
        }
    ],
    "water": {"eta_w": 300.0, "eta_g": 1.0, "s_E": 1e-3},
    "observe": {"front_quantile": 0.9},
}
SPACE = ParameterSpace(
    (Coefficient("water.eta_w", 10.0, 1e4, 300.0), Coefficient("water.s_E", 1e-4, 1e-2, 1e-3))
)


@pytest.fixture(scope="module")
def problem():
    base = member_scenes(COLUMN, {}, 1)[0]
    series = synth.template(base, ["water_front"], 0.004)
    truth = {"water.eta_w": 100.0, "water.s_E": 3e-3}
    data = synth.synthesize(COLUMN, truth, series, members=3, noise=0.0)
    exp = Experiment("column", member_scenes(COLUMN, {}, 2), data.series, SPACE, width=None)
    prob = Problem([exp], SPACE)
    prob.measure_unit(SPACE.theta0)
    return prob, data


def test_synthetic_data_record_their_truth_and_spread(problem):
    _, data = problem
    assert data.synthetic and data.truth["water.eta_w"] == 100.0
    front = data.series["water_front"]
    assert np.all(np.diff(front.value[-5:]) > 0)  # the front advances
    assert np.all(front.sigma >= synth.RESOLUTION["water_front"])


def test_forward_mode_jacobian_equals_central_differences(problem):
    prob, _ = problem
    theta = SPACE.theta0
    est = estimators.AutoDiff()(prob, theta)
    assert not est.failed and est.jacobian.shape == (prob.size, 2)
    h = 1e-5
    ev = prob.evaluate(np.stack([theta + [h, 0], theta - [h, 0], theta + [0, h], theta - [0, h]]))
    fd = np.stack([ev.residuals[0] - ev.residuals[1], ev.residuals[2] - ev.residuals[3]], 1)
    fd /= 2 * h
    scale = np.max(np.abs(fd))
    assert scale > 1e-3  # the front responds to both coefficients
    # the response is piecewise smooth (contacts start and end); at h = 1e-5 in theta the
    # differences straddle no kink here, and agree with AD to the round-off of the quotient
    np.testing.assert_allclose(est.jacobian, fd, atol=1e-6 * scale, rtol=1e-4)
    np.testing.assert_allclose(est.gradient, est.jacobian.T @ est.residuals, rtol=1e-12)


def test_reverse_mode_equals_forward_mode(problem):
    prob, _ = problem
    fwd = estimators.AutoDiff()(prob, SPACE.theta0)
    rev = estimators.AutoDiff("reverse")(prob, SPACE.theta0)
    np.testing.assert_allclose(rev.gradient, fwd.gradient, rtol=1e-8)
    assert rev.loss == pytest.approx(fwd.loss, rel=1e-12)


def test_a_window_cuts_the_derivative_but_not_the_values(problem):
    prob, _ = problem
    exp = prob.experiments[0]
    full = estimators.AutoDiff()(prob, SPACE.theta0)
    whole = estimators.AutoDiff(window=exp.horizon)(prob, SPACE.theta0)
    np.testing.assert_allclose(whole.jacobian, full.jacobian, rtol=1e-10, atol=1e-14)
    w = 3 * exp.frame_dt
    cut = estimators.AutoDiff(window=w)(prob, SPACE.theta0)
    np.testing.assert_allclose(cut.residuals, full.residuals, rtol=1e-12)
    times = np.asarray(exp.series["water_front"].coordinate)
    before = times <= w + 1e-12  # data in the first window: nothing cut yet
    np.testing.assert_allclose(cut.jacobian[before], full.jacobian[before], rtol=1e-8, atol=1e-14)
    late = times > w + exp.frame_dt
    # later points only see the coefficients' effect since their window began: smaller
    assert np.linalg.norm(cut.jacobian[late]) < np.linalg.norm(full.jacobian[late])


def test_smoothed_estimate_with_small_steps_is_the_jacobian(problem):
    prob, _ = problem
    full = estimators.AutoDiff()(prob, SPACE.theta0)
    # along two orthogonal directions of norm sqrt(2), sigma 1e-5: a rotated central difference
    # (the front, a quantile of positions, has kinks 1e-4 apart in theta: see the FD test)
    sm = estimators.Smoothed(sigma=1e-5, pairs=2, seed=3)(prob, SPACE.theta0)
    assert sm.runs == 5 * 2  # (2 pairs + centre) x 2 members
    assert sm.cost == 5 * 2  # counted forward runs: the same on a loaded machine
    # forward mode after a batch: a dry run (2 member runs) sizes the lists, then 2 tangent
    # runs, each dearer than a forward run; at the theta of the last run no dry run
    sized, again = prob.linearise(SPACE.theta0), prob.linearise(SPACE.theta0)
    assert sized.cost - again.cost == pytest.approx(2.0) and again.cost > 2.0
    scale = np.abs(full.jacobian).max()
    np.testing.assert_allclose(sm.jacobian, full.jacobian, rtol=1e-4, atol=1e-6 * scale)
    np.testing.assert_allclose(sm.gradient, full.gradient, rtol=1e-3)


def test_the_hybrid_on_a_simulation_combines_its_two_parts(problem):
    """On a real experiment (residuals scaled by sqrt(w) / sigma): the hybrid's per-packing
    terms average to the windowed forward-mode and the smoothed gradients, its gradient and
    Jacobian are their alpha-combination, and it costs the forward-mode call (a dry run at
    theta after a batch, then the tangent runs) plus 2 pairs x 2 members forward runs."""
    prob, _ = problem
    theta, w = SPACE.theta0, 3 * prob.experiments[0].frame_dt
    fwd = estimators.AutoDiff(window=w)(prob, theta)
    sm = estimators.Smoothed(sigma=0.1, pairs=2, seed=3)(prob, theta)
    hyb = estimators.Hybrid(window=w, sigma=0.1, pairs=2, seed=3)(prob, theta)
    lin = prob.linearise(theta, w)  # after the hybrid's batch: with its dry run again
    assert hyb.runs == 2 + 2 + 2 * 2 * 2 and hyb.cost == pytest.approx(lin.cost + 8)
    g1, _ = estimators.first_order_terms(prob, lin)
    np.testing.assert_allclose(g1.mean(0), fwd.gradient, rtol=1e-10)
    eps = estimators.orthogonal_directions(2, 2, np.random.default_rng([3, 0]))
    ev = prob.evaluate(np.concatenate([theta + 0.1 * eps, theta - 0.1 * eps]))
    g0, _ = estimators.smoothed_terms(prob, ev, eps, 0.1)
    np.testing.assert_allclose(g0.mean(0), sm.gradient, rtol=1e-8)
    alpha, _ = estimators.hybrid_weights(g1, g0)
    assert np.all((alpha >= 0) & (alpha <= 1))
    np.testing.assert_allclose(
        hyb.gradient, alpha * fwd.gradient + (1 - alpha) * sm.gradient, rtol=1e-8
    )
    scale = np.abs(sm.jacobian).max()
    np.testing.assert_allclose(
        hyb.jacobian, alpha * fwd.jacobian + (1 - alpha) * sm.jacobian, atol=1e-8 * scale
    )


def test_the_ensemble_residual_is_the_mean_over_packings(problem):
    prob, _ = problem
    exp = prob.experiments[0]
    ev = prob.evaluate(SPACE.theta0[None])
    members = ev.members[0][0]  # (K, R)
    assert members.shape[0] == 2 and not np.allclose(members[0], members[1])
    mean = members.mean(0)
    np.testing.assert_allclose(ev.residuals[0], (mean - exp.target.value) / exp.target.sigma)


def test_an_overflowing_ensemble_is_replayed_on_wider_lists(problem):
    from jdem import neighbors

    prob, _ = problem
    exp = prob.experiments[0]
    ample = exp.states
    reference = prob.evaluate(SPACE.theta0[None]).residuals
    # pair rows one slot wide, rebuilt at the first step: that rebuild overflows at once
    squeezed = {
        name: dataclasses.replace(cl, idx=cl.idx[..., :1])
        for name, cl in jax.vmap(neighbors.force_rebuild)(ample.nbrs).items()
    }
    exp.states = ample.replace(nbrs=squeezed)
    replayed = prob.evaluate(SPACE.theta0[None])
    widths = neighbors.capacities(exp.states.nbrs)
    assert checked.batch_shape(exp.states) == (2,)
    assert all(pair > 1 for _, pair in widths.values())  # the members were widened
    # the same run as with ample rows, up to the summation order of the rebuilt rows
    np.testing.assert_allclose(replayed.residuals, reference, rtol=1e-8, atol=1e-10)
    exp.states = ample


def test_twin_recovery_of_eta_w_and_s_e(problem):
    """A reduced twin experiment: Levenberg-Marquardt on the forward-mode Jacobian, from a start
    3 x off the truth, fits the synthetic front (of a packing it never ran) at least as well
    as the truth does, recovers the identified coefficient, and reports an uncertainty that
    covers the truth. 40 ms of front barely see eta_w: the check says so (not identified)."""
    from jdem.calibrate import optimizers, uncertainty

    prob, data = problem
    log = []
    opt = optimizers.LevenbergMarquardt(estimators.AutoDiff(), max_iterations=12)
    theta = opt.run(prob, SPACE.theta0, budget=1e9, log=log.append)
    truth = np.array([data.truth["water.eta_w"], data.truth["water.s_E"]])
    ev = prob.evaluate(np.stack([SPACE.theta0, theta, SPACE.theta(truth)]))
    start, fitted, at_truth = ev.loss
    assert fitted < 0.2 * start and fitted <= at_truth
    assert len(log) <= 8  # converged, not stopped by the iteration limit
    unc = uncertainty.estimate(prob, theta, step=0.02)
    error = np.log(unc.values) - np.log(truth)
    assert np.all(np.abs(error) <= 2.5 * unc.sigma_psi), (error, unc.sigma_psi)
    assert unc.identifiability[1] == "identified" and abs(error[1]) < 0.3  # s_E
    assert unc.identifiability[0] != "identified"  # eta_w: a flat direction in 40 ms
