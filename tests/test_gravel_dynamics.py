"""Gravel dynamics against closed-form mechanics (docs/MODEL.md §6-7).

A sphere rolling and sliding down an incline, a sphere held by static friction, rolling
resistance, conservation laws of an isolated cluster and of an undamped gas in a box, and the
force balance of a settled pile. Float64 throughout.
"""

from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np
import pytest

import jdem
from jdem import neighbors
from jdem.system import ROLLING, ROTATION, TANGENTIAL

pytestmark = pytest.mark.filterwarnings(
    "ignore:scatter inputs have incompatible types:FutureWarning"
)

R = 0.005  # sphere radius [m]
G = 9.81  # [m/s^2]
KN = 1e4  # [N/m]
KT = 2.0 / 7.0 * KN  # the default tangential stiffness [N/m]


def _gravity(theta_deg):
    th = math.radians(theta_deg)
    return np.array([G * math.sin(th), 0.0, -G * math.cos(th)])


def _fit_acceleration(t, x, t0):
    """2 x (quadratic coefficient) of a least-squares fit of x(t) for t > t0."""
    sel = t > t0
    return 2.0 * np.polyfit(t[sel], x[sel], 2)[0]


# --------------------------------------------------------------------------------------------
# A sphere on an incline (bed only, slope through slope_deg)
# --------------------------------------------------------------------------------------------

INCLINE_DT = 2e-5  # [s]: t_c (sphere on bed) = 1.2 ms, ~60 steps per contact period
INCLINE_STEPS = 2500  # 0.05 s


@pytest.fixture(scope="module")
def incline(make_gravel):
    """Run ``(slope_deg, mu)`` on one compiled system; returns (scene, t, x, v, omega)."""
    cache = {}
    base = []

    def make(slope, mu, rolling=0.0):
        return make_gravel(
            count=1,
            walls=["bed"],
            size=(0.2, 0.05, 0.05),
            region={"min": [0.02, 0.02, 0.0], "max": [0.0302, 0.0302, 0.0102]},
            gravity=G,
            slope_deg=slope,
            kn=KN,
            zeta=0.3,
            mu=mu,
            rolling=rolling,
            dt=INCLINE_DT,
            stride=25,
            n_steps=INCLINE_STEPS,
        )

    def run(slope, mu, rolling=0.0):
        key = (slope, mu, rolling)
        if key not in cache:
            scene = make(slope, mu, rolling)
            np.testing.assert_allclose(
                np.asarray(scene.params.gravity), _gravity(slope), rtol=1e-14, atol=1e-14
            )
            # Reuse the state (hence the compiled rollout) of the first scene of this system;
            # slope and friction live in params.
            owner = next((b for b in base if b.system == scene.system), None)
            if owner is None:
                base.append(scene)
                owner = scene
            m = float(scene.state.particles.mass[0])
            th = math.radians(slope)
            # Start at the static normal overlap m g cos(theta) / k_n, at rest.
            x0 = np.array([[0.025, 0.025, R - m * G * math.cos(th) / KN]])
            state = owner.state.replace(position=jnp.asarray(x0))
            final, frames = jdem.compiled_rollout(owner.system, scene.n_frames)(state, scene.params)
            t = np.asarray(frames.time)
            pos = np.asarray(frames.position)[:, 0]
            cache[key] = (
                scene,
                t,
                pos - x0[0],
                np.asarray(frames.velocity)[:, 0],
                np.asarray(frames.omega)[:, 0],
            )
        return cache[key]

    return run


def test_rolls_without_slipping(incline):
    """tan(20 deg) = 0.36 < (7/2) mu = 1.75: rolling, a = (5/7) g sin(theta).

    Tolerance 1 % (brief); the fit is after a 10 ms transient in which the tangential spring
    (period 1.2 ms, zeta_t = 0.3) loads to the rolling friction force; measured error < 1e-9.
    """
    scene, t, x, v, w = incline(20.0, 0.5)
    assert TANGENTIAL in scene.system.terms and ROTATION in scene.system.terms
    th = math.radians(20.0)
    assert _fit_acceleration(t, x[:, 0], 0.01) == pytest.approx(5 / 7 * G * math.sin(th), rel=0.01)
    # No slip: contact-point speed v_x - omega_y r is ~0 (1e-3 of v), it stays on the bed
    # and does not drift sideways.
    late = t > 0.01
    assert np.abs(v[late, 0] - w[late, 1] * R).max() < 1e-3 * v[-1, 0]
    assert np.abs(x[:, 2]).max() < 1e-9 and np.abs(x[:, 1]).max() < 1e-12


def test_slides_when_friction_is_too_small(incline):
    """tan(30 deg) = 0.58 > (7/2) mu = 0.35: sliding, a = g (sin - mu cos).

    The sliding friction mu m g cos(theta) also spins the sphere up at
    alpha = (5/2) mu g cos(theta) / r. Tolerances 1 % (brief); measured < 1e-9 after the
    millisecond in which the spring reaches the Coulomb limit.
    """
    _, t, x, v, w = incline(30.0, 0.1)
    th = math.radians(30.0)
    a_slide = G * (math.sin(th) - 0.1 * math.cos(th))
    assert _fit_acceleration(t, x[:, 0], 0.01) == pytest.approx(a_slide, rel=0.01)
    alpha = 2.5 * 0.1 * G * math.cos(th) / R
    late = t > 0.01
    slope_w = np.polyfit(t[late], w[late, 1], 1)[0]
    assert slope_w == pytest.approx(alpha, rel=0.01)
    assert np.all(v[late, 0] - w[late, 1] * R > 0.01)  # it really slips


def test_rolling_resistance_slows_rolling(incline):
    """Rolling torque saturated at mu_r r |f_n| while rolling: a = (5/7) g (sin - mu_r cos).

    tan(20 deg) = 0.36 > mu_r = 0.1, so it still rolls. 1 % as above.
    """
    scene, t, x, _, _ = incline(20.0, 0.5, rolling=0.1)
    assert ROLLING in scene.system.terms
    th = math.radians(20.0)
    expected = 5 / 7 * G * (math.sin(th) - 0.1 * math.cos(th))
    assert _fit_acceleration(t, x[:, 0], 0.01) == pytest.approx(expected, rel=0.01)


def test_rolling_resistance_holds_a_sphere_below_its_angle(incline):
    """tan(5 deg) = 0.087 < mu_r = 0.3 < mu: the sphere must stop (static rolling resistance).

    Once the tangential spring has taken m g sin(theta) (elastic displacement
    m g sin(theta)/k_t = 0.4 um), the centre must not keep moving: over the last 25 ms it
    may move by less than that elastic displacement.
    """
    scene, t, x, _, _ = incline(5.0, 0.5, rolling=0.3)
    m = float(scene.state.particles.mass[0])
    elastic = m * G * math.sin(math.radians(5.0)) / KT
    late = t >= t[-1] - 0.025
    assert np.ptp(x[late, 0]) < elastic


# --------------------------------------------------------------------------------------------
# Static friction: a sphere clamped between bed and lid on a slope
# --------------------------------------------------------------------------------------------
# A free sphere on a slope always rolls (no rolling resistance): sticking contacts do not stop
# it, since the contact point of a rolling sphere does not move. Clamped between two parallel
# planes it cannot roll (no-slip at both contacts forces v = 0 and omega = 0), so only the
# tangential springs hold it: by symmetry of the torques each contact carries m g sin(theta)/2,
# so the centre moves m g sin(theta) / (2 k_t) and stays.

CLAMP = 2e-6  # each wall's overlap before gravity [m]: k_n * CLAMP = 0.02 N ~ 1.5 m g
CLAMP_SLOPE = 10.0  # [deg]


@pytest.fixture(scope="module")
def clamped(make_gravel):
    cache = {}
    base = []

    def run(mu):
        if mu not in cache:
            scene = make_gravel(
                count=1,
                walls=["bed", "top"],
                size=(0.2, 0.05, 2 * R - 2 * CLAMP),
                region={"min": [0.02, 0.02, 0.0], "max": [0.0302, 0.0302, 2 * R]},
                gravity=G,
                slope_deg=CLAMP_SLOPE,
                kn=KN,
                zeta=0.3,
                mu=mu,
                dt=INCLINE_DT,
                stride=50,
                n_steps=5000,
            )
            owner = base[0] if base else scene
            base.append(owner)
            m = float(scene.state.particles.mass[0])
            th = math.radians(CLAMP_SLOPE)
            # Normal equilibrium: bed overlap - lid overlap = m g cos / k_n.
            x0 = np.array([[0.025, 0.025, R - CLAMP - m * G * math.cos(th) / (2 * KN)]])
            state = owner.state.replace(position=jnp.asarray(x0))
            final, frames = jdem.compiled_rollout(owner.system, scene.n_frames)(state, scene.params)
            cache[mu] = (
                m,
                np.asarray(frames.time),
                np.asarray(frames.position)[:, 0] - x0[0],
                np.asarray(frames.velocity)[:, 0],
                np.asarray(frames.omega)[:, 0],
                np.asarray(frames.wall_force),
            )
        return cache[mu]

    return run


def test_static_friction_holds_a_clamped_sphere(clamped):
    """mu = 0.5: holds (needs m g sin/2 <= mu k_n (CLAMP - m g cos/2k_n), 0.0012 <= 0.0066 N).

    Bound: the centre displacement stays below m g sin(theta) / k_t, twice the static value
    m g sin / (2 k_t) (the spring's overshoot while it loads is < 1 %), and the sphere is at rest.
    """
    m, t, x, v, w, wall = clamped(0.5)
    th = math.radians(CLAMP_SLOPE)
    elastic = m * G * math.sin(th) / KT
    assert np.abs(x[:, 0]).max() < elastic
    assert x[-1, 0] == pytest.approx(elastic / 2, rel=1e-3)
    assert np.abs(v[-1]).max() < 1e-9 and np.abs(w[-1]).max() < 1e-6
    # Each wall carries half of the downslope weight (equal torques), within 1e-3.
    np.testing.assert_allclose(wall[-1, :, 0], m * G * math.sin(th) / 2, rtol=1e-3)


def test_clamped_sphere_sliding(clamped):
    """Below the holding friction the clamped sphere moves; two closed forms, 1 % each.

    mu = 0.01: both contacts slide, a = g sin - mu (N_bed + N_lid)/m, N_bed + N_lid = 2 k_n CLAMP.
    mu = 0.05: the bed contact (larger normal force) sticks and the lid slides: rolling on the
    bed, I a / r^2 = F_bed - F_lid, F_lid = mu N_lid, so a = (g sin - 2 mu N_lid / m) / 1.4 with
    N_lid = k_n CLAMP - m g cos / 2.
    """
    th = math.radians(CLAMP_SLOPE)
    m, t, x, v, w, _ = clamped(0.01)
    both = G * math.sin(th) - 0.01 * 2 * KN * CLAMP / m
    assert _fit_acceleration(t, x[:, 0], 0.01) == pytest.approx(both, rel=0.01)
    m, t, x, v, w, _ = clamped(0.05)
    n_lid = KN * CLAMP - m * G * math.cos(th) / 2
    rolling = (G * math.sin(th) - 2 * 0.05 * n_lid / m) / 1.4
    assert _fit_acceleration(t, x[:, 0], 0.01) == pytest.approx(rolling, rel=0.01)
    late = t > 0.01
    assert np.abs(v[late, 0] - w[late, 1] * R).max() < 1e-3 * v[-1, 0]  # bed contact sticks


# --------------------------------------------------------------------------------------------
# Conservation laws
# --------------------------------------------------------------------------------------------


def test_momentum_of_an_isolated_cluster(make_gravel, restart_at):
    """8 spheres, no walls or gravity, friction and rotation on, converging with random spins.

    Every pair force is evaluated from both sides with exactly negated inputs, so total force
    is zero up to the summation round-off: momentum must hold to 1e-12 of sum |m v|
    (measured 2e-16) over 2000 steps with many frictional contacts.
    """
    scene = make_gravel(
        count=8,
        region={"min": [0.035] * 3, "max": [0.0605] * 3},
        spacing=1.05,
        kn=KN,
        zeta=0.1,
        mu=0.5,
        dt=2e-5,
        stride=10,
        n_steps=2000,
        capacity=3.0,
    )
    assert {TANGENTIAL, ROTATION} <= scene.system.terms and not scene.system.planes
    rng = np.random.default_rng(1)
    x = np.asarray(scene.state.position)
    v = -(x - x.mean(0)) * 20.0 + rng.normal(0, 0.05, x.shape)
    w = rng.normal(0, 20.0, x.shape)
    final, frames = jdem.compiled_rollout(scene.system, scene.n_frames)(
        restart_at(scene, x, v, w), scene.params
    )
    assert not bool(neighbors.overflowed(final.nbrs))
    m = np.asarray(scene.state.particles.mass)
    vel, pos = np.asarray(frames.velocity), np.asarray(frames.position)
    p = np.einsum("n,fnk->fk", m, vel)
    scale = np.sum(m * np.linalg.norm(v, axis=1))
    np.testing.assert_allclose(p, np.broadcast_to(m @ v, p.shape), rtol=0, atol=1e-12 * scale)
    # It was a real collision cluster: most pairs touched and spins changed by friction.
    d = np.linalg.norm(pos[:, :, None] - pos[:, None], axis=-1) + np.eye(8) * 1.0
    touched = np.any(d < 2 * R, axis=0)
    assert np.count_nonzero(np.triu(touched)) >= 6
    assert np.abs(np.asarray(frames.omega)[-1] - w).max() > 1.0
    ke = 0.5 * np.einsum("n,fnk->f", m, vel**2)
    assert ke[-1] < 0.9 * ke[0]  # damping and sliding dissipate


def test_energy_of_an_undamped_gas_in_a_box(make_gravel, restart_at):
    """12 frictionless spheres in a closed box, zeta = 0, 10^4 steps at dt = t_c/50.

    Kinetic plus spring energy (1/2 k q^2 per pair and wall contact, from the frames) must
    stay within 2e-3 of its start. Velocity Verlet has no secular drift for this smooth
    potential; each contact's energy error is O((omega dt)^2) ~ 5e-4 of the pair's energy,
    random in sign from contact to contact (measured max 8e-4 over ~120 contacts).
    """
    box = 0.04
    m0 = 2650.0 * math.pi / 6 * (2 * R) ** 3
    tc = math.pi / math.sqrt(KN / (m0 / 2))
    dt = tc / 50
    scene = make_gravel(
        count=12,
        size=(box,) * 3,
        packing="random",
        seed=3,
        walls=["bed", "left", "right", "upstream", "downstream", "top"],
        kn=KN,
        zeta=0.0,
        mu=0.0,
        dt=dt,
        stride=10,
        n_steps=10_000,
        capacity=3.0,
    )
    assert TANGENTIAL not in scene.system.terms
    rng = np.random.default_rng(2)
    x = np.asarray(scene.state.position)
    v = rng.normal(0, 0.3, x.shape)
    final, frames = jdem.compiled_rollout(scene.system, scene.n_frames)(
        restart_at(scene, x, v), scene.params
    )
    assert not bool(neighbors.overflowed(final.nbrs))
    m = np.asarray(scene.state.particles.mass)
    pos, vel = np.asarray(frames.position), np.asarray(frames.velocity)
    kinetic = 0.5 * np.einsum("n,fnk->f", m, vel**2)
    dist = np.linalg.norm(pos[:, :, None] - pos[:, None], axis=-1)
    iu = np.triu_indices(12, 1)
    q_pair = np.clip(2 * R - dist[:, iu[0], iu[1]], 0, None)
    q_wall = np.clip(np.concatenate([R - pos, R - (box - pos)], axis=2), 0, None)
    energy = kinetic + 0.5 * KN * (np.sum(q_pair**2, 1) + np.sum(q_wall**2, (1, 2)))
    e0 = 0.5 * m @ np.sum(v**2, 1)
    contacts = np.sum(np.diff((q_pair > 0).astype(int), axis=0) == 1)
    assert contacts > 30  # many collisions in the record
    assert np.abs(energy / e0 - 1).max() < 2e-3


# --------------------------------------------------------------------------------------------
# A settled pile
# --------------------------------------------------------------------------------------------


def test_settled_pile_weight_on_walls(make_gravel, restart_at):
    """36 spheres dropped into an open box (5 walls) settle; the walls carry their weight.

    The sum over walls of the z force of the particles on them equals -M g within 0.5 %
    (brief), once the pile is at rest (kinetic energy < 1e-6 M g d). The residual is the
    centre-of-mass acceleration; measured < 1e-5 after 0.45 s at zeta_n = 0.7.
    """
    box = 0.035
    scene = make_gravel(
        count=36,
        size=(box, box, 0.1),
        region={"min": [0, 0, 0], "max": [box, box, 0.1]},
        spacing=1.15,
        walls=["bed", "left", "right", "upstream", "downstream"],
        gravity=G,
        kn=KN,
        zeta=0.7,
        mu=0.5,
        dt=5e-5,
        stride=450,
        n_steps=9000,
        capacity=3.0,
    )
    rng = np.random.default_rng(0)
    x = np.asarray(scene.state.position).copy()
    x[:, :2] += rng.uniform(-0.07, 0.07, (36, 2)) * 2 * R  # break the lattice's columns
    final, frames = jdem.compiled_rollout(scene.system, scene.n_frames)(
        restart_at(scene, x), scene.params
    )
    assert not bool(neighbors.overflowed(final.nbrs))
    m = np.asarray(scene.state.particles.mass)
    weight = m.sum() * G
    wall_z = np.asarray(frames.wall_force)[:, :, 2].sum(1)
    kinetic = 0.5 * np.einsum("n,fnk->f", m, np.asarray(frames.velocity) ** 2)
    z = np.asarray(frames.position)[:, :, 2]
    # It fell: the lattice's three 1.5 mm layer gaps closed at least.
    assert z[-1].max() < x[:, 2].max() - 3 * 0.15 * 2 * R
    assert np.all(kinetic[-3:] < 1e-6 * weight * 2 * R)
    np.testing.assert_allclose(wall_z[-3:], -weight, rtol=5e-3)
    # Before settling the balance is visibly off (the test can fail).
    assert np.abs(wall_z[:5] / -weight - 1).max() > 0.05
