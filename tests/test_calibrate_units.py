"""Calibration building blocks on their own: dotted parameter paths, the bounded parameter map,
fit-specification errors, the smoothed-gradient directions, and the optimisers on a problem
whose optimum and covariance are known in closed form (no simulation)."""

import dataclasses
import types
import zlib

import numpy as np
import pytest
from helpers.toy import Identity

import jdem
from jdem import params as P
from jdem.calibrate import estimators, optimizers, trust
from jdem.calibrate.fit import SMOOTH_WIDTH, profile_width, resolve_method, stored_width
from jdem.calibrate.problem import Evaluation
from jdem.calibrate.space import Coefficient, ParameterSpace, SpaceError
from jdem.calibrate.spec import FitError, parse_fit


@pytest.fixture(scope="module")
def seed_params():
    return jdem.load_scene("sabo_dam_seed", duration=0.01).params


def test_dotted_paths_address_the_scene_coefficients(seed_params):
    assert float(P.get_leaf(seed_params, "water.eta_w")) == pytest.approx(1.49)
    assert float(P.get_leaf(seed_params, "contact.gravel-wall.mu")) == pytest.approx(0.4)
    new = P.replace_leaves(
        seed_params, {"water.s_E": 5e-3, "contact.gravel-gravel.rolling_friction": 0.1}
    )
    assert float(new.water.s_E) == 5e-3 and float(new.contact["gravel-gravel"].mu_roll) == 0.1
    assert float(new.water.eta_w) == pytest.approx(1.49)  # the rest untouched
    with pytest.raises(P.ParamPathError, match="did you mean 'water.eta_w'"):
        P.get_leaf(seed_params, "water.etaw")


SPACE = ParameterSpace(
    (
        Coefficient("water.eta_w", 2e2, 5e3, 1e3),
        Coefficient("water.eta_g", 0.03, 3.0, 0.6),
        Coefficient("contact.gravel-gravel.mu", 0.1, 0.9, 0.5, transform="linear"),
    )
)


def test_theta_maps_onto_the_box_and_back(seed_params):
    theta = SPACE.theta0
    np.testing.assert_allclose(SPACE.values(theta), [1e3, 0.6, 0.5], rtol=1e-12)
    # theta = 0 is the geometric (log) or arithmetic (linear) centre of the box
    np.testing.assert_allclose(SPACE.values(np.zeros(3)), [1e3, np.sqrt(0.09), 0.5], rtol=1e-12)
    # any theta, however large, stays inside the box
    far = SPACE.values(np.array([40.0, -40.0, 40.0]))
    assert 2e2 < far[0] <= 5e3 * (1 + 1e-12) and 0.03 * (1 - 1e-12) <= far[1] < 3.0
    assert far[2] <= 0.9
    params = SPACE.to_params(theta, seed_params)
    np.testing.assert_allclose(SPACE.from_params(params), theta, atol=1e-5)
    # d psi / d theta against a central difference of psi = log(value)
    h = 1e-6
    fd = (SPACE.psi(theta + h) - SPACE.psi(theta - h)) / (2 * h)
    np.testing.assert_allclose(SPACE.dpsi_dtheta(theta), fd, rtol=1e-6)
    assert len(list(SPACE.corners())) == 8


@pytest.mark.parametrize(
    "kw, message",
    [
        ({"lower": 0.0}, "log coefficient needs lower > 0"),
        ({"start": 1e4}, "strictly inside"),
        ({"upper": 1.0}, "must be below upper"),
        ({"transform": "exp"}, "one of"),
    ],
)
def test_bad_coefficients_are_named(kw, message):
    base = {"name": "water.eta_w", "lower": 2e2, "upper": 5e3, "start": 1e3}
    with pytest.raises(SpaceError, match=message) as err:
        Coefficient(**{**base, **kw})
    assert "water.eta_w" in str(err.value)


FIT = """
title = "t"
[parameters]
"water.eta_w" = { lower = 1.0, upper = 1e4, start = 1e3 }
[method]
optimizer = "levenberg-marquardt"
[[experiments]]
name = "a"
scene = "dam_break_ko"
data = "x.h5"
"""


@pytest.mark.parametrize(
    "edit, message",
    [
        (("optimizer = ", "optimiser = "), "method.optimiser: unknown key"),
        (('"levenberg-marquardt"', '"lbfgs"'), "method.optimizer = 'lbfgs'"),
        (("start = 1e3", "start = 1e5"), "strictly inside"),
        (('scene = "dam_break_ko"', ""), "experiments\\[0\\].scene: required"),
        (("[method]", '[method]\nestimator = "reverse"'), "needs a residual Jacobian"),
        (("[method]", '[method]\nestimator = "smoothed"\nwindow = 0.1'), "has no window"),
        (
            ("[method]", '[method]\nestimator = "forward"\nsmoothed_trials = true'),
            "smoothed_trials = true: needs",
        ),
        (
            ('optimizer = "levenberg-marquardt"', 'optimizer = "adam"\nbroyden = true'),
            "method.broyden = true: needs optimizer",
        ),
        (
            ("[method]", "[method]\nbroyden = true\nsmoothed_trials = true"),
            "smoothed_trials = true\\)",
        ),
        (("title", "title = = "), "not valid TOML"),
        (('"water.eta_w"', '"dt"'), "parameters.dt: dt cannot be fitted: the fit runs every"),
        (('optimizer = "levenberg-marquardt"', 'optimizer = "cma-es"\npopsize = 1'), "popsize"),
        (('data = "x.h5"', 'data = "x.h5"\nset = { dt = 1e-5 }'), "set.dt = 1e-05: a fit sets"),
    ],
)
def test_fit_specification_errors_name_the_key(edit, message):
    with pytest.raises((FitError, jdem.SceneError), match=message):
        parse_fit(FIT.replace(*edit, 1))


def test_fit_specification_resolves_and_validates():
    spec = parse_fit(FIT)
    assert spec.space.names == ("water.eta_w",)
    assert spec.method["members"] == 4 and spec.experiments[0].name == "a"


@pytest.mark.parametrize(
    "method, derivative, width",
    [
        ('estimator = "smoothed"', False, None),
        ('optimizer = "cma-es"', False, None),
        ('estimator = "smoothed"', True, SMOOTH_WIDTH),  # the trust check's tangents
        ("", False, SMOOTH_WIDTH),  # auto: it may choose forward mode
        ('estimator = "forward"', False, SMOOTH_WIDTH),
        ('estimator = "hybrid"', False, SMOOTH_WIDTH),
        ('estimator = "smoothed"\nwidth = 2e-3', False, 2e-3),
    ],
)
def test_a_fit_compares_exact_profiles_unless_it_differentiates_through_them(
    method, derivative, width
):
    """A zeroth-order fit compares the measured quantity itself: a smooth profile lies off the
    exact one (the smooth column height 0.5 mm under the exact, docs/FIT.md), which would bias
    it; a fit that differentiates through the profiles needs them smooth."""
    spec = parse_fit(FIT.replace('optimizer = "levenberg-marquardt"', method, 1))
    assert profile_width(spec.method, derivative) == width


def test_a_stored_fit_keeps_the_profiles_it_ran_on():
    """A fit file names its profiles; one from before they were named ran on smooth ones."""
    unset, set_ = {"width": None}, {"width": 3e-3}
    assert stored_width(unset, {"profile_width": "null"}) is None
    assert stored_width(unset, {"profile_width": "0.002"}) == 0.002
    assert stored_width(unset, {}) == SMOOTH_WIDTH and stored_width(set_, {}) == 3e-3


@pytest.mark.parametrize(
    "trust_horizon, estimator, width", [(0.01, "smoothed", None), (9.0, "forward", SMOOTH_WIDTH)]
)
def test_an_auto_estimator_compares_the_profiles_of_the_estimator_it_chooses(
    monkeypatch, trust_horizon, estimator, width
):
    """``estimator = "auto"`` is resolved by the trust horizon: shorter than the fit, the
    smoothed estimator and exact profiles from then on; longer, forward mode on smooth ones."""
    widths = []
    problem = types.SimpleNamespace(
        experiments=[types.SimpleNamespace(horizon=1.0)], set_width=widths.append
    )
    monkeypatch.setattr(trust, "tangent_growth", lambda e, theta: (None, None, None, trust_horizon))
    spec = parse_fit(FIT)
    choice, resolved = resolve_method(problem, spec.space.theta0, spec, log=lambda line: None)
    assert choice.method["estimator"] == estimator == resolved.method["estimator"]
    assert widths == [width] and resolved.method["width"] == width


def test_orthogonal_directions_are_orthogonal_with_norm_sqrt_p():
    e = estimators.orthogonal_directions(6, 3, np.random.default_rng(0))
    np.testing.assert_allclose(e[:3] @ e[:3].T, 3 * np.eye(3), atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(e, axis=1), np.sqrt(3), rtol=1e-12)


# --- optimisers on a problem known in closed form --------------------------------------------


@dataclasses.dataclass
class LinearProblem:
    """r(theta) = A theta - b: optimum (A^T A)^-1 A^T b; every call 'costs' one unit per row."""

    a: np.ndarray
    b: np.ndarray
    space: ParameterSpace

    def evaluate(self, thetas):
        thetas = np.atleast_2d(thetas)
        r = thetas @ self.a.T - self.b
        return Evaluation(r, [r[:, None]], [""] * len(r), float(len(r)), len(r), float(len(r)))

    def linearise(self, theta, window_s=None, mode="forward"):
        from jdem.calibrate.problem import Linearisation

        r = self.a @ theta - self.b
        return Linearisation(r, self.a, self.a.T @ r, None, [r[None]], "", 3.0, 1, 3.0)

    @property
    def experiments(self):
        """One 'experiment' of one packing whose prediction is the residual itself."""
        return [Identity()]


@dataclasses.dataclass
class SmoothExp:
    """r(theta) = A exp(theta / 2) - b: smooth and nonlinear; a candidate is one member run."""

    a: np.ndarray
    b: np.ndarray
    space: ParameterSpace = ParameterSpace(
        tuple(Coefficient(f"water.c{i}", 1e-3, 1e3, 1.0) for i in range(3))
    )
    experiments: tuple = (Identity(),)

    def evaluate(self, thetas):
        r = np.exp(np.atleast_2d(thetas) / 2) @ self.a.T - self.b
        return Evaluation(r, [r[:, None]], [""] * len(r), float(len(r)), len(r), float(len(r)))


@pytest.fixture
def linear():
    rng = np.random.default_rng(3)
    a = rng.standard_normal((12, 3))
    truth = np.array([0.4, -0.7, 1.1])
    space = ParameterSpace(tuple(Coefficient(f"water.c{i}", 1e-3, 1e3, 1.0) for i in range(3)))
    return LinearProblem(a, a @ truth + 0.01 * rng.standard_normal(12), space), a


def test_levenberg_marquardt_reaches_the_least_squares_optimum(linear):
    problem, a = linear
    best = np.linalg.lstsq(a, problem.b, rcond=None)[0]
    log = []
    theta = optimizers.LevenbergMarquardt(estimators.AutoDiff()).run(
        problem, np.zeros(3), 1e9, log.append
    )
    np.testing.assert_allclose(theta, best, atol=1e-6)
    assert len(log) <= 6  # the start, then for a linear problem one step and convergence
    # resuming from the stored state continues, not restarts
    again = optimizers.LevenbergMarquardt(estimators.AutoDiff()).run(
        problem, np.zeros(3), 1e9, log.append, state=log[1]["state"]
    )
    np.testing.assert_allclose(again, best, atol=1e-6)


def test_cma_es_and_adam_approach_the_optimum(linear):
    problem, a = linear
    best = np.linalg.lstsq(a, problem.b, rcond=None)[0]
    log = []
    theta = optimizers.CMAES(sigma0=0.5, max_iterations=60).run(
        problem, np.zeros(3), 1e9, log.append
    )
    assert np.max(np.abs(theta - best)) < 1e-2
    # each generation is one batch of the default population 4 + floor(3 ln 3) = 7 candidates
    # (generation 0 evaluates the start: one run)
    assert log[0]["cost"] == 1 and log[-1]["cost"] == 1 + 7 * (len(log) - 1)
    # every logged loss is the loss evaluated at the logged point (none is NaN; alone rather
    # than in its batch, the matrix product may round the last bit differently)
    for rec in log:
        assert rec["loss"] == pytest.approx(problem.evaluate(rec["theta"][None]).loss[0], 1e-12)
    theta = optimizers.Adam(estimators.AutoDiff(), 0.1, max_iterations=300).run(
        problem, np.zeros(3), 1e9, lambda r: None
    )
    assert np.max(np.abs(theta - best)) < 2e-2


def test_gauss_newton_covariance_of_a_linear_problem(linear):
    """For r = A theta - b the central differences are exact: C_psi = D (A^T A)^-1 D with
    D = d psi / d theta, and a coefficient the data do not see is reported as a flat direction."""
    from jdem.calibrate import uncertainty

    problem, a = linear
    theta = np.array([0.9, -0.2, 0.5])
    unc = uncertainty.estimate(problem, theta, step=0.1)
    d = np.diag(problem.space.dpsi_dtheta(theta))
    exact = d @ np.linalg.inv(a.T @ a) @ d
    np.testing.assert_allclose(unc.sigma_psi_data, np.sqrt(np.diag(exact)), rtol=1e-8)
    r = a @ theta - problem.b
    assert unc.chi2 == pytest.approx(r @ r, rel=1e-12) and unc.dof == 12 - 3
    # away from the optimum the misfit is far above the data sigma: sigma scaled by the Birge ratio
    birge = r @ r / 9
    assert birge > 1
    np.testing.assert_allclose(unc.covariance, exact * birge, rtol=1e-8)
    np.testing.assert_allclose(unc.sigma_psi, unc.sigma_psi_data * np.sqrt(birge), rtol=1e-12)
    assert unc.warning is None  # above the noise: scaled, not flagged

    at_edge = uncertainty.estimate(problem, np.array([6.0, 0.0, -6.0]), step=0.1)
    assert at_edge.identifiability[0] == "at the upper bound"
    assert at_edge.identifiability[2] == "at the lower bound"
    blind = dataclasses.replace(problem, a=np.concatenate([a[:, :2], 1e-9 * a[:, 2:]], 1))
    unc = uncertainty.estimate(blind, theta, step=0.1)
    assert unc.identifiability[2] == "not identified by these data" and unc.sigma_psi[2] > 1e3
    assert "not identified" not in unc.identifiability[:2]
    flattest = unc.eigenvectors[:, 0]  # eigh: ascending eigenvalues
    assert abs(flattest[2]) > 0.99


def test_a_fit_below_the_data_noise_is_flagged(linear):
    """At the optimum of the linear problem the residuals are the 0.01 noise of b while the
    problem's sigma is 1: chi^2 ~ 9e-4 on 9 dof, far in the lower tail (P ~ 1e-17)."""
    from jdem.calibrate import uncertainty

    problem, a = linear
    best = np.linalg.lstsq(a, problem.b, rcond=None)[0]
    unc = uncertainty.estimate(problem, best, step=0.1)
    assert unc.chi2 < 1e-2 and "below the data noise" in unc.warning
    # data 3 sigma off along the residual direction (orthogonal to the columns of A): the same
    # optimum, chi^2 = 9 = dof, no warning
    r = a @ best - problem.b
    noisy = dataclasses.replace(problem, b=a @ best - 3.0 * r / np.linalg.norm(r))
    unc = uncertainty.estimate(noisy, best, step=0.1)
    assert unc.chi2 == pytest.approx(9.0, rel=1e-6) and unc.warning is None


@dataclasses.dataclass
class ChaoticLinear:
    """Member k at theta predicts A theta - b + L xi(theta, k): a realisation noise along the
    columns of L, correlated over the residuals (one packing lies above the mean all run long)
    and drawn afresh at every theta (chaos: common packings do not make nearby thetas agree)."""

    a: np.ndarray
    modes: np.ndarray
    b: np.ndarray
    space: ParameterSpace
    members: int

    def evaluate(self, thetas):
        thetas = np.atleast_2d(thetas)
        pred = []
        for th in thetas:
            rng = np.random.default_rng(zlib.crc32(th.tobytes()))
            xi = rng.standard_normal((self.members, self.modes.shape[1]))
            pred.append(self.a @ th - self.b + xi @ self.modes.T)
        pred = np.asarray(pred)
        n = len(thetas)
        return Evaluation(pred.mean(1), [pred], [""] * n, 1.0, n * self.members, 1.0)

    @property
    def experiments(self):
        return [Identity(self.members)]


def _chaotic(members, amplitude):
    rng = np.random.default_rng(5)
    a = rng.standard_normal((30, 3))
    modes = amplitude * np.stack([a[:, 0] / np.linalg.norm(a[:, 0]), np.ones(30) / 30**0.5], 1)
    space = ParameterSpace(tuple(Coefficient(f"water.c{i}", 1e-3, 1e3, 1.0) for i in range(3)))
    return ChaoticLinear(a, modes, rng.standard_normal(30), space, members)


def test_smoothed_trials_take_levenberg_marquardt_closer_through_chaos():
    """On a chaotic problem (a fresh realisation at every theta), a trial judged by one run
    against the centre run of the current point is mostly rejected by noise, and lam then
    runs away. Judged by the smoothed estimator's mean over its 2M + 1 runs, at the same
    counted budget (member runs), the fits end closer to the least-squares optimum of the
    mean prediction: over 16 starts, in at least 11 (12 here) and with a median error below
    0.8 x the plain one's (0.70 here)."""

    def counted(problem):  # cost = member runs, as jdem counts them
        evaluate = problem.evaluate
        problem.evaluate = lambda t: dataclasses.replace(ev := evaluate(t), cost=float(ev.runs))
        return problem

    errors = {False: [], True: []}
    for seed in range(16):
        problem = _chaotic(2, 1.0)
        best = np.linalg.lstsq(problem.a, problem.b, rcond=None)[0]
        start = best + np.random.default_rng(seed).normal(0.0, 1.0, 3)
        for trials in errors:
            est = estimators.Smoothed(0.1, 3, seed, average=trials)
            opt = optimizers.LevenbergMarquardt(est, trials_by_estimator=trials, max_iterations=100)
            log = []
            theta = opt.run(counted(_chaotic(2, 1.0)), start, 200.0, log.append)
            assert log[-1]["runs"] <= 200 + 14  # the budget, overrun by at most one estimate
            errors[trials].append(np.max(np.abs(theta - best)))
    plain, smoothed = np.asarray(errors[False]), np.asarray(errors[True])
    assert np.sum(smoothed < plain) >= 11
    assert np.median(smoothed) < 0.8 * np.median(plain)


def test_ensemble_uncertainty_without_chaos_is_gauss_newton():
    """Members that agree (L = 0): S = 0, Sigma = I, and the differences of a linear model are
    exact, so the ensemble sigma is the Gauss-Newton one, D (A^T A)^-1 D."""
    from jdem.calibrate import uncertainty

    fresh = _chaotic(members=4, amplitude=0.0)
    theta = np.array([0.9, -0.2, 0.5])
    unc = uncertainty.ensemble(fresh, theta, fit_members=2, fit_chi2=1e-6, step=0.3)
    d = np.diag(fresh.space.dpsi_dtheta(theta))
    exact = d @ np.linalg.inv(fresh.a.T @ fresh.a) @ d
    np.testing.assert_allclose(unc.sigma_psi_data, np.sqrt(np.diag(exact)), rtol=1e-8)
    r = fresh.a @ theta - fresh.b
    assert unc.chi2_fresh == pytest.approx(r @ r, rel=1e-10) and unc.chi2 == 1e-6
    assert unc.method == "ensemble" and unc.warning is None  # not judged on the fit's own chi^2
    # the most informative direction first, sigma = sqrt(Birge ratio / information)
    assert unc.birge == pytest.approx(max(1.0, (r @ r) / 27), rel=1e-10)
    dirs = unc.directions()
    info = [d["information"] for d in dirs]
    assert info == sorted(info, reverse=True)
    assert dirs[0]["sigma_log"] == pytest.approx((unc.birge / info[0]) ** 0.5, rel=1e-12)
    with pytest.raises(ValueError, match="needs >= 3"):
        uncertainty.ensemble(_chaotic(2, 0.0), theta, 2, 1.0)


def test_ensemble_uncertainty_counts_correlated_chaos_and_gauss_newton_does_not():
    """With a realisation noise L xi of amplitude 3 along A's first column, the fit (least squares
    on K members) errs by A+ (data noise + the measured realisation - the mean of K), covariance
    A+ (I + (1 + 1/K) L L^T) A+^T. On M = 2000 fresh members the sampling error of that is ~3 %
    and the difference noise of J, 3 / (2 * 0.3 * sqrt(M)) = 0.11 per residual, is taken out:
    within 10 % of the exact sigma. Gauss-Newton, whose differences see two fresh realisations
    per coefficient, reads that noise as slope and claims a far smaller sigma."""
    from jdem.calibrate import uncertainty

    k, theta = 2, np.array([0.9, -0.2, 0.5])
    fresh = _chaotic(members=2000, amplitude=3.0)
    unc = uncertainty.ensemble(fresh, theta, fit_members=k, fit_chi2=1.0, step=0.3)
    d = np.diag(fresh.space.dpsi_dtheta(theta))
    pinv = np.linalg.pinv(fresh.a)
    cov_res = np.eye(30) + (1 + 1 / k) * fresh.modes @ fresh.modes.T
    exact = np.sqrt(np.diag(d @ pinv @ cov_res @ pinv.T @ d))
    np.testing.assert_allclose(unc.sigma_psi_data, exact, rtol=0.1)
    naive = np.sqrt(np.diag(d @ pinv @ pinv.T @ d))
    assert unc.sigma_psi_data[0] > 3 * naive[0]  # the chaos hides coefficient 0's signal
    gauss_newton = uncertainty.estimate(_chaotic(k, 3.0), theta, step=0.1)
    assert gauss_newton.sigma_psi_data[0] < 0.5 * unc.sigma_psi_data[0]
    # on 4 fresh members the difference noise swamps coefficient 0: its direction is flat
    few = uncertainty.ensemble(_chaotic(4, 30.0), theta, fit_members=k, fit_chi2=1.0, step=0.3)
    assert few.directions()[-1]["sigma_log"] is None
    assert few.identifiability[0] == "not identified by these data"


def test_ensemble_intervals_cover_the_truth_at_the_nominal_rate():
    """Twin experiments of the linear model with a chaos correlated along the whole series (30
    residuals, covariance exp(-|i - j| / 5): full rank, so 8 members cannot estimate it as a
    matrix): measured run = truth + data noise + one realisation, fit = least squares on the
    mean of K = 2 members, uncertainty from 8 fresh ones. The 95 % intervals (in theta, where the
    model is linear) must hold each coefficient's truth in 95 % of 300 cases: at least 90 %
    (4 binomial standard errors of 1.3 % below), and at most 99 % over all three (not merely
    wide). The synthetic likelihood this replaced (weights from the inverse of the 30 x 30
    sample covariance) covered 86, 96 and 92 % here: coefficient 0 fails."""
    from jdem.calibrate import uncertainty

    truth, k = np.array([0.9, -0.2, 0.5]), 2
    i = np.arange(30)
    chol = np.linalg.cholesky(np.exp(-np.abs(i[:, None] - i[None]) / 5.0))
    rng = np.random.default_rng(0)
    base = _chaotic(members=8, amplitude=0.0)
    hits = []
    for _ in range(300):
        measured = base.a @ truth + rng.standard_normal(30) + chol @ rng.standard_normal(30)
        fresh = ChaoticLinear(base.a, chol, measured, base.space, 8)  # residual A theta - data
        fit_mean = chol @ rng.standard_normal((k, 30)).mean(0)
        theta = np.linalg.lstsq(base.a, measured - fit_mean, rcond=None)[0]
        unc = uncertainty.ensemble(fresh, theta, fit_members=k, fit_chi2=1.0, step=0.3)
        sigma = unc.sigma_psi / base.space.dpsi_dtheta(theta)
        hits.append(np.abs(theta - truth) <= unc.quantile_95 * sigma)
    assert np.all(np.mean(hits, 0) >= 0.90) and np.mean(hits) <= 0.99


def test_a_fit_stopped_short_of_its_optimum_is_named_with_the_step_left():
    """The ensemble interval assumes the fit ended at its packings' optimum. On the correlated
    chaos twin (2000 fresh members: every direction identified), a fit stopped at theta_opt +
    delta gets the Gauss-Newton step from its own residuals, -dpsi/dtheta x delta along each
    direction (the model is linear in theta), within 2 % and 0.1 sigma, and a warning for each
    direction where it exceeds sigma (here two of three); at the optimum nothing is named."""
    from jdem.calibrate import uncertainty

    k, truth = 2, np.array([0.9, -0.2, 0.5])
    rng = np.random.default_rng(3)
    fresh = _chaotic(members=2000, amplitude=3.0)
    measured = fresh.a @ truth + rng.standard_normal(30)
    target = measured - fresh.modes @ rng.standard_normal((k, 2)).mean(0)  # the fit's K-mean
    fresh = dataclasses.replace(fresh, b=measured)
    optimum = np.linalg.lstsq(fresh.a, target, rcond=None)[0]
    for delta in (np.zeros(3), np.array([1.2, -0.9, 0.6])):
        theta = optimum + delta
        r = fresh.a @ theta - target
        z, _ = uncertainty.member_residuals(fresh, theta, 0.3)
        unc = uncertainty.from_member_residuals(z, fresh.space, theta, k, r @ r, 0.3, 0, r)
        dirs = unc.directions()
        assert all(d["status"] == "identified" for d in dirs)
        expected = -fresh.space.dpsi_dtheta(theta) * delta
        for d in dirs:
            c = np.array(list(d["combination"].values()))
            assert (
                abs(d["remaining_step"] - c @ expected)
                <= 0.02 * abs(c @ expected) + 0.1 * d["sigma_log"]
            )
        off = [
            abs(np.array(list(d["combination"].values())) @ expected) > d["sigma_log"] for d in dirs
        ]
        assert len(unc.unconverged()) == sum(off) and sum(off) == (2 if delta.any() else 0)


def test_a_fit_stopped_short_is_polished_to_its_optimum_by_one_gauss_newton_step():
    """The twin above, linear in psi (the log coefficients, as the polish steps) rather than in
    theta, the fit's packings a problem of their own (the mean of K realisations, A psi -
    target). From psi_opt + delta the polish takes the Gauss-Newton step of the pooled K + M
    residuals, for one evaluation of the K packings: it lands on the pooled optimum within the
    Jacobian's sampling error (0.05 of delta's 0.9 here), nothing is left unconverged, and the
    intervals are centred there with the same sigma. It is not taken where the fresh packings
    ask for the opposite step (here the fit's residuals of the wrong sign), nor beyond the
    members' difference step, and not kept where chi^2 rises beyond its noise (here every
    residual 100 higher at the new point) or where the fit's residuals there still ask for a
    step beyond sigma (here a loss the step does not change); a fit at its optimum is not moved
    (no evaluation)."""
    from jdem.calibrate import fit, uncertainty

    class LinearInPsi(ChaoticLinear):
        def evaluate(self, thetas):
            return super().evaluate(self.space.psi(np.atleast_2d(thetas)))

    k, m, truth = 2, 2000, np.array([0.9, -0.2, 0.5])
    rng = np.random.default_rng(3)
    base = _chaotic(members=m, amplitude=3.0)
    measured = base.a @ truth + rng.standard_normal(30)
    target = measured - base.modes @ rng.standard_normal((k, 2)).mean(0)
    fresh = LinearInPsi(base.a, base.modes, measured, base.space, m)
    packings = LinearInPsi(base.a, 0.0 * base.modes, target, base.space, k)
    optimum = np.linalg.lstsq(base.a, target, rcond=None)[0]  # in psi
    for delta in (np.zeros(3), np.array([0.9, -0.6, 0.45])):
        psi = optimum + delta
        theta = base.space.theta(np.exp(psi))
        at_fit = packings.evaluate(theta[None])
        r = at_fit.residuals[0]
        z, _ = uncertainty.member_residuals(fresh, theta, 0.3)
        unc = uncertainty.from_member_residuals(z, base.space, theta, k, r @ r, 0.3, 0, r)
        log = []
        new, moved, ev, record = fit.polish(packings, theta, unc, at_fit, 0.3, log.append)
        if not delta.any():
            assert new is theta and moved is unc and ev is at_fit and not record["accepted"]
            assert record["member_runs"] == 0 and not log
            continue
        assert record["accepted"] and record["member_runs"] == k
        assert record["chi2_after"] < record["chi2_before"] == pytest.approx(r @ r)
        pooled = (k * r + m * z[0].mean(0)) / (k + m)  # the model is linear: its optimum exactly
        assert np.max(np.abs(base.space.psi(new) - (psi - np.linalg.pinv(base.a) @ pooled))) < 0.05
        assert moved.unconverged() == [] and moved.chi2 == record["chi2_after"]
        np.testing.assert_allclose(moved.sigma_psi, unc.sigma_psi)
        np.testing.assert_allclose(moved.psi, base.space.psi(new), atol=1e-12)
        d = moved.directions()[0]
        c = np.array(list(d["combination"].values()))
        assert d["value"] == pytest.approx(c @ base.space.psi(new))
        np.testing.assert_array_equal(ev.residuals, packings.evaluate(new[None]).residuals)
        wrong = uncertainty.from_member_residuals(z, base.space, theta, k, r @ r, 0.3, 0, -r)
        kept, same, ev, record = fit.polish(packings, theta, wrong, at_fit, 0.3, log.append)
        assert kept is theta and same is wrong and ev is at_fit and not record["accepted"]
        assert "opposite" in record["reason"] and record["member_runs"] == 0
        reach = np.max(np.abs(new - theta))
        kept, same, _, record = fit.polish(packings, theta, unc, at_fit, reach / 2, log.append)
        assert kept is theta and same is unc and record["member_runs"] == 0
        assert "beyond the members' difference step" in record["reason"]
        cliff = LinearInPsi(base.a, 0.0 * base.modes, target - 100.0, base.space, k)
        kept, same, _, record = fit.polish(cliff, theta, unc, at_fit, 0.3, log.append)
        assert kept is theta and same is unc and record["member_runs"] == k
        assert record["chi2_after"] > record["chi2_before"] + 2 * record["chi2_noise"] > 0
        stuck = types.SimpleNamespace(  # a loss the step does not move: as far to go after
            experiments=packings.experiments, space=base.space, evaluate=lambda t, ev=at_fit: ev
        )
        kept, same, _, record = fit.polish(stuck, theta, unc, at_fit, 0.3, log.append)
        assert kept is theta and same is unc and record["member_runs"] == k
        assert record["chi2_after"] == record["chi2_before"] and record["unconverged_after"]
        assert "still ask for a step beyond sigma" in record["reason"]


def test_the_information_standard_error_matches_its_spread_over_ensembles():
    """The jackknife SE of each direction's information (8 blocks of 2 of M = 16 fresh members)
    against the actual spread of that information over 300 independent ensembles of the
    correlated-chaos twin above. The best direction's mean SE is within 0.8-1.5 x its spread (a
    jackknife is conservative for smooth statistics, Efron & Stein 1981; sampling error ~5 % at
    300 cases); no direction's SE is below 0.8 x (at 1/G instead of (G-1)/G the SE would be
    ~0.4 x). Measured: 0.97, 1.8, 2.2 x for the three: wide, not optimistic, for the weaker ones,
    whose sorted eigenvalues are not smooth functions of the members."""
    from jdem.calibrate import uncertainty

    truth, i = np.array([0.9, -0.2, 0.5]), np.arange(30)
    chol = np.linalg.cholesky(np.exp(-np.abs(i[:, None] - i[None]) / 5.0))
    rng = np.random.default_rng(0)
    base = _chaotic(members=16, amplitude=0.0)
    info, se = [], []
    for _ in range(300):
        measured = base.a @ truth + rng.standard_normal(30) + chol @ rng.standard_normal(30)
        fresh = ChaoticLinear(base.a, chol, measured, base.space, 16)
        theta = np.linalg.lstsq(base.a, measured, rcond=None)[0]
        unc = uncertainty.ensemble(fresh, theta, fit_members=2, fit_chi2=1.0, step=0.3)
        dirs = unc.directions()
        info.append([d["information"] for d in dirs])
        se.append([d["information_se"] for d in dirs])
    info, se = np.asarray(info), np.asarray(se, float)
    assert np.all(info > 0)  # every direction seen in every case: the comparison is defined
    ratio = se.mean(0) / info.std(0)
    assert 0.8 <= ratio[0] <= 1.5 and np.all(ratio >= 0.8), ratio


def test_broyden_updates_reach_a_smooth_optimum_in_fewer_member_runs():
    """r(theta) = A exp(theta / 2) - b, zero at the truth: with smoothed Jacobians (2P + 1 = 7
    runs each) Levenberg-Marquardt needs 32-40 runs to be within 1e-6 of the truth; with
    Broyden's secant updates a step costs one run after the first estimate, and the
    convergence stays superlinear (Dennis & More 1974), so over 16 starts it is there in
    every one, in fewer runs where both get there, at a median below 0.75 x (0.63 here)."""
    reach = {False: [], True: []}
    for seed in range(16):
        rng = np.random.default_rng(seed)
        a, truth = rng.standard_normal((10, 3)), rng.uniform(-1.0, 1.0, 3)
        start = truth + rng.normal(0.0, 1.0, 3)
        for broyden in reach:
            problem = SmoothExp(a, a @ np.exp(truth / 2))
            est = estimators.Smoothed(0.1, 3, seed)
            opt = optimizers.LevenbergMarquardt(est, max_iterations=200, broyden=broyden)
            log = []
            opt.run(problem, start, 200.0, log.append)
            close = [r["runs"] for r in log if np.max(np.abs(r["theta"] - truth)) < 1e-6]
            reach[broyden].append(close[0] if close else np.inf)
    plain, secant = np.asarray(reach[False]), np.asarray(reach[True])
    assert np.all(np.isfinite(secant))
    both = np.isfinite(plain)
    assert np.all(secant[both] < plain[both])
    assert np.median(secant[both] / plain[both]) < 0.75


def test_broyden_s_update_maps_the_step_onto_the_change_and_keeps_the_rest():
    rng = np.random.default_rng(1)
    j, step, change = rng.standard_normal((5, 3)), rng.standard_normal(3), rng.standard_normal(5)
    updated = optimizers._secant(j, step, change)
    np.testing.assert_allclose(updated @ step, change, atol=1e-12)
    across = np.cross(step, rng.standard_normal(3))  # orthogonal to the step
    np.testing.assert_allclose(updated @ across, j @ across, atol=1e-12)
