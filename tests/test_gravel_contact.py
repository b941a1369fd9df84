"""Gravel contact laws against closed-form results (docs/MODEL.md §6-7).

Covers: normal impacts of two spheres and of a sphere on a wall (restitution and contact
duration of the linear spring-dashpot, unclipped and with the no-tension clip), tangential
history across neighbour-list rebuilds, which terms a scene compiles, and both precisions.
"""

from __future__ import annotations

import functools
import math

import jax
import jax.extend
import jax.numpy as jnp
import numpy as np
import pytest

import jdem
from jdem import integrate, neighbors
from jdem.contact import gravel as gravel_law
from jdem.system import GRAVEL_PILLAR, ROTATION, TANGENTIAL

pytestmark = pytest.mark.filterwarnings(
    "ignore:scatter inputs have incompatible types:FutureWarning"
)

R = 0.005  # sphere radius [m]
KN = 1e4  # gravel-gravel normal stiffness [N/m]
KN_WALL = 2e4  # gravel-wall stiffness, different so that the wall table is seen to be used [N/m]
V0 = 0.2  # normal approach speed [m/s]
STEPS_PER_CONTACT = 400  # dt = t_c / 400
N_FRAMES = int(1.6 * STEPS_PER_CONTACT)  # 20 steps of approach, the contact, then free flight
ZETAS = (0.05, 0.2, 0.5)


# --------------------------------------------------------------------------------------------
# Closed forms (independent of jdem's own helpers, which are checked against them below)
# --------------------------------------------------------------------------------------------


def analytic_unclipped(zeta):
    """e = exp(-pi zeta / sqrt(1 - zeta^2)) and omega0 * t_c = pi / sqrt(1 - zeta^2)."""
    return math.exp(-math.pi * zeta / math.sqrt(1 - zeta**2)), math.pi / math.sqrt(1 - zeta**2)


def analytic_clipped(zeta):
    """Restitution and omega0 * (force duration, overlap duration) of the no-tension model.

    With beta = zeta omega0, omega = omega0 sqrt(1 - zeta^2), the overlap is
    x(t) = (v0/omega) exp(-beta t) sin(omega t) until k x + c x' = 0, i.e.
    tan(omega t) = -2 beta omega / (omega^2 - beta^2) (root in (pi/2, pi) for zeta < 1/sqrt 2,
    atan2 keeps the right branch for any zeta < 1). Then the force is zero and the spheres leave
    at the constant speed |x'(t_end)| = e v0, so the overlap closes x(t_end)/(e v0) later.
    Everything is returned in units of 1/omega0 (times) and v0 (speeds).
    """
    beta, omega = zeta, math.sqrt(1 - zeta**2)
    t_end = (math.pi - math.atan2(2 * beta * omega, omega**2 - beta**2)) / omega
    decay = math.exp(-beta * t_end)
    e = -decay * (math.cos(omega * t_end) - beta / omega * math.sin(omega * t_end))
    x_end = decay * math.sin(omega * t_end) / omega
    return e, t_end, t_end + x_end / e


def test_closed_forms_and_jdem_helpers():
    # The clipped model never pulls, so it loses less energy than the unclipped one, its force
    # ends before pi/omega and (leaving faster, unbraked by tension) its overlap closes sooner
    # than the unclipped one's; both tend to e = 1, t = pi/omega0 without damping. jdem's
    # helpers follow docs/MODEL.md §6.
    for zeta in ZETAS:
        e, tc = analytic_unclipped(zeta)
        e_clip, t_end, t_sep = analytic_clipped(zeta)
        assert e < e_clip < 1
        assert t_end < t_sep < tc
        # (rel 1e-6: the helpers compute in JAX's default dtype, float32 unless x64 is on)
        assert float(gravel_law.restitution(zeta)) == pytest.approx(e, rel=1e-6)
        assert float(gravel_law.contact_duration(KN, 1.0, zeta)) == pytest.approx(
            tc / math.sqrt(KN), rel=1e-6
        )
    e0, t_end0, t_sep0 = analytic_clipped(1e-9)
    assert e0 == pytest.approx(1.0, abs=1e-8) and t_end0 == pytest.approx(math.pi, rel=1e-8)


# --------------------------------------------------------------------------------------------
# Normal impacts
# --------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def impact(make_gravel, restart_at, with_contact):
    """``impact(target, clip, zeta, steps_per_contact)`` -> measurements (cached per module).

    One scene per (target, clip); zeta and dt are set in params, so every zeta reuses the
    compiled rollout.
    """
    scenes = {}

    def base(target, clip):
        if (target, clip) not in scenes:
            wall = target == "wall"
            scenes[target, clip] = make_gravel(
                count=1 if wall else 2,
                walls=["bed"] if wall else [],
                kn=KN,
                zeta=0.2,
                wall={"kn": KN_WALL},
                no_tension=clip,
                region={"min": [0.0, 0.0, 0.0], "max": [0.0202, 0.01, 0.01]},
            )
        return scenes[target, clip]

    @functools.cache
    def run(target, clip, zeta, steps_per_contact=STEPS_PER_CONTACT):
        scene = base(target, clip)
        return run_impact(scene, restart_at, with_contact, target, zeta, steps_per_contact)

    return run


def run_impact(scene, restart_at, with_contact, target, zeta, steps_per_contact):
    """Run one frictionless normal impact and measure it (float64, one frame per step).

    target "pair": two equal spheres approach head-on along x at +-V0/2 (m* = m/2, k = KN).
    target "wall": one sphere falls onto the bed at V0 (m* = m, k = KN_WALL, the gravel-wall
    table). dt = t_c / steps_per_contact. Returns measured and analytic numbers in a dict.
    """
    wall = target == "wall"
    m = float(scene.state.particles.mass[0])
    m_eff, k = (m, KN_WALL) if wall else (m / 2, KN)
    omega0 = math.sqrt(k / m_eff)
    e_lin, wtc = analytic_unclipped(zeta)
    dt = wtc / omega0 / steps_per_contact
    params = with_contact(scene.params, zeta_n=zeta, zeta_t=zeta).replace(
        dt=jnp.asarray(dt, scene.params.dt.dtype)
    )
    gap = 20.5 * V0 * dt  # contact starts between steps 20 and 21
    if wall:
        x = [[0.05, 0.05, R + gap]]
        v = [[0.0, 0.0, -V0]]
    else:
        x = [[0.04, 0.05, 0.05], [0.04 + 2 * R + gap, 0.05, 0.05]]
        v = [[V0 / 2, 0.0, 0.0], [-V0 / 2, 0.0, 0.0]]
    state = restart_at(scene, x, v)
    roll = jdem.compiled_rollout(scene.system, N_FRAMES * steps_per_contact // STEPS_PER_CONTACT)
    final, frames = roll(state, params)
    assert not bool(neighbors.overflowed(final.nbrs))
    pos, vel = np.asarray(frames.position), np.asarray(frames.velocity)
    t = np.asarray(frames.time)
    if wall:
        q, vn = R - pos[:, 0, 2], -vel[:, 0, 2]
    else:
        q = 2 * R - np.linalg.norm(pos[:, 1] - pos[:, 0], axis=1)
        vn = vel[:, 0, 0] - vel[:, 1, 0]  # approach speed, > 0 while closing
    inside = np.nonzero(q > 0)[0]
    i0, i1 = inside[0], inside[-1]
    assert 0 < i0 and i1 < len(q) - 10, "the contact must start and end inside the record"
    # Overlap start and end by linear interpolation between the frames around the crossings.
    t_start = t[i0 - 1] + (t[i0] - t[i0 - 1]) * (-q[i0 - 1]) / (q[i0] - q[i0 - 1])
    t_stop = t[i1] + (t[i1 + 1] - t[i1]) * q[i1] / (q[i1] - q[i1 + 1])
    # Force-active steps: velocity Verlet changes v over a step iff the force at either end of
    # it is non-zero, so n_changes - 1 steps of force, resolved to one step (t_c/400).
    changed = np.nonzero(np.abs(np.diff(vn)) > 0)[0]
    force_duration = (changed[-1] - changed[0]) * dt
    out = {
        "e": -vn[-1] / V0,
        "overlap_duration": t_stop - t_start,
        "force_duration": force_duration,
        "e_lin": e_lin,
        "tc": wtc / omega0,
        "dt": dt,
    }
    e_clip, t_end, t_sep = analytic_clipped(zeta)
    out.update(e_clip=e_clip, t_end=t_end / omega0, t_sep=t_sep / omega0)
    return out


@pytest.mark.parametrize("target", ["pair", "wall"])
@pytest.mark.parametrize("zeta", ZETAS)
def test_unclipped_restitution_and_duration(impact, target, zeta):
    """no_tension = false: the classical linear spring-dashpot results (docs/MODEL.md §6).

    Tolerances: velocity Verlet evaluates the dashpot with the half-step velocity, an O(dt)
    error of relative size ~ zeta * omega0 * dt in the damping rate; at dt = t_c/400 that moves
    e by <= 0.2 % (measured 0.19 % at zeta = 0.5) and t_c by <= 0.15 %. 1 % (e) and 2 % (t_c)
    therefore leave a wide margin while still catching a wrong c_n (a factor sqrt 2 in m* or
    c_n moves e by > 10 % at zeta = 0.2) or a wrong m* in t_c (41 %).
    """
    r = impact(target, False, zeta)
    assert r["e"] == pytest.approx(r["e_lin"], rel=0.01)
    assert r["overlap_duration"] == pytest.approx(r["tc"], rel=0.02)
    # Unclipped, the force lasts exactly as long as the overlap (it pulls at the end).
    assert r["force_duration"] == pytest.approx(r["tc"], rel=0.02)


@pytest.mark.parametrize("target", ["pair", "wall"])
@pytest.mark.parametrize("zeta", ZETAS)
def test_clipped_restitution_and_duration(impact, target, zeta):
    """no_tension = true (the default): force ends when k x + c x' = 0, see analytic_clipped.

    Same O(dt) error budget as the unclipped test (measured <= 0.22 % in e, <= 0.2 % in the
    durations at dt = t_c/400).
    """
    r = impact(target, True, zeta)
    assert r["e"] == pytest.approx(r["e_clip"], rel=0.01)
    assert r["force_duration"] == pytest.approx(r["t_end"], rel=0.02)
    assert r["overlap_duration"] == pytest.approx(r["t_sep"], rel=0.02)
    if zeta >= 0.2:  # the clip matters: clipped and unclipped differ by far more than 1 %
        assert r["e"] > 1.05 * r["e_lin"]


def test_restitution_error_is_first_order_in_dt(impact):
    """The small restitution error at zeta = 0.5 is discretisation, not model: it halves with dt.

    (First order: ratio 0.5; accept < 0.65 to allow the O(dt^2) remainder.)
    """
    coarse = impact("pair", False, 0.5)
    fine = impact("pair", False, 0.5, steps_per_contact=2 * STEPS_PER_CONTACT)
    err_coarse = abs(coarse["e"] / coarse["e_lin"] - 1)
    err_fine = abs(fine["e"] / fine["e_lin"] - 1)
    assert err_fine < 0.65 * err_coarse
    assert err_fine < 2e-3


# --------------------------------------------------------------------------------------------
# Tangential history across neighbour-list rebuilds
# --------------------------------------------------------------------------------------------


def test_remap_history_by_partner():
    """remap_history moves each contact's displacement to its partner's new slot."""
    pad = 5
    h = jnp.asarray(np.arange(1.0, 19.0).reshape(2, 3, 3))  # rows 0,1; slots 0..2
    idx_old = jnp.asarray([[1, 3, pad], [0, pad, pad]])
    idx_new = jnp.asarray([[3, 4, 1, pad], [pad, pad, pad, pad]])  # reordered, new, dropped
    out = np.asarray(neighbors.remap_history(h, idx_old, idx_new, pad))
    assert out.shape == (2, 4, 3)
    np.testing.assert_array_equal(out[0, 0], h[0, 1])  # partner 3 moved from slot 1 to 0
    np.testing.assert_array_equal(out[0, 1], 0.0)  # partner 4 is new: no history
    np.testing.assert_array_equal(out[0, 2], h[0, 0])  # partner 1 moved from slot 0 to 2
    np.testing.assert_array_equal(out[0, 3], 0.0)  # empty slot
    np.testing.assert_array_equal(out[1], 0.0)  # partner 0 left the list: history dropped
    # Narrowing keeps the partners that remain.
    narrow = np.asarray(neighbors.remap_history(h, idx_old, jnp.asarray([[1], [0]]), pad))
    np.testing.assert_array_equal(narrow[:, 0], np.asarray(h[:, 0]))


HIST_S = 2e-6  # compression of each contact of the clamped pair [m]
HIST_STEPS = 1000


def history_run(make_scene, restart_at, skin):
    """Sliding-then-sticking gravel-gravel contact with a third sphere passing by.

    No gravity. Spheres A (index 0) and B (index 2) are squeezed between the left and right
    walls by HIST_S at each of their three contacts; A starts at 5 cm/s along x, so the A-B
    contact (and A's wall contact) slides, then sticks once both roll along their walls at a
    common speed. Sphere C (index 1) flies over A at 2 m/s, 50 um above contact, so it never
    touches anything but enters and leaves A's pair row when the skin is small: the A-B pair
    lives in A's row (half list, partner index > row) and C's index lies between A's and B's,
    so B's slot in A's row shifts from 0 to 1 and back, mid-contact.
    Returns per-step positions, the A-B tangential displacement found by partner id, A's row.
    """
    width = 4 * R - 3 * HIST_S
    # The lattice start (three spheres in a row along x, 10 um apart) gives every row a
    # neighbour, so the lists get slots (capacity 3 x occupancy) for the restart below.
    scene = make_scene(
        count=3,
        walls=["left", "right"],
        size=(0.1, width, 0.05),
        region={"min": [0, 0, 0], "max": [0.1, width, 0.05]},
        kn=KN,
        zeta=0.4,
        mu=0.5,
        skin=skin,
        capacity=3.0,
    )
    x0 = [
        [0.02, R - HIST_S, 0.02],  # A
        [0.0222, R + 1e-6, 0.02 + 2 * R + 5e-5],  # C
        [0.02, width - (R - HIST_S), 0.02],  # B
    ]
    v0 = [[0.05, 0, 0], [-2.0, 0, 0], [0, 0, 0]]
    state = restart_at(scene, x0, v0)
    step = jdem.make_step(scene.system)

    def run(state, params):
        state = integrate.prime_at_start(state, params, scene.system)

        def body(s, _):
            s = step(s, params)
            row = s.nbrs["gg"].idx[0]
            h_ab = jnp.sum(jnp.where((row == 2)[:, None], s.history["gg"][0], 0.0), 0)
            return s, (
                s.position,
                s.velocity,
                s.omega,
                h_ab,
                row,
                s.nbrs["gg"].candidates.reference_position[0],
            )

        return jax.lax.scan(body, state, None, length=HIST_STEPS)

    final, out = jax.jit(run)(state, scene.params)
    assert not bool(neighbors.overflowed(final.nbrs))
    return scene, [np.asarray(o) for o in out]


@pytest.fixture(scope="module")
def history_runs(make_gravel, restart_at):
    return history_run(make_gravel, restart_at, 1e-4), history_run(make_gravel, restart_at, 1.0)


def test_history_survives_rebuild(history_runs):
    (small_scene, small), (big_scene, big) = history_runs
    pos_s, vel_s, om_s, h_s, row_s, ref_s = small
    pos_b, vel_b, om_b, h_b, row_b, ref_b = big
    # The small skin rebuilt A's list many times and moved B's slot while A-B was in contact;
    # the huge skin never rebuilt (C is in the list from the start).
    rebuilds = np.count_nonzero(np.any(np.diff(ref_s, axis=0) != 0, axis=1))
    assert rebuilds > 50
    assert np.count_nonzero(np.any(np.diff(ref_b, axis=0) != 0, axis=1)) == 0
    slot_b = np.argmax(row_s == 2, axis=1)
    moves = np.nonzero(np.diff(slot_b))[0] + 1
    assert len(moves) >= 2, "C must enter and leave A's row"
    # ...and at those moments the contact carried history (not trivially zero) and was in contact.
    gap_ab = np.linalg.norm(pos_s[:, 0] - pos_s[:, 2], axis=1) - 2 * R
    assert np.all(gap_ab[moves] < 0)
    assert np.all(np.linalg.norm(h_s[moves], axis=1) > 1e-7)  # m; spring force > 3e-4 N
    # C never touched A, so the two runs describe the same physics: identical to round-off.
    # (Slot sums differ only by exact zeros, so in practice they agree bit for bit; allow
    # 1e-12 of the displacement scale for reordered sums.)
    scale = np.abs(pos_b - pos_b[0]).max()
    assert np.linalg.norm(pos_s[:, 1] - pos_s[:, 0], axis=1).min() > 2 * R
    np.testing.assert_allclose(pos_s, pos_b, rtol=0, atol=1e-12 * scale)
    np.testing.assert_allclose(h_s, h_b, rtol=0, atol=1e-12 * np.abs(h_b).max())
    np.testing.assert_allclose(om_s, om_b, rtol=0, atol=1e-12 * np.abs(om_b).max())


def test_history_run_slides_then_sticks(history_runs):
    """The scenario is what its name says: the A-B contact slides first and sticks later."""
    scene, (pos, vel, om, h, _, _) = history_runs[1]
    n = pos[:, 0] - pos[:, 2]
    n /= np.linalg.norm(n, axis=1)[:, None]
    v_rel = vel[:, 0] - vel[:, 2] - np.cross(R * om[:, 0] + R * om[:, 2], n)
    v_t = v_rel - np.sum(v_rel * n, 1)[:, None] * n
    slip = np.linalg.norm(v_t, axis=1)
    # Tangential force rebuilt from the history, -k_t xi - c_t v_t, against mu f_n, f_n = k_n q
    # (the pair is squeezed statically, so the normal dashpot is negligible).
    m_eff = float(scene.state.particles.mass[0]) / 2
    kt = 2.0 / 7.0 * KN
    ct = 2 * 0.4 * math.sqrt(m_eff * kt)
    q = 2 * R - np.linalg.norm(pos[:, 0] - pos[:, 2], axis=1)
    coulomb = np.linalg.norm(-kt * h - ct * v_t, axis=1) / (0.5 * KN * q)
    assert slip[:20].min() > 0.03  # m/s: sliding at first (A starts at 5 cm/s)
    # While sliding the force sits on the Coulomb limit. 5 %: the rebuilt force uses the
    # recorded end-of-step velocity where the step used the half-step one (measured -2.3 %).
    np.testing.assert_allclose(coulomb[5:100], 1.0, rtol=0.05)
    # Then the contact sticks: both roll along their walls at one speed, far below the limit.
    assert slip[-100:].max() < 1e-3 * 0.05
    assert coulomb[-100:].max() < 0.5


# --------------------------------------------------------------------------------------------
# What a scene compiles
# --------------------------------------------------------------------------------------------


def _count_eqns(jaxpr):
    n = 0
    for eqn in jaxpr.eqns:
        n += 1
        for sub in jax.extend.core.jaxprs_in_params(eqn.params):
            n += _count_eqns(sub)
    return n


def _step_size(scene):
    closed = jax.make_jaxpr(jdem.make_step(scene.system))(scene.state, scene.params)
    return _count_eqns(closed.jaxpr)


def test_no_pillar_term_without_pillars(make_gravel):
    box = {"min": [0.0, 0.0, 0.0], "max": [0.03, 0.03, 0.03]}
    plain = make_gravel(count=4, walls=["bed"], region=box, mu=0.5)
    pillar = make_gravel(
        count=4,
        walls=["bed"],
        region=box,
        mu=0.5,
        pillars=[{"diameter": 0.01, "x": 0.08, "y": [0.05]}],
    )
    assert GRAVEL_PILLAR not in plain.system.terms and not plain.system.pillars
    assert GRAVEL_PILLAR in pillar.system.terms
    assert "gp" not in plain.state.history and "gp" in pillar.state.history
    assert _step_size(plain) < _step_size(pillar)


def test_frictionless_scene_has_no_tangential_state(make_gravel):
    box = {"min": [0.0, 0.0, 0.0], "max": [0.03, 0.03, 0.03]}
    smooth = make_gravel(count=4, walls=["bed"], region=box, mu=0.0)
    rough = make_gravel(count=4, walls=["bed"], region=box, mu=0.5)
    assert TANGENTIAL not in smooth.system.terms and ROTATION not in smooth.system.terms
    assert smooth.state.history == {}
    assert smooth.state.omega is None and smooth.state.torque is None
    assert TANGENTIAL in rough.system.terms and set(rough.state.history) == {"gg", "gw"}
    assert _step_size(smooth) < _step_size(rough)


def test_reloaded_scene_reuses_the_compiled_rollout(make_gravel):
    """compiled_rollout is cached per (system, n_frames); a reload must not recompile."""
    first = make_gravel(count=2, mu=0.3)
    again = make_gravel(count=2, mu=0.3)
    assert first.system == again.system
    assert jax.tree_util.tree_structure(first.state) == jax.tree_util.tree_structure(again.state)


def test_reloaded_scene_with_cell_lists_keeps_its_treedef():
    """The same with jax-md cell lists, whose allocation makes a new cell-list closure."""
    d = {
        "duration": 0.001,
        "dt": 1e-5,
        "gravity": 0.0,
        "domain": {"length": 0.2, "width": 0.2, "height": 0.2, "walls": []},
        "particles": [
            {
                "kind": "gravel",
                "diameter": 0.01,
                "count": 27,
                "region": {"min": [0.0, 0.0, 0.0], "max": [0.2, 0.2, 0.2]},
            }
        ],
        "contact": {"gravel-gravel": {"kn": 1e4, "mu": 0.3}},
        "neighbor": {"cell_list": "on"},
    }
    first, again = jdem.load_scene(d), jdem.load_scene(d)
    assert first.state.nbrs["gg"].candidates.cell_list_fn is not None  # cell lists really in use
    assert jax.tree_util.tree_structure(first.state) == jax.tree_util.tree_structure(again.state)


# --------------------------------------------------------------------------------------------
# Precision
# --------------------------------------------------------------------------------------------


def _float_leaves(tree):
    return [
        x
        for x in jax.tree_util.tree_leaves(tree)
        if hasattr(x, "dtype") and jnp.issubdtype(x.dtype, jnp.floating)
    ]


PREC_DT = 1e-5  # [s], t_c / 84


def _pair_bounce(make_scene, precision):
    """Two frictional spheres colliding obliquely; returns (scene, final, frames)."""
    region = {"min": [0.02, 0.04, 0.04], "max": [0.0402 + 2 * R, 0.06, 0.06]}
    scene = make_scene(
        count=2,
        region=region,
        kn=KN,
        zeta=0.2,
        mu=0.3,
        dt=PREC_DT,
        stride=10,
        n_steps=300,
        precision=precision,
    )
    v = jnp.asarray([[0.1, 0.02, 0.0], [-0.1, 0.0, 0.0]], scene.state.position.dtype)
    state = scene.state.replace(velocity=v)
    final, frames = jdem.compiled_rollout(scene.system, scene.n_frames)(state, scene.params)
    return scene, final, frames


def test_float32_and_float64_both_run(make_gravel):
    s64, f64, fr64 = _pair_bounce(make_gravel, "float64")  # enables x64 for the process
    s32, f32, fr32 = _pair_bounce(make_gravel, "float32")  # ...which must not leak into float32
    for scene, final, frames, dtype in (
        (s64, f64, fr64, jnp.float64),
        (s32, f32, fr32, jnp.float32),
    ):
        assert scene.state.position.dtype == dtype
        assert frames.position.dtype == dtype and frames.velocity.dtype == dtype
        for leaf in _float_leaves((final, frames)) + _float_leaves(scene.params):
            assert leaf.dtype == dtype
            assert np.all(np.isfinite(np.asarray(leaf)))
        m = np.asarray(scene.state.particles.mass)
        p = np.einsum("n,fnk->fk", m, np.asarray(frames.velocity, float))
        # Momentum is conserved to the precision's round-off: each of the ~170 contact
        # half-kicks rounds v by <= eps/2, a random walk of ~7 eps; allow 50 eps of m v.
        eps = float(jnp.finfo(dtype).eps)
        np.testing.assert_allclose(p, p[:1].repeat(len(p), 0), atol=50 * eps * m[0] * 0.1)
    # The two precisions agree to float32 accuracy on the outcome of the collision. That
    # accuracy is set by the position update x + dt v: in float32 each step's increment is
    # rounded to the spacing of x (3.7e-9 m at 3.5 cm), a bias of up to spacing/(2 dt) in the
    # effective speed (1.9e-4 m/s here) that shifts the contact; allow spacing/dt.
    v32, v64 = np.asarray(fr32.velocity[-1], float), np.asarray(fr64.velocity[-1], float)
    assert abs(v64[0, 0] - 0.1) > 0.05  # they did collide
    spacing = float(np.spacing(np.float32(np.abs(np.asarray(fr64.position)).max())))
    np.testing.assert_allclose(v32, v64, rtol=0, atol=spacing / PREC_DT)
