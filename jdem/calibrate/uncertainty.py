"""Uncertainty of a fit and what the data identify.

At the fitted theta the residual Jacobian is taken by central differences of the ensemble
residuals with a step of several percent (``step`` in theta; the same for every optimiser, so
CMA-ES and gradient fits are judged alike, and smooth over the grain-scale chaos), in
psi = log(value):

- Gauss-Newton covariance C = (J^T J)^-1 (residuals are already divided by the data sigma);
  sigma_psi = sqrt(diag C) is the relative uncertainty of each coefficient;
- identifiability from the eigen-decomposition of the Fisher information J^T J: a coefficient
  is *identified* when sigma_psi < 0.5 (known within a factor 1.6), *weakly* when
  sigma_psi < ln 10 (within a decade), else *not identified*; the flattest direction is
  reported (a flat direction is a result, not a failure);
- a model that cannot fit the data within their sigma (reduced chi^2 > 1) gets its sigma
  scaled by sqrt(reduced chi^2) (the Birge ratio): ``sigma_psi`` is that scaled value,
  ``sigma_psi_data`` the one from the data sigma alone;
- a value at an end of its box (:data:`AT_BOUND`) is reported as "at the lower / upper bound"
  instead of identified: widen the box, or read it as a one-sided limit;
- a fit whose chi^2 lies far *below* its distribution (P(chi^2_dof <= chi^2) < :data:`BELOW_NOISE`)
  matches the data better than their sigma allows: the sigma is overestimated, or, on a chaotic
  scene, the optimiser found a trajectory realisation that happens to match the measured one.
  Either way the Gauss-Newton sigma is not trustworthy, and :attr:`Uncertainty.warning` says so
  (docs/CALIBRATION.md, twin experiments: the fits of truths a and c);
- the spread over packings: for each member k a Gauss-Newton step from the fit with that
  member's own residuals and Jacobian, psi_k = psi* - (J_k^T J_k)^-1 J_k^T r_k; their standard
  deviation says how much one flume run (one packing) would move the fit.

:func:`estimate` treats the residuals as independent with the data sigma. On a chaotic scene
they are not: one packing's profiles lie above or below the ensemble mean over the whole run,
and the measured run is itself one realisation of that chaos. :func:`ensemble` (``uncertainty =
"ensemble"``) measures that chaos on M *fresh* packings (none of the fit's), at the fit and a
step either side in every coefficient, and propagates it through the estimator the fit used:

- J from the central differences of the M-member mean (a step of several percent in theta
  averages over the chaos), and H = J^T J less the part the noise of those differences adds,
  (1/M) * the members' spread of J_k^T J_k (noise is not read as slope: a direction where H is
  not positive is *flat*);
- the fit minimised the plain chi^2 of its K-member mean, so its error is
  H^-1 J^T (data noise + the measured run's realisation - the mean realisation of K packings).
  Its covariance is the sandwich C = H^-1 + (1 + 1/K) Cov(q), where q_k = H^-1 J^T d_k is the
  Gauss-Newton step that member k's deviation d_k from the fresh mean alone would cause. Only
  P x P matrices are estimated or inverted, so M need only exceed P; a synthetic likelihood
  (Wood 2010) would weight by the inverse of an R x R sample covariance, which with M < R
  overstates the information many times over, and is the information of a weighted fit that
  jdem does not run;
- the Birge ratio from chi^2 of the fresh mean against the data sigma inflated by the mean
  realisation variance per residual (``chi2_fresh``): the fit's own chi^2 is biased low by the
  optimiser's choice of a lucky realisation, the fresh one is not;
- each direction's information with its standard error over the packings (a jackknife that
  leaves out blocks of packings, :func:`information_se`): whether M packings suffice.

With no chaos and a linear model this is exactly the Gauss-Newton covariance; with a known
correlated realisation noise the 95 % intervals cover the truth at the nominal rate
(tests/test_calibrate_units.py). The member residuals are kept
(:attr:`Uncertainty.member_residuals`): :func:`from_member_residuals` re-analyses them without
running anything, on fewer members, and ``previous`` extends them with more packings at the
cost of the new ones only.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import scipy.stats

IDENTIFIED, WEAK = 0.5, float(np.log(10.0))
"""sigma_psi thresholds: identified (factor 1.6), weakly identified (a decade)."""

BELOW_NOISE = 1e-3
"""Lower-tail probability of chi^2 under which a fit is "below the noise" (see the module doc)."""

AT_BOUND = 0.02
"""A fitted value within this fraction of its box (in u = sigmoid(theta)) of an end is "at the
bound": the data want a value outside the box, and a Gauss-Newton sigma, which assumes an
interior minimum, does not describe it."""


@dataclasses.dataclass
class Uncertainty:
    """All in psi = log(value) ("linear" coefficients: value) unless named otherwise."""

    names: tuple
    values: np.ndarray
    sigma_psi: np.ndarray
    sigma_psi_data: np.ndarray
    covariance: np.ndarray
    eigenvalues: np.ndarray
    eigenvectors: np.ndarray
    identifiability: list
    member_values: np.ndarray
    spread_psi: np.ndarray
    chi2: float
    dof: int
    cost: float
    method: str = "gauss-newton"
    chi2_fresh: float | None = None
    member_residuals: np.ndarray | None = None  # ensemble: (1 + 2P, M, R), kept for re-analysis
    birge: float = 1.0  # the factor on the covariance (reduced chi^2 when above 1)
    information_se: np.ndarray | None = None  # ensemble: jackknife SE of each eigenvalue

    @property
    def warning(self) -> str | None:
        """Why the sigma should not be trusted, or None (the ensemble sigma does not rest on
        the fit's own chi^2)."""
        return below_noise_warning(self.chi2, self.dof) if self.method == "gauss-newton" else None

    def directions(self) -> list[dict]:
        """:func:`directions` of this estimate."""
        return directions(
            self.names, self.eigenvalues, self.eigenvectors, self.birge, self.information_se
        )

    @property
    def information(self) -> np.ndarray:
        """The information matrix (P, P) in psi: the positive eigen-directions only (a flat
        direction holds none)."""
        return (self.eigenvectors * np.maximum(self.eigenvalues, 0.0)) @ self.eigenvectors.T

    def as_dict(self) -> dict:
        out = {}
        for i, name in enumerate(self.names):
            with np.errstate(over="ignore"):  # a flat direction: an unbounded interval
                interval = self.values[i] * np.exp(np.array([-1.96, 1.96]) * self.sigma_psi[i])
            out[name] = {
                "value": float(self.values[i]),
                "sigma_log": float(self.sigma_psi[i]),
                "interval_95": [float(interval[0]), float(interval[1])],
                "sigma_log_data": float(self.sigma_psi_data[i]),
                "packing_spread_log": float(self.spread_psi[i]),
                "identifiability": self.identifiability[i],
            }
        return out


def directions(names, eigenvalues, eigenvectors, birge: float = 1.0, information_se=None):
    """The eigen-directions of the information, most informative first: the combination of the
    psi (log value; value for a linear coefficient) as a unit vector, its information and
    sigma_log (Birge-scaled; None where the information is not positive: a flat direction,
    which the data do not pin), and, given ``information_se``, the information's standard
    error over the packings (:func:`information_se`; None for a flat direction)."""
    out = []
    for j in np.argsort(eigenvalues)[::-1]:
        w, vec = float(eigenvalues[j]), np.asarray(eigenvectors[:, j], float)
        vec = vec * np.sign(vec[np.argmax(np.abs(vec))])
        d = {
            "combination": {n: float(c) for n, c in zip(names, vec, strict=True)},
            "information": w,
            "sigma_log": float(np.sqrt(birge / w)) if w > 0 else None,
        }
        if information_se is not None:
            d["information_se"] = float(information_se[j]) if w > 0 else None
        out.append(d)
    return out


def below_noise_warning(chi2: float, dof: int) -> str | None:
    """The warning for a fit whose chi^2 lies in the lower tail of chi^2_dof, else None."""
    p_low = float(scipy.stats.chi2.cdf(chi2, dof))
    if p_low >= BELOW_NOISE:
        return None
    return (
        f"chi2/dof = {chi2 / dof:.3g} is below the data noise "
        f"(P(chi2_{dof} <= {chi2:.4g}) = {p_low:.1e}): the data sigma is "
        "overestimated, or the fit matches one chaotic realisation; the Gauss-Newton sigma "
        'understates the uncertainty (use uncertainty = "ensemble", or check the sigma)'
    )


def classify(sigma_psi, u=None) -> list:
    """Identifiability of each coefficient from sigma_psi and its place u in the box."""
    out = []
    for i, s in enumerate(sigma_psi):
        if u is not None and u[i] < AT_BOUND:
            out.append("at the lower bound")
        elif u is not None and u[i] > 1 - AT_BOUND:
            out.append("at the upper bound")
        else:
            out.append(
                "identified"
                if s < IDENTIFIED
                else "weakly identified"
                if s < WEAK
                else "not identified"
            )
    return out


def _inverse(fisher):
    """(eigenvalues, eigenvectors, covariance) of a Fisher information (P, P): a direction the
    data do not see (eigenvalue <= 0) gets a huge variance, never a pseudo-inverse's zero."""
    w, v = np.linalg.eigh(0.5 * (fisher + fisher.T))
    floor = max(1e-30 * float(w.max()), 1e-300)
    return w, v, (v / np.maximum(w, floor)) @ v.T


def _result(space, theta, w, v, cov, birge, member_psi, **rest) -> Uncertainty:
    """The parts both estimates share: sigma from the covariance ``cov`` (Birge-scaled by
    ``birge``), the classification, and the per-member values of the psi ``member_psi``."""
    sigma_data = np.sqrt(np.diag(cov))
    sigma = sigma_data * np.sqrt(birge)
    log = np.asarray([c.transform == "log" for c in space.coefficients])
    return Uncertainty(
        names=space.names,
        values=space.values(theta),
        sigma_psi=sigma,
        sigma_psi_data=sigma_data,
        covariance=cov * birge,
        eigenvalues=w,
        eigenvectors=v,
        identifiability=classify(sigma, 1.0 / (1.0 + np.exp(-theta))),
        member_values=np.where(log, np.exp(member_psi), member_psi),
        spread_psi=member_psi.std(axis=0, ddof=1) if len(member_psi) > 1 else np.zeros(len(theta)),
        birge=birge,
        **rest,
    )


def member_alone(problem, members, b: int, k: int) -> np.ndarray:
    """Residuals (R,) of member k alone at candidate b (``members``: per experiment (B, K, R_e))."""
    return np.concatenate(
        [
            exp.residuals(m[b, k : k + 1])
            for exp, m in zip(problem.experiments, members, strict=True)
        ]
    )


def estimate(problem, theta, step: float = 0.1) -> Uncertainty:
    """Uncertainty at ``theta`` from central differences of step ``step`` (2P evaluations)."""
    theta = np.asarray(theta, float)
    p = len(theta)
    eye = np.eye(p) * step
    ev = problem.evaluate(np.concatenate([theta[None], theta + eye, theta - eye]))
    if any(ev.failed):
        raise RuntimeError(f"a run near the fit failed: {[f for f in ev.failed if f][0]}")
    dpsi = problem.space.dpsi_dtheta(theta)
    jac = (ev.residuals[1 : 1 + p] - ev.residuals[1 + p :]).T / (2 * step) / dpsi[None]
    w, v, cov = _inverse(jac.T @ jac)
    r = ev.residuals[0]
    dof = max(len(r) - p, 1)
    birge = max(1.0, float(r @ r) / dof)
    # the same differences, member by member: one Gauss-Newton step per packing
    psi, member_psi = problem.space.psi(theta), []
    for k in range(min(e.members for e in problem.experiments)):
        res = [member_alone(problem, ev.members, b, k) for b in range(1 + 2 * p)]
        jk = (np.stack(res[1 : 1 + p]) - np.stack(res[1 + p :])).T / (2 * step) / dpsi[None]
        delta = -np.linalg.lstsq(jk, res[0], rcond=None)[0]
        member_psi.append(psi + np.clip(delta, -3.0, 3.0))
    return _result(
        problem.space,
        theta,
        w,
        v,
        cov,
        birge,
        np.asarray(member_psi),
        chi2=float(r @ r),
        dof=dof,
        cost=ev.cost,
    )


def ensemble(
    fresh,
    theta,
    fit_members: int,
    fit_chi2: float,
    step: float = 0.3,
    log=None,
    previous=None,
) -> Uncertainty:
    """The ensemble (sandwich) uncertainty at ``theta`` (see the module doc).

    ``fresh``: the fit's Problem rebuilt on packings the fit did not use; ``fit_members``: K,
    the fit's packings per experiment; ``fit_chi2``: the fit's own chi^2 at ``theta``
    (reported, not used); ``step``: the central-difference step in theta; ``previous``: member
    residuals (1 + 2P, M0, R) already computed at this ``theta`` and ``step`` on the M0
    packings before ``fresh``'s, joined in front (M0 + M >= 3).
    Costs (2P + 1) M member runs; ``log(line)`` after each candidate, if given.
    """
    m0 = 0 if previous is None else previous.shape[1]
    m = min(e.members for e in fresh.experiments)
    if m0 + m < 3:
        raise ValueError(f"uncertainty_members = {m0 + m}: the ensemble uncertainty needs >= 3")
    z, cost = member_residuals(fresh, theta, step, log)
    if previous is not None:
        z = np.concatenate([previous, z], 1)
    unc = from_member_residuals(z, fresh.space, theta, fit_members, fit_chi2, step)
    unc.cost = cost
    return unc


def member_residuals(fresh, theta, step: float, log=None) -> tuple[np.ndarray, float]:
    """Each of ``fresh``'s members' residuals alone, (1 + 2P, M, R), at ``theta`` and at
    ``theta`` +- ``step`` along each axis, and their cost in forward-run equivalents."""
    theta = np.asarray(theta, float)
    p = len(theta)
    m = min(e.members for e in fresh.experiments)
    eye = np.eye(p) * step
    # one candidate (M members) per batch: a batch of all (2P + 1) M members would rebuild
    # every member's lists whenever any one of them needs it
    evs = []
    for t in np.concatenate([theta[None], theta + eye, theta - eye]):
        evs.append(fresh.evaluate(t[None]))
        if log:
            log(f"jdem: uncertainty candidate {len(evs)}/{1 + 2 * p}: {evs[-1].seconds:.3g} s")
    failed = [f for ev in evs for f in ev.failed if f]
    if failed:
        raise RuntimeError(f"a run near the fit failed: {failed[0]}")
    members = [np.concatenate(per) for per in zip(*(ev.members for ev in evs), strict=True)]
    z = np.asarray(
        [[member_alone(fresh, members, b, k) for k in range(m)] for b in range(1 + 2 * p)]
    )
    return z, sum(ev.cost for ev in evs)


JACKKNIFE_GROUPS = 8
"""Blocks of packings left out in turn for the information's standard error."""


def information_se(z, space, theta, fit_members, step, vectors, groups=JACKKNIFE_GROUPS):
    """Standard error of the information v^T F v along each column v of ``vectors`` (P, D),
    over the packings: a delete-a-group jackknife, the M members of ``z`` in ``groups`` blocks,
    each left out once (variance (G - 1) / G * sum of the squared deviations of the G
    replicates). It says whether M packings suffice: a direction whose information is not
    several SE above 0 is not established. None when a replicate would keep fewer than 3."""
    m = z.shape[1]
    blocks = np.array_split(np.arange(m), min(groups, m))
    if m - max(len(b) for b in blocks) < 3:
        return None
    reps = []
    for block in blocks:
        keep = np.setdiff1d(np.arange(m), block)
        f = from_member_residuals(z[:, keep], space, theta, fit_members, 0.0, step, groups=0)
        reps.append(np.einsum("pd,pq,qd->d", vectors, f.information, vectors))
    reps = np.asarray(reps)
    g = len(blocks)
    return np.sqrt((g - 1) / g * np.sum((reps - reps.mean(0)) ** 2, 0))


def from_member_residuals(
    z, space, theta, fit_members: int, fit_chi2: float, step: float, groups=JACKKNIFE_GROUPS
):
    """:func:`ensemble` from its member residuals ``z`` (1 + 2P, M, R) (the fit file keeps them:
    ``result/member_residuals``); any M >= 3 of them (the first M: fewer members, no run).
    ``groups``: the jackknife blocks of :func:`information_se` (0: no standard error)."""
    theta = np.asarray(theta, float)
    p, m, n_res = len(theta), z.shape[1], z.shape[2]
    mean = z[0].mean(0)
    dev = z[0] - mean  # (M, R): each member's realisation at the fit
    dpsi = space.dpsi_dtheta(theta)
    jk = (z[1 : 1 + p] - z[1 + p :]).transpose(1, 2, 0) / (2 * step) / dpsi  # (M, R, P)
    jac = jk.mean(0)
    djk = jk - jac
    # J^T J of the M-member mean, less what the noise of its differences adds
    hessian = jac.T @ jac - np.einsum("krp,krq->pq", djk, djk) / (m * (m - 1))
    w_h, v_h = np.linalg.eigh(0.5 * (hessian + hessian.T))
    seen = w_h > 0
    inverse = (v_h[:, seen] / w_h[seen]) @ v_h[:, seen].T  # (J^T J)^-1 where the data see
    # J^T S J, S the covariance of one realisation, less what the difference noise of J adds
    projected = dev @ jac  # (M, P)
    s_djk = np.einsum("mr,krp->kmp", dev, djk)  # (M_J, M, P): dev_m . djk
    jsj = projected.T @ projected / (m - 1)
    jsj = jsj - np.einsum("kmp,kmq->pq", s_djk, s_djk) / ((m - 1) * m * (m - 1))
    w_s, v_s = np.linalg.eigh(0.5 * (jsj + jsj.T))
    jsj = (v_s * np.maximum(w_s, 0.0)) @ v_s.T
    steps = dev @ (inverse @ jac.T).T  # (M, P): the Gauss-Newton step of each realisation
    cov = inverse + (1.0 + 1.0 / fit_members) * inverse @ jsj @ inverse
    # information on the directions the data see; the others keep their (non-positive) J^T J
    basis = v_h[:, seen]
    if seen.any():
        w_f, v_f = np.linalg.eigh(np.linalg.inv(basis.T @ cov @ basis))
    else:  # every direction flat
        w_f, v_f = np.zeros(0), np.zeros((0, 0))
    w = np.concatenate([w_f, w_h[~seen]])
    v = np.concatenate([basis @ v_f, v_h[:, ~seen]], 1)
    floor = max(1e-30 * float(np.abs(w_h).max()), 1e-300)
    cov = cov + (v_h[:, ~seen] / floor) @ v_h[:, ~seen].T
    dof = max(n_res - p, 1)
    # chi^2 of the fresh mean, scaled to its expectation under the model, dof: the data noise
    # and the measured realisation off the fitted directions, the fit's K and the fresh M ones
    tr_s = float(np.sum(dev * dev)) / (m - 1)
    tr_ps = float(np.sum((dev @ jac) * steps)) / (m - 1)  # the part along J's columns
    expected = dof + (1.0 + 1.0 / m) * tr_s - (1.0 - 1.0 / fit_members) * tr_ps
    chi2_fresh = float(mean @ mean) * dof / expected
    birge = max(1.0, chi2_fresh / dof)
    # one Gauss-Newton step per fresh member from its own residuals: how far one packing moves it
    member_psi = space.psi(theta) - np.clip(z[0] @ (inverse @ jac.T).T, -3.0, 3.0)
    return _result(
        space,
        theta,
        w,
        v,
        cov,
        birge,
        member_psi,
        chi2=float(fit_chi2),
        dof=dof,
        cost=0.0,
        method="ensemble",
        chi2_fresh=chi2_fresh,
        member_residuals=z,
        information_se=information_se(z, space, theta, fit_members, step, v, groups)
        if groups
        else None,
    )
