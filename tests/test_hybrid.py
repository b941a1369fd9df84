"""The hybrid gradient estimator on toy problems whose gradient is known (no simulation): its
variance weighting beats the smoothed estimate where the first-order derivative is unbiased,
its bias guard drops the first-order part where the pathwise derivative is wrong, its cost and
Jacobian, and its place in a fit specification."""

import dataclasses
import zlib

import numpy as np
import pytest

from jdem.calibrate import estimators, trust
from jdem.calibrate.fit import make_estimator
from jdem.calibrate.problem import Evaluation, Linearisation
from jdem.calibrate.space import Coefficient, ParameterSpace
from jdem.calibrate.spec import FitError, parse_fit

TANGENT_FACTOR = 2.5
"""The toy's cost of one member's forward-mode run, in forward runs."""


@dataclasses.dataclass
class Scaled:
    """A toy experiment: residuals sqrt(w) (mean of the member predictions - value) / sigma."""

    value: np.ndarray
    sigma: np.ndarray
    weight: float
    members: int

    def residuals(self, member_predictions):
        mean = np.mean(member_predictions, axis=0)
        return np.sqrt(self.weight) * (mean - self.value) / self.sigma


@dataclasses.dataclass
class Toy:
    """K packings of one toy experiment: member k at theta predicts ``predict(theta, k)`` (R,)
    with the pathwise derivative ``tangent(theta, k)`` (R, P). Forward runs cost 1 each, a
    forward-mode member run TANGENT_FACTOR."""

    predict: object
    tangent: object
    experiment: Scaled
    space: ParameterSpace

    @property
    def experiments(self):
        return [self.experiment]

    def _members(self, theta):
        return np.stack([self.predict(theta, k) for k in range(self.experiment.members)])

    def evaluate(self, thetas):
        thetas = np.atleast_2d(thetas)
        pred = np.stack([self._members(th) for th in thetas])
        r = np.stack([self.experiment.residuals(p) for p in pred])
        runs = len(thetas) * self.experiment.members
        return Evaluation(r, [pred], [""] * len(thetas), float(runs), runs, float(runs))

    def linearise(self, theta, window_s=None, mode="forward"):
        exp = self.experiment
        pred = self._members(theta)
        jk = np.stack([self.tangent(theta, k) for k in range(exp.members)])
        scale = np.sqrt(exp.weight) / exp.sigma
        jac = scale[:, None] * jk.mean(0)
        r = exp.residuals(pred)
        cost = TANGENT_FACTOR * exp.members
        return Linearisation(r, jac, jac.T @ r, [jk], [pred], "", cost, exp.members, cost)


SPACE = ParameterSpace(tuple(Coefficient(f"water.c{i}", 1e-3, 1e3, 1.0) for i in range(3)))
RNG = np.random.default_rng(11)
A = RNG.standard_normal((8, 3))
B = RNG.standard_normal(8)
SIGMA = np.linspace(0.5, 2.0, 8)
THETA = np.array([0.3, -0.2, 0.5])


def known_gradient():
    """The gradient of 0.5 |sqrt(w) (A theta - b) / sigma|^2 at THETA, w = 2."""
    j = np.sqrt(2.0) * A / SIGMA[:, None]
    return j.T @ (j @ THETA - np.sqrt(2.0) * B / SIGMA)


def chaotic_linear(draw, members=8, slope=0.2, noise=0.05):
    """Member k predicts (A + D_k) theta + noise xi(theta, k): a packing-specific slope D_k
    (zero mean) and a realisation noise drawn afresh at every theta (chaos). The pathwise
    derivative A + D_k is unbiased for the mean model's."""
    rng = np.random.default_rng([draw, 1])
    slopes = slope * rng.standard_normal((members, *A.shape))

    def predict(theta, k):
        xi = np.random.default_rng([draw, k, zlib.crc32(np.asarray(theta).tobytes())])
        return (A + slopes[k]) @ theta + noise * xi.standard_normal(len(B))

    def tangent(theta, k):
        return A + slopes[k]

    return Toy(predict, tangent, Scaled(B, SIGMA, 2.0, members), SPACE)


def staircase(draw, members=8, step=0.02):
    """Member k predicts A stair_k(theta), stair_k = step floor(theta / step + u_k), u_k uniform
    per packing: its mean over packings is A theta (+ a constant), a smooth model, but every
    member is piecewise constant: the pathwise derivative is zero (biased)."""
    u = np.random.default_rng([draw, 2]).uniform(size=(members, 3))

    def predict(theta, k):
        return A @ (step * np.floor(theta / step + u[k]) - step * 0.5)

    def tangent(theta, k):
        return np.zeros_like(A)

    return Toy(predict, tangent, Scaled(B, SIGMA, 2.0, members), SPACE)


def test_hybrid_has_lower_variance_than_the_smoothed_estimate_where_first_order_is_unbiased():
    """Over 48 independent sets of packings (and smoothing directions), the hybrid's gradients
    scatter less about the known gradient than the smoothed ones do, and the parts it combines
    are exactly the two estimators' gradients (their per-packing terms average to them)."""
    exact = known_gradient()
    hybrid, smoothed, fired = [], [], []
    for draw in range(48):
        toy = chaotic_linear(draw)
        hyb = estimators.Hybrid(sigma=0.1, pairs=3, seed=draw)
        smo = estimators.Smoothed(sigma=0.1, pairs=3, seed=draw)
        hybrid.append(hyb(toy, THETA).gradient)
        smoothed.append(smo(toy, THETA).gradient)
        g1, _ = estimators.first_order_terms(toy, toy.linearise(THETA))
        eps = estimators.orthogonal_directions(3, 3, np.random.default_rng([draw, 0]))
        ev = toy.evaluate(np.concatenate([THETA + 0.1 * eps, THETA - 0.1 * eps]))
        g0, _ = estimators.smoothed_terms(toy, ev, eps, 0.1)
        np.testing.assert_allclose(g1.mean(0), toy.linearise(THETA).gradient, rtol=1e-10)
        np.testing.assert_allclose(g0.mean(0), smoothed[-1], rtol=1e-10, atol=1e-12)
        fired.append(estimators.hybrid_weights(g1, g0)[1])
    hybrid, smoothed = np.asarray(hybrid), np.asarray(smoothed)
    spread_h = np.sum(np.mean((hybrid - exact) ** 2, 0))
    spread_s = np.sum(np.mean((smoothed - exact) ** 2, 0))
    assert spread_h < spread_s
    # the hybrid is not the smoothed estimate relabelled: the guard kept the first-order part
    # in most components
    assert np.mean(fired) < 0.5


def test_bias_guard_drops_a_zero_pathwise_derivative():
    """On the staircase the first-order derivative is zero with no spread over packings, so
    variance weighting alone would take it whole (alpha = 1). The guard sees it differ from
    the smoothed estimate by many standard errors, drops it, and the hybrid is the smoothed
    estimate, which points along the known gradient."""
    exact = known_gradient()
    for draw in range(4):
        toy = staircase(draw)
        hyb = estimators.Hybrid(sigma=0.1, pairs=3, seed=draw)(toy, THETA, iteration=2)
        smo = estimators.Smoothed(sigma=0.1, pairs=3, seed=draw)(toy, THETA, iteration=2)
        np.testing.assert_allclose(hyb.gradient, smo.gradient, rtol=1e-12)
        np.testing.assert_allclose(hyb.jacobian, smo.jacobian, rtol=1e-12)
        assert trust.cosine(smo.gradient, exact) > 0.99
        g1, _ = estimators.first_order_terms(toy, toy.linearise(THETA))
        eps = estimators.orthogonal_directions(3, 3, np.random.default_rng([draw, 2]))
        ev = toy.evaluate(np.concatenate([THETA + 0.1 * eps, THETA - 0.1 * eps]))
        g0, _ = estimators.smoothed_terms(toy, ev, eps, 0.1)
        alpha, biased = estimators.hybrid_weights(g1, g0)
        assert np.all(biased) and np.all(alpha == 0)
        unguarded, _ = estimators.hybrid_weights(g1, g0, bias_threshold=1e12)
        assert np.all(unguarded == 1)  # what the guard prevents: the zero derivative alone


def test_hybrid_jacobian_and_cost():
    """Jacobian (R, P); cost = the forward-mode run (K members x its factor) + 2 x pairs x K
    forward runs: the smoothed centre run is the forward-mode run at theta, shared."""
    toy = chaotic_linear(0, members=4)
    for pairs in (2, 3, 5):
        est = estimators.Hybrid(window=0.05, pairs=pairs)(toy, THETA)
        assert est.jacobian.shape == (len(B), 3) and est.gradient.shape == (3,)
        assert est.cost == pytest.approx(4 * TANGENT_FACTOR + 2 * pairs * 4)
        assert est.runs == 4 + 2 * pairs * 4
        assert est.loss == pytest.approx(0.5 * est.residuals @ est.residuals)
    smoothed = estimators.Smoothed(pairs=5)(toy, THETA)
    assert smoothed.cost == (2 * 5 + 1) * 4
    with pytest.raises(ValueError, match="at least 2"):
        estimators.Hybrid()(chaotic_linear(0, members=1), THETA)
    with pytest.raises(ValueError, match="bias_threshold"):
        estimators.Hybrid(bias_threshold=0.0)


FIT = """
title = "t"
[parameters]
"water.eta_w" = { lower = 1.0, upper = 1e4, start = 1e3 }
"water.s_E" = { lower = 1e-4, upper = 1e-2, start = 1e-3 }
[method]
estimator = "hybrid"
[[experiments]]
name = "a"
scene = "dam_break_ko"
data = "x.h5"
"""


def test_fit_spec_with_the_hybrid_estimator():
    spec = parse_fit(FIT.replace("[method]", "[method]\nwindow = 0.05\nbias_threshold = 3.0"))
    assert spec.method["estimator"] == "hybrid" and spec.method["bias_threshold"] == 3.0
    est = make_estimator(spec.method, spec.space.size)
    assert est == estimators.Hybrid(0.05, 0.1, 2, 1, 3.0)  # pairs default P, seed default 1
    with pytest.raises(FitError, match="method.members = 1"):
        parse_fit(FIT.replace("[method]", "[method]\nmembers = 1"))
    with pytest.raises(FitError, match="smoothed_trials"):
        parse_fit(FIT.replace("[method]", "[method]\nsmoothed_trials = true"))
    # without a window the hybrid's forward part is cut at the shortest trust horizon
    method = parse_fit(FIT).method
    assert trust.needs_tangents({**method, "uncertainty": "ensemble"})
    choice = trust.choose(method, [0.08, 0.12], [0.4, 0.4])
    assert choice.method["estimator"] == "hybrid" and choice.method["window"] == 0.08
    assert "0.08 s" in choice.reasons[0]
