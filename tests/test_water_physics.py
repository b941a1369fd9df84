"""Physical consequences of the water-particle model (docs/MODEL.md §3-5), from short runs.

Every run here is small (2 to 150 particles, float64, <= 0.1 s simulated) and
every test checks that the run's neighbour lists did not overflow: a rollout
outside ``jdem.runner.run`` does not replay overflowed chunks, and dropped list
entries silently break Newton's third law (seen while writing these tests: a
collapsing cubic column overflows ``capacity_multiplier = 1.5``).
"""

from __future__ import annotations

import dataclasses
import math

import jax.numpy as jnp
import numpy as np
import pytest

import jdem
from jdem import neighbors, observe
from jdem.system import TANGENTIAL

G = 9.81
RHO_W = 1000.0
R_W = 3e-3  # water particle radius [m]
M_W = RHO_W * 4.0 / 3.0 * math.pi * R_W**3  # 1.131e-4 kg
E_W = 2.25e9


def _no_overflow(state):
    assert not bool(neighbors.overflowed(state.nbrs)), "neighbour list overflow: results invalid"


def _with_positions(scene, x, v):
    """Scene state with new positions/velocities, lists and contact history re-allocated."""
    system = scene.system
    x = jnp.asarray(x, scene.state.position.dtype)
    nbrs = neighbors.allocate(
        neighbors.neighbor_fns(system), x, scene.state.particles.radius, system
    )
    history = dict(scene.state.history)
    if system.has(TANGENTIAL) and "gg" in history:
        history["gg"] = jnp.zeros((system.n_gravel, nbrs["gg"].idx.shape[1], 3), x.dtype)
    return scene.state.replace(
        position=x, velocity=jnp.asarray(v, x.dtype), nbrs=nbrs, history=history
    )


def _water(diameter, count, lo, hi, velocity=(0.0, 0.0, 0.0), **kw):
    return {
        "kind": "water",
        "diameter": diameter,
        "count": count,
        "region": {"min": list(lo), "max": list(hi)},
        "velocity": list(velocity),
        **kw,
    }


# ------------------------------------------------------------ Newton's third law


def test_momentum_conserved_isolated_cluster():
    """Water + gravel, overlapping and moving, no walls, no gravity: total momentum
    is conserved to round-off. Every law (gravel spring/dashpot/friction with
    rotation, water pressure + damping, water-gravel drag) is active.

    Tolerance: impulses per step are |f| dt ~ 1 N x 1e-6 s; float64 round-off of a
    few hundred such sums is ~1e-19 N s. A missing or asymmetric reaction shows up
    at the size of one impulse (~1e-6 N s). 1e-12 of the total |m v| (~1e-4 N s)
    sits safely between the two.
    """
    cfg = {
        "duration": 4e-4,
        "dt": 1e-6,
        "output_stride": 50,
        "gravity": 0.0,
        "precision": "float64",
        "domain": {"length": 0.1, "width": 0.1, "height": 0.1, "walls": []},
        "particles": [
            {
                "kind": "gravel",
                "diameters": [0.010, 0.008],
                "counts": [1, 1],
                "density": 2650.0,
                "region": {"min": [0.0, 0.0, 0.0], "max": [0.03, 0.02, 0.02]},
            },
            _water(0.006, 8, (0.05, 0.05, 0.05), (0.08, 0.08, 0.08)),
        ],
        "contact": {"gravel-gravel": {"kn": 1.0e4, "zeta_n": 0.2, "mu": 0.5}},
        "water": {"eta_w": 2.0e4, "eta_g": 1.0, "s_E": 0.01},
    }
    sc = jdem.load_scene(cfg)
    assert sc.system.has(TANGENTIAL)
    rng = np.random.default_rng(7)
    c = np.array([0.05, 0.05, 0.05])
    x = np.empty((10, 3))
    x[0], x[1] = c, c + [8.5e-3, 0.0, 0.0]  # gravel overlap 0.5 mm
    x[2:] = c + rng.uniform(-8e-3, 12e-3, (8, 3))  # water around and inside the gravel
    v = rng.normal(0.0, 0.3, (10, 3))
    st = _with_positions(sc, x, v)
    m = np.asarray(sc.state.particles.mass)
    final, frames = jdem.compiled_rollout(sc.system, sc.n_frames)(st, sc.params)
    _no_overflow(final)
    vel = np.asarray(frames.velocity)
    p0 = m @ v
    scale = np.sum(m[:, None] * np.abs(v))
    p = np.einsum("n,fnk->fk", m, vel)
    err = np.max(np.abs(p - p0)) / scale
    # the cluster must really interact: velocities change by O(1)
    assert np.max(np.abs(vel[-1] - v)) > 0.05
    assert err < 1e-12, f"momentum drift {err:.3g} of sum |m v|"


# ------------------------------------------------- water-water collisions


@pytest.fixture(scope="module")
def collision():
    """A head-on water pair with eta_w = 0; one compiled rollout, varied by params/state."""
    dt = 2.5e-7
    cfg = {
        "duration": 4e-3,
        "dt": dt,
        "output_stride": 4,
        "gravity": 0.0,
        "precision": "float64",
        "domain": {"length": 0.1, "width": 0.1, "height": 0.1, "walls": []},
        "particles": [_water(0.006, 2, (0.03, 0.04, 0.04), (0.0465, 0.0465, 0.0465))],
        "water": {"eta_w": 0.0, "eta_g": 1.0, "s_E": 0.01},
    }
    sc = jdem.load_scene(cfg)
    roll = jdem.compiled_rollout(sc.system, sc.n_frames)

    def run(s_e, v_rel, dt_=dt, eta_w=0.0):
        # start 0.2 mm apart, approaching at v_rel along a skew axis
        n = np.array([1.0, 2.0, 2.0]) / 3.0
        x0 = np.array([0.05, 0.05, 0.05])
        x = np.array([x0, x0 + (2 * R_W + 2e-4) * n])
        v = np.array([0.5 * v_rel * n, -0.5 * v_rel * n])
        params = sc.params.replace(
            dt=jnp.asarray(dt_, jnp.float64),
            water=dataclasses.replace(
                sc.params.water,
                s_E=jnp.asarray(s_e, jnp.float64),
                eta_w=jnp.asarray(eta_w, jnp.float64),
            ),
        )
        final, fr = roll(_with_positions(sc, x, v), params)
        _no_overflow(final)
        pos, vel = np.asarray(fr.position), np.asarray(fr.velocity)
        d = np.linalg.norm(pos[:, 1] - pos[:, 0], axis=1)
        ke = 0.5 * M_W * np.sum(vel**2, axis=(1, 2))
        return {
            "q_max": 2 * R_W - d.min(),
            "ke0": 0.5 * M_W * np.sum(v**2),
            "ke_end": ke[-1],
            "apart": d[-1] > 2 * R_W,
            "v_end": vel[-1],
        }

    return run


def _q_max_energy(s_e, v_rel):
    """Peak overlap from 1/2 m* v^2 = int_0^q f dq with f = E A^2 q / V0 (docs/MODEL.md §3):
    A = pi r^2 (1.935 x - 0.935 x^2), x = q / 2r, p_i = p_j = E A q / V0, f = A p."""
    e = s_e * E_W
    v0 = 4.0 / 3.0 * math.pi * R_W**3
    ke = 0.5 * (M_W / 2) * v_rel**2

    def work(qm):
        q = np.linspace(0.0, qm, 4001)
        xs = q / (2 * R_W)
        a = math.pi * R_W**2 * (1.935 * xs - 0.935 * xs**2)
        f = e * a**2 * q / v0
        return np.sum(0.5 * (f[1:] + f[:-1]) * np.diff(q))

    lo, hi = 0.0, R_W
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if work(mid) < ke else (lo, mid)
    return 0.5 * (lo + hi)


def test_elastic_without_eta_w(collision):
    """eta_w = 0: the collision returns all kinetic energy (docs/MODEL.md §3).

    Tolerance (omega dt)^2: velocity Verlet conserves a shadow energy that differs
    from the true one by O((omega dt)^2) while the contact is stiffest, with
    omega = sqrt(k / m*) at the peak, k = 3 * 2.2 E q_max^2 / r the tangent
    stiffness of f ~ 2.2 E q^3 / r: ~2e-6 here. After the contact the force has
    vanished smoothly (f ~ q^3), so the residual is far smaller (measured 3e-12).
    Real dissipation is far larger: eta_w = 20 N s/m^3 (1e-4 of the scenes')
    would already lose ~1 %.
    """
    dt = 2.5e-7
    r = collision(0.01, 0.5)
    assert r["apart"]
    k = 3 * 2.2 * 0.01 * E_W * r["q_max"] ** 2 / R_W
    tol = k / (M_W / 2) * dt**2
    assert 1e-7 < tol < 1e-5
    rel = abs(r["ke_end"] - r["ke0"]) / r["ke0"]
    assert rel < tol, f"kinetic energy changed by {rel:.3g}"
    # elastic head-on exchange of equal masses: velocities reverse
    n = np.array([1.0, 2.0, 2.0]) / 3.0
    np.testing.assert_allclose(r["v_end"][0], -0.25 * n, rtol=1e-5, atol=1e-9)


def test_peak_overlap_scaling(collision):
    """q_max ~ s_E^(-1/4) v^(1/2) (docs/MODEL.md §3), and its value from the energy balance.

    The power law is exact for f ~ q^3; the quadratic term of A_w makes f grow a
    little slower, so at these overlaps (x = q/2r ~ 0.03-0.07) the ratio comes out
    2.014 instead of 2: 2 % tolerance. The energy balance is exact for the model
    law: its only errors are the sampling of the peak (every 4 steps: relative
    (omega * 2 dt)^2 / 2 < 1e-5) and the Verlet error (< 1e-6): 1e-4 tolerance
    (measured 1e-6).
    """
    base = collision(0.01, 0.5)["q_max"]
    soft = collision(0.01 / 16, 0.5)["q_max"]  # s_E / 16 -> q_max x 2
    fast = collision(0.01, 2.0)["q_max"]  # v x 4 -> q_max x 2
    assert soft / base == pytest.approx(2.0, rel=0.02)
    assert fast / base == pytest.approx(2.0, rel=0.02)
    for q, s_e, v in ((base, 0.01, 0.5), (soft, 0.01 / 16, 0.5), (fast, 0.01, 2.0)):
        assert q == pytest.approx(_q_max_energy(s_e, v), rel=1e-4)


def test_restitution_depends_on_eta_w_over_s_e_to_the_quarter(collision):
    """A water pair's restitution is a function of one number, the damping ratio of the
    collision zeta = c q_s / (m* v) with c = eta_w pi r^2 and the overlap scale
    q_s = (2 m* v^2 / k)^(1/4) of f = k q^3, k ~ 2.2 E_w / r: zeta ~ eta_w s_E^(-1/4) v^(-1/2)
    (docs/MODEL.md §3, "A collision's restitution"). So doubling eta_w is undone by s_E x 16
    or by v x 4, while doubling eta_w alone changes e by 0.27 (0.67 -> 0.40).

    Tolerance 0.01: the quadratic term of A_w makes f fall short of k q^3 by about 0.97 x
    (x = q / 2r <= 0.03 here), which moves zeta by under 1 % between the cases; e changes by
    0.39 per unit ln zeta (the doubling above), so by under 0.004 (measured 0.001-0.002)."""
    n = np.array([1.0, 2.0, 2.0]) / 3.0

    def restitution(eta_w, s_e, v_rel):
        r = collision(s_e, v_rel, eta_w=eta_w)
        assert r["apart"]
        return float((r["v_end"][1] - r["v_end"][0]) @ n) / v_rel

    base = restitution(1000.0, 0.01, 0.5)
    assert 0.5 < base < 0.8  # a collision that dissipates a good part of its energy
    assert restitution(2000.0, 0.16, 0.5) == pytest.approx(base, abs=0.01)
    assert restitution(2000.0, 0.01, 2.0) == pytest.approx(base, abs=0.01)
    assert base - restitution(2000.0, 0.01, 0.5) > 0.2


# --------------------------------------------------------- hydrostatic tank

TANK_SPACING = 1.01
TANK_PITCH = 2 * R_W * 1.001 * TANK_SPACING  # lattice nearest-neighbour distance
TANK_CELL = TANK_PITCH * math.sqrt(2.0)  # fcc cube edge


def _tank(s_e):
    """3 x 3 fcc cells x 8 layers (144 particles) in a closed box, settled for 0.1 s.

    An fcc start (spacing 1.01) is close to the settled state, so eta_w = 2e4
    damps it within 0.1 s (max |v| ~1e-5 m/s at the end). A cubic start instead
    collapses into a disordered pack (needs > 0.5 s and loses the layers).
    """
    length = 2.5 * TANK_CELL + 2 * R_W + 1e-4
    height = 3.5 * TANK_CELL + 2 * R_W + 1e-4
    cfg = {
        "duration": 0.1,
        "output_interval": 0.01,
        "precision": "float64",
        "domain": {
            "length": length,
            "width": length,
            "height": 0.1,
            "walls": ["bed", "left", "right", "upstream", "downstream"],
        },
        "particles": [
            _water(
                0.006,
                144,
                (0.0, 0.0, 0.0),
                (length, length, height),
                packing="fcc",
                spacing=TANK_SPACING,
            )
        ],
        "water": {"eta_w": 2.0e4, "eta_g": 1.0, "s_E": s_e},
        "neighbor": {"capacity_multiplier": 2.0},
    }
    sc = jdem.load_scene(cfg)
    assert sc.system.n_water == 144
    final, frames = jdem.compiled_rollout(sc.system, sc.n_frames)(sc.state, sc.params)
    _no_overflow(final)
    z0 = np.asarray(sc.state.position[:, 2])
    layer = np.round((z0 - z0.min()) / (TANK_CELL / 2)).astype(int)
    return sc, final, frames, layer


@pytest.fixture(scope="module")
def tanks():
    return {s_e: _tank(s_e) for s_e in (0.01, 0.002)}


def _layer_means(final, layer):
    z = np.asarray(final.position[:, 2])
    p = np.asarray(final.pressure)
    ks = np.arange(layer.max() + 1)
    return (
        np.array([z[layer == k].mean() for k in ks]),
        np.array([p[layer == k].mean() for k in ks]),
    )


@pytest.mark.parametrize("s_e", [0.01, 0.002])
def test_tank_bed_carries_weight(tanks, s_e):
    """The bed force equals the water's weight within 1 % once settled.

    Side walls only push horizontally (water has no tangential force), so at rest
    the bed carries all the weight. At the end max |v| ~1e-5 m/s (asserted < 1e-3);
    measured bed force / weight = 1.0016 (s_E = 0.01) and 0.9987 (s_E = 0.002),
    the residue of the settling motion. 1 % (the brief's tolerance) is tight
    enough to catch a lost wall term or a wrong wall-force sign.
    """
    sc, final, frames, _ = tanks[s_e]
    weight = sc.system.n_water * M_W * G
    v = np.asarray(final.velocity)
    assert np.max(np.abs(v)) < 1e-3
    bed = sc.system.planes[0]
    assert bed.name == "bed"
    f_bed = np.asarray(frames.wall_force)[-1, 0]
    assert f_bed[2] == pytest.approx(-weight, rel=0.01)  # force ON the bed: downward
    # the side walls carry no vertical load at all
    np.testing.assert_allclose(np.asarray(frames.wall_force)[-1, 1:, 2], 0.0, atol=1e-12)


def test_the_end_wall_force_is_the_downstream_walls_thrust_balanced_by_the_upstream_wall(tanks):
    """The profile ``end_wall_force`` of a settled tank is the particles' force on the
    downstream wall (outward, +x) and, at rest, static equilibrium in x leaves only the two end
    walls to hold the water: it balances the upstream wall's force within 1 % (the residue of
    the settling motion, as for the bed's load)."""
    sc, final, frames, _ = tanks[0.01]
    names = [plane.name for plane in sc.system.planes]
    wall = np.asarray(frames.wall_force)[-1]
    thrust = np.asarray(
        observe.make_profiles_fn(sc, names=["end_wall_force"])(final)["end_wall_force"]
    )
    np.testing.assert_array_equal(thrust, wall[names.index("downstream")])
    assert thrust[0] > 0.0
    assert thrust[0] == pytest.approx(-wall[names.index("upstream"), 0], rel=0.01)


@pytest.mark.parametrize("s_e", [0.01, 0.002])
def test_tank_pressure_grows_with_depth(tanks, s_e):
    """Layer-mean pressure decreases strictly from the bed layer to the top layer.

    Note (lead's observation with the shipped cubic-start tank, reproduced: layer
    means 17.5, 18.6, 18.6, 13.9, ... kPa at 0.6 s): a particle on the bed counts
    the wall as a partner with delta_i = q (docs/MODEL.md §4), so for the same section
    A_w(delta) it loses only half the volume of a water pair (q = delta, not 2 delta),
    which lowers the bed layer's pressure. That is the model as specified, not a
    code bug. From this fcc start the bed layer is still the highest (the effect
    only narrows its lead over layer 1: 12.27 vs 11.77 kPa, against ~1.3 kPa
    between the other layers), so the whole column is asserted monotone.
    """
    _, final, _, layer = tanks[s_e]
    z, p = _layer_means(final, layer)
    assert len(z) == 8
    assert np.all(np.diff(z) > 0)
    assert np.all(np.diff(p) < 0), f"layer mean pressures {np.round(p)} Pa"


def test_tank_pressure_scales_with_s_e_one_third(tanks):
    """At a fixed load f ~ E q^3 gives q ~ E^(-1/3) and p = E A q / V0 ~ E q^2 ~ E^(1/3):
    five times s_E gives 5^(1/3) = 1.710 times the pressure in every layer.
    5 % tolerance: the A_w quadratic term and the slightly different settled
    geometries move the ratio by ~1 % (measured 1.70-1.71)."""
    _, p_stiff = _layer_means(tanks[0.01][1], tanks[0.01][3])
    _, p_soft = _layer_means(tanks[0.002][1], tanks[0.002][3])
    np.testing.assert_allclose(p_stiff / p_soft, 5.0 ** (1.0 / 3.0), rtol=0.05)


def test_tank_pressure_gradient_report(tanks, record_property):
    """Pressure gradient over the layers above the bed against rho_w g (reported,
    not asserted to match: the particle pressure p = E dV / V0 acts on the small
    contact section A_w, not on the cell area, so it is many times the hydrostatic
    pressure; see the test report). Asserted only: positive and finite."""
    for s_e, (_, final, _, layer) in tanks.items():
        z, p = _layer_means(final, layer)
        slope = -np.polyfit(z[1:], p[1:], 1)[0]
        ratio = slope / (RHO_W * G)
        record_property(f"dp_dz_over_rho_g_sE{s_e}", float(ratio))
        print(
            f"s_E = {s_e}: dp/dz = {slope:.4g} Pa/m = {ratio:.3g} rho_w g; "
            f"layer p = {np.round(p).tolist()} Pa"
        )
        assert 1.0 < ratio < 1e3


# ------------------------------------------------------------- permeability


def _pour(layer):
    """Water (6 x 6 x 2 cubic, 72 particles) thrown at 1 m/s at a layer, gravity off.

    Gravity is off so that a 'fixed' gravel layer needs no support: the gravel is
    at density 1e7 kg/m^3 (14 kg per sphere against 1e-4 kg per water particle),
    so it moves by micrometres. layer = "gravel": a 3 x 3 layer of touching 14 mm
    spheres at z = 0.05 m, bed at z = 0 below it to catch the water;
    layer = "wall": the same water start relative to an impermeable plane (the bed)
    at the height of the gravel layer's top surface (gravity off: only relative
    positions matter). Returns (final water z, surface height, gravel displacement).
    """
    side = 0.0425  # 3 gravel spheres of 14 mm across (pitch 14.014 mm)
    z_layer = 0.05  # gravel centres
    z_top = z_layer + 0.007  # top surface of the gravel layer
    gap = 0.004  # water bottom starts 4 mm above the surface
    shift = 0.0 if layer == "gravel" else z_top
    wlo = np.array([0.0, 0.0, z_top + gap - shift])
    whi = wlo + [side, side, 3 * 0.0066 + 0.0006]
    particles = [
        _water(
            0.006,
            72,
            wlo.tolist(),
            whi.tolist(),
            velocity=(0.0, 0.0, -1.0),
            packing="cubic",
            spacing=1.1,
        )
    ]
    if layer == "gravel":
        particles.insert(
            0,
            {
                "kind": "gravel",
                "diameter": 0.014,
                "count": 9,
                "density": 1.0e7,
                "region": {
                    "min": [0.0, 0.0, z_layer - 0.007],
                    "max": [side, side, z_layer + 0.007],
                },
                "packing": "cubic",
                "spacing": 1.0,
            },
        )
    cfg = {
        "duration": 0.06,
        "output_interval": 0.01,
        "gravity": 0.0,
        "precision": "float64",
        "domain": {
            "length": side,
            "width": side,
            "height": 0.12,
            "walls": ["bed", "left", "right", "upstream", "downstream"],
        },
        "particles": particles,
        "contact": {"gravel-gravel": {"kn": 1.0e4, "zeta_n": 0.3, "mu": 0.5}},
        "water": {"eta_w": 2.0e4, "eta_g": 1.0, "s_E": 0.01},
        # the water crowds into the gravel layer: rows fill far beyond the start's
        "neighbor": {"capacity_multiplier": 4.0},
    }
    sc = jdem.load_scene(cfg)
    assert sc.system.n_gravel == (9 if layer == "gravel" else 0)
    final, frames = jdem.compiled_rollout(sc.system, sc.n_frames)(sc.state, sc.params)
    _no_overflow(final)
    ng = sc.system.n_gravel
    z = np.asarray(final.position[ng:, 2])
    moved = np.max(
        np.abs(np.asarray(final.position[:ng]) - np.asarray(sc.state.position[:ng])), initial=0.0
    )
    vz = np.asarray(final.velocity[ng:, 2])
    return z, z_top - shift, z_layer - 0.007 - shift, moved, vz


@pytest.fixture(scope="module")
def pours():
    return {k: _pour(k) for k in ("gravel", "wall")}


def test_water_drains_through_gravel_layer(pours):
    """Most water ends below the gravel layer (centre below its bottom surface).

    Threshold 80 % (measured 92 % at 0.06 s; 54 % at 0.03 s, 75 % at 0.04 s): the
    water-gravel contact is a drag, not a pressure (docs/MODEL.md §5), so nothing stops
    the water; the quadratic drag removes speed as exp(-(c/m) s) over the overlap
    path s, c/m = 0.5 eta_g rho_w pi r_bar^2 / m = 347 /m (r_bar = 5 mm): a particle
    aimed at a sphere's centre (s = 20 mm) keeps only 0.1 % of its speed and is
    carried on by the water behind it, one aimed at a pore hardly overlaps; so a
    few particles still sit in the layer at the end.
    The drag must also act: the water that passed is slowed (mean v_z > -0.9 m/s
    from -1 m/s; measured -0.34 m/s); with no water-gravel interaction at all it would keep -1 m/s.
    """
    z, top, bottom, moved, vz = pours["gravel"]
    below = np.mean(z < bottom)
    assert moved < 1e-4  # the heavy layer stayed in place
    assert below > 0.8, f"only {below:.0%} of the water below the gravel layer"
    assert np.mean(vz) > -0.9, f"mean water v_z {np.mean(vz):.3g} m/s: no drag?"


def test_water_held_by_impermeable_surface(pours):
    """The same water start against an impermeable plane: every centre stays above it
    (by at least r - q_max; the 1 m/s impact overlap is < 1 mm: min centre height
    measured 7.5 mm at the end), none passes, and the water rebounds (v_z > 0)."""
    z, top, _, _, vz = pours["wall"]
    assert np.all(z > top + 2e-3)
    assert np.mean(vz) > 0
