"""Gradient estimators: the method is a choice passed in (like diffrax's ``adjoint=``).

Every estimator is called as ``estimator(problem, theta, iteration)`` and returns an
:class:`Estimate`: the loss L = 0.5 |r|^2 at theta, its gradient in theta, the residuals and,
where the method gives one, a Jacobian (R, P) for Gauss-Newton / Levenberg-Marquardt, and what
it cost (forward-run equivalents, measured; and member rollouts, counted). All of them average
over the experiments' ensembles of packings (the members are the same at every iteration:
common random numbers).

- :class:`AutoDiff`: mode "forward", ``jax.jacfwd`` through the whole rollout (``window=None``,
  "full") or cut every ``window`` seconds ("windowed": truncated, each window restarted from
  the current-theta trajectory with its gradient stopped). Exact for the full run, but a
  chaotic run's tangents grow exponentially (see :func:`jdem.calibrate.trust.trust_check`).
  Mode "reverse": the same derivative by ``jax.grad`` through the checkpointed scan; a
  gradient only (no Jacobian), at a cost that does not grow with P.
- :class:`Smoothed`: the gradient (and Jacobian) of the Gaussian-smoothed ensemble loss,
  E_eps L(theta + sigma eps), from antithetic pairs along random orthogonal directions:
  unbiased for the smoothed objective whatever the chaos, at 2 x pairs + 1 ensemble runs.
- :class:`Hybrid`: the two combined per coefficient (the alpha-order estimator of Suh et al.
  2022), weighted by their variances over the packings, the first-order part dropped where
  it disagrees with the smoothed one beyond their combined standard error (its bias).
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np


@dataclasses.dataclass
class Estimate:
    """Loss, gradient and cost of one estimator call at ``theta``.

    loss: 0.5 |r|^2; gradient (P,); residuals (R,); jacobian (R, P) or None; members: per
    experiment (K, R_e) member predictions at theta; member_jacobians: per experiment
    (K, R_e, P) or None; cost: forward-run equivalents (wall time / one member's forward run);
    runs: member rollouts; failed: "" or why a run at theta blew up.
    """

    theta: np.ndarray
    loss: float
    gradient: np.ndarray
    residuals: np.ndarray
    jacobian: np.ndarray | None
    members: list
    member_jacobians: list | None
    cost: float
    runs: int
    failed: str = ""


def _from_linearisation(problem, theta, lin) -> Estimate:
    loss = 0.5 * float(lin.residuals @ lin.residuals)
    return Estimate(
        theta=np.asarray(theta, float),
        loss=np.inf if lin.failed else loss,
        gradient=lin.gradient,
        residuals=lin.residuals,
        jacobian=lin.jacobian,
        members=lin.members,
        member_jacobians=lin.member_jacobians,
        cost=lin.cost,
        runs=lin.runs,
        failed=lin.failed,
    )


MODES = ("forward", "reverse")
"""Differentiation modes of :class:`AutoDiff`."""


@dataclasses.dataclass(frozen=True)
class AutoDiff:
    """The derivative of the rollout by automatic differentiation, cut every ``window`` seconds
    (None: the full run).

    mode "forward": the Jacobian by ``jax.jacfwd`` (P tangents through the scan); "reverse":
    the gradient only, by ``jax.grad`` through the checkpointed scan.
    """

    mode: str = "forward"
    window: float | None = None

    def __post_init__(self):
        if self.mode not in MODES:
            raise ValueError(f"AutoDiff: mode = {self.mode!r}, expected one of {MODES}")

    @property
    def gives_jacobian(self) -> bool:
        return self.mode == "forward"

    @property
    def name(self) -> str:
        kind = "" if self.mode == "forward" else "reverse-"
        return f"full-{self.mode}" if self.window is None else f"windowed-{kind}{self.window:g}s"

    def __call__(self, problem, theta, iteration: int = 0) -> Estimate:
        lin = problem.linearise(theta, self.window, mode=self.mode)
        return _from_linearisation(problem, theta, lin)


def orthogonal_directions(pairs: int, size: int, rng) -> np.ndarray:
    """(pairs, size) random directions, orthogonal in blocks of ``size``, each of norm sqrt(P).

    With pairs = P the antithetic estimate is a central difference along a random rotation of
    the axes (lower variance than independent Gaussian directions, same expectation).
    """
    rows = []
    while len(rows) < pairs:
        q, _ = np.linalg.qr(rng.standard_normal((size, size)))
        rows.extend(q.T)
    return np.sqrt(size) * np.asarray(rows[:pairs])


@dataclasses.dataclass(frozen=True)
class Smoothed:
    """Gaussian-smoothing (evolution-strategies) gradient of the ensemble loss.

    sigma: smoothing scale in theta units; pairs: antithetic pairs per call; seed: of the
    directions (a new set each iteration, drawn from (seed, iteration)). The Jacobian of the
    smoothed residuals comes with it: J ~ sum_m (r(theta + s e_m) - r(theta - s e_m)) e_m^T
    / (2 s M), so Levenberg-Marquardt can use it as well. ``average``: the residuals (and the
    loss) are the mean over all 2M + 1 runs, an estimate of the smoothed residuals whose
    chaotic noise is ~sqrt(2M + 1) smaller than one run's; else those of the centre run.
    """

    sigma: float = 0.1
    pairs: int = 3
    seed: int = 0
    average: bool = False
    gives_jacobian = True

    @property
    def name(self) -> str:
        return f"smoothed-s{self.sigma:g}-m{self.pairs}"

    def __call__(self, problem, theta, iteration: int = 0) -> Estimate:
        theta = np.asarray(theta, float)
        rng = np.random.default_rng([self.seed, iteration])
        eps = orthogonal_directions(self.pairs, len(theta), rng)
        batch = np.concatenate([theta[None], theta + self.sigma * eps, theta - self.sigma * eps])
        ev = problem.evaluate(batch)
        m, scale = self.pairs, 1.0 / (2 * self.sigma * self.pairs)
        r0, up, down = ev.residuals[0], ev.residuals[1 : 1 + m], ev.residuals[1 + m :]
        loss_up, loss_down = ev.loss[1 : 1 + m], ev.loss[1 + m :]
        jac = scale * np.einsum("mr,mp->rp", up - down, eps)
        bad = [f for f in ev.failed if f]
        r = ev.residuals.mean(0) if self.average else r0
        return Estimate(
            theta=theta,
            loss=np.inf if (bad if self.average else ev.failed[0]) else 0.5 * float(r @ r),
            gradient=scale * (loss_up - loss_down) @ eps,
            residuals=r,
            jacobian=jac,
            members=[m[0] for m in ev.members],
            member_jacobians=None,
            cost=ev.cost,
            runs=ev.runs,
            failed=bad[0] if bad else "",
        )


@dataclasses.dataclass(frozen=True)
class Hybrid:
    """Forward mode (cut every ``window`` seconds) and the smoothed estimate, combined per
    coefficient p: g_p = alpha_p g1_p + (1 - alpha_p) g0_p, the Jacobian column alike.

    Each part is a mean over the K packings of per-packing terms (the first-order gradient
    J_k^T r, the smoothed one the antithetic differences of packing k against the mean
    residuals), so their variances v1, v0 and covariance c (of the means: the spread over
    packings / K) are measured at every call. alpha_p = (v0 - c) / (v1 + v0 - 2c), clipped to
    [0, 1], the variance-optimal weight of two unbiased estimates, unless the **bias guard**
    fires: |g1_p - g0_p| > ``bias_threshold`` sqrt(v1 + v0 - 2c) (the standard error of the
    difference), then alpha_p = 0 (the first-order derivative of a chaotic or discontinuous
    run is biased, and its small variance would otherwise win).

    The smoothed part uses ``pairs`` antithetic pairs of scale ``sigma`` (directions from
    (seed, iteration), as :class:`Smoothed`); its centre run is the forward-mode run at theta
    (shared). Cost: the forward-mode run (K member runs with P tangents, plus a forward run at
    theta unless the last evaluation was there) and 2 x pairs x K forward runs. Needs K >= 2.
    """

    window: float | None = None
    sigma: float = 0.1
    pairs: int = 3
    seed: int = 0
    bias_threshold: float = 2.0
    gives_jacobian = True

    def __post_init__(self):
        if not 0 < self.bias_threshold < np.inf:
            raise ValueError(
                f"Hybrid: bias_threshold = {self.bias_threshold!r}, expected a finite number > 0"
            )

    @property
    def name(self) -> str:
        cut = "full" if self.window is None else f"{self.window:g}s"
        return f"hybrid-{cut}-s{self.sigma:g}-m{self.pairs}"

    def __call__(self, problem, theta, iteration: int = 0) -> Estimate:
        theta = np.asarray(theta, float)
        few = [e.members for e in problem.experiments if e.members < 2]
        if few:
            raise ValueError(
                f"Hybrid: an experiment has {few[0]} packing; the variances that weight the "
                "two parts need at least 2 (method.members)"
            )
        lin = problem.linearise(theta, self.window, mode="forward")
        rng = np.random.default_rng([self.seed, iteration])
        eps = orthogonal_directions(self.pairs, len(theta), rng)
        ev = problem.evaluate(np.concatenate([theta + self.sigma * eps, theta - self.sigma * eps]))
        g1, j1 = first_order_terms(problem, lin)
        g0, j0 = smoothed_terms(problem, ev, eps, self.sigma)
        alpha, _ = hybrid_weights(g1, g0, self.bias_threshold)
        bad = [f for f in [lin.failed, *ev.failed] if f]
        r = lin.residuals
        return Estimate(
            theta=theta,
            loss=np.inf if lin.failed else 0.5 * float(r @ r),
            gradient=alpha * g1.mean(0) + (1 - alpha) * g0.mean(0),
            residuals=r,
            jacobian=alpha * lin.jacobian + (1 - alpha) * j0,
            members=lin.members,
            member_jacobians=lin.member_jacobians,
            cost=lin.cost + ev.cost,
            runs=lin.runs + ev.runs,
            failed=bad[0] if bad else "",
        )


def hybrid_weights(g1, g0, bias_threshold: float = 2.0):
    """alpha (P,) of the first-order part, and whether the bias guard fired (P,), from the
    per-packing terms g1, g0 (K, P) whose means are the two gradients (see :class:`Hybrid`).

    The two are computed on the same packings, so their covariance c enters both the weight,
    alpha = (v0 - c) / (v1 + v0 - 2c) clipped to [0, 1] (the variance-optimal one), and the
    standard error of their difference, sqrt(v1 + v0 - 2c) (the variance of the mean of the
    per-packing differences). With no spread in the difference alpha is 0."""
    g1, g0 = np.asarray(g1, float), np.asarray(g0, float)
    k = len(g1)
    d1, d0 = g1 - g1.mean(0), g0 - g0.mean(0)
    v0, c = np.sum(d0 * d0, 0) / (k * (k - 1)), np.sum(d1 * d0, 0) / (k * (k - 1))
    v_gap = (g1 - g0).var(0, ddof=1) / k  # v1 + v0 - 2c
    gap = np.abs(g1.mean(0) - g0.mean(0))
    biased = ~(gap <= bias_threshold * np.sqrt(v_gap))
    alpha = np.divide(v0 - c, v_gap, out=np.zeros_like(v_gap), where=v_gap > 0)
    return np.where(biased, 0.0, np.clip(alpha, 0.0, 1.0)), biased


def _linear_residuals(exp, x):
    """The residual of each packing's row in x (K, R_e) alone, less the offset: the linear
    part of ``exp.residuals`` per packing, whose mean over the packings it is."""
    zero = exp.residuals(np.zeros_like(x[:1]))
    return np.stack([exp.residuals(row[None]) - zero for row in x])


def first_order_terms(problem, lin):
    """Per-packing first-order gradients J_k^T r (K, P), and the mean Jacobian (R, P)."""
    terms = []
    rows = _rows(lin.members)
    for exp, jk, (lo, hi) in zip(problem.experiments, lin.member_jacobians, rows, strict=True):
        per = np.stack([_linear_residuals(exp, jk[..., p]) for p in range(jk.shape[-1])], -1)
        terms.append(np.einsum("krp,r->kp", per, lin.residuals[lo:hi]))
    return np.sum(terms, axis=0), lin.jacobian


def smoothed_terms(problem, ev, eps, sigma):
    """Per-packing smoothed gradients (K, P) and the smoothed Jacobian (R, P) from the runs at
    theta + sigma eps (first half of ``ev``) and theta - sigma eps (second half).

    The smoothed gradient sum_m (L(+) - L(-)) eps_m / (2 sigma M) is exactly the mean over
    packings k of sum_m ((r+_k - r-_k) . (r+ + r-) / 2) eps_m / (2 sigma M)."""
    m, scale = len(eps), 1.0 / (2 * sigma * len(eps))
    up, down = ev.residuals[:m], ev.residuals[m:]
    terms = []
    rows = _rows([pred[0] for pred in ev.members])
    for exp, pred, (lo, hi) in zip(problem.experiments, ev.members, rows, strict=True):
        diff = np.stack([_linear_residuals(exp, pred[i] - pred[m + i]) for i in range(m)], 1)
        half = 0.5 * (up[:, lo:hi] + down[:, lo:hi])  # (M, R_e)
        terms.append(scale * np.einsum("kmr,mr,mp->kp", diff, half, eps))
    return np.sum(terms, axis=0), scale * np.einsum("mr,mp->rp", up - down, eps)


def _rows(members):
    """(start, stop) of each experiment's rows in the stacked residuals, from its (K, R_e)
    member predictions."""
    sizes = np.array([m.shape[-1] for m in members])
    return list(zip(np.cumsum(sizes) - sizes, np.cumsum(sizes), strict=True))


ESTIMATORS = {
    "forward": functools.partial(AutoDiff, "forward"),
    "reverse": functools.partial(AutoDiff, "reverse"),
    "smoothed": Smoothed,
    "hybrid": Hybrid,
}
"""Estimator kinds by the name a fit specification uses; the AutoDiff ones take the window."""
