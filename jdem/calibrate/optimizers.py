"""Optimisers driven from the host, one checked evaluation at a time.

Each optimiser runs ``problem`` from theta0 until its budget (forward-run equivalents) is
spent or it converges, calling ``log(record)`` after every iteration with a plain dict
(iteration, theta, loss, cost and runs so far, what happened) and keeping a resumable
``state`` of plain arrays and numbers in the record, so that an interrupted fit continues
where it stopped (:func:`jdem.calibrate.fit.run_fit`), to the bit: the resumed fit logs and
returns exactly what the uninterrupted one would. A candidate whose run blows up gets an
infinite loss and is logged, never raised. The logged theta is a point that was evaluated and
its loss the loss evaluated there.

- :class:`LevenbergMarquardt`: Gauss-Newton steps on the residual Jacobian of any estimator
  that gives one (forward mode, windowed, smoothed), damped as in Nielsen (1999); each trial
  point costs one forward evaluation (no tangents), a Jacobian is computed only at accepted
  points (with Broyden updates, only where a secant-updated one fails).
- :class:`Adam`: optax's Adam on the gradient of any estimator.
- :class:`CMAES`: the ``cma`` package's CMA-ES (the gradient-free baseline DEM users use), its
  population evaluated as one batch. Its state is every generation's candidates and the losses
  told, replayed into a fresh optimiser on resume (nothing is pickled).

``budget`` is a :class:`Budget` (forward-run equivalents, and optionally wall seconds) or a
plain number of forward-run equivalents.

The optimisers live on the host (not in one jitted ``optimistix``/``optax`` solve) because a
DEM fit must be able to widen the contact lists between evaluations (a new shape), reject a
blown-up candidate, log, and resume; the steps themselves are a few P x P operations.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from jdem.calibrate.estimators import Estimate


class ReplayError(ValueError):
    """A stored optimiser state that cannot be continued (altered, or from another fit)."""


NOT_REPLAYABLE = (
    "the stored CMA-ES state holds no replayable generations of this seed (fit files of older "
    "jdem versions stored a pickle, which jdem never loads): the fit's results stand and "
    "--report works, but it cannot be resumed; start a new fit file"
)


@dataclasses.dataclass
class Budget:
    """What a fit may spend: ``cost`` forward-run equivalents and, if given, ``seconds`` of
    wall time, of which ``spent_seconds`` were spent by earlier sessions of the same fit."""

    cost: float
    seconds: float | None = None
    spent_seconds: float = 0.0
    started: float = dataclasses.field(default_factory=time.perf_counter)

    def elapsed(self) -> float:
        """Wall seconds of the fit so far [s], earlier sessions included."""
        return self.spent_seconds + time.perf_counter() - self.started

    def left(self, cost: float) -> bool:
        """Whether an iteration may start after ``cost`` forward-run equivalents."""
        return cost < self.cost and (self.seconds is None or self.elapsed() < self.seconds)


def as_budget(budget) -> Budget:
    return budget if isinstance(budget, Budget) else Budget(float(budget))


@dataclasses.dataclass
class Tally:
    """Cost spent so far: forward-run equivalents and member rollouts."""

    cost: float = 0.0
    runs: int = 0

    def add(self, cost, runs):
        if np.isnan(cost):
            raise RuntimeError("the cost unit is not measured: call problem.measure_unit(theta)")
        self.cost += float(cost)
        self.runs += int(runs)

    def state(self, **extra) -> dict:
        """A resumable optimiser state: ``extra`` and the cost so far."""
        return {**extra, "cost": self.cost, "runs": self.runs}


def _record(iteration, theta, loss, tally, problem, **extra) -> dict:
    theta = np.asarray(theta, float)
    return {
        "iteration": iteration,
        "theta": theta,
        "values": problem.space.values(theta),
        "loss": float(loss),
        "cost": tally.cost,
        "runs": tally.runs,
        **extra,
    }


@dataclasses.dataclass
class LevenbergMarquardt:
    """Levenberg-Marquardt on the residual Jacobian of ``estimator``.

    Solves (J^T J + lam D) delta = -J^T r with D = diag(J^T J) (scale-invariant, floored),
    accepts a step that lowers L, and updates lam by the gain ratio rho (Nielsen 1999:
    lam *= max(1/3, 1 - (2 rho - 1)^3) on success, lam *= nu, nu *= 2 on failure). Stops when
    the step is below ``xtol`` in theta, an accepted step lowers L by less than ``ftol``
    (relative) or a rejected one was predicted to, lam exceeds ``max_lam`` (no descent left),
    or after ``max_iterations`` / the budget. ``trials_by_estimator``: a trial point is judged
    by the estimator itself (for the averaged smoothed estimator: its mean loss over 2M + 1
    runs, against the current point's, instead of one run against the centre run of the
    current point), and an accepted trial's estimate is the next Jacobian. ``broyden``: after
    every trial the Jacobian takes Broyden's (1965) rank-1 secant update from the trial's
    residuals, J += (dr - J step) step^T / |step|^2, and an accepted trial's residuals become the
    current ones, so that a step costs one run per member; the estimator is called again only
    when a step from a Jacobian that an accepted step updated is rejected (lam is then kept) or
    would end the fit, as in Transtrum & Sethna (2012, arXiv:1201.5885).
    """

    estimator: object
    lam: float = 1e-2
    xtol: float = 1e-3
    ftol: float = 1e-3
    max_lam: float = 1e4
    max_iterations: int = 30
    max_step: float = 2.0
    trials_by_estimator: bool = False
    broyden: bool = False
    name: str = "levenberg-marquardt"

    def run(self, problem, theta0, budget, log, state=None):
        """Iterate from ``theta0`` (or the stored ``state``) until converged or out of budget.

        The state holds the current point and damping, the iteration whose estimate is current
        (``est_it``), whether that estimate was already paid for and whether the fit converged,
        so that a resumed fit recomputes the same estimate without charging it twice and
        spends its budget exactly as the uninterrupted fit does."""
        if not getattr(self.estimator, "gives_jacobian", False):
            raise ValueError(f"{self.estimator.name}: Levenberg-Marquardt needs a Jacobian")
        if self.broyden and self.trials_by_estimator:
            raise ValueError("broyden updates need one-run trials, not trials_by_estimator")
        budget = as_budget(budget)
        s = state or {"theta": np.asarray(theta0, float), "lam": self.lam, "nu": 2.0, "it": 0}
        tally = Tally(s.get("cost", 0.0), s.get("runs", 0))
        theta, lam, nu, it = np.asarray(s["theta"], float), s["lam"], s["nu"], int(s["it"])
        est_it, paid = int(s.get("est_it", it)), bool(s.get("est_paid", True))
        stale = bool(s.get("stale", False))  # the Jacobian moved by a secant since its estimate

        def save(rec):
            kept = dict(theta=theta, lam=lam, nu=nu, it=it, est_it=est_it, est_paid=paid)
            if self.broyden:  # the secant-updated estimate is not recomputable: keep it
                kept.update(stale=stale, jacobian=est.jacobian, residuals=est.residuals)
                kept["loss"] = est.loss
            rec["state"] = tally.state(converged=done, **kept)
            log(rec)

        done = bool(s.get("converged", False))
        more = it < self.max_iterations and budget.left(tally.cost)
        if done or (state is not None and not more):
            return theta
        if self.broyden and state is not None and paid:
            est = _secant_estimate(theta, s["jacobian"], s["residuals"], float(s["loss"]))
        else:
            est = self.estimator(problem, theta, est_it)
            if state is None or not paid:
                tally.add(est.cost, est.runs)
        paid = True
        if est.failed:
            raise RuntimeError(f"the start point failed: {est.failed}")
        if state is None:  # iteration 0: the start, so that every curve begins there
            save(
                _record(
                    0,
                    theta,
                    est.loss,
                    tally,
                    problem,
                    accepted=True,
                    lam=lam,
                    rho=np.nan,
                    trial_loss=est.loss,
                    failed="",
                    step=0.0,
                )
            )
        while it < self.max_iterations and budget.left(tally.cost):
            it += 1
            j, r = est.jacobian, est.residuals
            jtj, g = j.T @ j, j.T @ r
            d = np.maximum(np.diag(jtj), 1e-9 * max(float(np.max(np.diag(jtj))), 1e-30))
            step = np.linalg.solve(jtj + lam * np.diag(d), -g)
            norm = float(np.max(np.abs(step)))
            if norm > self.max_step:
                step *= self.max_step / norm
            if self.trials_by_estimator:
                trial_est = self.estimator(problem, theta + step, it)
                tally.add(trial_est.cost, trial_est.runs)
                new_loss, failed = trial_est.loss, trial_est.failed
            else:
                trial = problem.evaluate((theta + step)[None])
                tally.add(trial.cost, trial.runs)
                new_loss, failed = float(trial.loss[0]), trial.failed[0]
            predicted = -(g @ step + 0.5 * step @ jtj @ step)
            rho = (est.loss - new_loss) / predicted if predicted > 0 else -1.0
            accepted = bool(np.isfinite(new_loss) and new_loss < est.loss)
            gain = (est.loss - new_loss) / max(est.loss, 1e-300)
            small = float(np.max(np.abs(step))) < self.xtol or (accepted and gain < self.ftol)
            # a rejected step whose model gain is below ftol: the model sees nothing left
            stop = small or (not accepted and predicted < self.ftol * est.loss)
            # a step from a secant-updated Jacobian that fails or would stop the fit: re-estimate
            refresh = stale and (stop or not accepted)
            if accepted:
                theta = theta + step
                lam *= max(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3)
                nu = 2.0
            elif not refresh:
                lam, nu = lam * nu, 2.0 * nu
            rec = _record(
                it,
                theta,
                min(est.loss, new_loss),
                tally,
                problem,
                accepted=accepted,
                lam=lam,
                rho=rho,
                trial_loss=new_loss,
                failed=failed,
                step=float(np.max(np.abs(step))),
            )
            done = not refresh and (stop or lam > self.max_lam)
            if accepted and self.trials_by_estimator:
                est, est_it = trial_est, it
            elif self.broyden and accepted and not refresh:
                new_r = trial.residuals[0]
                est = _secant_estimate(theta, _secant(j, step, new_r - r), new_r, new_loss)
                stale = True
            elif self.broyden and not refresh and np.all(np.isfinite(trial.residuals[0])):
                est = dataclasses.replace(est, jacobian=_secant(j, step, trial.residuals[0] - r))
            elif accepted or refresh:
                est_it, paid = it, False
                if not done and budget.left(tally.cost):
                    est = self.estimator(problem, theta, it)
                    tally.add(est.cost, est.runs)
                    paid, stale = True, False
                    rec.update(cost=tally.cost, runs=tally.runs)
            save(rec)
            if done:
                break
        return theta


def _secant(jacobian, step, change):
    """Broyden's rank-1 update of ``jacobian`` (R, P) so that it maps ``step`` (P,) onto the
    residuals' ``change`` (R,), leaving directions orthogonal to the step as they were."""
    return jacobian + np.outer(change - jacobian @ step, step) / float(step @ step)


def _secant_estimate(theta, jacobian, residuals, loss):
    """The current point's estimate between two estimator calls: its residuals and loss as one
    run measured them, its Jacobian from secant updates (no members, no cost)."""
    jacobian, residuals = np.asarray(jacobian, float), np.asarray(residuals, float)
    return Estimate(
        theta=np.asarray(theta, float),
        loss=loss,
        gradient=jacobian.T @ residuals,
        residuals=residuals,
        jacobian=jacobian,
        members=[],
        member_jacobians=None,
        cost=0.0,
        runs=0,
    )


@dataclasses.dataclass
class Adam:
    """optax.adam on ``estimator``'s gradient; the best point seen is returned."""

    estimator: object
    learning_rate: float = 0.2
    max_iterations: int = 30
    name: str = "adam"

    def run(self, problem, theta0, budget, log, state=None):
        import jax.numpy as jnp
        import optax

        budget = as_budget(budget)
        opt = optax.adam(self.learning_rate)
        s = state or {"theta": np.asarray(theta0, float), "it": 0}
        tally = Tally(s.get("cost", 0.0), s.get("runs", 0))
        theta, it = np.asarray(s["theta"], float), s["it"]
        opt_state = opt.init(jnp.asarray(theta))
        if "mu" in s:
            opt_state = (
                optax.ScaleByAdamState(
                    jnp.asarray(s["count"]), jnp.asarray(s["mu"]), jnp.asarray(s["nu"])
                ),
                opt_state[1],
            )
        best = (s.get("best_loss", np.inf), np.asarray(s.get("best", theta), float))
        while it < self.max_iterations and budget.left(tally.cost):
            est = self.estimator(problem, theta, it)
            tally.add(est.cost, est.runs)
            it += 1
            if est.loss < best[0]:
                best = (est.loss, theta)
            rec = _record(it, theta, est.loss, tally, problem, best=best[1], failed=est.failed)
            if est.failed:
                theta = best[1]  # step back from a blown-up point
            else:
                updates, opt_state = opt.update(jnp.asarray(est.gradient), opt_state)
                theta = np.asarray(optax.apply_updates(jnp.asarray(theta), updates), float)
            adam = opt_state[0]
            rec["state"] = tally.state(
                theta=theta,
                it=it,
                count=np.asarray(adam.count),
                mu=np.asarray(adam.mu),
                nu=np.asarray(adam.nu),
                best=best[1],
                best_loss=best[0],
            )
            log(rec)
        return best[1]


@dataclasses.dataclass
class CMAES:
    """CMA-ES (``cma.CMAEvolutionStrategy``) in theta, population evaluated as one batch.

    Generation 0 evaluates the start; each generation's record is its best candidate, with
    the loss evaluated there, and the distribution ``mean`` (``xfavorite``, never evaluated by
    CMA-ES itself) beside it; the fit's result is the last mean, the usual choice for a noisy
    objective. A failed candidate is told 10 x the worst finite loss + 1.

    The state is the seed and, per generation, the candidates asked (G, lambda, P) and the
    values told (G, lambda). A resume builds a fresh optimiser with the same seed and options
    and replays them: ``cma`` samples from NumPy's global generator, seeded at construction,
    so each replayed ask() draws the stored candidates bit for bit (checked: a state whose
    replay differs is refused) and the resumed fit continues exactly as the uninterrupted one.
    """

    sigma0: float = 1.0
    popsize: int | None = None
    seed: int = 1
    max_iterations: int = 100
    name: str = "cma-es"

    def _fresh(self, theta0):
        import cma

        opts = {"seed": self.seed, "verbose": -9}
        if self.popsize:
            opts["popsize"] = self.popsize
        return cma.CMAEvolutionStrategy(np.asarray(theta0, float), self.sigma0, opts)

    def _replay(self, es, state):
        """Replay the stored generations into the fresh ``es`` (ReplayError if they differ)."""
        if "candidates" not in state or int(state.get("seed", self.seed)) != self.seed:
            raise ReplayError(NOT_REPLAYABLE)
        candidates, told = np.asarray(state["candidates"]), np.asarray(state["told"])
        for g, (xs, values) in enumerate(zip(candidates, told, strict=True)):
            asked = np.asarray(es.ask())
            if asked.shape != xs.shape or not np.array_equal(asked, xs):
                raise ReplayError(
                    f"the stored CMA-ES generation {g + 1} differs from its replay (the file "
                    "was altered, or written with another cma version): it cannot be resumed "
                    "bit-identically; start a new fit"
                )
            es.tell(list(xs), list(values))
        return list(candidates), list(told)

    def run(self, problem, theta0, budget, log, state=None):
        budget = as_budget(budget)
        es = self._fresh(theta0)
        if state:
            candidates, told = self._replay(es, state)
            tally = Tally(state["cost"], state["runs"])
        else:
            candidates, told, tally = [], [], Tally()
            start = problem.evaluate(np.asarray(theta0, float)[None])
            tally.add(start.cost, start.runs)
            rec = _record(
                0,
                theta0,
                start.loss[0],
                tally,
                problem,
                mean=np.asarray(theta0, float),
                sigma=self.sigma0,
                failed=start.failed[0],
            )
            rec["state"] = self._state(tally, candidates, told, len(theta0))
            log(rec)  # generation 0: the start, evaluated
        while es.countiter < self.max_iterations and budget.left(tally.cost) and not es.stop():
            xs = np.asarray(es.ask())
            ev = problem.evaluate(xs)
            tally.add(ev.cost, ev.runs)
            losses = ev.loss
            finite = losses[np.isfinite(losses)]
            worst = float(finite.max()) if len(finite) else 1e30
            values = np.where(np.isfinite(losses), losses, 10.0 * worst + 1.0)
            es.tell(list(xs), list(values))
            candidates.append(xs)
            told.append(values)
            best = int(np.argmin(losses))
            rec = _record(
                es.countiter,
                xs[best],
                float(losses[best]),
                tally,
                problem,
                mean=np.asarray(es.result.xfavorite, float),
                sigma=float(es.sigma),
                failed="; ".join(f for f in ev.failed if f),
            )
            rec["state"] = self._state(tally, candidates, told, xs.shape[1])
            log(rec)
        return np.asarray(es.result.xfavorite, float)

    def _state(self, tally, candidates, told, size):
        shape = (0, 0, size)
        return tally.state(
            seed=self.seed,
            candidates=np.asarray(candidates, float) if candidates else np.zeros(shape),
            told=np.asarray(told, float) if told else np.zeros((0, 0)),
        )


OPTIMIZERS = {"levenberg-marquardt": LevenbergMarquardt, "adam": Adam, "cma-es": CMAES}
"""Optimisers by the name a fit specification uses."""


def fitted_theta(history: dict) -> np.ndarray:
    """The theta an optimiser returns after the last stored iteration of ``history``: the
    CMA-ES mean, Adam's best point, else (Levenberg-Marquardt) the last logged point."""
    key = next((k for k in ("mean", "best") if k in history), "theta")
    return np.asarray(history[key][-1], float)
