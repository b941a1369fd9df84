"""Water-particle laws of docs/MODEL.md §3-5 against hand-computed numbers.

Every expected value is computed here from the docs/MODEL.md formulas with explicit
numbers (never by calling the jdem function under test). Force checks go through
``make_force_fn`` in float64, so the whole assembly (gathers, two-pass pressure,
normals, signs, wall and pillar bookkeeping) is exercised, not only the helpers.

Tolerances: float64 arithmetic of a few dozen operations gives relative errors
~1e-15; ``RTOL = 1e-10`` leaves room for cancellation in differences of positions
(x_i - x_j of values ~0.05 m with a 5 mm separation loses ~1 digit) and still
catches any wrong constant, factor of 2 or sign.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jdem
import jdem.precision
from jdem import neighbors
from jdem.contact import drag, water
from jdem.forces import make_force_fn

RTOL = 1e-10
E_W = 2.25e9  # [Pa] docs/MODEL.md eq 4 at s_E = 1
PI = math.pi


# ---------------------------------------------------------------- helpers


@pytest.fixture(scope="module", autouse=True)
def _float64():
    # the helper-level checks below need float64 before any scene is loaded
    # (load_scene of a float64 scene does the same, process-wide)
    jdem.precision.set_precision("float64")


def _scene(particles, walls=(), pillars=(), water_tbl=None, contact=None, dt=1e-6):
    cfg = {
        "duration": 1e-5,
        "dt": dt,
        "dt_check": False,
        "output_stride": 1,
        "gravity": 0.0,
        "precision": "float64",
        "domain": {"length": 0.1, "width": 0.1, "height": 0.1, "walls": list(walls)},
        "particles": particles,
        "water": water_tbl or {"eta_w": 2.0e4, "eta_g": 1.0, "s_E": 0.01},
    }
    if pillars:
        cfg["pillars"] = list(pillars)
    if contact:
        cfg["contact"] = contact
    return jdem.load_scene(cfg)


def _water_block(diameter, count, lo, hi, velocity=(0.0, 0.0, 0.0)):
    return {
        "kind": "water",
        "diameter": diameter,
        "count": count,
        "region": {"min": list(lo), "max": list(hi)},
        "velocity": list(velocity),
        "packing": "cubic",
    }


def _gravel_block(diameter, lo, hi, density=2650.0):
    return {
        "kind": "gravel",
        "diameter": diameter,
        "count": 1,
        "density": density,
        "region": {"min": list(lo), "max": list(hi)},
    }


GRAVEL_CONTACT = {"gravel-gravel": {"kn": 1.0e4, "zeta_n": 0.2, "mu": 0.0}}

_FORCE_FNS = {}


def _forces(scene, x, v):
    """Forces at positions x, velocities v (lists re-allocated for the new positions)."""
    system = scene.system
    if system not in _FORCE_FNS:
        _FORCE_FNS[system] = jax.jit(make_force_fn(system))
    x = jnp.asarray(x, jnp.float64)
    v = jnp.asarray(v, jnp.float64)
    nbrs = neighbors.allocate(
        neighbors.neighbor_fns(system), x, scene.state.particles.radius, system
    )
    st = scene.state
    out = _FORCE_FNS[system](x, v, st.omega, st.history, nbrs, st.particles, scene.params)
    return jax.tree_util.tree_map(np.asarray, out)


def _unit(*c):
    c = np.asarray(c, float)
    return c / np.linalg.norm(c)


# ------------------------------------------------- eq 3 and cap heights


def test_cap_heights_unequal_radii():
    # r_i = 3 mm, r_j = 2 mm, d = 4 mm -> q = 1 mm.
    # delta_i = 3 - (16 + 9 - 4)/(2*4) = 3 - 21/8 = 0.375 mm
    # delta_j = 2 - (16 + 4 - 9)/(2*4) = 2 - 11/8 = 0.625 mm = q - delta_i
    d, ri, rj = 4e-3, 3e-3, 2e-3
    assert float(water.cap_height(d, ri, rj)) == pytest.approx(0.375e-3, rel=1e-12)
    assert float(water.cap_height(d, rj, ri)) == pytest.approx(0.625e-3, rel=1e-12)
    q, a_i, a_j = water.pair_section(d, ri, rj)
    assert float(q) == pytest.approx(1e-3, rel=1e-12)
    # A_w(0.375 mm, 3 mm): x = 0.125 -> pi * 9e-6 * (1.935*0.125 - 0.935*0.015625)
    assert float(a_i) == pytest.approx(PI * 9e-6 * (0.241875 - 0.014609375), rel=1e-12)
    # A_w(0.625 mm, 2 mm): x = 0.3125 -> pi * 4e-6 * (0.6046875 - 0.0913085938)
    assert float(a_j) == pytest.approx(PI * 4e-6 * (0.6046875 - 0.935 * 0.09765625), rel=1e-12)
    # apart: no section
    q, a_i, a_j = water.pair_section(5.5e-3, ri, rj)
    assert float(q) == 0.0 and float(a_i) == 0.0 and float(a_j) == 0.0


@pytest.mark.parametrize(
    "x, factor",
    [
        (0.0, 0.0),  # first touch: no section
        (0.5, 0.9675 - 0.23375),  # 1.935*0.5 - 0.935*0.25 = 0.73375
        (1.0, 1.0),  # full section pi r^2 (1.935 - 0.935)
        (1.5, 1.0),  # clipped at x = 1 (unclipped fit: 0.8012)
        (3.0, 1.0),  # clipped (unclipped fit would be negative: -2.61)
        (-0.2, 0.0),  # clipped at x = 0
    ],
)
def test_section_area(x, factor):
    r = 3e-3
    assert float(water.section_area(x * r, r)) == pytest.approx(PI * r * r * factor, abs=1e-18)


def test_pressure_law_numbers():
    # dV = 1e-9 m^3 on r = 3 mm at s_E = 0.01: V0 = 4/3 pi 27e-9 = 1.130973e-7 m^3
    # p = 2.25e7 * 1e-9 / 1.130973e-7 = 1.98944e5 Pa
    p = water.pressure(1e-9, 3e-3, 0.01 * E_W)
    assert float(p) == pytest.approx(2.25e7 * 1e-9 / (4.0 / 3.0 * PI * 27e-9), rel=1e-12)
    assert float(p) == pytest.approx(1.989437e5, rel=1e-6)


# ------------------------------------------ water pair through make_force_fn


@pytest.fixture(scope="module")
def pair_scene():
    return _scene([_water_block(0.006, 2, (0.03, 0.04, 0.04), (0.05, 0.0465, 0.0465))])


def _pair_expected(d, r, s_e, eta_w, n, v0, v1):
    """Force on particle 0 (n from 1 to 0) for an equal pair, by hand from docs/MODEL.md §3."""
    q = 2 * r - d
    x = (q / 2) / r
    a = PI * r * r * (1.935 * x - 0.935 * x * x)
    dv = a * q
    p = s_e * E_W * dv / (4.0 / 3.0 * PI * r**3)
    f_p = a * p  # A_ij (p_i + p_j)/2 with A_i = A_j and p_i = p_j
    vn = float(np.dot(np.subtract(v0, v1), n))
    f_d = -eta_w * PI * r * r * vn
    return p, f_p, f_d


def test_equal_pair_pressure_and_force(pair_scene):
    r, d = 3e-3, 5.4e-3  # q = 0.6 mm, delta = 0.3 mm, x = 0.1
    n = _unit(1.0, 2.0, 2.0)  # a skew normal: catches axis mix-ups
    x1 = np.array([0.05, 0.05, 0.05])
    x0 = x1 + d * n
    v0, v1 = np.array([-0.5, 0.02, 0.03]), np.array([0.05, -0.01, 0.0])
    out = _forces(pair_scene, [x0, x1], [v0, v1])
    # By hand: A = pi 9e-6 (0.1935 - 0.00935) = 5.2069e-6 m^2, dV = 3.1241e-9 m^3,
    # p = 2.25e7 * dV / 1.13097e-7 = 6.2151e5 Pa, f_p = A p = 3.236 N.
    a = PI * 9e-6 * (0.1935 - 0.00935)
    p_hand = 2.25e7 * a * 0.6e-3 / (4.0 / 3.0 * PI * 27e-9)
    assert p_hand == pytest.approx(6.21506e5, rel=1e-5)
    p, f_p, f_d = _pair_expected(d, r, 0.01, 2e4, n, v0, v1)
    assert p == pytest.approx(p_hand, rel=1e-12)
    np.testing.assert_allclose(out.pressure, [p, p], rtol=RTOL)
    f0 = (f_p + f_d) * n
    np.testing.assert_allclose(out.force[0], f0, rtol=RTOL, atol=1e-18)
    np.testing.assert_allclose(out.force[1], -f0, rtol=RTOL, atol=1e-18)
    # the damping opposes the approach: (v0 - v1).n = -0.1433 m/s -> f_d = +0.081 N,
    # 2.5 % of f_p: far above RTOL, so a missing or wrong-signed damping fails above
    assert f_d == pytest.approx(2e4 * PI * 9e-6 * 0.43 / 3, rel=1e-9)


def test_pair_damping_alone(pair_scene):
    # Just touching (q = 1e-9 r): pressure ~0, only the damping -eta_w pi r^2 vn n.
    r = 3e-3
    d = 2 * r * (1 - 1e-9)
    n = _unit(0.0, 0.0, 1.0)
    x1 = np.array([0.05, 0.05, 0.05])
    v0, v1 = np.array([0.0, 0.0, 0.2]), np.zeros(3)  # separating at 0.2 m/s
    out = _forces(pair_scene, [x1 + d * n, x1], [v0, v1])
    f_d = -2e4 * PI * 9e-6 * 0.2  # -1.131e-1 N: pulls them together
    np.testing.assert_allclose(out.force[0], [0, 0, f_d], rtol=1e-6, atol=1e-12)
    np.testing.assert_allclose(out.force[1], [0, 0, -f_d], rtol=1e-6, atol=1e-12)
    # apart (d > 2r): nothing at all, although the partner is inside the list cutoff
    out = _forces(pair_scene, [x1 + 1.01 * 2 * r * n, x1], [v0, v1])
    np.testing.assert_array_equal(out.force, 0.0)
    np.testing.assert_array_equal(out.pressure, 0.0)


def test_unequal_pair():
    # r_0 = 3 mm (row 0 block), r_1 = 2 mm; d = 4 mm as in test_cap_heights.
    sc = _scene(
        [
            _water_block(0.006, 1, (0.01, 0.01, 0.01), (0.02, 0.02, 0.02)),
            _water_block(0.004, 1, (0.05, 0.05, 0.05), (0.06, 0.06, 0.06)),
        ]
    )
    ri, rj, d = 3e-3, 2e-3, 4e-3
    q, di, dj = 1e-3, 0.375e-3, 0.625e-3
    a_i = PI * ri**2 * (1.935 * di / ri - 0.935 * (di / ri) ** 2)
    a_j = PI * rj**2 * (1.935 * dj / rj - 0.935 * (dj / rj) ** 2)
    p_i = 2.25e7 * a_i * q / (4 / 3 * PI * ri**3)  # each loses its own A_w q (eq 6)
    p_j = 2.25e7 * a_j * q / (4 / 3 * PI * rj**3)
    n = _unit(-1.0, 0.5, 0.25)
    x1 = np.array([0.05, 0.05, 0.05])
    v0, v1 = np.array([0.01, 0.0, 0.0]), np.array([0.0, 0.03, -0.02])
    vn = float(np.dot(v0 - v1, n))
    r_bar = 2.5e-3
    f = 0.5 * (a_i + a_j) * 0.5 * (p_i + p_j) - 2e4 * PI * r_bar**2 * vn
    out = _forces(sc, [x1 + d * n, x1], [v0, v1])
    np.testing.assert_allclose(out.pressure, [p_i, p_j], rtol=RTOL)
    np.testing.assert_allclose(out.force[0], f * n, rtol=RTOL)
    np.testing.assert_allclose(out.force[1], -f * n, rtol=RTOL)


def test_two_pass_pressure_chain():
    # Chain 0 - 1 - 2 along x with overlaps 0.6 mm (0-1) and 0.3 mm (1-2):
    # p_1 sums both contacts (eq 5); the 0-1 force uses (p_0 + p_1)/2 (eq 1).
    sc = _scene([_water_block(0.006, 3, (0.01, 0.05, 0.05), (0.05, 0.0565, 0.0565))])
    r = 3e-3

    def section(q):
        x = q / 2 / r
        return PI * r * r * (1.935 * x - 0.935 * x * x)

    v0 = 4.0 / 3.0 * PI * r**3
    q01, q12 = 0.6e-3, 0.3e-3
    a01, a12 = section(q01), section(q12)
    p0 = 2.25e7 * a01 * q01 / v0
    p2 = 2.25e7 * a12 * q12 / v0
    p1 = 2.25e7 * (a01 * q01 + a12 * q12) / v0
    f01 = a01 * (p0 + p1) / 2
    f12 = a12 * (p1 + p2) / 2
    x = np.array([[0.05, 0.05, 0.05], [0.05 + 2 * r - q01, 0.05, 0.05], [0.0, 0.05, 0.05]])
    x[2, 0] = x[1, 0] + 2 * r - q12
    out = _forces(sc, x, np.zeros((3, 3)))
    np.testing.assert_allclose(out.pressure, [p0, p1, p2], rtol=RTOL)
    np.testing.assert_allclose(out.force[:, 0], [-f01, f01 - f12, f12], rtol=RTOL)
    np.testing.assert_allclose(out.force[:, 1:], 0.0, atol=1e-15)


# ------------------------------------------------------------ walls (§4)


def test_wall_contact_on_bed():
    sc = _scene([_water_block(0.006, 1, (0.04, 0.04, 0.01), (0.06, 0.06, 0.02))], walls=["bed"])
    r, z = 3e-3, 2.5e-3  # q = 0.5 mm, delta = q, x = 1/6
    q, xr = 0.5e-3, 0.5e-3 / 3e-3
    a = PI * r * r * (1.935 * xr - 0.935 * xr * xr)  # pi 9e-6 (0.3225 - 0.025972) m^2
    p = 2.25e7 * a * q / (4 / 3 * PI * r**3)  # 8.34e5 Pa
    assert a == pytest.approx(8.38413e-6, rel=1e-5)
    assert p == pytest.approx(8.3398e5, rel=1e-4)
    v = np.array([0.01, -0.02, -0.03])  # approaching the bed at 3 cm/s
    f_z = a * p + 2e4 * PI * r * r * 0.03  # pressure + damping, both up
    out = _forces(sc, [[0.05, 0.05, z]], [v])
    np.testing.assert_allclose(out.pressure, [p], rtol=RTOL)
    np.testing.assert_allclose(out.force[0], [0.0, 0.0, f_z], rtol=RTOL, atol=1e-18)
    np.testing.assert_allclose(out.wall_force[0], [0.0, 0.0, -f_z], rtol=RTOL, atol=1e-18)
    # no tangential force from the wall, ever (docs/MODEL.md §2): x and y are exactly zero
    assert out.force[0, 0] == 0.0 and out.force[0, 1] == 0.0


def test_wall_and_neighbour_share_pressure():
    # A particle on the bed (q_w = 0.5 mm) with a neighbour above (q = 0.6 mm):
    # p_0 = E (A_w(q_w) q_w + A_w(q/2) q) / V0, bed force = A_w(q_w) p_0.
    sc = _scene([_water_block(0.006, 2, (0.04, 0.04, 0.01), (0.0465, 0.06, 0.02))], walls=["bed"])
    r = 3e-3
    vol = 4 / 3 * PI * r**3
    xw, xp = 0.5e-3 / r, 0.3e-3 / r
    a_w = PI * r * r * (1.935 * xw - 0.935 * xw**2)
    a_p = PI * r * r * (1.935 * xp - 0.935 * xp**2)
    p0 = 2.25e7 * (a_w * 0.5e-3 + a_p * 0.6e-3) / vol
    p1 = 2.25e7 * a_p * 0.6e-3 / vol
    x = np.array([[0.05, 0.05, 2.5e-3], [0.05, 0.05, 2.5e-3 + 5.4e-3]])
    out = _forces(sc, x, np.zeros((2, 3)))
    np.testing.assert_allclose(out.pressure, [p0, p1], rtol=RTOL)
    f_pair = a_p * (p0 + p1) / 2
    np.testing.assert_allclose(out.force[:, 2], [a_w * p0 - f_pair, f_pair], rtol=RTOL)
    np.testing.assert_allclose(out.wall_force[0, 2], -a_w * p0, rtol=RTOL)


# ------------------------------------------------------------ drag (§5)


@pytest.fixture(scope="module")
def drag_scene():
    # gravel r_g = 5 mm (row 0), water pair r = 3 mm (rows 1, 2)
    return _scene(
        [
            _gravel_block(0.010, (0.01, 0.01, 0.01), (0.03, 0.03, 0.03)),
            _water_block(0.006, 2, (0.05, 0.05, 0.05), (0.0625, 0.06, 0.06)),
        ],
        contact=GRAVEL_CONTACT,
    )


def _drag_config(u):
    """Gravel at rest at c, water 1 overlapping it along n, water 2 far away."""
    c = np.array([0.05, 0.05, 0.05])
    n = _unit(2.0, -1.0, 2.0)
    x = np.array([c, c + 6e-3 * n, [0.08, 0.08, 0.08]])  # d = 6 mm < 8 mm: overlapping
    v = np.zeros((3, 3))
    v[1] = u * n + np.array([0.3, 0.6, 0.0])  # (0.3, 0.6, 0).n = 0: tangential
    return x, v, n


@pytest.mark.parametrize("u", [-0.2, -0.4, 0.2])
def test_drag_sign_and_magnitude(drag_scene, u):
    x, v, n = _drag_config(u)
    out = _forces(drag_scene, x, v)
    # f_w = -0.5 eta_g rho_w pi r_bar^2 u|u| n, r_bar = (3 + 5)/2 mm = 4 mm
    # u = -0.2 m/s: f = +0.5 * 1000 * pi * 1.6e-5 * 0.04 = 1.0053e-3 N along +n
    f = -0.5 * 1.0 * 1000.0 * PI * 16e-6 * u * abs(u)
    if u == -0.2:
        assert f == pytest.approx(1.00531e-3, rel=1e-5)
    np.testing.assert_allclose(out.force[1], f * n, rtol=RTOL, atol=1e-18)
    np.testing.assert_allclose(out.force[0], -f * n, rtol=RTOL, atol=1e-18)  # reaction on gravel
    # opposes the relative normal velocity (only the normal part: the tangential
    # slip (0.3, 0.6, 0) contributes nothing)
    assert np.dot(out.force[1], n) * u < 0
    np.testing.assert_array_equal(out.force[2], 0.0)
    # a gravel contact adds nothing to the volume loss (docs/MODEL.md §5)
    np.testing.assert_array_equal(out.pressure, 0.0)


def test_drag_quadratic(drag_scene):
    f1 = _forces(drag_scene, *_drag_config(-0.2)[:2]).force[1]
    f2 = _forces(drag_scene, *_drag_config(-0.4)[:2]).force[1]
    np.testing.assert_allclose(f2, 4.0 * f1, rtol=RTOL)  # doubling u_n quadruples f


def test_drag_uses_gravel_velocity(drag_scene):
    # gravel moving with the water along n: no relative normal velocity, no drag
    x, v, n = _drag_config(-0.2)
    v[0] = -0.2 * n
    out = _forces(drag_scene, x, v)
    np.testing.assert_allclose(out.force[:2], 0.0, atol=1e-18)


def test_drag_only_while_overlapping(drag_scene):
    x, v, n = _drag_config(-0.2)
    x[1] = x[0] + 8.2e-3 * n  # 0.2 mm apart, inside the list cutoff
    out = _forces(drag_scene, x, v)
    np.testing.assert_array_equal(out.force, 0.0)


def test_gravel_adds_nothing_to_pressure(drag_scene):
    # water pair overlapping by 0.6 mm; then the gravel overlaps water 1 deeply:
    # pressures and the water-water force stay exactly the pair-only values.
    r = 3e-3
    a = PI * r * r * (1.935 * 0.1 - 0.935 * 0.01)
    p = 2.25e7 * a * 0.6e-3 / (4 / 3 * PI * r**3)
    w1 = np.array([0.05, 0.05, 0.05])
    w2 = w1 + np.array([5.4e-3, 0.0, 0.0])
    far = np.array([0.09, 0.09, 0.09])
    near = w1 + np.array([-4e-3, 0.0, 0.0])  # 4 mm from w1, 9.4 mm from w2
    zero = np.zeros((3, 3))
    alone = _forces(drag_scene, [far, w1, w2], zero)
    mixed = _forces(drag_scene, [near, w1, w2], zero)
    np.testing.assert_allclose(alone.pressure, [p, p], rtol=RTOL)
    np.testing.assert_array_equal(mixed.pressure, alone.pressure)
    # at rest there is no drag either: the forces are the pair forces, untouched
    np.testing.assert_array_equal(mixed.force, alone.force)
    np.testing.assert_allclose(alone.force[1], [-a * p, 0, 0], rtol=RTOL)


def test_drag_helper_matches():
    # the helper itself: f = -0.5 eta_g rho_w pi r_bar^2 u|u|, with eta_g = 2, r_bar = 4 mm
    f = drag.drag_force(2.0, 1000.0, 4e-3, 0.3, True)
    assert float(f) == pytest.approx(-0.5 * 2 * 1000 * PI * 16e-6 * 0.09, rel=1e-12)


# ------------------------------------------------------------ pillars (§4-5)


def _pillar_scene(kind, eta_g=1.0):
    return _scene(
        [_water_block(0.006, 1, (0.01, 0.04, 0.01), (0.02, 0.06, 0.02))],
        pillars=[{"diameter": 0.01, "x": 0.05, "y": [0.05], "water": kind}],
        water_tbl={"eta_w": 2.0e4, "eta_g": eta_g, "s_E": 0.01},
    )


@pytest.fixture(scope="module")
def pillar_scenes():
    return {k: _pillar_scene(k) for k in ("impermeable", "drag")}


def test_impermeable_pillar_static(pillar_scenes):
    # centre 7.5 mm from the axis at z = 0.02 (beside the shaft): q = 0.5 mm like the bed test
    sc = pillar_scenes["impermeable"]
    n = _unit(1.0, 1.0, 0.0)
    x = np.array([0.05, 0.05, 0.02]) + 7.5e-3 * n
    r, q = 3e-3, 0.5e-3
    a = PI * r * r * (1.935 * q / r - 0.935 * (q / r) ** 2)
    p = 2.25e7 * a * q / (4 / 3 * PI * r**3)
    out = _forces(sc, [x], np.zeros((1, 3)))
    np.testing.assert_allclose(out.pressure, [p], rtol=RTOL)
    np.testing.assert_allclose(out.force[0], a * p * n, rtol=RTOL, atol=1e-18)
    np.testing.assert_allclose(out.pillar_force[0], -a * p * n, rtol=RTOL, atol=1e-18)


def test_drag_pillar_static_and_moving(pillar_scenes):
    sc = pillar_scenes["drag"]
    n = _unit(1.0, 1.0, 0.0)
    x = np.array([0.05, 0.05, 0.02]) + 7.5e-3 * n
    out = _forces(sc, [x], np.zeros((1, 3)))
    # drag-only: no pressure, no push at rest
    np.testing.assert_array_equal(out.pressure, 0.0)
    np.testing.assert_array_equal(out.force, 0.0)
    # moving into the pillar at 0.3 m/s: f = 0.5 * 1000 * pi * r_bar^2 * 0.09 along +n,
    # r_bar = (3 + 5)/2 mm
    v = -0.3 * n
    f = 0.5 * 1000.0 * PI * 16e-6 * 0.09
    out = _forces(sc, [x], [v])
    np.testing.assert_allclose(out.force[0], f * n, rtol=RTOL)
    np.testing.assert_allclose(out.pillar_force[0], -f * n, rtol=RTOL)
    np.testing.assert_array_equal(out.pressure, 0.0)


def test_pillar_permeability_dynamic():
    """Drag-only pillar: the particle passes through it (slowed by the drag);
    impermeable pillar: it bounces back. Thresholds: crossing means the centre
    ends downstream of the far surface of the pillar + r (x > 0.05 + 8 mm); a bounce
    means it ends upstream of the first contact with vx < 0.
    """
    results = {}
    for kind in ("drag", "impermeable"):
        cfg = {
            "duration": 0.1,
            "output_interval": 0.01,
            "gravity": 0.0,
            "precision": "float64",
            "domain": {"length": 0.1, "width": 0.1, "height": 0.1, "walls": []},
            "particles": [
                _water_block(
                    0.006,
                    1,
                    (0.0235, 0.047, 0.017),
                    (0.0305, 0.0535, 0.0235),
                    velocity=(0.5, 0.0, 0.0),
                )
            ],
            "pillars": [{"diameter": 0.01, "x": 0.05, "y": [0.05], "water": kind}],
            # eta_w small: with the scenes' 2e4 the wall contact is overdamped
            # (m / (eta_w pi r^2) = 0.2 ms) and the particle would stick, not bounce
            "water": {"eta_w": 200.0, "eta_g": 0.1, "s_E": 0.01},
        }
        sc = jdem.load_scene(cfg)
        x0 = np.asarray(sc.state.position).copy()
        assert x0[0, 0] == pytest.approx(0.0265, abs=1e-4)  # 15.5 mm before the axis
        x0[0, 1] = 0.05 + 2e-4  # nearly head-on
        st = sc.state.replace(position=jnp.asarray(x0))
        final, frames = jdem.compiled_rollout(sc.system, sc.n_frames)(st, sc.params)
        results[kind] = (
            np.asarray(final.position[0]),
            np.asarray(final.velocity[0]),
            np.asarray(frames.pillar_force),
        )
    x, v, pf = results["drag"]
    # drag-only: the speed after crossing is 0.5 exp(-c/m * path) with c/m =
    # 0.5 eta_g rho_w pi r_bar^2 / m = 22.2 /m and path 16 mm: ~0.35 m/s
    assert x[0] > 0.05 + 8e-3 and v[0] > 0.2
    x, v, pf = results["impermeable"]
    assert x[0] < 0.05 - 8e-3 and v[0] < -0.1


def test_mixed_pillars_bookkeeping():
    # pillar 0 drag-only at y = 0.03, pillar 1 impermeable at y = 0.07; one water
    # particle touching each (q = 0.5 mm), both moving into their pillar at 0.3 m/s.
    # Each pillar must get exactly the reaction of its own law, at its own index.
    sc = _scene(
        [_water_block(0.006, 2, (0.01, 0.04, 0.01), (0.02, 0.0565, 0.02))],
        pillars=[
            {"diameter": 0.01, "x": 0.05, "y": [0.03], "water": "drag"},
            {"diameter": 0.01, "x": 0.05, "y": [0.07], "water": "impermeable"},
        ],
    )
    r, q = 3e-3, 0.5e-3
    x = np.array([[0.05 - 7.5e-3, 0.03, 0.02], [0.05 - 7.5e-3, 0.07, 0.02]])
    v = np.array([[0.3, 0.0, 0.0], [0.3, 0.0, 0.0]])
    a = PI * r * r * (1.935 * q / r - 0.935 * (q / r) ** 2)
    p = 2.25e7 * a * q / (4 / 3 * PI * r**3)
    f_drag = 0.5 * 1.0 * 1000.0 * PI * 16e-6 * 0.09  # along -x (n = -x, u_n = -0.3)
    f_imp = a * p + 2e4 * PI * r * r * 0.3  # pressure + damping, along -x
    out = _forces(sc, x, v)
    np.testing.assert_allclose(out.pressure, [0.0, p], rtol=RTOL, atol=1e-9)
    np.testing.assert_allclose(out.force, [[-f_drag, 0, 0], [-f_imp, 0, 0]], rtol=RTOL, atol=1e-15)
    np.testing.assert_allclose(
        out.pillar_force, [[f_drag, 0, 0], [f_imp, 0, 0]], rtol=RTOL, atol=1e-15
    )
