"""Assemble the scene's interaction terms into one force function.

Only the terms in ``system.terms`` are traced, so a gravel-only scene has no
water code in its jaxpr and a water-only scene no rotation or contact history.
Pairs come from the flat pair lists of :mod:`jdem.neighbors` (each pair once, in row
order): a pair's force is computed once, added to its row particle and subtracted from
its partner, and the partner sums of every list go through one segment sum (exact
antisymmetry, one scatter per step). Pillars are looked up in a candidate grid
(:func:`jdem.geometry.pillar_grid`), not tested densely.

XLA:CPU fuses a producer into each of its consumers, so a per-pair force consumed by
the segment sum and its operand layout, three components each, would be computed many
times over; the assembly therefore *stages* (materialises) each list's per-pair forces
(:func:`jdem.staging.stage`) before they are consumed. Staging the gathered inputs or the
water pairs' geometry as well was measured slower (docs/PERFORMANCE.md).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jdem import terms
from jdem.batching import segment_sum
from jdem.contact import drag, gravel, water
from jdem.geometry import (
    cross,
    pillar_distance,
    pillar_grid,
    plane_arrays,
    plane_distance,
    safe_norm,
)
from jdem.neighbors import WALLS
from jdem.pytree import pytree_dataclass
from jdem.staging import on_listed, stage
from jdem.system import (
    GRAVEL_GRAVEL,
    KIND_NAMES,
    ROLLING,
    ROTATION,
    TANGENTIAL,
    WATER_GRAVEL,
    WATER_WALL,
    WATER_WATER,
    System,
)

ROLL_SUFFIX = "_roll"
"""History key suffix of the rolling angles, beside the tangential displacements."""


@pytree_dataclass
class Forces:
    """Result of one force evaluation (gravity excluded).

    force (N, 3) [N]; torque (n_gravel, 3) [N m] or None; history dict [m];
    wall_force (planes, 3) and pillar_force (pillars, 3), the particles' force on
    each wall [N]; pressure (n_water,) [Pa].
    """

    force: jax.Array
    torque: jax.Array | None
    history: dict
    wall_force: jax.Array
    pillar_force: jax.Array
    pressure: jax.Array


def pair_geometry(x_i, x_j, valid):
    """Centre distance d [m] and unit normal n from j to i for gathered pairs."""
    dx = x_i - x_j
    d = safe_norm(dx)
    ok = valid & (d > 0)
    n = dx / jnp.where(ok, d, 1.0)[..., None]
    return d, n, ok


def _dot(a, b):
    return jnp.sum(a * b, -1)


DROPPED = 1 << 30
"""Segment index of padding pairs: out of range of every sum, so a segment sum drops it."""


def _flat(nbrs, name, pad):
    """Row and partner indices of list ``name``'s pairs for gathers (padding: 0), validity,
    the same indices for segment sums (padding: :data:`DROPPED`) and the history slots."""
    i, j, slot = nbrs[name].pairs
    valid = j < pad
    i_sum, j_sum = (jnp.where(valid, k, DROPPED) for k in (i, j))
    return jnp.where(valid, i, 0), jnp.where(valid, j, 0), valid, i_sum, j_sum, slot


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
    vn = _dot(v_rel, n)
    q = jnp.where(touching, geo.q, 0.0)
    spring, k_n, k_t = gravel.stiffness(q, r_eff, cp, system.law)
    fn = gravel.normal_force(q, vn, m_eff, spring, k_n, cp.zeta_n, system.clip_tension)
    f = fn[..., None] * n
    torque_i = torque_j = None
    if system.has(TANGENTIAL):
        vt = v_rel - vn[..., None] * n
        ft, xi = gravel.tangential_force(
            gravel.rotate_history(xi, n), vt, fn, m_eff, k_t, cp, dt, touching
        )
        f = f + ft
        n_ft = cross(n, ft)  # both contact points: torque -r n x f_t on i and on j
        torque_i = -r_i[..., None] * n_ft
        torque_j = None if r_j is None else -r_j[..., None] * n_ft
    if system.has(ROLLING):
        omega_roll = omega_rel - _dot(omega_rel, n)[..., None] * n  # twisting left free
        roll, theta = gravel.rolling_torque(
            gravel.rotate_history(theta, n), omega_roll, fn, m_eff, r_eff, k_t, cp, dt, touching
        )
        torque_i = roll if torque_i is None else torque_i + roll
        if r_j is not None:
            torque_j = -roll if torque_j is None else torque_j - roll
    return f, torque_i, torque_j, (xi, theta)


def _scatter(values, idx, n):
    """Sum of per-slot ``values`` (rows, slots, ...) onto partners ``idx`` (rows, slots)."""
    flat = values.reshape((-1,) + values.shape[2:])
    return segment_sum(flat, idx.reshape(-1), n)


def _history_of(history, key):
    return history.get(key), history.get(key + ROLL_SUFFIX)


def _store_history(new_history, key, xi_theta, system):
    xi, theta = xi_theta
    if system.has(TANGENTIAL):
        new_history[key] = xi
    if system.has(ROLLING):
        new_history[key + ROLL_SUFFIX] = theta


def _slot_gather(rows, slot):
    """Per-pair values of a per-slot array (n, C, 3), zero for padding pairs."""
    if rows is None:
        return None
    return rows.reshape(-1, rows.shape[-1]).at[slot].get(mode="fill", fill_value=0.0)


def _slot_scatter(values, slot, like):
    """The per-slot array (n, C, 3) of per-pair ``values``, zero in unlisted slots."""
    if values is None:
        return None
    flat = jnp.zeros((like.shape[0] * like.shape[1], like.shape[2]), values.dtype)
    return flat.at[slot].set(values, mode="drop").reshape(like.shape)


class _Sums:
    """Per-pair contributions to particle sums, collected for one segment sum per quantity.

    ``add(key, values, idx)``: values (P, 3) summed onto particles ``idx`` (P,) (out of
    range: dropped) in sum ``key`` ("force" over all particles, "torque" over gravel).
    ``total(key, n, dtype)`` (n, 3).
    """

    def __init__(self):
        self.values, self.idx = {}, {}

    def add(self, key, values, idx):
        self.values.setdefault(key, []).append(values)
        self.idx.setdefault(key, []).append(idx)

    def total(self, key, n, dtype):
        if key not in self.values:
            return jnp.zeros((n, 3), dtype)
        return segment_sum(jnp.concatenate(self.values[key]), jnp.concatenate(self.idx[key]), n)


def _gravel_pairs(x, v, w, p, history, nbrs, params, system, gate=None, sums=None, axis_name=None):
    """Gravel-gravel pair forces. With ``sums`` (a :class:`_Sums` over all particles) the
    forces and torques on both partners are added to it and (None, None, history) returned;
    otherwise (force (ng, 3), torque (ng, 3) or None, history)."""
    ng = system.n_gravel
    ii, jj, valid, i_raw, j_raw, slot = _flat(nbrs, "gg", ng)
    r, m = p.radius[:ng], p.mass[:ng]
    xi_hist = _history_of(history, "gg")

    def law(ii, jj, valid, slot):
        hist_in = tuple(_slot_gather(h, slot) for h in xi_hist)
        gathered = (x[ii], x[jj], v[ii], v[jj], r[ii], r[jj], m[ii], m[jj])
        if w is not None:
            gathered += (w[ii], w[jj])
        x_i, x_j, v_i, v_j, r_i, r_j, m_i, m_j, *ws = gathered
        d, n, ok = pair_geometry(x_i, x_j, valid)
        q = r_i + r_j - d
        touching = ok & (q > 0)
        v_rel = v_i - v_j
        omega_rel = None
        if ws:
            w_i, w_j = ws
            v_rel = v_rel - cross(r_i[..., None] * w_i + r_j[..., None] * w_j, n)
            omega_rel = w_i - w_j
        m_eff = m_i * m_j / (m_i + m_j)
        r_eff = r_i * r_j / (r_i + r_j)
        geo = ContactGeometry(n, q, touching, v_rel, omega_rel, m_eff, r_eff, r_i, r_j)
        f, t_i, t_j, hist = gravel_contact(
            geo, hist_in, params.contact[GRAVEL_GRAVEL], system, params.dt
        )
        return (f, t_i, t_j), hist

    (f, t_i, t_j), hist = on_listed(law, gate, valid, ii, jj, valid, slot, axis_name=axis_name)
    hist = tuple(
        None if new is None else _slot_scatter(new, slot, old)
        for new, old in zip(hist, xi_hist, strict=True)
    )
    own = sums if sums is not None else _Sums()
    own.add("force", f, i_raw)
    own.add("force", -f, j_raw)
    if t_i is not None:
        own.add("torque", t_i, i_raw)
        own.add("torque", t_j, j_raw)
    if sums is not None:
        return None, None, hist
    dtype = f.dtype
    torque = None if t_i is None else own.total("torque", ng, dtype)
    return own.total("force", ng, dtype), torque, hist


def _gravel_walls(x, v, w, p, history, nbrs, cp, params, system, sums, axis_name=None):
    """Gravel on planes, on the (particle, plane) entries of the "gw" list (those that can
    touch before the next rebuild, :func:`jdem.neighbors.wall_search`).

    Forces and torques on the particles go into ``sums``; the history stays dense,
    (n_gravel, planes, 3), read and written at slot particle x planes + plane (no remap at a
    rebuild; an entry that left the list is out of contact, so its history is zero). Returns
    the particles' force on each plane (planes, 3) [N] and the new history.
    """
    k_n = len(system.planes)
    i, k, valid, i_sum, k_sum, slot = _flat(nbrs, WALLS, k_n)
    points, normals = plane_arrays(system.planes, x.dtype)

    def law(i, k, valid, slot):
        n = normals[k]
        r, m = p.radius[i], p.mass[i]
        q = r - _dot(x[i] - points[k], n)
        touching = valid & (q > 0)
        v_rel = v[i]
        omega_rel = None
        if w is not None:
            v_rel = v_rel - cross(r[..., None] * w[i], n)
            omega_rel = w[i]
        hist_in = tuple(_slot_gather(h, slot) for h in history)
        geo = ContactGeometry(n, q, touching, v_rel, omega_rel, m, r, r, None)
        f, torque, _, hist = gravel_contact(geo, hist_in, cp, system, params.dt)
        return (), (f, torque, hist)  # unstaged: staging the wall law was slower (T13)

    _, (f, torque, hist) = on_listed(law, None, valid, i, k, valid, slot, axis_name=axis_name)
    hist = tuple(
        None if new is None else _slot_scatter(new, slot, old)
        for new, old in zip(hist, history, strict=True)
    )
    sums.add("force", f, i_sum)
    if torque is not None:
        sums.add("torque", torque, i_sum)
    return -segment_sum(f, k_sum, k_n), hist


def _gravel_fixed(gap, n, x, v, w, p, history, cp, params, system):
    """Gravel against pillars: gap (ng, K) from the surface, n (ng, K, 3)."""
    ng = system.n_gravel
    r, m = p.radius[:ng, None], p.mass[:ng, None]
    q = r - gap
    touching = q > 0
    v_rel = jnp.broadcast_to(v[:ng, None], n.shape)
    omega_rel = None
    if w is not None:
        v_rel = v_rel - cross(r[..., None] * w[:, None], n)
        omega_rel = jnp.broadcast_to(w[:, None], n.shape)
    m_eff = jnp.broadcast_to(m, q.shape)
    r_eff = jnp.broadcast_to(r, q.shape)
    geo = ContactGeometry(n, q, touching, v_rel, omega_rel, m_eff, r_eff, r, None)
    f, torque, _, hist = gravel_contact(geo, history, cp, system, params.dt)
    return f, torque, hist


def _water_pairs(x, v, p, nbrs, system, gate=None):
    """Overlap, sections and kinematics of water-water pairs (flat list, water indices)."""
    ng, nw = system.n_gravel, system.n_water
    ii, jj, valid, i_raw, j_raw, _ = _flat(nbrs, "ww", nw)
    xw, vw, rw = x[ng:], v[ng:], p.radius[ng:]
    x_i, x_j, v_i, v_j, r_i, r_j = xw[ii], xw[jj], vw[ii], vw[jj], rw[ii], rw[jj]
    d, n, ok = pair_geometry(x_i, x_j, valid)
    q, a_i, a_j = water.pair_section(d, r_i, r_j)
    touching = ok & (q > 0)
    q, a_i, a_j = (jnp.where(touching, t, 0.0) for t in (q, a_i, a_j))
    vn = _dot(v_i - v_j, n)
    r_bar = 0.5 * (r_i + r_j)
    return (ii, jj, i_raw, j_raw), n, q, a_i, a_j, touching, vn, r_bar


def _water_fixed(gap, n, v, r):
    q, a = water.wall_section(gap, r[:, None])
    return q, a, _dot(v[:, None], n)


def _water_gravel_drag(x, v, p, nbrs, params, system, gate=None, axis_name=None):
    """Drag on water from gravel partners per pair (P, 3), with (water, gravel) raw indices."""
    ng = system.n_gravel
    ii, jj, valid, i_raw, j_raw, _ = _flat(nbrs, "wg", ng)
    xw, vw, rw = x[ng:], v[ng:], p.radius[ng:]
    wp = params.water

    def law(ii, jj, valid):
        x_i, x_g, v_i, v_g, r_i, r_g = xw[ii], x[jj], vw[ii], v[jj], rw[ii], p.radius[jj]
        d, n, ok = pair_geometry(x_i, x_g, valid)
        touching = ok & (r_i + r_g - d > 0)
        u_n = _dot(v_i - v_g, n)
        f = drag.drag_force(wp.eta_g, wp.rho_w, 0.5 * (r_i + r_g), u_n, touching)[..., None] * n
        return (f,), ()

    (f,), _ = on_listed(law, gate, valid, ii, jj, valid, axis_name=axis_name)
    return f, i_raw, j_raw


def pillar_grids(system: System) -> dict:
    """Candidate grids of the scene's pillar contacts by their term's key (jdem.terms.TERMS):
    "gp" gravel, "wp" water on impermeable pillars, "wd" water on drag-only pillars (only
    those present); indices into the term's pillar subset."""
    grids = {}
    for t in terms.present(system, partner="pillar"):
        pillars = _pillar_subset(system, t.pillar_water)[1]
        reach = system.radius_max[KIND_NAMES.index(t.kinds[0])]
        if pillars:
            grids[t.key] = pillar_grid(pillars, system.domain_lo, system.domain_hi, reach)
    return grids


def _pillar_subset(system: System, water: str | None):
    """(global indices, pillars) of the pillars with the given water behaviour (None: all)."""
    chosen = [(i, pl) for i, pl in enumerate(system.pillars) if water in (None, pl.water)]
    return tuple(i for i, _ in chosen), tuple(pl for _, pl in chosen)


def _onto_pillars(f, cand, k):
    """Force of the particles on each of k pillars from per-slot forces on particles [N]."""
    return -_scatter(f, cand, k + 1)[:k]


def make_force_fn(system: System, axis_name=None):
    """Return ``force_fn(x, v, omega, history, nbrs, particles, params, gate=None) -> Forces``.

    ``gate``: a traced bool for :func:`stage` (default: one made from ``x``); the step
    passes one that is shared by the members of an ensemble. ``axis_name``: the vmap axis of
    an ensemble (:func:`jdem.staging.on_listed`), else None.
    """
    ng, nw = system.n_gravel, system.n_water
    planes, pillars = system.planes, system.pillars
    grids = pillar_grids(system)
    fixed_gravel_terms = [  # walls, then pillars (the table's order)
        t for t in terms.present(system, law="gravel-contact") if t.partner != "particle"
    ]

    def force_fn(x, v, w, history, nbrs, p, params, gate=None) -> Forces:
        dtype = x.dtype
        if gate is None:
            gate = x[0, 0] == x[0, 0]
        f_gravel = jnp.zeros((ng, 3), dtype)
        f_water = jnp.zeros((nw, 3), dtype)
        torque = jnp.zeros((ng, 3), dtype) if system.has(ROTATION) else None
        wall_force = jnp.zeros((len(planes), 3), dtype)
        pillar_force = jnp.zeros((len(pillars), 3), dtype)
        new_history = {}
        pressure = jnp.zeros((nw,), dtype)
        sums = _Sums()

        def add_torque(t, extra):
            return t if extra is None or t is None else t + extra

        if system.has(GRAVEL_GRAVEL):
            _, _, hist = _gravel_pairs(
                x, v, w, p, history, nbrs, params, system, gate, sums, axis_name
            )
            _store_history(new_history, "gg", hist, system)
        for term in fixed_gravel_terms:
            key, cp = term.key, params.contact[term.name]
            if term.partner == "plane":
                hist_w = _history_of(history, key)
                wall_g, hist = _gravel_walls(
                    x, v, w, p, hist_w, nbrs, cp, params, system, sums, axis_name
                )
                wall_force = wall_force + wall_g
            else:
                cand, gap, n = pillar_distance(x[:ng], grids[key])
                f, t, hist = _gravel_fixed(
                    gap, n, x, v, w, p, _history_of(history, key), cp, params, system
                )
                f_gravel = f_gravel + f.sum(1)
                torque = add_torque(torque, None if t is None else t.sum(1))
                pillar_force = pillar_force + _onto_pillars(f, cand, len(pillars))
            _store_history(new_history, key, hist, system)

        if nw:
            f_water, pressure, wall_w, pillar_w = _water_forces(
                x, v, p, nbrs, params, system, grids, gate, sums, axis_name
            )
            wall_force = wall_force + wall_w
            pillar_force = pillar_force + pillar_w

        force = jnp.concatenate([f_gravel, f_water]) + sums.total("force", system.n, dtype)
        if torque is not None:
            torque = torque + sums.total("torque", ng, dtype)
        return Forces(force, torque, new_history, wall_force, pillar_force, pressure)

    return force_fn


def _water_forces(x, v, p, nbrs, params, system, grids, gate=None, sums=None, axis_name=None):
    """Water terms: two-pass pressure model, walls, pillars and drag (MODEL.md §3-5).

    Pair forces go into ``sums`` (global particle indices). Returns the fixed-wall force on
    water (nw, 3), pressure (nw,), force on planes (P, 3) and on pillars (K, 3) [N, Pa].
    """
    ng, nw = system.n_gravel, system.n_water
    wp = params.water
    dtype = x.dtype
    xw, vw, rw = x[ng:], v[ng:], p.radius[ng:]
    f_water = jnp.zeros((nw, 3), dtype)
    wall_force = jnp.zeros((len(system.planes), 3), dtype)
    pillar_force = jnp.zeros((len(system.pillars), 3), dtype)

    # Pass 1: volume loss over every pressure contact (eq 5), then pressure (eq 4).
    volume_loss = jnp.zeros((nw,), dtype)
    if system.has(WATER_WATER):
        (ii, jj, i_raw, j_raw), n_ww, q, a_i, a_j, touching, vn, r_bar = _water_pairs(
            x, v, p, nbrs, system, gate
        )
        volume_loss = volume_loss + segment_sum(
            jnp.concatenate([a_i * q, a_j * q]), jnp.concatenate([i_raw, j_raw]), nw
        )
    fixed = []
    if system.has(WATER_WALL):
        fixed.append((None, *plane_distance(xw, system.planes)))
    if "wp" in grids:
        fixed.append(pillar_distance(xw, grids["wp"]))
    fixed = [(cand, n, *_water_fixed(gap, n, vw, rw)) for cand, gap, n in fixed]
    for *_, q_f, a_f, _ in fixed:
        volume_loss = volume_loss + jnp.sum(a_f * q_f, 1)
    pressure = water.pressure(volume_loss, rw, wp.modulus)

    # Pass 2: pair forces (eq 1) and normal damping (second eq 6).
    if system.has(WATER_WATER):
        p_i, p_j = pressure[ii], pressure[jj]
        mag = water.pair_pressure_force(a_i, a_j, p_i, p_j)
        mag = mag + water.damping_force(wp.eta_w, r_bar, vn, touching)
        (f,) = stage(gate, mag[..., None] * n_ww)
        sums.add("force", f, ng + i_raw)
        sums.add("force", -f, ng + j_raw)
    impermeable, _ = _pillar_subset(system, "impermeable")
    for cand, n, q_f, a_f, vn_f in fixed:
        mag = a_f * pressure[:, None] + water.damping_force(wp.eta_w, rw[:, None], vn_f, q_f > 0)
        f = mag[..., None] * n
        f_water = f_water + f.sum(1)
        if cand is None:
            wall_force = wall_force - f.sum(0)
        else:
            on = _onto_pillars(f, cand, len(impermeable))
            pillar_force = pillar_force.at[jnp.asarray(impermeable, jnp.int32)].add(on)

    if "wd" in grids:
        drag_only, sel = _pillar_subset(system, "drag")
        cand, gap, n = pillar_distance(xw, grids["wd"])
        r_p = jnp.asarray([pl.radius for pl in sel] + [0.0], dtype)[cand]
        mag = drag.drag_force(
            wp.eta_g, wp.rho_w, 0.5 * (rw[:, None] + r_p), _dot(vw[:, None], n), gap < rw[:, None]
        )
        f = mag[..., None] * n
        f_water = f_water + f.sum(1)
        pillar_force = pillar_force.at[jnp.asarray(drag_only, jnp.int32)].add(
            _onto_pillars(f, cand, len(sel))
        )

    if system.has(WATER_GRAVEL):
        f, i_raw, j_raw = _water_gravel_drag(x, v, p, nbrs, params, system, gate, axis_name)
        sums.add("force", f, ng + i_raw)
        sums.add("force", -f, j_raw)
    return f_water, pressure, wall_force, pillar_force
