"""The trust check: may this gradient be used on this scene, over this horizon?

Run it before fitting (``jdem calibrate FIT.toml --trust``, or from Python). At theta it
compares the estimator's gradient with central finite differences of the same ensemble loss
at two step sizes (their cosine and magnitude ratio; and the two differences with each other,
which says whether the loss is smooth at those scales at all), and measures how fast the
tangents grow along the run: the RMS over particles of |dx_i / d psi_p| per frame (psi = log
value), its exponential growth rate, and the **trust horizon**, the first time at which a
``relative_change`` (default 10 %) of any coefficient, extrapolated linearly, would move the
particles by more than ``displacement`` (default the smallest particle radius) in RMS. Beyond
it a derivative describes a grain-scale event, not the response of the profiles: a window
longer than the trust horizon gives no information, and the report says so.

The same horizons choose a fit's defaults (:func:`resolve_method`, ``estimator = "auto"`` and
``uncertainty = "auto"``): forward mode only inside the trusted horizon, the smoothed estimator
beyond it, and the ensemble uncertainty wherever the scene is chaotic within the fit.
"""

from __future__ import annotations

import dataclasses
import time

import jax
import jax.numpy as jnp
import numpy as np

from jdem.integrate import make_rollout


@dataclasses.dataclass
class TrustReport:
    """Outcome of :func:`trust_check` (all arrays NumPy; psi = log of the coefficient)."""

    estimator: str
    gradient: np.ndarray
    fd_steps: tuple
    fd_gradients: list
    cosine: list
    magnitude_ratio: list
    fd_cosine: float
    times: list
    tangent_rms: list
    growth_rate: list
    trust_horizon: list
    cost: dict

    def as_dict(self, names) -> dict:
        """A JSON-ready view (per experiment: growth rate per coefficient, trust horizon)."""
        return {
            "estimator": self.estimator,
            "gradient": np.asarray(self.gradient).tolist(),
            "fd_steps": list(self.fd_steps),
            "fd_gradients": [np.asarray(g).tolist() for g in self.fd_gradients],
            "cosine": self.cosine,
            "magnitude_ratio": self.magnitude_ratio,
            "fd_cosine": self.fd_cosine,
            "growth_rate": [
                dict(zip(names, np.asarray(r).tolist(), strict=True)) for r in self.growth_rate
            ],
            "trust_horizon": self.trust_horizon,
            "cost": self.cost,
        }

    def summary(self, names) -> str:
        lines = [f"trust check of {self.estimator}:"]
        for h, c, m in zip(self.fd_steps, self.cosine, self.magnitude_ratio, strict=True):
            lines.append(
                f"  against central differences, step {h:g}: cosine {c:+.3f}, |g|/|fd| {m:.3g}"
            )
        lines.append(f"  the two differences with each other: cosine {self.fd_cosine:+.3f}")
        for i, (rate, horizon) in enumerate(zip(self.growth_rate, self.trust_horizon, strict=True)):
            rates = ", ".join(f"{n} {r:.3g}" for n, r in zip(names, rate, strict=True))
            lines.append(
                f"  experiment {i}: tangent growth rate [1/s] {rates}; "
                f"trust horizon {horizon:.3g} s"
            )
        return "\n".join(lines)


def cosine(a, b) -> float:
    a, b = np.asarray(a, float), np.asarray(b, float)
    return float(a @ b / (np.linalg.norm(a) * np.linalg.norm(b) + 1e-300))


def fd_gradient(problem, theta, step: float):
    """Central differences of the ensemble loss in theta: (gradient (P,), Evaluation)."""
    p = len(theta)
    eye = np.eye(p) * step
    ev = problem.evaluate(np.concatenate([theta + eye, theta - eye]))
    return (ev.loss[:p] - ev.loss[p:]) / (2 * step), ev


def _tangent_fn(exp):
    """jitted theta -> (F, P) RMS over particles of |dx/dtheta_p| for member 0 of ``exp``."""
    rollout = make_rollout(exp.system, exp.n_frames, record=lambda s, _: s.position)
    state = jax.tree_util.tree_map(lambda a: a[0], exp.states)

    def positions(theta):
        return rollout(state, exp.space.to_params(theta, exp.base_params))[1]

    def tangents(theta):
        jac = jax.jacfwd(positions)(theta)  # (F, N, 3, P)
        return jnp.sqrt(jnp.mean(jnp.sum(jac * jac, axis=2), axis=1))

    return jax.jit(tangents)


def tangent_growth(exp, theta, relative_change=0.1, displacement=None):
    """Per-frame tangent RMS (F, P) in psi, growth rate per coefficient [1/s], trust horizon [s].

    The growth rate is the least-squares slope of log(rms) against time over the frames in
    which the tangent is non-zero (the response has started); the trust horizon is the first
    frame time at which relative_change * rms exceeds ``displacement`` (default: the smallest
    particle radius), or the run's horizon when it never does.
    """
    rms = np.asarray(_tangent_fn(exp)(jnp.asarray(theta, exp.base_params.dt.dtype)), float)
    rms = rms / exp.space.dpsi_dtheta(theta)[None]  # d/dtheta -> d/dpsi
    times = np.arange(1, exp.n_frames + 1) * exp.frame_dt
    rates = []
    for col in rms.T:
        live = col > 0
        if live.sum() < 3:
            rates.append(0.0)
            continue
        rates.append(float(np.polyfit(times[live], np.log(col[live]), 1)[0]))
    limit = (
        float(np.min(exp.scene.state.particles.radius)) if displacement is None else displacement
    )
    over = np.nonzero(np.any(relative_change * rms > limit, axis=1))[0]
    horizon = float(times[over[0]]) if len(over) else float(times[-1])
    return times, rms, np.asarray(rates), horizon


def trust_check(problem, theta, estimator, steps=(0.05, 0.2), relative_change=0.1):
    """Compare ``estimator`` with central differences at ``steps`` and measure tangent growth.

    Cost: one estimator call, 2P ensemble evaluations per step, and one forward-mode run of one
    member per experiment (positions recorded: for short and medium horizons).
    """
    theta = np.asarray(theta, float)
    est = estimator(problem, theta)
    fds, cost = [], {"estimator": est.cost, "differences": 0.0, "tangents": 0.0}
    for h in steps:
        g, ev = fd_gradient(problem, theta, h)
        fds.append(g)
        cost["differences"] += ev.cost
    t0 = time.perf_counter()
    growth = [tangent_growth(exp, theta, relative_change) for exp in problem.experiments]
    cost["tangents"] = problem.cost(time.perf_counter() - t0)  # compile included
    return TrustReport(
        estimator=estimator.name,
        gradient=est.gradient,
        fd_steps=tuple(steps),
        fd_gradients=fds,
        cosine=[cosine(est.gradient, g) for g in fds],
        magnitude_ratio=[
            float(np.linalg.norm(est.gradient) / (np.linalg.norm(g) + 1e-300)) for g in fds
        ],
        fd_cosine=cosine(fds[0], fds[-1]),
        times=[g[0] for g in growth],
        tangent_rms=[g[1] for g in growth],
        growth_rate=[g[2] for g in growth],
        trust_horizon=[g[3] for g in growth],
        cost=cost,
    )


# --- the defaults follow the evidence -------------------------------------------------------


@dataclasses.dataclass
class MethodChoice:
    """The estimator and uncertainty a fit uses, and why (:func:`choose`).

    method: the fit's method table with "auto" resolved; trust_horizon, fit_horizon: per
    experiment [s] (None: no tangent run was needed); reasons, warnings: one line each."""

    method: dict
    trust_horizon: list | None
    fit_horizon: list
    reasons: list
    warnings: list

    def as_dict(self) -> dict:
        return {
            "estimator": self.method["estimator"],
            "window": self.method["window"],
            "uncertainty": self.method["uncertainty"],
            "uncertainty_step": self.method["uncertainty_step"],
            "trust_horizon": self.trust_horizon,
            "fit_horizon": self.fit_horizon,
            "reasons": self.reasons,
            "warnings": self.warnings,
        }


def needs_tangents(method) -> bool:
    """Whether :func:`choose` needs the trust horizons for ``method``: to resolve an "auto",
    or to check an explicit forward-mode estimator or Gauss-Newton uncertainty, or to give a
    hybrid estimator without a ``window`` its window."""
    gradient = method["optimizer"] != "cma-es"
    tangents = ("auto", "forward") + (("hybrid",) if method["window"] is None else ())
    return (gradient and method["estimator"] in tangents) or method["uncertainty"] in (
        "auto",
        "gauss-newton",
    )


def choose(method: dict, trust_horizon, fit_horizon) -> MethodChoice:
    """Resolve ``estimator = "auto"`` and ``uncertainty = "auto"`` from the trust horizons.

    The scene is *smooth* over the fit when every experiment's trust horizon reaches its
    horizon (``trust_horizon``, ``fit_horizon``: per experiment [s]; trust None: not measured,
    allowed only when nothing needs it). Estimator: forward mode when it stays inside the
    trusted horizon (the whole run on a smooth scene; a ``window`` no longer than every trust
    horizon), else the smoothed estimator. Uncertainty: Gauss-Newton on a smooth scene, else
    the ensemble. A hybrid estimator without a ``window`` gets the shortest trust horizon as
    its window. An explicit forward estimator beyond the trusted horizon, or Gauss-Newton on
    a chaotic scene, is kept with a warning. The default ``uncertainty_step``: 0.3 for the
    ensemble, 0.1 for Gauss-Newton."""
    out = dict(method)
    reasons, warnings = [], []
    if trust_horizon is None:
        smooth, short = None, "not measured"
    else:
        smooth = all(t >= h - 1e-12 for t, h in zip(trust_horizon, fit_horizon, strict=True))
        short = ", ".join(
            f"{t:.3g} s of {h:.3g} s" for t, h in zip(trust_horizon, fit_horizon, strict=True)
        )
    window = method["window"]
    inside = smooth or (
        window is not None
        and trust_horizon is not None
        and all(window <= t + 1e-12 for t in trust_horizon)
    )
    if method["optimizer"] == "cma-es":
        if out["estimator"] == "auto":
            out["estimator"] = "none"
            reasons.append("estimator: none (cma-es uses no gradient)")
    elif out["estimator"] == "auto":
        if inside:
            out["estimator"] = "forward"
            span = "the whole run" if window is None else f"windows of {window:g} s"
            reasons.append(
                f"estimator: forward mode over {span}, inside the trust horizon ({short})"
            )
        else:
            out["estimator"], out["window"] = "smoothed", None
            reasons.append(
                f"estimator: smoothed, since the trust horizon ({short}) is shorter than "
                + ("the fit" if window is None else f"the window {window:g} s")
            )
    elif out["estimator"] == "hybrid" and window is None and trust_horizon is not None:
        out["window"] = min(trust_horizon)
        reasons.append(
            f"window: {out['window']:.3g} s for the hybrid's forward part, the shortest trust "
            f"horizon ({short})"
        )
    elif out["estimator"] == "forward" and not inside:
        warnings.append(
            f'estimator = "forward" beyond the trust horizon ({short}): its derivative '
            'describes grain-scale events, not the profiles; use estimator = "auto"'
        )
    if out["estimator"] != "smoothed" and out["smoothed_trials"]:
        out["smoothed_trials"] = False
        reasons.append("smoothed_trials: off (the estimator is not the smoothed one)")
    if out["uncertainty"] == "auto":
        out["uncertainty"] = "gauss-newton" if smooth else "ensemble"
        reasons.append(
            "uncertainty: "
            + (
                f"gauss-newton, the scene is smooth over the fit ({short})"
                if smooth
                else f"ensemble, the scene is chaotic within the fit ({short})"
            )
        )
    elif out["uncertainty"] == "gauss-newton" and not smooth:
        warnings.append(
            f'uncertainty = "gauss-newton" while the trust horizon ({short}) is shorter than '
            "the fit: it reads the packings' chaos as information and understates the "
            'uncertainty; use uncertainty = "auto" (the ensemble)'
        )
    if out["uncertainty_step"] is None:
        out["uncertainty_step"] = 0.3 if out["uncertainty"] == "ensemble" else 0.1
    return MethodChoice(out, trust_horizon, list(fit_horizon), reasons, warnings)


def resolve_method(problem, theta, method: dict, log=print) -> MethodChoice:
    """:func:`choose` for ``problem`` at ``theta``: the trust horizon of each experiment by
    :func:`tangent_growth` (one forward-mode run of one member each) when it is needed;
    the choice and its reasons are logged."""
    horizons = [float(e.horizon) for e in problem.experiments]
    trust = None
    if needs_tangents(method):
        trust = [float(tangent_growth(e, theta)[3]) for e in problem.experiments]
    choice = choose(method, trust, horizons)
    for line in choice.reasons:
        log(f"jdem: {line}")
    for line in choice.warnings:
        log(f"jdem: warning: {line}")
    return choice
