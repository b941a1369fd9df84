"""A fit problem: experiments sharing one parameter space, evaluated in checked batches.

:class:`Problem` is what estimators and optimisers talk to. It evaluates the stacked
residuals r(theta) (R,) of all its experiments (each the ensemble mean over that experiment's
packings, divided by sigma, times sqrt(weight)), for a batch of thetas at once (CMA-ES
populations, smoothed-gradient perturbations, line searches), or with their forward-mode
Jacobian, or with a reverse-mode gradient. Every call goes through :func:`jdem.checked.call`
(a call whose contact lists overflowed is redone on wider lists, never silently wrong), spreads
its members over the devices (:func:`jdem.members.over_members`, in the compiled programs of
:class:`jdem.calibrate.experiment.Experiment`), is timed apart from its compilation, and is
charged in **forward-run equivalents**: its wall time over the time of one member's forward run
of every experiment, measured at set-up in the same process (``unit_seconds``). A candidate
whose run blows up (NaN, escape) is reported as failed with the reason, not raised.

The loss is L = 0.5 |r|^2 (chi^2 / 2).
"""

from __future__ import annotations

import dataclasses
import time

import jax
import jax.numpy as jnp
import numpy as np

from jdem import checked, neighbors
from jdem.calibrate.spec import FitError
from jdem.state import HEALTH_REASONS


@dataclasses.dataclass
class Evaluation:
    """Residuals of a batch of B thetas.

    residuals (B, R); members: per experiment (B, K, R_e) member predictions; failed: (B,)
    reason or "" per candidate; seconds: wall time (no compile); runs: member rollouts; cost:
    forward-run equivalents, counted (runs weighted by each experiment's share of the unit),
    so that it does not depend on the machine's load.
    """

    residuals: np.ndarray
    members: list
    failed: list
    seconds: float
    runs: int
    cost: float

    @property
    def loss(self) -> np.ndarray:
        """0.5 |r|^2 per candidate (inf where failed)."""
        return loss_of(self.residuals, self.failed)


def loss_of(residuals, failed) -> np.ndarray:
    """L = 0.5 |r|^2 per row of ``residuals`` (B, R), inf where ``failed`` (B,) says why."""
    value = 0.5 * np.sum(np.asarray(residuals) ** 2, axis=1)
    return np.where([bool(f) for f in failed], np.inf, value)


@dataclasses.dataclass
class Linearisation:
    """r(theta) (R,) and a derivative: the Jacobian (R, P) (forward mode) or only the gradient
    of L (P,) (reverse mode); per experiment the member Jacobians (K, R_e, P) when known."""

    residuals: np.ndarray
    jacobian: np.ndarray | None
    gradient: np.ndarray
    member_jacobians: list | None
    members: list
    failed: str
    seconds: float
    runs: int
    cost: float


class Problem:
    """Experiments that share one :class:`~jdem.calibrate.space.ParameterSpace`."""

    def __init__(self, experiments, space):
        self.experiments, self.space = list(experiments), space
        self._executables = {}
        self.compile_seconds = 0.0
        self.unit_seconds = None
        self._unit_of = {}  # id(experiment): seconds of one member's forward run
        self._unit_share = {}  # id(experiment): its member run's share of the unit
        self._tangent_factor = {}  # (id(experiment), kind, window): derivative / forward run
        self._sized_at = None  # the theta whose forward run last sized the contact lists
        self.progress = None  # progress(what, seconds, cost) after every evaluation, if set

    @property
    def size(self) -> int:
        return sum(e.size for e in self.experiments)

    def windows(self, window_s):
        """The derivative window in frames of each experiment (None: the whole run)."""
        if window_s is None:
            return [None] * len(self.experiments)
        return [max(1, round(window_s / e.frame_dt)) for e in self.experiments]

    def _run(self, exp, kind, window, states, arg):
        """Call a compiled function of ``exp`` through the checked loop; (output, seconds)."""
        exe_key = (id(exp), kind, window)

        def call(s):
            caps = tuple(sorted(neighbors.capacities(s.nbrs).items()))
            key = (*exe_key, checked.batch_shape(s), caps)
            if key not in self._executables:
                t0 = time.perf_counter()
                fn = exp.compiled(kind, window)
                self._executables[key] = fn.lower(s, arg).compile()
                self.compile_seconds += time.perf_counter() - t0
            t0 = time.perf_counter()
            out = jax.block_until_ready(self._executables[key](s, arg))
            return out, time.perf_counter() - t0

        (out, seconds), used, replays = checked.call(
            call, states, exp.system, overflowed_of=lambda o: o[0][-1][1]
        )
        if replays:  # keep the wider lists for the members (every copy has the same widths)
            exp.states = jax.tree_util.tree_map(lambda a: a[: exp.members], used)
        return out, seconds

    def _checked_theta(self, theta) -> np.ndarray:
        """``theta`` as floats, refused (ValueError) unless its last axis has one value per
        fitted coefficient."""
        theta = np.asarray(theta, float)
        if theta.ndim == 0 or theta.shape[-1] != self.space.size:
            length = theta.shape[-1] if theta.ndim else "no axis"
            raise ValueError(
                f"theta has length {length}, the fit space has {self.space.size} coefficients "
                f"({', '.join(self.space.names)})"
            )
        return theta

    def _report(self, what, seconds, cost):
        if self.progress is not None:
            self.progress(what, seconds, cost)

    def evaluate(self, thetas) -> Evaluation:
        """Residuals of every theta in ``thetas`` (B, P), all members of all experiments."""
        thetas = np.atleast_2d(self._checked_theta(thetas))
        b = len(thetas)
        self._sized_at = thetas[0].tobytes() if b == 1 else None
        residuals, members, failed, seconds, runs, cost = [], [], [""] * b, 0.0, 0, 0.0
        for exp in self.experiments:
            dtype = exp.base_params.dt.dtype
            arg = jnp.asarray(np.repeat(thetas, exp.members, axis=0), dtype)
            (pred, (health, _)), sec = self._run(exp, "forward", None, exp.tiled_states(b), arg)
            seconds, runs = seconds + sec, runs + b * exp.members
            cost += b * exp.members * self._unit_share.get(id(exp), np.nan)
            pred = np.asarray(pred, float).reshape(b, exp.members, -1)
            health = np.asarray(health).reshape(b, exp.members, 3)
            for i in range(b):
                failed[i] = failed[i] or _failure(exp, pred[i], health[i])
            members.append(pred)
            residuals.append(np.stack([exp.residuals(p) for p in pred]))
        self._report(f"{b} candidate{'s' if b > 1 else ''} evaluated", seconds, cost)
        return Evaluation(np.concatenate(residuals, 1), members, failed, seconds, runs, cost)

    def linearise(self, theta, window_s=None, mode="forward") -> Linearisation:
        """r(theta) and its derivative, cut every ``window_s`` seconds (None: never).

        Unless the last evaluation was a forward run at this very theta (Levenberg-Marquardt's
        accepted trial point), a forward dry run at theta first sizes the contact lists, so
        that the differentiated program is compiled once at the right widths; an overflow of
        the differentiated run itself is still detected and redone wider.

        ``mode`` "forward": the Jacobian by ``jax.jacfwd`` (P tangents through the scan);
        "reverse": the gradient of L by ``jax.grad`` through the checkpointed scan.
        """
        theta = self._checked_theta(theta)
        if theta.ndim != 1:
            raise ValueError(f"theta has shape {theta.shape}: linearise takes one theta (P,)")
        res, jacs, grads, member_jacs, members = [], [], [], [], []
        failed, seconds, runs, cost = "", 0.0, 0, 0.0
        if theta.tobytes() != self._sized_at:  # a forward dry run sizes the lists first
            dry = self.evaluate(theta[None])
            seconds, runs, cost = dry.seconds, dry.runs, dry.cost
        for exp, window in zip(self.experiments, self.windows(window_s), strict=True):
            arg = jnp.asarray(theta, exp.base_params.dt.dtype)
            kind = "jacobian" if mode == "forward" else "value_and_grad"
            out, sec = self._run(exp, kind, window, exp.states, arg)
            seconds, runs = seconds + sec, runs + exp.members
            cost += (
                exp.members
                * self._unit_share.get(id(exp), np.nan)
                * self._factor((id(exp), kind, window), sec / exp.members)
            )
            pred, aux = np.asarray(out[0], float), out[-1]
            failed = failed or _failure(exp, pred, np.asarray(aux[0]))
            r = exp.residuals(pred)
            res.append(r)
            members.append(pred)
            if mode == "forward":
                jk = np.asarray(out[1], float)  # (K, R, P)
                scale = np.sqrt(exp.weight) / exp.target.sigma
                jacs.append(scale[:, None] * jk.mean(0))
                member_jacs.append(jk)
            else:
                grads.append(np.asarray(out[2], float))
        r = np.concatenate(res)
        self._report(f"{mode}-mode derivative", seconds, cost)
        if mode == "forward":
            jac = np.concatenate(jacs)
            lin = (r, jac, jac.T @ r, member_jacs)
        else:
            lin = (r, None, np.sum(grads, axis=0), None)
        return Linearisation(*lin, members, failed, seconds, runs, cost)

    def _factor(self, key, member_seconds):
        """The cost of one member's derivative run in forward runs, measured at its first call
        (wall time against the unit) and then kept, so that later costs are counted."""
        if key not in self._tangent_factor and key[0] in self._unit_of:
            self._tangent_factor[key] = member_seconds / self._unit_of[key[0]]
        return self._tangent_factor.get(key, np.nan)

    def measure_unit(self, theta):
        """Time one forward run of one member of every experiment (after compiling): the unit
        of :meth:`cost`, measured on a forward batch of each experiment's K members."""
        start = self.evaluate(np.asarray(theta, float)[None])  # compile
        if start.failed[0]:
            raise StartError(
                f"the start point {self.space.as_dict(theta)} fails: {start.failed[0]}; choose "
                "other starts (parameters.NAME.start) or a smaller dt"
            )
        for exp in self.experiments:
            arg = jnp.asarray(np.repeat(theta[None], exp.members, 0), exp.base_params.dt.dtype)
            _, sec = self._run(exp, "forward", None, exp.states, arg)
            self._unit_of[id(exp)] = sec / exp.members
        unit = sum(self._unit_of.values())
        self._unit_share = {k: v / unit for k, v in self._unit_of.items()}
        self.unit_seconds = unit
        return unit

    def cost_units(self) -> dict:
        """The measured cost units, by experiment index (JSON-ready): one member's forward run
        of each experiment [s] and the derivative factors measured so far."""
        index = {id(e): i for i, e in enumerate(self.experiments)}
        return {
            "unit_of": [self._unit_of.get(id(e)) for e in self.experiments],
            "factors": [[index[k[0]], k[1], k[2], v] for k, v in self._tangent_factor.items()],
        }

    def restore_cost_units(self, units: dict):
        """Count costs in stored :meth:`cost_units` (a resumed fit counts as its first session
        did, so that it spends its budget exactly as an uninterrupted fit would)."""
        exps = self.experiments
        self._unit_of = {id(e): float(u) for e, u in zip(exps, units["unit_of"], strict=True)}
        unit = sum(self._unit_of.values())
        self._unit_share = {k: v / unit for k, v in self._unit_of.items()}
        self.unit_seconds = unit
        for i, kind, window, factor in units["factors"]:
            self._tangent_factor[(id(exps[i]), kind, window)] = factor

    def count_in_unit_of(self, other):
        """Count costs in ``other``'s unit (the same experiments, on other packings)."""
        for mine, theirs in zip(self.experiments, other.experiments, strict=True):
            self._unit_of[id(mine)] = other._unit_of[id(theirs)]
            self._unit_share[id(mine)] = other._unit_share[id(theirs)]
        self.unit_seconds = other.unit_seconds

    def set_width(self, width):
        """Every experiment's profiles smoothed over ``width`` [m] (None: exact) from now on."""
        for e in self.experiments:
            e.set_width(width)

    def list_widths(self) -> dict:
        """Each experiment's contact-list widths now, JSON-ready: {experiment: {list:
        [candidate slots, pair slots, flat pairs, cell capacity]}}. Widths grow when a run
        overflows and are kept; a run's compiled program depends on them (the fit module's
        doc says why a fit file keeps them)."""
        return {
            e.name: {k: list(v) for k, v in neighbors.sizes(e.states.nbrs).items()}
            for e in self.experiments
        }

    def set_list_widths(self, widths: dict):
        """Widen each experiment's member states to at least ``widths`` (:meth:`list_widths`
        of another process), contacts unchanged, so that its runs use that process's
        programs."""
        for e in self.experiments:
            have = neighbors.sizes(e.states.nbrs)
            stored = widths.get(e.name, {})
            want = {k: tuple(map(max, v, stored.get(k, v))) for k, v in have.items()}
            if want != have:
                e.states = checked.widen_to(e.states, e.system, want)

    def cost(self, seconds: float) -> float:
        """Forward-run equivalents of ``seconds`` of wall time."""
        if self.unit_seconds is None:
            raise RuntimeError("call measure_unit first")
        return seconds / self.unit_seconds


class StartError(FitError):
    """The start point of a fit fails (blows up): nothing could be fitted from it."""


def _failure(exp, pred, health) -> str:
    """Why a candidate's members failed ("" when all ran cleanly)."""
    bad = np.nonzero(np.asarray(health)[:, 0] >= 0)[0]
    if len(bad):
        step, particle, reason = (int(v) for v in np.asarray(health)[bad[0]])
        return (
            f"{exp.name}: member {int(bad[0])} stopped at step {step} "
            f"(t = {step * exp.scene.dt:.4g} s): particle {particle} {HEALTH_REASONS[reason]}"
        )
    if not np.all(np.isfinite(pred)):
        return f"{exp.name}: non-finite prediction"
    return ""
