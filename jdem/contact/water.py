"""Water-particle pressure model (docs/MODEL.md §3-4, paper eqs 1-6).

A water particle's internal pressure comes from its total volume loss over all
of its pressure contacts (water neighbours, walls, impermeable pillars); pair
forces then use the pressures of both partners. Two passes: pressures first,
then forces.
"""

from __future__ import annotations

import jax.numpy as jnp

SECTION_LINEAR = 1.935
SECTION_QUADRATIC = 0.935


def cap_height(d, r_i, r_j):
    """Penetration of sphere i into the overlap lens, delta_i [m] (docs/MODEL.md §3).

    delta_i = r_i - (d^2 + r_i^2 - r_j^2) / (2 d), for centre distance d > 0.
    """
    d_safe = jnp.where(d > 0, d, 1.0)
    return jnp.where(d > 0, r_i - (d_safe**2 + r_i**2 - r_j**2) / (2.0 * d_safe), r_i)


def section_area(delta, r):
    """Contact cross-section A_w(delta, r) of eq 3 [m^2], x = delta/r clipped to [0, 1]."""
    x = jnp.clip(delta / r, 0.0, 1.0)
    return jnp.pi * r**2 * (SECTION_LINEAR * x - SECTION_QUADRATIC * x**2)


def pair_section(d, r_i, r_j):
    """Overlap q [m] and contact sections A_wi, A_wj [m^2] of a water pair (zero if apart)."""
    q = r_i + r_j - d
    delta_i = cap_height(d, r_i, r_j)
    touching = q > 0
    a_i = jnp.where(touching, section_area(delta_i, r_i), 0.0)
    a_j = jnp.where(touching, section_area(q - delta_i, r_j), 0.0)
    return jnp.where(touching, q, 0.0), a_i, a_j


def wall_section(gap, r):
    """Overlap q [m] and section A [m^2] of a water particle on a wall or pillar.

    The wall is a partner with delta_i = q (docs/MODEL.md §4); ``gap`` is the centre's
    distance from the surface.
    """
    q = jnp.maximum(r - gap, 0.0)
    return q, jnp.where(q > 0, section_area(q, r), 0.0)


def pressure(volume_loss, radius, modulus):
    """Internal pressure p_i = s_E E_w dV_i / V_i0 [Pa] (eq 4)."""
    return modulus * volume_loss / (4.0 / 3.0 * jnp.pi * radius**3)


def pair_pressure_force(a_i, a_j, p_i, p_j):
    """Magnitude of the repulsive pressure force along n, A_ij (p_i + p_j)/2 [N] (eqs 1-2)."""
    return 0.5 * (a_i + a_j) * 0.5 * (p_i + p_j)


def damping_force(eta_w, r_bar, vn, touching):
    """Normal damping magnitude along n, -eta_w pi r_bar^2 vn [N] (second eq 6)."""
    return jnp.where(touching, -eta_w * jnp.pi * r_bar**2 * vn, 0.0)
