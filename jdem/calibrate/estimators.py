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


ESTIMATORS = {
    "forward": functools.partial(AutoDiff, "forward"),
    "reverse": functools.partial(AutoDiff, "reverse"),
    "smoothed": Smoothed,
}
"""Estimator kinds by the name a fit specification uses; the AutoDiff ones take the window."""
