"""Gravel contact laws (docs/MODEL.md §6): spring-dashpot normal force, tangential
spring-dashpot-Coulomb slider with history, optional Hertz-Mindlin and rolling resistance;
:func:`gravel_contact` applies them to a set of contacts with their history.

All functions broadcast over leading axes; scalar parameters come from
:class:`jdem.params.ContactParams`. Sign convention: ``n`` is the unit normal
pointing from the partner to the particle, ``q`` the overlap (> 0 in contact),
``vn`` = (v_i - v_j) . n (negative while approaching).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jdem.contact.pairs import dot
from jdem.geometry import cross, safe_norm
from jdem.pytree import pytree_dataclass
from jdem.system import ROLLING, TANGENTIAL

ROLL_SUFFIX = "_roll"
"""History key suffix of the rolling angles, beside the tangential displacements."""


def hertz_moduli(cp):
    """Effective Young's and shear moduli E*, G* of two bodies of the same material [Pa]."""
    e_star = cp.youngs / (2.0 * (1.0 - cp.poisson**2))
    g_star = cp.youngs / (4.0 * (2.0 - cp.poisson) * (1.0 + cp.poisson))
    return e_star, g_star


def _contact_radius(q, r_eff):
    """sqrt(R* q) with a finite gradient at q = 0 [m]."""
    s = r_eff * q
    positive = s > 0
    return jnp.where(positive, jnp.sqrt(jnp.where(positive, s, 1.0)), 0.0)


def stiffness(q, r_eff, cp, law: str):
    """Normal spring force [N], normal tangent stiffness [N/m] and tangential stiffness [N/m]."""
    if law == "linear":
        return cp.kn * q, jnp.broadcast_to(cp.kn, q.shape), jnp.broadcast_to(cp.kt, q.shape)
    e_star, g_star = hertz_moduli(cp)
    a = _contact_radius(q, r_eff)
    return (4.0 / 3.0) * e_star * a * q, 2.0 * e_star * a, 8.0 * g_star * a


def normal_force(q, vn, m_eff, spring, k_tangent, zeta_n, clip_tension: bool):
    """Normal force magnitude along n [N]: spring minus dashpot, zero out of contact.

    c_n = 2 zeta_n sqrt(m* k) with k the tangent stiffness. With ``clip_tension`` the
    total is clipped at zero so that a contact never pulls.
    """
    c_n = 2.0 * zeta_n * jnp.sqrt(m_eff * k_tangent)
    f = spring - c_n * vn
    if clip_tension:
        f = jnp.maximum(f, 0.0)
    return jnp.where(q > 0, f, 0.0)


def rotate_history(xi, n):
    """Project the tangential displacement onto the current tangent plane [m]."""
    return xi - jnp.sum(xi * n, -1, keepdims=True) * n


def spring_slider(xi, rate, k, c, limit, dt, in_contact):
    """Spring-dashpot-slider on an accumulated displacement (Cundall-Strack).

    xi += rate dt; f = -k xi - c rate; when |f| exceeds ``limit`` the force is scaled to the
    limit and xi reset to the value consistent with it (as LAMMPS gran/hooke/history does).
    Returns (f, xi), zero out of contact. Shapes (..., 3); k, c, limit broadcast over (...).
    """
    xi = xi + rate * dt
    k, c = k[..., None], c[..., None]
    f = -k * xi - c * rate
    f_mag = safe_norm(f)
    sliding = f_mag > limit
    scale = jnp.where(sliding, limit / jnp.where(sliding, f_mag, 1.0), 1.0)[..., None]
    k_safe = jnp.where(k > 0, k, 1.0)
    xi = jnp.where(sliding[..., None], scale * (xi + c * rate / k_safe) - c * rate / k_safe, xi)
    live = in_contact[..., None]
    return jnp.where(live, f * scale, 0.0), jnp.where(live, xi, 0.0)


def tangential_force(xi, vt, fn, m_eff, kt, cp, dt, in_contact):
    """Tangential force [N] and updated tangential displacement [m].

    Spring k_t on the displacement xi (already rotated into the tangent plane), dashpot
    c_t = 2 zeta_t sqrt(m* k_t), Coulomb limit mu |f_n|.
    """
    c_t = 2.0 * cp.zeta_t * jnp.sqrt(m_eff * kt)
    return spring_slider(xi, vt, kt, c_t, cp.mu * jnp.abs(fn), dt, in_contact)


def rolling_torque(theta, omega_roll, fn, m_eff, r_eff, kt, cp, dt, in_contact):
    """Rolling-resistance torque on particle i [N m] and updated rolling angle [rad].

    Elastic-plastic spring-dashpot model (Ai et al. 2011, type C; LAMMPS ``rolling sds``):
    k_r = k_t R*^2 on the accumulated relative rolling angle theta, dashpot
    c_r = 2 zeta_t sqrt(I_r k_r) with I_r = m* R*^2, capped at mu_r R* |f_n|. Unlike a
    constant directional torque it holds a sphere at rest below its rolling angle.
    """
    k_r = kt * r_eff**2
    c_r = 2.0 * cp.zeta_t * jnp.sqrt(m_eff * r_eff**2 * k_r)
    return spring_slider(
        theta, omega_roll, k_r, c_r, cp.mu_roll * r_eff * jnp.abs(fn), dt, in_contact
    )


def restitution(zeta):
    """Restitution of the unclipped linear spring-dashpot: exp(-pi zeta / sqrt(1 - zeta^2))."""
    return jnp.exp(-jnp.pi * zeta / jnp.sqrt(1.0 - zeta**2))


def contact_duration(k, m_eff, zeta):
    """Duration of an unclipped linear spring-dashpot contact [s]."""
    return jnp.pi / jnp.sqrt(k / m_eff * (1.0 - zeta**2))


@pytree_dataclass
class ContactGeometry:
    """A set of gravel contacts (shapes broadcast over leading axes).

    n: unit normal from the partner to i; q: overlap [m] (set to 0 out of contact); touching;
    v_rel: velocity of i's contact point relative to the partner's [m/s]; omega_rel: relative
    angular velocity [rad/s] or None without rotation; m_eff, r_eff: effective mass [kg] and
    radius [m]; r_i, r_j: radii [m], r_j None for a fixed wall or pillar (no partner torque).
    """

    n: jax.Array
    q: jax.Array
    touching: jax.Array
    v_rel: jax.Array
    omega_rel: jax.Array | None
    m_eff: jax.Array
    r_eff: jax.Array
    r_i: jax.Array
    r_j: jax.Array | None


def gravel_contact(geo: ContactGeometry, history, cp, system, dt):
    """Force on i, torques on i and on its partner j, and the new history of a contact set.

    ``history`` is (tangential displacement, rolling angle), either None when its term is
    absent; ``cp`` the pair's contact parameters; ``dt`` [s]. Everything is zero out of contact.
    """
    n, touching, v_rel, omega_rel = geo.n, geo.touching, geo.v_rel, geo.omega_rel
    m_eff, r_eff, r_i, r_j = geo.m_eff, geo.r_eff, geo.r_i, geo.r_j
    xi, theta = history
    vn = dot(v_rel, n)
    q = jnp.where(touching, geo.q, 0.0)
    spring, k_n, k_t = stiffness(q, r_eff, cp, system.law)
    fn = normal_force(q, vn, m_eff, spring, k_n, cp.zeta_n, system.clip_tension)
    f = fn[..., None] * n
    torque_i = torque_j = None
    if system.has(TANGENTIAL):
        vt = v_rel - vn[..., None] * n
        ft, xi = tangential_force(rotate_history(xi, n), vt, fn, m_eff, k_t, cp, dt, touching)
        f = f + ft
        n_ft = cross(n, ft)  # both contact points: torque -r n x f_t on i and on j
        torque_i = -r_i[..., None] * n_ft
        torque_j = None if r_j is None else -r_j[..., None] * n_ft
    if system.has(ROLLING):
        omega_roll = omega_rel - dot(omega_rel, n)[..., None] * n  # twisting left free
        roll, theta = rolling_torque(
            rotate_history(theta, n), omega_roll, fn, m_eff, r_eff, k_t, cp, dt, touching
        )
        torque_i = roll if torque_i is None else torque_i + roll
        if r_j is not None:
            torque_j = -roll if torque_j is None else torque_j - roll
    return f, torque_i, torque_j, (xi, theta)


def history_of(history, key):
    """(tangential displacements, rolling angles) of contact term ``key``, None where absent."""
    return history.get(key), history.get(key + ROLL_SUFFIX)


def store_history(new_history, key, xi_theta, system):
    """Put contact term ``key``'s new (tangential, rolling) history into ``new_history``."""
    xi, theta = xi_theta
    if system.has(TANGENTIAL):
        new_history[key] = xi
    if system.has(ROLLING):
        new_history[key + ROLL_SUFFIX] = theta
