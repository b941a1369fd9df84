"""Gravel contact laws (MODEL.md §6): spring-dashpot normal force, tangential
spring-dashpot-Coulomb slider with history, optional Hertz-Mindlin and rolling resistance.

All functions broadcast over leading axes; scalar parameters come from
:class:`jdem.params.ContactParams`. Sign convention: ``n`` is the unit normal
pointing from the partner to the particle, ``q`` the overlap (> 0 in contact),
``vn`` = (v_i - v_j) . n (negative while approaching).
"""

from __future__ import annotations

import jax.numpy as jnp

from jdem.geometry import safe_norm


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


def tangential_force(xi, vt, fn, m_eff, kt, cp, dt, in_contact):
    """Tangential force [N] and updated tangential displacement [m] (Cundall-Strack slider).

    The spring acts on the accumulated displacement xi (already rotated into the
    tangent plane); when |f_t| exceeds mu |f_n| the force is scaled to the Coulomb
    limit and xi is reset to the value consistent with it (as LAMMPS gran/hooke/history).
    """
    c_t = 2.0 * cp.zeta_t * jnp.sqrt(m_eff * kt)
    xi = xi + vt * dt
    ft = -kt[..., None] * xi - c_t[..., None] * vt
    f_mag = safe_norm(ft)
    f_max = cp.mu * jnp.abs(fn)
    sliding = f_mag > f_max
    scale = jnp.where(sliding, f_max / jnp.where(sliding, f_mag, 1.0), 1.0)[..., None]
    kt_safe = jnp.where(kt > 0, kt, 1.0)[..., None]
    xi_slip = scale * (xi + c_t[..., None] * vt / kt_safe) - c_t[..., None] * vt / kt_safe
    xi = jnp.where(sliding[..., None], xi_slip, xi)
    ft = ft * scale
    live = in_contact[..., None]
    return jnp.where(live, ft, 0.0), jnp.where(live, xi, 0.0)


def rolling_torque(omega_rel, fn, r_eff, mu_roll):
    """Constant directional rolling-resistance torque (model A) on particle i [N m]."""
    w = safe_norm(omega_rel, keepdims=True)
    direction = omega_rel / jnp.where(w > 0, w, 1.0)
    return -(mu_roll * r_eff * jnp.abs(fn))[..., None] * direction


def restitution(zeta):
    """Restitution of the unclipped linear spring-dashpot: exp(-pi zeta / sqrt(1 - zeta^2))."""
    return jnp.exp(-jnp.pi * zeta / jnp.sqrt(1.0 - zeta**2))


def contact_duration(k, m_eff, zeta):
    """Duration of an unclipped linear spring-dashpot contact [s]."""
    return jnp.pi / jnp.sqrt(k / m_eff * (1.0 - zeta**2))
