"""Gradients of a gravel rollout w.r.t. contact parameters (docs/ARCHITECTURE.md, principle 5).

Four spheres slide on the bed (gravity on), collide with each other obliquely and with the
downstream wall, for 400 steps in float64. The objective is the mean x of the gravel at the
end. Reverse mode (jax.grad through jdem.make_rollout's checkpointed scan) and forward mode
(jax.jvp) must agree with each other and with central finite differences, for k_n, zeta_n and
mu of both the gravel-gravel and the gravel-wall tables, and the full parameter gradient must
be finite (masked pairs and zero tangential velocities must not make NaN).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jdem
from jdem import integrate, neighbors

pytestmark = pytest.mark.filterwarnings(
    "ignore:scatter inputs have incompatible types:FutureWarning"
)

R = 0.005
PAIRS = ("gravel-gravel", "gravel-wall")
NAMES = [(pair, field) for pair in PAIRS for field in ("kn", "zeta_n", "mu")]
FD_STEP = 1e-5  # relative step of the central differences


@pytest.fixture(scope="module")
def problem(make_gravel, restart_at):
    scene = make_gravel(
        count=4,
        size=(0.06, 0.03, 0.03),
        region={"min": [0, 0, 0], "max": [0.06, 0.03, 0.01]},
        walls=["bed", "downstream"],
        gravity=9.81,
        kn=1e3,
        zeta=0.2,
        mu=0.4,
        wall={"kn": 2e3, "zeta_n": 0.3, "mu": 0.3},
        dt=5e-5,
        stride=20,
        n_steps=400,
        capacity=3.0,
    )
    x0 = [[0.026, 0.015, R], [0.0372, 0.0165, R], [0.0505, 0.0142, R + 3e-4], [0.0440, 0.0046, R]]
    v0 = [[0.6, 0.02, 0.0], [0.1, 0, 0], [0.2, 0, 0.05], [0.8, 0.05, 0]]
    w0 = [[0, 0, 0.0], [0, -20, 0], [10, 0, 0], [0, 0, 5]]
    state = restart_at(scene, x0, v0, w0)
    rollout = jdem.make_rollout(scene.system, scene.n_frames)  # checkpointed inner scan

    def objective(params):
        final, _ = rollout(state, params)
        return jnp.mean(final.position[:, 0])

    return scene, state, rollout, objective


def _theta(params):
    return np.array([float(getattr(params.contact[p], f)) for p, f in NAMES])


def _with(params, i, value):
    pair, field = NAMES[i]
    contact = dict(params.contact)
    contact[pair] = dataclasses.replace(contact[pair], **{field: value})
    return params.replace(contact=contact)


def _unit_tangent(params, i):
    zero = jax.tree_util.tree_map(jnp.zeros_like, params)
    return _with(zero, i, jnp.ones_like(params.dt))


@pytest.fixture(scope="module")
def finite_differences(problem):
    scene, state, _, _ = problem
    roll = jdem.compiled_rollout(scene.system, scene.n_frames)  # same program, compiled once

    def f(params):
        return jnp.mean(roll(state, params)[0].position[:, 0])

    theta = _theta(scene.params)
    out = []
    for i in range(len(NAMES)):
        h = FD_STEP * theta[i]
        dtype = scene.params.dt.dtype
        plus = f(_with(scene.params, i, jnp.asarray(theta[i] + h, dtype)))
        minus = f(_with(scene.params, i, jnp.asarray(theta[i] - h, dtype)))
        out.append((float(plus) - float(minus)) / (2 * h))
    return np.array(out)


@pytest.fixture(scope="module")
def reverse(problem):
    scene, _, _, objective = problem
    return jax.jit(jax.grad(objective))(scene.params)


def test_run_exercises_contacts_friction_and_rebuilds(problem):
    scene, state, rollout, _ = problem
    final, frames = jdem.compiled_rollout(scene.system, scene.n_frames)(state, scene.params)
    assert not bool(neighbors.overflowed(final.nbrs))
    assert int(final.health[0]) == -1  # healthy: nothing left the domain, no NaN
    pos, vel, om = (np.asarray(a) for a in (frames.position, frames.velocity, frames.omega))
    gaps = np.linalg.norm(pos[:, :, None] - pos[:, None], axis=-1) - 2 * R + 9 * np.eye(4)
    assert np.count_nonzero(np.triu(np.any(gaps < 0, axis=0))) >= 2  # gravel-gravel contacts
    assert np.any(pos[:, :, 0] > 0.06 - R)  # the downstream wall is hit
    slip = np.abs(vel[:, :, 0] - om[:, :, 1] * R)
    assert slip.max() > 0.1  # spheres slide on the bed (Coulomb limit active, mu matters)
    # At least one neighbour rebuild after the chunk-start one: the list's reference
    # positions moved on.
    start = integrate.prime_at_start(state, scene.params, scene.system)
    moved = np.abs(
        np.asarray(final.nbrs["gg"].candidates.reference_position)
        - np.asarray(start.nbrs["gg"].candidates.reference_position)
    ).max()
    assert moved > 0.5 * scene.system.skin


def test_full_gradient_is_finite(reverse):
    leaves = jax.tree_util.tree_leaves(reverse)
    assert leaves and all(bool(jnp.all(jnp.isfinite(x))) for x in leaves)


def test_grad_matches_finite_differences(reverse, finite_differences):
    """Tolerance 1e-4 relative (brief). At h = 1e-5 x theta the truncation error is
    ~1e-10 relative and the round-off ~eps |f| / h ~ 1e-11 / (theta df/dtheta), measured
    <= 4e-7 for all six parameters (the smallest, d/dk_n, is still 1000x above noise)."""
    g = np.array([float(getattr(reverse.contact[p], f)) for p, f in NAMES])
    assert np.all(g != 0)
    np.testing.assert_allclose(g, finite_differences, rtol=1e-4)
    # Sign sanity: a rougher bed holds the sliding gravel back.
    assert g[NAMES.index(("gravel-wall", "mu"))] < 0


def test_jvp_matches_grad_and_finite_differences(problem, reverse, finite_differences):
    """Forward mode, one tangent per parameter; equals reverse mode to 1e-9 (both exact AD of
    the same program; measured 1e-13) and FD to 1e-4."""
    scene, _, _, objective = problem
    jvp = jax.jit(lambda p, t: jax.jvp(objective, (p,), (t,)))
    g = np.array([float(getattr(reverse.contact[p], f)) for p, f in NAMES])
    forward = []
    for i in range(len(NAMES)):
        primal, tangent = jvp(scene.params, _unit_tangent(scene.params, i))
        assert np.isfinite(float(primal)) and np.isfinite(float(tangent))
        forward.append(float(tangent))
    forward = np.array(forward)
    np.testing.assert_allclose(forward, g, rtol=1e-9)
    np.testing.assert_allclose(forward, finite_differences, rtol=1e-4)
