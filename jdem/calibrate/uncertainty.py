"""Uncertainty of a fit and what the data identify.

At the fitted theta the residual Jacobian is taken by central differences of the ensemble
residuals with a step of several percent (``step`` in theta; the same for every optimiser, so
CMA-ES and gradient fits are judged alike, and smooth over the grain-scale chaos), in
psi = log(value):

- Gauss-Newton covariance C = (J^T J)^-1 (residuals are already divided by the data sigma);
  sigma_psi = sqrt(diag C) is the relative uncertainty of each coefficient;
- identifiability from the eigen-decomposition of the Fisher information F = J^T J: a
  direction, or a coefficient (its information profiled over the others, 1 / C_ii), is
  *identified* only when its information is established against its own standard error over
  the packings (a jackknife, :func:`jackknife_se`): at least :data:`Z_IDENTIFIED` = 2 standard
  errors above zero, and its 95 % interval narrower than the box along it (data that bound a
  value no better than its box tell nothing about it). Otherwise it is *not identified by
  these data* and gets no interval; the flat directions are reported (a flat direction is a
  result, not a failure). Intervals are
  given per identified eigen-direction (:func:`directions`), and per coefficient only where the
  coefficient itself is identified, so that a flat direction never inflates them. With one
  packing no standard error can be measured: the information is then taken as it is, and the
  report says so (``information_se`` None);
- a model that cannot fit the data within their sigma (reduced chi^2 > 1) gets its sigma
  scaled by sqrt(reduced chi^2) (the Birge ratio): ``sigma_psi`` is that scaled value,
  ``sigma_psi_data`` the one from the data sigma alone;
- a value at an end of its box (:data:`AT_BOUND`) is reported as "at the lower / upper bound"
  instead of identified: widen the box, or read it as a one-sided limit;
- a fit whose chi^2 lies far *below* its distribution (P(chi^2_dof <= chi^2) < :data:`BELOW_NOISE`)
  matches the data better than their sigma allows: the sigma is overestimated, or, on a chaotic
  scene, the optimiser found a trajectory realisation that happens to match the measured one.
  Either way the Gauss-Newton sigma is not trustworthy, and :attr:`Uncertainty.warning` says so
  (docs/VALIDATION.md, §4, twin experiments: the fits of truths a and c);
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
- the 95 % intervals are +- t_{0.975, M-1} sigma (:func:`quantile_95`: 2.365 at M = 8), not
  the normal's 1.96 sigma, and the "identified" rule's interval-inside-the-box test uses the
  same quantile. In the linear-Gaussian limit the error along a unit direction v is
  e = v^T H^-1 J^T (data noise + measured realisation - mean of K), of variance a + b:
  a = v^T H^-1 v from the data sigma (known), b = (1 + 1/K) v^T Cov(q) v from the realisations.
  The estimate b' of b is a sample covariance of M fresh deviations, b' ~ b chi^2_{M-1} / (M - 1),
  independent of e (other packings). Where the realisation dominates (a << b: the chaotic
  scenes the ensemble is for) e / sqrt(a + b') is Student-t with M - 1 degrees of freedom
  exactly; a known part a raises the Welch-Satterthwaite degrees of freedom to
  (M - 1) (1 + a / b)^2, so t_{M-1} errs wide there, by at most t_{0.975, M-1} / 1.96 (21 % at
  M = 8). The Birge ratio rests on R - P degrees of freedom and needs no such correction;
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

Two more parts of every fit report:

- the residual weights (:func:`weigh_by_packing_spread`): each residual is divided by
  sqrt(sigma_instrument^2 + (1 + 1/K) s^2), s^2 the variance of the fit's K packings at that
  point at the start (the measured run is one realisation, the prediction a mean of K), frozen
  for the whole fit, so that a chaotic series with a small instrument sigma cannot outweigh a
  smooth one;
- the valley (:func:`valley`): the points the fit and its uncertainty evaluated, and a scan
  along each coefficient that is not identified (:func:`scan`), whose chi^2 lies within the
  noise of the lowest one (chi^2 - chi^2_min <= chi2_1(95 %) x the Birge ratio); whether the
  data prefer a point other than the optimum found, and how far the valley reaches along each
  coefficient and each eigen-direction, from those points and from the information. A
  coefficient not identified whose scan stays within the noise up to one end of its box and
  leaves it on the other side is *bounded* on that side only (:func:`one_sided`).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import scipy.stats

Z_IDENTIFIED = 2.0
"""A direction or coefficient is identified when its information exceeds this many of its
standard errors over the packings (and is positive): below it, M packings cannot tell its
information from zero. It must also bound the value more tightly than the box does: its 95 %
interval narrower than the box's extent along it."""

IDENTIFIED_LABEL, NOT_IDENTIFIED = "identified", "not identified by these data"

BELOW_NOISE = 1e-3
"""Lower-tail probability of chi^2 under which a fit is "below the noise" (see the module doc)."""

AT_BOUND = 0.02
"""A fitted value within this fraction of its box (in u = sigmoid(theta)) of an end is "at the
bound": the data want a value outside the box, and a Gauss-Newton sigma, which assumes an
interior minimum, does not describe it."""

VALLEY_LEVEL = 0.95
"""The valley: chi^2 within chi2_1(VALLEY_LEVEL) (3.84) x the Birge ratio of the minimum."""

SCAN_FRACTIONS = (1.0 / 3.0, 2.0 / 3.0, 1.0)
"""Scan points along a coefficient: these fractions of the way (in theta) from the fit to the
AT_BOUND end of the box, on each side."""


NORMAL_95 = 1.96
"""The two-sided 95 % quantile of the normal: the Gauss-Newton intervals (no sampled covariance)."""


def quantile_95(dof: int | None) -> float:
    """The two-sided 95 % quantile of a fit's standardised error: Student-t with ``dof``
    degrees of freedom (the ensemble uncertainty: M - 1 for M fresh packings, see the module
    doc; 2.365 at M = 8), the normal's :data:`NORMAL_95` for None (Gauss-Newton)."""
    return NORMAL_95 if dof is None else float(scipy.stats.t.ppf(0.975, dof))


def established(information, se, sigma, extent, quantile=NORMAL_95) -> bool:
    """True when ``information`` > 0, at least Z_IDENTIFIED x its standard error ``se`` (None:
    one packing, no standard error measured: not required), and the 95 % interval, 2 x
    ``quantile`` x ``sigma`` (:func:`quantile_95`), is narrower than the box's ``extent`` along
    it (all in psi)."""
    if not information > 0:
        return False
    if se is not None and information < Z_IDENTIFIED * se:
        return False
    return bool(2 * quantile * sigma < extent)


@dataclasses.dataclass
class Uncertainty:
    """All in psi = log(value) ("linear" coefficients: value) unless named otherwise.

    ``coefficient_information``: 1 / C_ii of the data covariance (the information about psi_i
    with the others profiled out), with its jackknife standard error
    ``coefficient_information_se`` (None: not measured); ``information_se``: that of each
    eigen-direction (columns of ``eigenvectors``). ``bounds``: {i: ("upper" | "lower",
    value)} one-sided bounds found by :func:`one_sided`."""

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
    information_se: np.ndarray | None = None  # jackknife SE of each eigenvalue
    coefficient_information: np.ndarray | None = None
    coefficient_information_se: np.ndarray | None = None
    bounds: dict = dataclasses.field(default_factory=dict)
    is_log: np.ndarray | None = None  # (P,) True for a "log" coefficient
    box_psi: np.ndarray | None = None  # (P,) width of each coefficient's box in psi
    jacobian: np.ndarray | None = None  # (R, P) residual Jacobian in psi at the fit
    jacobian_noise: np.ndarray | None = None  # (R, P) what its difference noise adds to J^2
    quantile_dof: int | None = None  # the t quantile's degrees of freedom (None: normal)
    remaining_step: np.ndarray | None = None  # (P,) :func:`remaining_step` (None: not measured)
    hessian: np.ndarray | None = None  # (P, P) ensemble: J^T J in psi less its difference noise

    @property
    def quantile_95(self) -> float:
        """The half-width of every 95 % interval in sigma (:func:`quantile_95`)."""
        return quantile_95(self.quantile_dof)

    @property
    def warning(self) -> str | None:
        """Why the sigma should not be trusted, or None (the ensemble sigma does not rest on
        the fit's own chi^2)."""
        return below_noise_warning(self.chi2, self.dof) if self.method == "gauss-newton" else None

    def identified(self, i: int) -> bool:
        """Whether coefficient i is identified (its label, not at a bound nor bounded)."""
        return self.identifiability[i] == IDENTIFIED_LABEL

    def directions(self) -> list[dict]:
        """:func:`directions` of this estimate, with each combination's value at the fit."""
        return directions(
            self.names,
            self.eigenvalues,
            self.eigenvectors,
            self.birge,
            self.information_se,
            centre=self.psi,
            box=self.box_psi,
            quantile=self.quantile_95,
            step=self.remaining_step,
        )

    def unconverged(self) -> list[str]:
        """One line per identified direction along which :func:`remaining_step` exceeds its
        sigma: the fit stopped short of its own packings' optimum there, by more than the
        uncertainty it reports, and its interval is centred on a point the data do not prefer."""
        out = []
        for d in self.directions():
            if d.get("remaining_step") is not None and abs(d["remaining_step"]) > d["sigma_log"]:
                combo = " + ".join(
                    f"{c:.2f} ln {n}" for n, c in d["combination"].items() if abs(c) >= 0.05
                )
                out.append(
                    f"the fit has not converged along {combo}: one Gauss-Newton step from its "
                    f"residuals moves it by {d['remaining_step']:+.3g} "
                    f"({d['remaining_step'] / d['sigma_log']:+.1f} sigma)"
                )
        return out

    @property
    def psi(self) -> np.ndarray:
        """The fit in psi (log value, or value for a linear coefficient)."""
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(self.is_log, np.log(self.values), self.values)

    @property
    def information(self) -> np.ndarray:
        """The information matrix (P, P) in psi: the positive eigen-directions only (a flat
        direction holds none)."""
        return (self.eigenvectors * np.maximum(self.eigenvalues, 0.0)) @ self.eigenvectors.T

    def as_dict(self) -> dict:
        """Per coefficient: value, status (``identifiability``: "identified", "not identified
        by these data", "bounded above" / "bounded below", "at the lower / upper bound"), and
        only when identified its sigma_log and 95 % interval; a bounded one its bound."""
        out = {}
        for i, name in enumerate(self.names):
            ok = self.identified(i)
            info, se = self.coefficient_information, self.coefficient_information_se
            entry = {
                "value": float(self.values[i]),
                "identifiability": self.identifiability[i],
                "identified": ok,
                "sigma_log": float(self.sigma_psi[i]) if ok else None,
                "interval_95": _interval(
                    self.values[i], self.quantile_95 * self.sigma_psi[i], self.is_log[i]
                )
                if ok
                else None,
                "sigma_log_data": float(self.sigma_psi_data[i]) if ok else None,
                "information": None if info is None else float(info[i]),
                "information_se": None if se is None else float(se[i]),
                "packing_spread_log": float(self.spread_psi[i]),
            }
            if i in self.bounds:
                side, value = self.bounds[i]
                entry[f"{side}_bound"] = float(value)
            out[name] = entry
        return out


def _interval(value, half, log: bool) -> list:
    """The 95 % interval of a value with half-width ``half`` in psi (log: a factor; else
    additive)."""
    half = float(half)
    if log:
        with np.errstate(over="ignore"):
            return [float(value * np.exp(-half)), float(value * np.exp(half))]
    return [float(value - half), float(value + half)]


def directions(
    names,
    eigenvalues,
    eigenvectors,
    birge=1.0,
    information_se=None,
    centre=None,
    box=None,
    quantile=NORMAL_95,
    step=None,
):
    """The eigen-directions of the information, most informative first: the combination of the
    psi (log value; value for a linear coefficient) as a unit vector, its information, its
    standard error over the packings (:func:`jackknife_se`; None where not measured or the
    direction is flat), its status ("identified" when :func:`established`, its extent the
    box's ``box`` (P,) widths in psi projected on it; else "not identified by these data") and,
    identified only, sigma_log (Birge-scaled) and, given the fit's psi ``centre``, the
    combination's value there with its 95 % interval, +- ``quantile`` sigma_log
    (:func:`quantile_95`), and, given the psi ``step`` (:func:`remaining_step`), the step along
    it (``remaining_step``)."""
    out = []
    for j in np.argsort(eigenvalues)[::-1]:
        w, vec = float(eigenvalues[j]), np.asarray(eigenvectors[:, j], float)
        vec = vec * np.sign(vec[np.argmax(np.abs(vec))])
        se = None if information_se is None or w <= 0 else float(information_se[j])
        extent = np.inf if box is None else float(np.abs(vec) @ box)
        sigma = float(np.sqrt(birge / w)) if w > 0 else np.inf
        ok = established(w, se, sigma, extent, quantile)
        sigma = sigma if ok else None
        d = {
            "combination": {n: float(c) for n, c in zip(names, vec, strict=True)},
            "information": w,
            "information_se": se,
            "status": IDENTIFIED_LABEL if ok else NOT_IDENTIFIED,
            "sigma_log": sigma,
        }
        if centre is not None:
            c = float(vec @ centre)
            d["value"] = c
            d["interval_95"] = [c - quantile * sigma, c + quantile * sigma] if ok else None
        if step is not None:
            d["remaining_step"] = float(vec @ step) if ok else None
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


def classify(information, information_se, sigma, box, u=None, quantile=NORMAL_95) -> list:
    """Status of each coefficient from its information (P,), the information's standard error
    (P,) or None, its sigma_psi (P,), the box's width in psi (P,), its place u in the box and
    the intervals' ``quantile`` (see :func:`established`, :data:`AT_BOUND`)."""
    out = []
    for i, w in enumerate(information):
        if u is not None and u[i] < AT_BOUND:
            out.append("at the lower bound")
        elif u is not None and u[i] > 1 - AT_BOUND:
            out.append("at the upper bound")
        else:
            se = None if information_se is None else information_se[i]
            ok = established(w, se, sigma[i], box[i], quantile)
            out.append(IDENTIFIED_LABEL if ok else NOT_IDENTIFIED)
    return out


def contributions(unc: Uncertainty, problem) -> dict:
    """What each experiment tells about each coefficient: {experiment: {coefficient:
    {"information", "share"}}}. ``information`` is the diagonal of J_e^T J_e, J_e the
    experiment's rows of the residual Jacobian in psi at the fit (the information about that
    coefficient with the others held at the fit; ensemble: less what the noise of its
    differences adds), ``share`` its fraction of the sum over the experiments (None when no
    experiment informs that coefficient)."""
    if unc.jacobian is None:
        return {}
    noise = np.zeros_like(unc.jacobian) if unc.jacobian_noise is None else unc.jacobian_noise
    rows = np.cumsum([0] + [e.size for e in problem.experiments])
    info = np.asarray(
        [
            np.maximum(np.sum(unc.jacobian[a:b] ** 2 - noise[a:b], axis=0), 0.0)
            for a, b in zip(rows[:-1], rows[1:], strict=True)
        ]
    )  # (E, P)
    total = info.sum(0)
    return {
        e.name: {
            name: {
                "information": float(info[i, j]),
                "share": float(info[i, j] / total[j]) if total[j] > 0 else None,
            }
            for j, name in enumerate(unc.names)
        }
        for i, e in enumerate(problem.experiments)
    }


def _inverse(fisher):
    """(eigenvalues, eigenvectors, covariance) of a Fisher information (P, P): a direction the
    data do not see (eigenvalue <= 0) gets a huge variance, never a pseudo-inverse's zero."""
    w, v = np.linalg.eigh(0.5 * (fisher + fisher.T))
    floor = max(1e-30 * float(np.abs(w).max()), 1e-300)
    return w, v, (v / np.maximum(w, floor)) @ v.T


def _result(
    space, theta, w, v, cov, birge, member_psi, se=(None, None), quantile_dof=None, **rest
) -> Uncertainty:
    """The parts both estimates share: sigma from the covariance ``cov`` (Birge-scaled by
    ``birge``), the classification from the coefficients' information 1 / C_ii, ``se``
    (standard errors of (directions, coefficients), or None) and the intervals' quantile
    (``quantile_dof``, :func:`quantile_95`), and the per-member values of the psi
    ``member_psi``."""
    sigma_data = np.sqrt(np.diag(cov))
    sigma = sigma_data * np.sqrt(birge)
    log = np.asarray([c.transform == "log" for c in space.coefficients])
    info = 1.0 / np.diag(cov)
    box = space.psi(np.full(len(theta), 50.0)) - space.psi(np.full(len(theta), -50.0))
    return Uncertainty(
        names=space.names,
        values=space.values(theta),
        sigma_psi=sigma,
        sigma_psi_data=sigma_data,
        covariance=cov * birge,
        eigenvalues=w,
        eigenvectors=v,
        identifiability=classify(
            info, se[1], sigma, box, 1.0 / (1.0 + np.exp(-theta)), quantile_95(quantile_dof)
        ),
        member_values=np.where(log, np.exp(member_psi), member_psi),
        spread_psi=member_psi.std(axis=0, ddof=1) if len(member_psi) > 1 else np.zeros(len(theta)),
        birge=birge,
        information_se=se[0],
        coefficient_information=info,
        coefficient_information_se=se[1],
        is_log=log,
        box_psi=box,
        quantile_dof=quantile_dof,
        **rest,
    )


JACKKNIFE_GROUPS = 8
"""Blocks of packings left out in turn for the information's standard error."""


def jackknife_se(replicate, m: int, groups: int = JACKKNIFE_GROUPS, keep_at_least: int = 3):
    """Delete-a-group jackknife over M packings: ``replicate(keep)`` -> statistics (a tuple of
    arrays) computed without the block left out; returns their standard errors (variance
    (G - 1) / G x the sum of the squared deviations of the G replicates), or None when a
    replicate would keep fewer than ``keep_at_least`` packings."""
    blocks = np.array_split(np.arange(m), min(groups, m))
    if m < 2 or m - max(len(b) for b in blocks) < keep_at_least:
        return None
    reps = [replicate(np.setdiff1d(np.arange(m), block)) for block in blocks]
    g = len(blocks)
    out = []
    for part in zip(*reps, strict=True):
        part = np.asarray(part)
        out.append(np.sqrt((g - 1) / g * np.sum((part - part.mean(0)) ** 2, 0)))
    return tuple(out)


def _informations(fisher, vectors):
    """(v^T F v per column of ``vectors``, 1 / C_ii per coefficient) of an information F."""
    return np.einsum("pd,pq,qd->d", vectors, fisher, vectors), 1.0 / np.diag(_inverse(fisher)[2])


def members_mean(problem, members, b: int, keep) -> np.ndarray:
    """Residuals (R,) of the mean of members ``keep`` at candidate b (``members``: per
    experiment (B, K, R_e))."""
    return np.concatenate(
        [exp.residuals(m[b, keep]) for exp, m in zip(problem.experiments, members, strict=True)]
    )


def member_alone(problem, members, b: int, k: int) -> np.ndarray:
    """Residuals (R,) of member k alone at candidate b (``members``: per experiment (B, K, R_e))."""
    return members_mean(problem, members, b, slice(k, k + 1))


def estimate(problem, theta, step: float = 0.1) -> Uncertainty:
    """Uncertainty at ``theta`` from central differences of step ``step`` (2P evaluations);
    the information's standard error by a delete-one jackknife over the fit's packings (K >= 2:
    each replicate the Jacobian of the mean of the others)."""
    theta = np.asarray(theta, float)
    p = len(theta)
    eye = np.eye(p) * step
    ev = problem.evaluate(np.concatenate([theta[None], theta + eye, theta - eye]))
    if any(ev.failed):
        raise RuntimeError(f"a run near the fit failed: {[f for f in ev.failed if f][0]}")
    dpsi = problem.space.dpsi_dtheta(theta)

    def jacobian(res):
        return (res[1 : 1 + p] - res[1 + p :]).T / (2 * step) / dpsi[None]

    jac = jacobian(ev.residuals)
    w, v, cov = _inverse(jac.T @ jac)
    r = ev.residuals[0]
    dof = max(len(r) - p, 1)
    birge = max(1.0, float(r @ r) / dof)
    k_fit = min(e.members for e in problem.experiments)

    def replicate(keep):
        jk = jacobian(
            np.stack([members_mean(problem, ev.members, b, keep) for b in range(1 + 2 * p)])
        )
        return _informations(jk.T @ jk, v)

    se = jackknife_se(replicate, k_fit, keep_at_least=1)
    # the same differences, member by member: one Gauss-Newton step per packing
    psi, member_psi = problem.space.psi(theta), []
    for k in range(k_fit):
        res = [member_alone(problem, ev.members, b, k) for b in range(1 + 2 * p)]
        jk = jacobian(np.stack(res))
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
        se=(None, None) if se is None else se,
        chi2=float(r @ r),
        dof=dof,
        cost=ev.cost,
        jacobian=jac,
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


def information_se(z, space, theta, fit_members, step, vectors, groups=JACKKNIFE_GROUPS):
    """Standard errors over the packings of the information v^T F v along each column v of
    ``vectors`` (P, D) and of each coefficient's information 1 / C_ii: :func:`jackknife_se`
    over the M members of ``z`` in ``groups`` blocks. It says whether M packings suffice: a
    direction whose information is not :data:`Z_IDENTIFIED` SE above 0 is not established.
    None when a replicate would keep fewer than 3."""

    def replicate(keep):  # from the replicate's information, never from inverting its
        # covariance, whose flat directions' huge variances swamp the others in round-off
        f = from_member_residuals(z[:, keep], space, theta, fit_members, 0.0, step, groups=0)
        return np.einsum("pd,pq,qd->d", vectors, f.information, vectors), f.coefficient_information

    return jackknife_se(replicate, z.shape[1], groups)


def from_member_residuals(
    z,
    space,
    theta,
    fit_members: int,
    fit_chi2: float,
    step: float,
    groups=JACKKNIFE_GROUPS,
    fit_residuals=None,
):
    """:func:`ensemble` from its member residuals ``z`` (1 + 2P, M, R) (the fit file keeps them:
    ``result/member_residuals``); any M >= 3 of them (the first M: fewer members, no run).
    ``groups``: the jackknife blocks of :func:`information_se` (0: no standard error);
    ``fit_residuals``: the fit's own residuals (R,) at ``theta``, for :func:`remaining_step`."""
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
    se = information_se(z, space, theta, fit_members, step, v, groups) if groups else None
    unc = _result(
        space,
        theta,
        w,
        v,
        cov,
        birge,
        member_psi,
        se=(None, None) if se is None else se,
        chi2=float(fit_chi2),
        dof=dof,
        cost=0.0,
        method="ensemble",
        chi2_fresh=chi2_fresh,
        member_residuals=z,
        jacobian=jac,
        jacobian_noise=np.sum(djk**2, axis=0) / (m * (m - 1)),
        quantile_dof=m - 1,  # Cov(q) is a sample covariance of M fresh members (module doc)
        hessian=hessian,
    )
    if fit_residuals is not None:
        unc.remaining_step = remaining_step(unc, fit_residuals)
    return unc


def remaining_step(unc, residuals) -> np.ndarray:
    """The Gauss-Newton step (P,) in psi from the fit's own residuals ``residuals`` (R,) with
    the ensemble's Jacobian J (R, P) and its ``hessian`` H = J^T J, confined to the identified
    directions V (the others stay: a step along a flat one is noise): V a, a = -(V^T H V)^-1
    V^T J^T r. The ensemble interval assumes the fit ended at its packings' optimum; this is how
    far that optimum lies from it (zero when nothing is identified)."""
    dirs = [d for d in unc.directions() if d["status"] == IDENTIFIED_LABEL]
    if not dirs:
        return np.zeros(len(unc.names))
    v = np.array([[d["combination"][n] for n in unc.names] for d in dirs]).T  # (P, D)
    jac, hessian = unc.jacobian, unc.hessian
    a = -np.linalg.solve(v.T @ hessian @ v, v.T @ (jac.T @ np.asarray(residuals, float)))
    return v @ a


def pooled_step(unc, fit_residuals, fit_members: int) -> tuple[np.ndarray, np.ndarray]:
    """The :func:`remaining_step` (P,) from the residuals of all K + M packings at the fit, the
    fit's K (their mean ``fit_residuals``) and the M fresh ones, weighted by their numbers:
    under chaos each set is one realisation of its mean, and the pooled mean is the closest to
    the expected residual. Also the step from the M fresh ones alone, which the fit did not
    choose its point on: a check on the fit's own."""
    fresh = unc.member_residuals[0].mean(0)
    m = unc.member_residuals.shape[1]
    pooled = (fit_members * np.asarray(fit_residuals, float) + m * fresh) / (fit_members + m)
    return remaining_step(unc, pooled), remaining_step(unc, fresh)


def chi2_noise(unc, fit_members: int, draws: int = 500, seed: int = 0) -> float:
    """The standard deviation of the chi^2 of K = ``fit_members`` packings' mean residual at
    the fit, over K-subsets of the M fresh packings (all of them, or ``draws`` drawn): how much
    the fit's chi^2 changes when its packings' realisation is drawn afresh, as any move of a
    chaotic fit draws it. 0 with fewer than K + 1 fresh packings."""
    z = unc.member_residuals[0]
    m = len(z)
    if m <= fit_members:
        return 0.0
    rng = np.random.default_rng(seed)
    subsets = [rng.choice(m, fit_members, replace=False) for _ in range(draws)]
    return float(np.std([np.sum(z[s].mean(0) ** 2) for s in subsets], ddof=1))


def moved(unc, values, chi2: float, residuals) -> Uncertainty:
    """``unc`` (ensemble) moved to the point ``values`` (P,) nearby, where the fit's packings
    give ``chi2`` and ``residuals`` (R,): the same information, directions and sigma (its
    members' Jacobian and spread, measured at the old point, hold while the move is within
    their difference step), centred there, with the :func:`remaining_step` from there."""
    out = dataclasses.replace(
        unc,
        values=np.asarray(values, float),
        chi2=float(chi2),
        identifiability=list(unc.identifiability),
        bounds=dict(unc.bounds),
    )
    out.remaining_step = remaining_step(out, residuals)
    return out


# --- residual weights from the packings' own spread --------------------------------------------


def weigh_by_packing_spread(problem, theta) -> dict:
    """Divide each residual by sqrt(sigma_instrument^2 + (1 + 1/K) s^2), s^2 the variance of
    the K packings of its experiment at ``theta`` (one evaluation, K member runs), and keep
    those weights for the whole fit (a fixed weighted least squares: every estimator and the
    uncertainty see the same loss). Experiments of one packing keep the instrument sigma.
    Returns, per experiment, the share of points where the model's spread exceeds the
    instrument sigma and the largest ratio of the two, and the cost."""
    ev = problem.evaluate(np.asarray(theta, float)[None])
    out = {"cost_forward_runs": ev.cost, "experiments": {}}
    for exp, pred in zip(problem.experiments, ev.members, strict=True):
        instrument = getattr(exp, "instrument_sigma", exp.target.sigma)
        k = pred.shape[1]
        spread = pred[0].std(0, ddof=1) if k > 1 else np.zeros_like(instrument)
        exp.instrument_sigma = instrument
        sigma = np.sqrt(instrument**2 + (1.0 + 1.0 / k) * spread**2)
        exp.target = dataclasses.replace(exp.target, sigma=sigma)
        out["experiments"][exp.name] = {
            "packings": k,
            "spread_exceeds_instrument": float(np.mean(spread > instrument)),
            "max_spread_over_instrument": float(np.max(spread / instrument)),
        }
    return out


def copy_weights(fresh, problem):
    """Give ``fresh`` (the same experiments on other packings) ``problem``'s residual weights."""
    for mine, theirs in zip(fresh.experiments, problem.experiments, strict=True):
        mine.instrument_sigma = getattr(theirs, "instrument_sigma", theirs.target.sigma)
        mine.target = dataclasses.replace(mine.target, sigma=theirs.target.sigma)


# --- the valley: where else the data are as happy ------------------------------------------------


def valley_threshold(birge: float) -> float:
    """chi^2 above the minimum still within the noise: chi2_1(VALLEY_LEVEL) x the Birge ratio."""
    return float(scipy.stats.chi2.ppf(VALLEY_LEVEL, 1)) * max(birge, 1.0)


def scan_thetas(unc, theta) -> tuple[np.ndarray, list]:
    """The scan points (B, P) along each coefficient that is not identified, towards both ends
    of the box (:data:`SCAN_FRACTIONS` of the way to u = AT_BOUND), and (coefficient, side)
    of each ("lower" / "upper")."""
    theta = np.asarray(theta, float)
    edge = float(np.log((1 - AT_BOUND) / AT_BOUND))
    points, where = [], []
    for i in range(len(theta)):
        if unc.identified(i):
            continue
        for side, end in (("lower", -edge), ("upper", edge)):
            if (side == "lower" and theta[i] <= end) or (side == "upper" and theta[i] >= end):
                continue
            for f in SCAN_FRACTIONS:
                t = theta.copy()
                t[i] = theta[i] + f * (end - theta[i])
                points.append(t)
                where.append((i, side))
    return np.asarray(points).reshape(-1, len(theta)), where


def scan(problem, theta, unc) -> dict:
    """Evaluate :func:`scan_thetas` on the fit's own packings (one batch) and mark the
    coefficients it bounds on one side only (:func:`one_sided`, into ``unc.bounds`` and
    ``unc.identifiability``). Returns the points (theta, chi2, where) and the cost."""
    thetas, where = scan_thetas(unc, theta)
    if not len(thetas):
        return {"theta": thetas, "chi2": np.zeros(0), "where": [], "cost_forward_runs": 0.0}
    ev = problem.evaluate(np.concatenate([np.asarray(theta, float)[None], thetas]))
    chi2 = np.where([bool(f) for f in ev.failed], np.inf, np.sum(ev.residuals**2, 1))
    one_sided(unc, problem.space, chi2[0], thetas, chi2[1:], where)
    return {"theta": thetas, "chi2": chi2[1:], "where": where, "cost_forward_runs": ev.cost}


def one_sided(unc, space, chi2_fit, thetas, chi2, where):
    """Mark a coefficient that is not identified as bounded on one side: every scan point on
    one side within the noise of the fit (:func:`valley_threshold`), up to the box's end, and
    on the other side a point outside it; the bound is the innermost such point's value (the
    data exclude the values beyond it). A failed run (chi2 inf) counts as outside."""
    level = chi2_fit + valley_threshold(unc.birge)
    for i in sorted({w[0] for w in where}):
        inside, first_out = {}, {}
        for side in ("lower", "upper"):
            rows = [n for n, w in enumerate(where) if w == (i, side)]
            outside = [n for n in rows if chi2[n] > level]
            inside[side] = not outside
            if outside:  # rows run from the fit outwards
                first_out[side] = float(space.values(thetas[outside[0]])[i])
        if inside["lower"] and "upper" in first_out:
            unc.bounds[i] = ("upper", first_out["upper"])
            unc.identifiability[i] = "bounded above"
        elif inside["upper"] and "lower" in first_out:
            unc.bounds[i] = ("lower", first_out["lower"])
            unc.identifiability[i] = "bounded below"


def valley(unc, space, theta, chi2_fit, thetas, chi2, noise=None) -> dict:
    """The flat-valley report of a fit at ``theta`` (chi^2 ``chi2_fit``) from evaluated points
    ``thetas`` (B, P) with their ``chi2`` (B,) on the fit's packings; ``noise``: how much that
    chi^2 varies from one realisation of the packings to another (:func:`chi2_noise`, given
    for the ensemble), stated beside the comparison (``chi2_noise``).

    Keys: ``threshold_chi2`` (the noise, :func:`valley_threshold`); ``best`` (the lowest point:
    values, chi2); ``prefers_other_point`` (a point below the fit's chi^2 that is not the fit);
    ``coefficients``: {name: [lo, hi]} the values spanned by the points within the noise of the
    lowest, with the fit; ``directions``: per eigen-direction (most informative first) the
    half-width in psi from the information (sqrt(threshold / information); None: flat) and the
    range of the combination, relative to the fit, spanned by the points within the noise;
    ``message``: one line for the report."""
    theta = np.asarray(theta, float)
    thetas = np.concatenate([theta[None], np.asarray(thetas, float).reshape(-1, len(theta))])
    chi2 = np.concatenate([[chi2_fit], np.asarray(chi2, float)])
    finite = np.isfinite(chi2)
    thetas, chi2 = thetas[finite], chi2[finite]
    level = valley_threshold(unc.birge)
    best = int(np.argmin(chi2))
    inside = chi2 <= chi2[best] + level
    space_values = space.values(thetas)  # (B, P)
    psi = np.where(unc.is_log, np.log(space_values), space_values)
    lo, hi = space_values[inside].min(0), space_values[inside].max(0)
    prefers = bool(chi2[best] < chi2_fit and not np.allclose(thetas[best], theta))
    dirs = []
    for j in np.argsort(unc.eigenvalues)[::-1]:
        v = unc.eigenvectors[:, j]
        v = v * np.sign(v[np.argmax(np.abs(v))])
        along = (psi[inside] - psi[0]) @ v
        w = float(unc.eigenvalues[j])
        dirs.append(
            {
                "combination": {n: float(c) for n, c in zip(unc.names, v, strict=True)},
                "half_width_information": float(np.sqrt(level / w)) if w > 0 else None,
                "evaluated": [float(along.min()), float(along.max())],
            }
        )
    wide = [f"{n} {a:.3g}-{b:.3g}" for n, a, b in zip(unc.names, lo, hi, strict=True) if b > a]
    message = (
        f"the data prefer another point: chi2 {chi2[best]:.4g} at "
        + ", ".join(f"{n}={v:.4g}" for n, v in zip(unc.names, space_values[best], strict=True))
        + f" against {chi2_fit:.4g} at the fit"
        if prefers
        else f"no evaluated point is lower than the fit (chi2 {chi2_fit:.4g})"
    )
    if wide:
        message += f"; within the noise (delta chi2 <= {level:.3g}) the valley spans " + ", ".join(
            wide
        )
    if noise:
        message += (
            f"; but the fit's packings' chi2 varies by {noise:.3g} (one standard deviation) "
            "from one realisation to another, and under chaos each point is one: differences "
            "below about twice that are not evidence"
        )
    return {
        "chi2_noise": noise,
        "threshold_chi2": level,
        "best": {
            "values": dict(zip(unc.names, map(float, space_values[best]), strict=True)),
            "chi2": float(chi2[best]),
        },
        "prefers_other_point": prefers,
        "points": int(len(chi2)),
        "points_within_noise": int(inside.sum()),
        "coefficients": {
            n: [float(a), float(b)] for n, a, b in zip(unc.names, lo, hi, strict=True)
        },
        "directions": dirs,
        "message": message,
    }
