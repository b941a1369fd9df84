"""The 95 % quantile of the ensemble uncertainty: Student-t on M - 1 degrees of freedom, since its
covariance is a sample covariance of M fresh packings; the normal's 1.96 for Gauss-Newton."""

import dataclasses

import numpy as np
import pytest

from jdem.calibrate import uncertainty

P, R, K = 3, 200, 2
STEP = 0.3


@dataclasses.dataclass(frozen=True)
class _Linear:
    """A space where psi = theta = value (three "linear" coefficients on a wide box)."""

    names: tuple = ("water.a", "water.b", "water.c")
    coefficients: tuple = (dataclasses.make_dataclass("C", [("transform", str)])("linear"),) * P

    def psi(self, theta):
        return np.asarray(theta, float) * np.ones(P)

    values = psi

    def dpsi_dtheta(self, theta):
        return np.ones(P)


SPACE = _Linear()
A = np.stack([np.linspace(0, 1, R), np.sin(np.linspace(0, 3, R)), np.ones(R)], 1)
TRUTH = np.array([0.5, -0.3, 0.2])
CHAOS = 3.0 * np.linalg.cholesky(np.exp(-np.abs(np.subtract.outer(*[np.arange(R)] * 2)) / 1.0))
"""The realisation noise of one packing, correlated over neighbouring residuals, 3 x the data
sigma (1): a chaotic scene, where the sampled part of the sandwich dominates."""


def _twin(rng, m):
    """One twin of the linear model r = A psi - data + chaos: the measured run (truth, data
    noise, one realisation), the fit (least squares on the mean of K members' realisations)
    and the member residuals (1 + 2P, M, R) of M fresh packings at the fit and +- STEP."""
    data = A @ TRUTH + rng.standard_normal(R) + CHAOS @ rng.standard_normal(R)
    fit = np.linalg.lstsq(A, data - CHAOS @ rng.standard_normal((R, K)).mean(1), rcond=None)[0]
    chaos = rng.standard_normal((m, R)) @ CHAOS.T  # (M, R): the same packings at every point
    points = np.concatenate([fit[None], fit + STEP * np.eye(P), fit - STEP * np.eye(P)])
    z = (points @ A.T - data)[:, None, :] + chaos[None]
    return fit, z


def test_the_ensemble_interval_is_the_t_quantile_on_m_minus_1_and_gauss_newton_keeps_1_96():
    """t_{0.975, 7} = 2.3646 (tables): at M = 8 every ensemble 95 % interval, per direction
    and per coefficient, is +- 2.365 sigma, and the fit file records it."""
    assert uncertainty.quantile_95(7) == pytest.approx(2.3646, abs=1e-4)
    assert uncertainty.quantile_95(None) == 1.96
    fit, z = _twin(np.random.default_rng(1), 8)
    unc = uncertainty.from_member_residuals(z, SPACE, fit, K, 1.0, STEP, groups=0)
    assert unc.quantile_dof == 7 and unc.quantile_95 == pytest.approx(2.3646, abs=1e-4)
    d = unc.directions()[0]
    assert d["status"] == "identified"
    lo, hi = d["interval_95"]
    assert (hi - lo) / 2 == pytest.approx(2.3646 * d["sigma_log"], rel=1e-4)
    p = unc.as_dict()["water.c"]
    assert p["identified"]
    half = (p["interval_95"][1] - p["interval_95"][0]) / 2
    assert half == pytest.approx(2.3646 * p["sigma_log"], rel=1e-4)
    # a direction with 2 x 1.96 sigma inside its box but 2 x 2.365 sigma not is not identified
    assert uncertainty.established(1.0, None, 1.0, 4.5)
    assert not uncertainty.established(1.0, None, 1.0, 4.5, unc.quantile_95)


def test_the_t_interval_covers_at_95_percent_where_1_96_undercovers():
    """2000 twins of M = 8 fresh packings on the chaotic linear model: the reported t_{0.975, 7}
    intervals hold each coefficient's truth in 95 % +- 1.5 % (3 binomial standard errors of
    0.5 %) of them (measured 95.1-95.8 %: the Birge ratio, never below 1, widens them a little);
    +- 1.96 sigma holds it in fewer, outside that band (the normal quantile on a t_7 error
    alone: 91 %; measured 91-93 %)."""
    rng = np.random.default_rng(2)
    errors, sigmas = [], []
    for _ in range(2000):
        fit, z = _twin(rng, 8)
        unc = uncertainty.from_member_residuals(z, SPACE, fit, K, 1.0, STEP, groups=0)
        errors.append(fit - TRUTH)
        sigmas.append(unc.sigma_psi)
    errors, sigmas = np.abs(errors), np.asarray(sigmas)
    t_cover = np.mean(errors <= unc.quantile_95 * sigmas, 0)
    normal_cover = np.mean(errors <= 1.96 * sigmas, 0)
    np.testing.assert_allclose(t_cover, 0.95, atol=0.015)
    assert np.all(normal_cover < 0.935) and np.mean(normal_cover) < 0.93
