"""Water-gravel drag (docs/MODEL.md §5, paper eq 7)."""

from __future__ import annotations

import jax.numpy as jnp


def drag_force(eta_g, rho_w, r_bar, u_n, touching):
    """Drag magnitude along n on the water particle [N].

    f = -0.5 eta_g rho_w A_dw u_n |u_n|, A_dw = pi r_bar^2, u_n = (v_w - v_g) . n with n
    pointing from the gravel (or pillar) to the water particle. The partner gets -f.
    """
    return jnp.where(touching, -0.5 * eta_g * rho_w * jnp.pi * r_bar**2 * u_n * jnp.abs(u_n), 0.0)
