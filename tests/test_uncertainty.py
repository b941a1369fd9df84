"""What a fit reports as identified, on toy problems whose information is known in closed form:
one identified direction, one flat, one bounded on one side only; the valley report; the
residual weights from the packings' spread; and the defaults chosen from the trust horizons."""

import dataclasses
import types

import numpy as np
import pytest

from jdem.calibrate import trust, uncertainty
from jdem.calibrate.experiment import Target
from jdem.calibrate.problem import Evaluation
from jdem.calibrate.space import Coefficient, ParameterSpace

R = 20
X = np.linspace(0.0, 1.0, R)


@dataclasses.dataclass
class _Experiment:
    """K packings of one toy experiment: member k predicts model(psi) * (1 + g_k) + e_k."""

    target: Target
    members: int
    name: str = "toy"

    def residuals(self, member_predictions):
        return (np.mean(member_predictions, 0) - self.target.value) / self.target.sigma


FIT = [1.0, 1.0, 0.03]
"""The toy's fit (and truth): c2 far below the value psi_c = log(30) where it starts to act."""


@dataclasses.dataclass
class Toy:
    """psi_0 moves the whole series (identified), psi_1 nothing (flat), and psi_2 only once it
    nears psi_c = log(30): r ~ softplus(psi_2 - psi_c) x^2, so every value below a few fits the
    same (bounded above). In psi, J = (1 + mean g) [a_0 x, 0, a_2 sigmoid(psi_2 - psi_c) x^2]."""

    space: ParameterSpace
    members: int = 6
    gain: float = 0.02  # packing-to-packing gain spread: a measurable information SE
    a0: float = 4.0
    a2: float = 40.0

    def __post_init__(self):
        rng = np.random.default_rng(0)
        self.g = self.gain * rng.standard_normal(self.members)
        self.e = 0.01 * rng.standard_normal((self.members, R))
        self.data = self.model(self.space.psi(self.space.theta(FIT)))
        target = Target(self.data, np.ones(R), {"s": slice(0, R)})
        self.experiments = [_Experiment(target, self.members)]

    def model(self, psi):
        soft = np.logaddexp(0.0, psi[2] - np.log(30.0))
        return 1.0 + self.a0 * psi[0] * X + self.a2 * soft * X**2

    def jacobian(self):
        """The exact Jacobian (R, P) in psi at FIT, of the members' mean."""
        gate = 1.0 / (1.0 + 30.0 / FIT[2])
        scale = 1.0 + self.g.mean()
        return scale * np.stack([self.a0 * X, np.zeros(R), self.a2 * gate * X**2], 1)

    def evaluate(self, thetas):
        thetas = np.atleast_2d(thetas)
        pred = np.stack(
            [self.model(self.space.psi(t))[None] * (1.0 + self.g[:, None]) + self.e for t in thetas]
        )  # (B, K, R)
        exp = self.experiments[0]
        res = np.stack([exp.residuals(p) for p in pred])
        b = len(thetas)
        return Evaluation(res, [pred], [""] * b, 1.0, b * self.members, float(b))


def _space():
    return ParameterSpace(tuple(Coefficient(f"water.c{i}", 1e-2, 1e2, 1.0) for i in range(3)))


def test_identified_flat_and_one_sided_on_a_toy_with_known_information():
    """F = J^T J of the exact Jacobian: c0 identified with sigma_log = sqrt(Birge C_00) and its
    own interval; c1 without information (flat); c2 with information a_2^2 sigmoid^2 |x^2|^2
    too small to bound it inside its box, which the scan finds bounded above (values below the
    fit give the same series, the upper end of the box does not)."""
    space = _space()
    toy = Toy(space)
    theta = space.theta(FIT)
    unc = uncertainty.estimate(toy, theta, step=0.01)
    jac = toy.jacobian()
    fisher = jac.T @ jac
    w = np.linalg.eigvalsh(fisher)
    np.testing.assert_allclose(np.sort(unc.eigenvalues)[1:], w[1:], rtol=2e-3)
    cov = np.linalg.inv(fisher[np.ix_([0, 2], [0, 2])])
    assert unc.coefficient_information[0] == pytest.approx(1.0 / cov[0, 0], rel=2e-3)
    dirs = unc.directions()
    assert [d["status"] for d in dirs] == ["identified"] + ["not identified by these data"] * 2
    top = dirs[0]
    assert abs(top["combination"]["water.c0"]) > 0.999
    assert top["sigma_log"] == pytest.approx(np.sqrt(unc.birge / w[-1]), rel=2e-3)
    lo, hi = top["interval_95"]
    assert hi - lo == pytest.approx(2 * 1.96 * top["sigma_log"], rel=1e-9)
    assert all(d["sigma_log"] is None and d["interval_95"] is None for d in dirs[1:])
    assert unc.identifiability == ["identified"] + ["not identified by these data"] * 2
    report = unc.as_dict()
    sigma0 = np.sqrt(unc.birge * cov[0, 0])
    assert report["water.c0"]["sigma_log"] == pytest.approx(sigma0, rel=2e-3)
    assert report["water.c1"]["interval_95"] is None and report["water.c2"]["interval_95"] is None
    # the scan: c2 stays within the noise all the way down, and leaves it upwards
    scanned = uncertainty.scan(toy, theta, unc)
    assert unc.identifiability[2] == "bounded above"
    bound = unc.as_dict()["water.c2"]["upper_bound"]
    assert FIT[2] < bound < 1e2
    assert unc.identifiability[1] == "not identified by these data"  # flat both ways
    assert "upper_bound" not in unc.as_dict()["water.c1"]
    assert unc.identifiability[0] == "identified"  # not scanned
    assert len(scanned["theta"]) == 2 * 2 * len(uncertainty.SCAN_FRACTIONS)


def test_a_separately_measured_coefficient_is_identified_with_its_interval():
    """The toy without c2's column (a_2 = 0): c0's information is a_0^2 |x|^2 (1 + mean g)^2,
    its interval a factor exp(+-1.96 sigma) about the fit."""
    space = _space()
    toy = Toy(space, a2=0.0)
    theta = space.theta(FIT)
    unc = uncertainty.estimate(toy, theta, step=0.01)
    info = ((1.0 + toy.g.mean()) * toy.a0) ** 2 * (X @ X)
    assert unc.coefficient_information[0] == pytest.approx(info, rel=1e-3)
    assert unc.identifiability[0] == "identified"
    p = unc.as_dict()["water.c0"]
    sigma = np.sqrt(unc.birge / info)
    assert p["sigma_log"] == pytest.approx(sigma, rel=1e-3)
    np.testing.assert_allclose(p["interval_95"], np.exp([-1.96 * sigma, 1.96 * sigma]), rtol=1e-3)
    # its standard error over the 6 packings is measured, and far below the information
    assert 0 < p["information_se"] < info / uncertainty.Z_IDENTIFIED


def test_information_within_two_standard_errors_is_not_identified():
    assert uncertainty.established(1.0, 0.49, 0.1, 10.0)
    assert not uncertainty.established(1.0, 0.51, 0.1, 10.0)  # under 2 SE above zero
    assert not uncertainty.established(1.0, None, 3.0, 10.0)  # wider than the box
    assert not uncertainty.established(0.0, None, 0.1, 10.0)
    # a packing gain spread so large that the one direction's information is not established
    space = _space()
    noisy = Toy(space, gain=3.0, a2=0.0)
    unc = uncertainty.estimate(noisy, space.theta(FIT), step=0.01)
    d = unc.directions()[0]
    assert d["information"] < uncertainty.Z_IDENTIFIED * d["information_se"]
    assert d["status"] == "not identified by these data" and d["interval_95"] is None


def test_the_valley_reports_a_lower_point_and_its_width():
    """Points evaluated along c0: one lower than the fit 2 units of psi away, one within the
    noise, one far outside. The report names the lower point, spans the within-noise values,
    and gives each direction's information half-width 1.96 sigma."""
    space = _space()
    toy = Toy(space, a2=0.0)
    theta = space.theta(FIT)
    unc = uncertainty.estimate(toy, theta, step=0.01)
    chi2_fit = 10.0
    values = [[np.e**2, 1.0, 0.03], [np.e, 1.0, 0.03], [np.e**-3, 1.0, 0.03]]
    points = np.stack([space.theta(v) for v in values])
    v = uncertainty.valley(unc, space, theta, chi2_fit, points, [9.0, 12.0, 40.0])
    assert v["prefers_other_point"] and v["best"]["chi2"] == 9.0
    assert v["best"]["values"]["water.c0"] == pytest.approx(np.e**2)
    level = 3.841458820694124 * max(unc.birge, 1.0)
    assert v["threshold_chi2"] == pytest.approx(level)
    assert v["points_within_noise"] == 3  # the fit, the lower one and the one at 12
    np.testing.assert_allclose(v["coefficients"]["water.c0"], [1.0, np.e**2], rtol=1e-9)
    top = v["directions"][0]
    assert top["half_width_information"] == pytest.approx(
        1.96 * unc.directions()[0]["sigma_log"], rel=1e-3
    )
    np.testing.assert_allclose(top["evaluated"], [0.0, 2.0], atol=1e-9)
    assert "prefer another point" in v["message"]
    same = uncertainty.valley(unc, space, theta, chi2_fit, points[2:], [40.0])
    assert not same["prefers_other_point"] and same["points_within_noise"] == 1
    assert v["chi2_noise"] is None and "realisation" not in v["message"]
    noisy = uncertainty.valley(unc, space, theta, chi2_fit, points, [9.0, 12.0, 40.0], noise=5.0)
    assert noisy["chi2_noise"] == 5.0 and "varies by 5 " in noisy["message"]
    assert noisy["prefers_other_point"]  # stated beside the comparison, not changing it


def test_the_chi2_noise_of_k_packings_is_the_spread_of_a_fresh_realisation():
    """Fresh members' residuals mu + e, e ~ N(0, s^2) independent over R residuals: the chi^2
    of the mean of K of them has variance 4 (s^2 / K) |mu|^2 + 2 R (s^2 / K)^2. On 4000
    members, 2000 K-subsets estimate its standard deviation within 3 % (the sampling error of
    a sd from 2000 draws, 1.6 %, twice); none with at most K members."""
    rng = np.random.default_rng(0)
    r, k, s = 40, 2, 0.7
    mu = rng.normal(0.0, 1.0, r)
    z = (mu + s * rng.standard_normal((4000, r)))[None]
    exact = np.sqrt(4 * s**2 / k * mu @ mu + 2 * r * (s**2 / k) ** 2)
    noise = uncertainty.chi2_noise(types.SimpleNamespace(member_residuals=z), k, draws=2000)
    assert noise == pytest.approx(exact, rel=0.03)
    assert uncertainty.chi2_noise(types.SimpleNamespace(member_residuals=z[:, :2]), k) == 0.0


def test_the_packings_spread_enters_the_residual_weights():
    """Member k predicts m + e_k: the residual sigma becomes sqrt(sigma_i^2 + (1 + 1/K) s^2)
    with s the members' standard deviation at each point, frozen for the fit; a fresh problem
    gets the same weights."""
    space = _space()
    toy = Toy(space, gain=0.0, a2=0.0)
    toy.e[:, :5] *= 100.0  # a chaotic stretch: the packings differ by ~1 there
    theta = space.theta(FIT)
    info = uncertainty.weigh_by_packing_spread(toy, theta)
    s = toy.e.std(0, ddof=1)
    expected = np.sqrt(1.0 + (1.0 + 1.0 / toy.members) * s**2)
    np.testing.assert_allclose(toy.experiments[0].target.sigma, expected, rtol=1e-12)
    assert info["experiments"]["toy"]["spread_exceeds_instrument"] > 0
    # again at another theta: still weighted against the instrument sigma, not compounded
    uncertainty.weigh_by_packing_spread(toy, theta)
    np.testing.assert_allclose(toy.experiments[0].target.sigma, expected, rtol=1e-12)
    fresh = Toy(space, gain=0.0, a2=0.0)
    uncertainty.copy_weights(fresh, toy)
    np.testing.assert_allclose(fresh.experiments[0].target.sigma, expected, rtol=1e-12)


METHOD = {
    "estimator": "auto",
    "window": None,
    "optimizer": "levenberg-marquardt",
    "smoothed_trials": False,
    "uncertainty": "auto",
    "uncertainty_step": None,
}


def test_defaults_follow_the_trust_horizon():
    smooth = trust.choose(METHOD, [0.4], [0.4])
    assert (
        smooth.method["estimator"] == "forward" and smooth.method["uncertainty"] == "gauss-newton"
    )
    assert smooth.method["uncertainty_step"] == 0.1 and not smooth.warnings
    chaotic = trust.choose(METHOD, [0.1, 0.4], [0.4, 0.4])
    assert chaotic.method["estimator"] == "smoothed" and chaotic.method["uncertainty"] == "ensemble"
    assert chaotic.method["uncertainty_step"] == 0.3
    assert "0.1 s of 0.4 s" in chaotic.reasons[0]
    # a window inside the trust horizon keeps forward mode; a longer one does not
    windowed = trust.choose({**METHOD, "window": 0.05}, [0.1], [0.4])
    assert windowed.method["estimator"] == "forward" and windowed.method["window"] == 0.05
    assert windowed.method["uncertainty"] == "ensemble"
    long = trust.choose({**METHOD, "window": 0.2, "smoothed_trials": True}, [0.1], [0.4])
    assert long.method["estimator"] == "smoothed" and long.method["window"] is None
    assert long.method["smoothed_trials"]
    # explicit choices against the evidence are kept, with a warning each
    explicit = {**METHOD, "estimator": "forward", "uncertainty": "gauss-newton"}
    warned = trust.choose(explicit, [0.1], [0.4])
    assert warned.method["estimator"] == "forward" and len(warned.warnings) == 2
    assert "trust horizon" in warned.warnings[0] and "gauss-newton" in warned.warnings[1]
    # cma-es needs no estimator, and with an explicit ensemble no tangent run at all
    cma = {**METHOD, "optimizer": "cma-es", "uncertainty": "ensemble"}
    assert not trust.needs_tangents(cma)
    assert trust.choose(cma, None, [0.4]).method["estimator"] == "none"


def _ensemble_residuals(space, theta, rng, m=16, step=0.1, gain=0.3):
    """z (1 + 2P, M, R) of M packings of a toy where only psi_0 + psi_1 acts (the flat
    directions psi_0 - psi_1 and psi_2, the first not along an axis): member k's residuals
    (1 + g_k) a_0 x (s - s fit) + e_k, s = psi_0 + psi_1, at theta and theta +- step e_j."""
    p = len(theta)
    g = gain * rng.standard_normal(m)
    e = rng.standard_normal((m, R))
    fit = space.psi(theta)[:2].sum()
    thetas = np.concatenate([theta[None], theta + step * np.eye(p), theta - step * np.eye(p)])
    return np.stack(
        [(1 + g)[:, None] * 4.0 * X * (space.psi(t)[:2].sum() - fit) + e for t in thetas]
    )


def test_the_ensemble_information_standard_error_is_the_spread_over_packings():
    """With flat directions beside it (one not along an axis, whose huge variance must not
    swamp the others in round-off), the jackknife standard error of the identified direction's
    information matches the spread of that information over independent sets of
    16 packings (within a factor 2: a jackknife of 8 blocks is itself uncertain by ~25 %)."""
    space = _space()
    theta = space.theta(FIT)
    rng = np.random.default_rng(5)
    info, se = [], []
    for _ in range(200):
        z = _ensemble_residuals(space, theta, rng)
        unc = uncertainty.from_member_residuals(z, space, theta, 4, 0.0, 0.1)
        top = int(np.argmax(unc.eigenvalues))
        info.append(unc.eigenvalues[top])
        se.append(unc.information_se[top])
    ratio = np.mean(se) / np.std(info, ddof=1)
    assert 0.5 < ratio < 2.0, ratio
