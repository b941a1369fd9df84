"""ab_step.py variant: gravel-gravel pairs with vectors as (3, P) arrays (structure of arrays).

The partners are gathered component by component (``g``); the first try gathered
``x.T[:, ii]`` in one gather (T12 gives both)."""

import jax
import jax.numpy as jnp

from jdem import forces
from jdem.contact import gravel
from jdem.forces import _flat, _history_of
from jdem.staging import stage
from jdem.system import GRAVEL_GRAVEL, ROLLING, TANGENTIAL

MODE = {"hist": "T_after"}


def dot3(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def cross3(a, b):
    return jnp.stack([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def norm3(a):
    sq = dot3(a, a)
    pos = sq > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, sq, 1.0)), 0.0)


def slider3(xi, rate, k, c, limit, dt, live):
    xi = xi + rate * dt
    f = -k * xi - c * rate
    f_mag = norm3(f)
    sliding = f_mag > limit
    scale = jnp.where(sliding, limit / jnp.where(sliding, f_mag, 1.0), 1.0)
    k_safe = jnp.where(k > 0, k, 1.0)
    xi = jnp.where(sliding, scale * (xi + c * rate / k_safe) - c * rate / k_safe, xi)
    return jnp.where(live, f * scale, 0.0), jnp.where(live, xi, 0.0)


def gravel_pairs_soa(x, v, w, p, history, nbrs, params, system, gate=None, sums=None):
    assert not system.has(ROLLING) and system.has(TANGENTIAL) and w is not None
    ng = system.n_gravel
    ii, jj, valid, i_raw, j_raw, slot = _flat(nbrs, "gg", ng)
    xT, vT, wT = x[:ng].T, v[:ng].T, w.T
    r, m = p.radius[:ng], p.mass[:ng]
    def g(a, idx):
        return jnp.stack([a[k][idx] for k in range(3)])
    x_i, x_j, v_i, v_j, w_i, w_j = g(xT, ii), g(xT, jj), g(vT, ii), g(vT, jj), g(wT, ii), g(wT, jj)
    r_i, r_j, m_i, m_j = r[ii], r[jj], m[ii], m[jj]
    xi_old = _history_of(history, "gg")[0]
    flat_old = xi_old.reshape(-1, 3)
    if MODE["hist"] == "T_after":
        xi = flat_old.at[slot].get(mode="fill", fill_value=0.0).T
    else:
        xi = flat_old.T.at[:, slot].get(mode="fill", fill_value=0.0)
    dx = x_i - x_j
    d = norm3(dx)
    ok = valid & (d > 0)
    n = dx / jnp.where(ok, d, 1.0)
    q = r_i + r_j - d
    touching = ok & (q > 0)
    v_rel = v_i - v_j - cross3(r_i * w_i + r_j * w_j, n)
    m_eff = m_i * m_j / (m_i + m_j)
    r_eff = r_i * r_j / (r_i + r_j)
    cp = params.contact[GRAVEL_GRAVEL]
    vn = dot3(v_rel, n)
    q = jnp.where(touching, q, 0.0)
    spring, k_n, k_t = gravel.stiffness(q, r_eff, cp, system.law)
    fn = gravel.normal_force(q, vn, m_eff, spring, k_n, cp.zeta_n, system.clip_tension)
    vt = v_rel - vn * n
    xi = xi - dot3(xi, n) * n
    c_t = 2.0 * cp.zeta_t * jnp.sqrt(m_eff * k_t)
    ft, xi = slider3(xi, vt, k_t, c_t, cp.mu * jnp.abs(fn), params.dt, touching)
    f = fn * n + ft
    n_ft = cross3(n, ft)
    t_i, t_j = -r_i * n_ft, -r_j * n_ft
    new_flat = jnp.zeros_like(flat_old).at[slot].set(xi.T, mode="drop")
    hist = (new_flat.reshape(xi_old.shape), None)
    f, t_i, t_j = stage(gate, f.T, t_i.T, t_j.T)
    sums.add("force", f, i_raw)
    sums.add("force", -f, j_raw)
    sums.add("torque", t_i, i_raw)
    sums.add("torque", t_j, j_raw)
    return None, None, hist


ORIGINAL = forces._gravel_pairs


def use(soa: bool):
    forces._gravel_pairs = gravel_pairs_soa if soa else ORIGINAL
