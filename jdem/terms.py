"""The interaction terms of docs/MODEL.md, declared once: :data:`TERMS`, one row per term.

Each row names the term, the condition for its presence in a scene (from the particle counts,
the geometry and the contact coefficients, decided once on the host) and its implementation:
a function ``force(term, inputs, totals)`` that adds the term's forces, torques, forces on the
walls and contact history to :class:`jdem.forces.Totals`. Adding a term is one row and one
function here. The table is read by the scene builder (:func:`select_terms`,
:func:`list_cutoffs`), the initial state (history slots), the force assembly
(:func:`jdem.forces.make_force_fn`, which compiles exactly the scene's terms), the step-time
profiler (``benchmarks/speed.py --profile``) and the stability estimate (:mod:`jdem.timestep`).

Laws, and how the assembly runs their terms:

- "gravel-contact" (docs/MODEL.md §2, §6): spring-dashpot contacts with history, first; the
  logs' terms (§6b, kinds "wood") are of this law, on the spheres of each log's chain;
- "water-pressure" (§3-4): two passes over all of them, as a particle's pressure sums its
  volume loss over every pressure contact: the implementation adds its volume loss and
  returns the function of the pressures (nw,) [Pa] that adds its forces;
- "drag" (§5), after the pressure;
- "modifier": no implementation of its own, it changes the gravel contact law (tangential
  history, rotation, rolling resistance).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import jax.numpy as jnp

from jdem.batching import segment_sum
from jdem.contact import drag, gravel, water
from jdem.contact.gravel import ContactGeometry, history_of, store_history
from jdem.contact.pairs import (
    dot,
    listed_pairs,
    pair_geometry,
    slot_gather,
    slot_scatter,
)
from jdem.geometry import (
    cross,
    pillar_distance,
    plane_arrays,
    plane_distance,
)
from jdem.neighbors import WALLS
from jdem.staging import on_listed, stage
from jdem.system import (
    GRAVEL_GRAVEL,
    GRAVEL_PILLAR,
    GRAVEL_WALL,
    ROLLING,
    ROTATION,
    TANGENTIAL,
    WATER_GRAVEL,
    WATER_PILLAR,
    WATER_PILLAR_DRAG,
    WATER_WALL,
    WATER_WATER,
    WATER_WOOD,
    WATER_WOOD_DRAG,
    WOOD_GRAVEL,
    WOOD_PILLAR,
    WOOD_WALL,
    WOOD_WOOD,
)


@dataclasses.dataclass(frozen=True)
class SceneFacts:
    """What term selection looks at: counts, geometry and the completed contact tables."""

    n_gravel: int
    n_water: int
    planes: tuple
    pillars: tuple
    raw_contact: dict
    n_logs: int = 0
    log_water: tuple = ()


def _friction(facts) -> bool:
    return any(
        c["mu"] > 0 and (c["kt"] > 0 or c["law"] == "hertz") for c in facts.raw_contact.values()
    )


def _rolling(facts) -> bool:
    return any(c["rolling_friction"] > 0 for c in facts.raw_contact.values())


def _pillars_of(water: str):
    return lambda facts: any(p.water == water for p in facts.pillars)


@dataclasses.dataclass(frozen=True)
class Term:
    """One interaction term.

    name: its name in ``System.terms`` (and, for gravel contacts, in ``[contact]``).
    kinds: the element kinds it couples, "gravel" / "water" / "wood" (the row kind first).
    partner: "particle" (a pair list: of particles, or with the logs' chain spheres or
      capsules), "plane", "pillar" or None (a modifier of the gravel contact law: tangential
      history, rotation, rolling resistance).
    key: the pair list ("gg", "ww", "wg"; the logs' "lg", "ll", "wl"), pillar candidate grid
      ("gp", "wp", "wd", "lp") or gravel-plane list ("gw",
      :func:`jdem.neighbors.walls.wall_search`) it reads; also the key of its history slots
      ("lw", the logs on every plane, reads no list).
    law: "gravel-contact", "water-pressure", "drag" or "modifier" (see the module docstring).
    selected: whether a scene (:class:`SceneFacts`) has it.
    force: its implementation, ``force(term, inputs, totals)`` (None for a modifier).
    pillar_water: the pillars it acts on by their ``water`` behaviour (None: all).
    """

    name: str
    kinds: tuple[str, ...]
    partner: str | None
    key: str | None
    law: str
    selected: Callable[[SceneFacts], bool]
    force: Callable | None
    pillar_water: str | None = None


# --------------------------------------------------------------------------- gravel contacts


def gravel_gravel(term, c, out):
    """Gravel-gravel contacts on the flat "gg" list: forces and torques on both partners, the
    history at each pair's slot."""
    ng = c.system.n_gravel
    x, v, w, p = c.x, c.v, c.w, c.p
    ii, jj, valid, i_raw, j_raw, slot = listed_pairs(c.nbrs, term.key, ng)
    r, m = p.radius[:ng], p.mass[:ng]
    xi_hist = history_of(c.history, term.key)

    def law(ii, jj, valid, slot):
        hist_in = tuple(slot_gather(h, slot) for h in xi_hist)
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
        f, t_i, t_j, hist = gravel.gravel_contact(
            geo, hist_in, c.params.contact[term.name], c.system, c.params.dt
        )
        return (f, t_i, t_j), hist

    (f, t_i, t_j), hist = on_listed(law, c.gate, valid, ii, jj, valid, slot, axis_name=c.axis_name)
    hist = tuple(slot_scatter(new, slot, old) for new, old in zip(hist, xi_hist, strict=True))
    out.add("force", f, i_raw)
    out.add("force", -f, j_raw)
    if t_i is not None:
        out.add("torque", t_i, i_raw)
        out.add("torque", t_j, j_raw)
    store_history(out.history, term.key, hist, c.system)


def gravel_wall(term, c, out):
    """Gravel on planes, on the (particle, plane) entries of the "gw" list (those that can
    touch before the next rebuild, :func:`jdem.neighbors.walls.wall_search`).

    The history stays dense, (n_gravel, planes, 3), read and written at slot particle x planes
    + plane (no remap at a rebuild; an entry that left the list is out of contact, so its
    history is zero). The particles' force on each plane goes to ``out.wall_force`` [N].
    """
    x, v, w, p = c.x, c.v, c.w, c.p
    history = history_of(c.history, term.key)
    cp = c.params.contact[term.name]
    k_n = len(c.system.planes)
    i, k, valid, i_sum, k_sum, slot = listed_pairs(c.nbrs, WALLS, k_n)
    points, normals = plane_arrays(c.system.planes, x.dtype)

    def law(i, k, valid, slot):
        n = normals[k]
        r, m = p.radius[i], p.mass[i]
        q = r - dot(x[i] - points[k], n)
        touching = valid & (q > 0)
        v_rel = v[i]
        omega_rel = None
        if w is not None:
            v_rel = v_rel - cross(r[..., None] * w[i], n)
            omega_rel = w[i]
        hist_in = tuple(slot_gather(h, slot) for h in history)
        geo = ContactGeometry(n, q, touching, v_rel, omega_rel, m, r, r, None)
        f, torque, _, hist = gravel.gravel_contact(geo, hist_in, cp, c.system, c.params.dt)
        return (), (f, torque, hist)  # unstaged: staging the wall law was slower

    _, (f, torque, hist) = on_listed(law, None, valid, i, k, valid, slot, axis_name=c.axis_name)
    hist = tuple(slot_scatter(new, slot, old) for new, old in zip(hist, history, strict=True))
    out.add("force", f, i_sum)
    if torque is not None:
        out.add("torque", torque, i_sum)
    out.wall_force = out.wall_force + -segment_sum(f, k_sum, k_n)
    store_history(out.history, term.key, hist, c.system)


def gravel_on_fixed(gap, n, x, v, w, p, history, cp, params, system):
    """Gravel against fixed partners, dense: gap (ng, K) [m] from the surface, n (ng, K, 3).

    Returns force (ng, K, 3) [N], torque (ng, K, 3) [N m] or None, and the new history."""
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
    f, torque, _, hist = gravel.gravel_contact(geo, history, cp, system, params.dt)
    return f, torque, hist


def gravel_pillar(term, c, out):
    """Gravel on pillars, on the candidates of the "gp" grid; the force on each pillar goes
    to ``out.pillar_force`` [N]."""
    ng = c.system.n_gravel
    cp = c.params.contact[term.name]
    cand, gap, n = pillar_distance(c.x[:ng], c.grids[term.key])
    f, t, hist = gravel_on_fixed(
        gap, n, c.x, c.v, c.w, c.p, history_of(c.history, term.key), cp, c.params, c.system
    )
    out.f_gravel = out.f_gravel + f.sum(1)
    if t is not None:  # present with rotation: the torque sum exists
        out.torque = out.torque + t.sum(1)
    out.pillar_force = out.pillar_force + onto_pillars(f, cand, len(c.system.pillars))
    store_history(out.history, term.key, hist, c.system)


# --------------------------------------------------------------------------- water pressure


def water_water(term, c, out):
    """Water-water pressure contacts on the flat "ww" list: pass 1 adds each pair's volume
    loss to both partners (eq 5); pass 2 the pressure force (eqs 1-2) and normal damping
    (second eq 6), staged, to both."""
    ng, nw = c.system.n_gravel, c.system.n_water
    ii, jj, valid, i_raw, j_raw, _ = listed_pairs(c.nbrs, term.key, nw)
    xw, vw, rw = c.water
    x_i, x_j, v_i, v_j, r_i, r_j = xw[ii], xw[jj], vw[ii], vw[jj], rw[ii], rw[jj]
    d, n, ok = pair_geometry(x_i, x_j, valid)
    q, a_i, a_j = water.pair_section(d, r_i, r_j)
    touching = ok & (q > 0)
    q, a_i, a_j = (jnp.where(touching, t, 0.0) for t in (q, a_i, a_j))
    vn = dot(v_i - v_j, n)
    r_bar = 0.5 * (r_i + r_j)
    out.volume_loss = out.volume_loss + segment_sum(
        jnp.concatenate([a_i * q, a_j * q]), jnp.concatenate([i_raw, j_raw]), nw
    )

    def forces(pressure):
        p_i, p_j = pressure[ii], pressure[jj]
        mag = water.pair_pressure_force(a_i, a_j, p_i, p_j)
        mag = mag + water.damping_force(c.params.water.eta_w, r_bar, vn, touching)
        (f,) = stage(c.gate, mag[..., None] * n)
        out.add("force", f, ng + i_raw)
        out.add("force", -f, ng + j_raw)

    return forces


def _water_on_fixed(gap, n, c, out):
    """A fixed pressure partner of every water particle, dense: gap (nw, K) [m], n (nw, K, 3).

    Pass 1 adds the volume loss; returns pass 2, which adds the pressure and damping force to
    the water particles and returns it per slot (nw, K, 3) [N]."""
    _, vw, rw = c.water
    q, a = water.wall_section(gap, rw[:, None])
    vn = dot(vw[:, None], n)
    out.volume_loss = out.volume_loss + jnp.sum(a * q, 1)

    def forces(pressure):
        mag = a * pressure[:, None] + water.damping_force(
            c.params.water.eta_w, rw[:, None], vn, q > 0
        )
        f = mag[..., None] * n
        out.f_water = out.f_water + f.sum(1)
        return f

    return forces


def water_wall(term, c, out):
    """Water on planes (docs/MODEL.md §4: the wall is a partner with delta_i = q); the force on
    each plane goes to ``out.wall_force`` [N]."""
    gap, n = plane_distance(c.water[0], c.system.planes)
    on_water = _water_on_fixed(gap, n, c, out)

    def forces(pressure):
        out.wall_force = out.wall_force - on_water(pressure).sum(0)

    return forces


def water_pillar(term, c, out):
    """Water on impermeable pillars (a pressure partner, as a wall), on the "wp" grid."""
    cand, gap, n = pillar_distance(c.water[0], c.grids[term.key])
    on_water = _water_on_fixed(gap, n, c, out)
    chosen, _ = pillar_subset(c.system, term.pillar_water)

    def forces(pressure):
        on = onto_pillars(on_water(pressure), cand, len(chosen))
        out.pillar_force = out.pillar_force.at[jnp.asarray(chosen, jnp.int32)].add(on)

    return forces


def water_wood(term, c, out):
    """Water on impermeable logs (docs/MODEL.md §6b) on the "wl" list: each log's capsule a
    pressure partner as a wall is (§4), moving at its nearest surface point's velocity; the
    reaction acts on the log at that point."""
    w, (_, vw, rw) = c.water_logs, c.water
    r = rw[w.i]
    gap = jnp.where(c.logs.bodies.impermeable[w.j], w.gap, 1.0)  # drag-only logs: out of reach
    q, a = water.wall_section(gap, r)
    vn = dot(vw[w.i] - w.v_point, w.n)
    out.volume_loss = out.volume_loss + segment_sum(a * q, w.i_sum, c.system.n_water)

    def forces(pressure):
        mag = a * pressure[w.i] + water.damping_force(c.params.water.eta_w, r, vn, q > 0)
        _water_log_forces(mag, w, c, out)

    return forces


def _water_log_forces(mag, w, c, out):
    """Force magnitudes ``mag`` (P,) [N] along n on the water particles of the water-log
    pairs ``w`` (:class:`jdem.forces.WaterLogPairs`), the reaction on the logs at the levers:
    force and torque about the centre. Staged (:func:`jdem.staging.stage`): fused into its
    sums, the law ran once per use."""
    (f,) = stage(c.gate, mag[..., None] * w.n)
    out.add("force", f, c.system.n_gravel + w.i_sum)
    nl = c.system.n_logs
    out.add_log_bodies(-segment_sum(f, w.j_sum, nl), -segment_sum(cross(w.lever, f), w.j_sum, nl))


# --------------------------------------------------------------------------- drag


def water_pillar_drag(term, c, out):
    """Drag on water from drag-only pillars (eq 7 with the pillar as the partner), "wd" grid."""
    wp = c.params.water
    xw, vw, rw = c.water
    chosen, sel = pillar_subset(c.system, term.pillar_water)
    cand, gap, n = pillar_distance(xw, c.grids[term.key])
    r_p = jnp.asarray([pl.radius for pl in sel] + [0.0], xw.dtype)[cand]
    mag = drag.drag_force(
        wp.eta_g, wp.rho_w, 0.5 * (rw[:, None] + r_p), dot(vw[:, None], n), gap < rw[:, None]
    )
    f = mag[..., None] * n
    out.f_water = out.f_water + f.sum(1)
    on = onto_pillars(f, cand, len(sel))
    out.pillar_force = out.pillar_force.at[jnp.asarray(chosen, jnp.int32)].add(on)


def water_gravel_drag(term, c, out):
    """Drag between water and gravel partners (eq 7) on the flat "wg" list."""
    ng = c.system.n_gravel
    x, v, p = c.x, c.v, c.p
    ii, jj, valid, i_raw, j_raw, _ = listed_pairs(c.nbrs, term.key, ng)
    xw, vw, rw = c.water
    wp = c.params.water

    def law(ii, jj, valid):
        x_i, x_g, v_i, v_g, r_i, r_g = xw[ii], x[jj], vw[ii], v[jj], rw[ii], p.radius[jj]
        d, n, ok = pair_geometry(x_i, x_g, valid)
        touching = ok & (r_i + r_g - d > 0)
        u_n = dot(v_i - v_g, n)
        f = drag.drag_force(wp.eta_g, wp.rho_w, 0.5 * (r_i + r_g), u_n, touching)[..., None] * n
        return (f,), ()

    (f,), _ = on_listed(law, c.gate, valid, ii, jj, valid, axis_name=c.axis_name)
    out.add("force", f, ng + i_raw)
    out.add("force", -f, j_raw)


# --------------------------------------------------------------------------- logs


def wood_on_fixed(gap, n, c, history, cp):
    """The logs' chain spheres against fixed partners, dense: gap (nl S, K) [m] from the
    surface, n (nl S, K, 3). Returns force (nl S, K, 3) [N] on the spheres, their torque
    (nl S, K, 3) [N m] about their own centres or None, and the new history."""
    s = c.logs
    r = s.radius[:, None]
    q = r - gap
    touching = (q > 0) & s.present[:, None]
    v_rel = s.velocity[:, None] - cross(r[..., None] * s.omega[:, None], n)
    omega_rel = jnp.broadcast_to(s.omega[:, None], n.shape)
    m_eff = jnp.broadcast_to(s.mass[:, None], q.shape)
    r_eff = jnp.broadcast_to(r, q.shape)
    geo = ContactGeometry(n, q, touching, v_rel, omega_rel, m_eff, r_eff, r, None)
    f, torque, _, hist = gravel.gravel_contact(geo, history, cp, c.system, c.params.dt)
    return f, torque, hist


def wood_wall(term, c, out):
    """The logs' chain spheres on planes (dense: every sphere, every plane); their force on
    each plane goes to ``out.wall_force`` [N]."""
    gap, n = plane_distance(c.logs.centre, c.system.planes)
    cp = c.params.contact[term.name]
    f, t, hist = wood_on_fixed(gap, n, c, history_of(c.history, term.key), cp)
    out.add_logs(f.sum(1), None if t is None else t.sum(1))
    out.wall_force = out.wall_force - f.sum(0)
    store_history(out.history, term.key, hist, c.system)


def wood_pillar(term, c, out):
    """The logs' chain spheres on pillars, on the candidates of the "lp" grid; the force on
    each pillar goes to ``out.pillar_force`` [N]."""
    cand, gap, n = pillar_distance(c.logs.centre, c.grids[term.key])
    cp = c.params.contact[term.name]
    f, t, hist = wood_on_fixed(gap, n, c, history_of(c.history, term.key), cp)
    out.add_logs(f.sum(1), None if t is None else t.sum(1))
    out.pillar_force = out.pillar_force + onto_pillars(f, cand, len(c.system.pillars))
    store_history(out.history, term.key, hist, c.system)


def _sphere_contacts(i, j, valid, history, term, c):
    """Gravel-law contacts of chain spheres ``i`` with partner spheres ``j`` (broadcasting):
    each a tuple (centre, velocity, angular velocity or None, radius, mass); ``valid`` their
    shape; ``history`` theirs (:func:`jdem.contact.gravel.history_of`). Returns the force on
    i (..., 3) [N], the torques on i and j (or None) and the new history."""
    (x_i, v_i, w_i, r_i, m_i), (x_j, v_j, w_j, r_j, m_j) = i, j
    d, n, ok = pair_geometry(x_i, x_j, valid)
    q = r_i + r_j - d
    spin = r_i[..., None] * w_i
    omega_rel = jnp.broadcast_to(w_i, n.shape)
    if w_j is not None:
        spin = spin + r_j[..., None] * w_j
        omega_rel = omega_rel - w_j
    v_rel = v_i - v_j - cross(spin, n)
    shape = q.shape
    geo = ContactGeometry(
        n, q, ok & (q > 0), v_rel, omega_rel, jnp.broadcast_to(m_i * m_j / (m_i + m_j), shape),
        jnp.broadcast_to(r_i * r_j / (r_i + r_j), shape), jnp.broadcast_to(r_i, shape),
        jnp.broadcast_to(r_j, shape),
    )  # fmt: skip
    return gravel.gravel_contact(geo, history, c.params.contact[term.name], c.system, c.params.dt)


def _chain(s, index=slice(None)):
    """(centre, velocity, angular velocity, radius, mass) of the chain spheres ``index``."""
    return s.centre[index], s.velocity[index], s.omega[index], s.radius[index], s.mass[index]


def _listed_spheres(term, c, partner, n_partners):
    """Gravel-law contacts on the flat list of ``term`` (chain-sphere rows); ``partner(jj)``
    gives the partners ``jj``: ((centre, velocity, angular velocity or None, radius, mass),
    whether present); ``n_partners``: the list's pad value. Returns the staged per-pair force on the
    chain sphere (P, 3) [N] and the torques on both (or None), the row and partner indices for
    segment sums, and the new per-slot history."""
    s = c.logs
    ii, jj, valid, i_raw, j_raw, slot = listed_pairs(c.nbrs, term.key, n_partners)
    history = history_of(c.history, term.key)

    def law(ii, jj, valid, slot):
        hist_in = tuple(slot_gather(h, slot) for h in history)
        spheres, present = partner(jj)
        valid = valid & s.present[ii] & present
        f, t_i, t_j, hist = _sphere_contacts(_chain(s, ii), spheres, valid, hist_in, term, c)
        return (f, t_i, t_j), hist

    (f, t_i, t_j), hist = on_listed(law, c.gate, valid, ii, jj, valid, slot, axis_name=c.axis_name)
    hist = tuple(slot_scatter(new, slot, old) for new, old in zip(hist, history, strict=True))
    return f, t_i, t_j, i_raw, j_raw, hist


def wood_gravel(term, c, out):
    """The logs' chain spheres against gravel on the flat "lg" list (chain-sphere rows, gravel
    partners, d < r_i + r_j + skin at the last rebuild); the gravel gets the opposite force
    and its own torque."""
    ng, n_s = c.system.n_gravel, c.system.n_spheres
    w = c.w

    def gravel_spheres(jj):
        return (c.x[jj], c.v[jj], None if w is None else w[jj], c.p.radius[jj], c.p.mass[jj]), True

    f, t_i, t_j, i_raw, j_raw, hist = _listed_spheres(term, c, gravel_spheres, ng)
    out.add_logs(segment_sum(f, i_raw, n_s), None if t_i is None else segment_sum(t_i, i_raw, n_s))
    out.add("force", -f, j_raw)
    if t_j is not None and out.torque is not None:
        out.add("torque", t_j, j_raw)
    store_history(out.history, term.key, hist, c.system)


def wood_wood(term, c, out):
    """Chain spheres of two different logs on the flat "ll" list (each pair once, the log of
    the partner after the row's, :func:`jdem.neighbors.species.lowest_partner`)."""
    s, n_s = c.logs, c.system.n_spheres

    def partner(jj):
        return _chain(s, jj), s.present[jj]

    f, t_i, t_j, i_raw, j_raw, hist = _listed_spheres(term, c, partner, n_s)
    both = jnp.concatenate([i_raw, j_raw])
    torque = None if t_i is None else segment_sum(jnp.concatenate([t_i, t_j]), both, n_s)
    out.add_logs(segment_sum(jnp.concatenate([f, -f]), both, n_s), torque)
    store_history(out.history, term.key, hist, c.system)


def water_wood_drag(term, c, out):
    """Drag between water and the logs (eq 7, the log's capsule the partner, r_bar the mean
    of the two radii) on the "wl" list, with the nearest surface point's velocity."""
    wp, w, (_, vw, rw) = c.params.water, c.water_logs, c.water
    r = rw[w.i]
    r_bar = 0.5 * (r + c.logs.bodies.radius[w.j])
    u_n = dot(vw[w.i] - w.v_point, w.n)
    _water_log_forces(drag.drag_force(wp.eta_g, wp.rho_w, r_bar, u_n, w.gap < r), w, c, out)


# --------------------------------------------------------------------------- pillars


def pillar_subset(system, behaviour: str | None):
    """(global indices, pillars) of the pillars with the given water behaviour (None: all)."""
    chosen = [(i, pl) for i, pl in enumerate(system.pillars) if behaviour in (None, pl.water)]
    return tuple(i for i, _ in chosen), tuple(pl for _, pl in chosen)


def onto_pillars(f, cand, k):
    """Force of the particles on each of k pillars from per-slot forces f (n, slots, 3) on the
    particles at candidates ``cand`` (n, slots) (k: empty) [N]."""
    flat = f.reshape((-1,) + f.shape[2:])
    return -segment_sum(flat, cand.reshape(-1), k + 1)[:k]


TERMS = (
    Term(GRAVEL_GRAVEL, ("gravel", "gravel"), "particle", "gg", "gravel-contact",
         lambda f: f.n_gravel > 1, gravel_gravel),
    Term(GRAVEL_WALL, ("gravel",), "plane", WALLS, "gravel-contact",
         lambda f: f.n_gravel > 0 and bool(f.planes), gravel_wall),
    Term(GRAVEL_PILLAR, ("gravel",), "pillar", "gp", "gravel-contact",
         lambda f: f.n_gravel > 0 and bool(f.pillars), gravel_pillar),
    Term(TANGENTIAL, ("gravel",), None, None, "modifier",
         lambda f: f.n_gravel + f.n_logs > 0 and _friction(f), None),
    Term(ROLLING, ("gravel",), None, None, "modifier",
         lambda f: f.n_gravel + f.n_logs > 0 and _rolling(f), None),
    Term(ROTATION, ("gravel",), None, None, "modifier",
         lambda f: f.n_gravel > 0 and (_friction(f) or _rolling(f)), None),
    Term(WATER_WATER, ("water", "water"), "particle", "ww", "water-pressure",
         lambda f: f.n_water > 1, water_water),
    Term(WATER_WALL, ("water",), "plane", None, "water-pressure",
         lambda f: f.n_water > 0 and bool(f.planes), water_wall),
    Term(WATER_PILLAR, ("water",), "pillar", "wp", "water-pressure",
         lambda f: f.n_water > 0 and _pillars_of("impermeable")(f), water_pillar, "impermeable"),
    Term(WATER_PILLAR_DRAG, ("water",), "pillar", "wd", "drag",
         lambda f: f.n_water > 0 and _pillars_of("drag")(f), water_pillar_drag, "drag"),
    Term(WATER_GRAVEL, ("water", "gravel"), "particle", "wg", "drag",
         lambda f: f.n_water > 0 and f.n_gravel > 0, water_gravel_drag),
    Term(WATER_WOOD, ("water", "wood"), "particle", "wl", "water-pressure",
         lambda f: f.n_water > 0 and "impermeable" in f.log_water, water_wood),
    Term(WATER_WOOD_DRAG, ("water", "wood"), "particle", "wl", "drag",
         lambda f: f.n_water > 0 and f.n_logs > 0, water_wood_drag),
    Term(WOOD_WALL, ("wood",), "plane", "lw", "gravel-contact",
         lambda f: f.n_logs > 0 and bool(f.planes), wood_wall),
    Term(WOOD_PILLAR, ("wood",), "pillar", "lp", "gravel-contact",
         lambda f: f.n_logs > 0 and bool(f.pillars), wood_pillar),
    Term(WOOD_GRAVEL, ("wood", "gravel"), "particle", "lg", "gravel-contact",
         lambda f: f.n_logs > 0 and f.n_gravel > 0, wood_gravel),
    Term(WOOD_WOOD, ("wood", "wood"), "particle", "ll", "gravel-contact",
         lambda f: f.n_logs > 1, wood_wood),
)  # fmt: skip
BY_NAME = {t.name: t for t in TERMS}
MODIFIERS = frozenset(t.name for t in TERMS if t.law == "modifier")


def select_terms(
    ng: int, nw: int, planes, pillars, raw_contact: dict, n_logs: int = 0, log_water=()
) -> frozenset:
    """The terms of a scene with ``ng`` gravel and ``nw`` water particles and ``n_logs`` logs.

    Args:
      ng, nw, n_logs: element counts.
      planes, pillars: the scene's walls and pillars (jdem.system.Plane, Pillar).
      raw_contact: the completed contact tables per contact pair (jdem.materials).
      log_water: the logs' water behaviours, "impermeable" or "drag" (docs/MODEL.md §6b).
    """
    facts = SceneFacts(ng, nw, tuple(planes), tuple(pillars), raw_contact, n_logs, tuple(log_water))
    return frozenset(t.name for t in TERMS if t.selected(facts))


def present(system, **match) -> tuple[Term, ...]:
    """The rows of ``system``'s terms whose fields equal ``match`` (e.g. ``partner="pillar"``)."""
    return tuple(
        t for t in TERMS if system.has(t.name) and all(getattr(t, k) == v for k, v in match.items())
    )


def list_cutoffs(
    terms, r_gravel: float, r_water: float, r_wood: float = 0.0
) -> tuple[tuple[str, float], ...]:
    """Contact range of each pair list the terms need [m]: "gg", "ww", "wg", "lg", "ll", "wl".

    ``r_gravel``, ``r_water``, ``r_wood``: the largest radius of each kind [m] (0 when
    absent; the logs': their chain spheres').
    """
    reach = {"gravel": r_gravel, "water": r_water, "wood": r_wood}
    cutoffs = {
        t.key: sum(reach[k] for k in t.kinds)
        for t in TERMS
        if t.partner == "particle" and t.name in terms
    }  # the water-log terms share "wl"
    return tuple(cutoffs.items())
