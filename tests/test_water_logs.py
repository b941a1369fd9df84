"""Water against logs (docs/MODEL.md §6b), float64: one water particle beside a log, by hand.

The log's capsule (the axis segment between its end spheres' centres, the chain radius) is
the water's partner: impermeable, a pressure partner as a wall is (eqs 3-6, §4), moving with
the log; drag-only, the drag of eq 7 alone. The reaction acts on the log at the nearest
surface point, so an off-centre push turns it.
"""

import math

import jax.numpy as jnp
import numpy as np
import pytest

import jdem
from jdem import neighbors
from jdem.forces import make_force_fn
from jdem.params import WATER_BULK_MODULUS

D, L = 0.03, 0.06
"""The log [m]: a diameter of five water particles."""
R_W = 0.003
ETA_W, ETA_G, S_E, RHO_W = 2e4, 1.0, 0.01, 1000.0
CENTRE = np.array([0.1, 0.05, 0.05])


def _scene(water: str):
    d = {
        "precision": "float64",
        "duration": 0.001,
        "dt": 1e-6,
        "domain": {"length": 0.2, "width": 0.1, "height": 0.1, "walls": []},
        "particles": [
            {
                "kind": "water",
                "diameter": 2 * R_W,
                "count": 1,
                "region": {"min": [0.0, 0.0, 0.0], "max": [0.006, 0.006, 0.006]},
            }
        ],
        "logs": [
            {
                "count": 1,
                "diameter": D,
                "length": L,
                "axis": "x",
                "water": water,
                "region": {"min": [0.05, 0.0, 0.0], "max": [0.2, 0.1, 0.1]},
            }
        ],
        "water": {"eta_w": ETA_W, "eta_g": ETA_G, "s_E": S_E, "rho_w": RHO_W},
        "contact": {"wood-wood": {"kn": 1e3, "mu": 0.3}},
    }
    return jdem.load_scene(d)


def _forces(scene, x_water, v_water, v_log=(0.0, 0.0, 0.0)):
    """One force evaluation with the water particle at ``x_water`` and the log at CENTRE (the
    contact lists rebuilt there)."""
    st = scene.state
    logs = st.logs.replace(position=jnp.asarray([CENTRE]), velocity=jnp.asarray([v_log]))
    x = jnp.asarray([x_water])
    points = neighbors.with_log_spheres(x, st.particles.radius, logs, scene.system)
    nbrs = neighbors.rebuild(st.nbrs, *points, scene.system)
    assert not bool(neighbors.overflowed(nbrs))
    out = make_force_fn(scene.system)(
        x, jnp.asarray([v_water]), None, st.history, nbrs, st.particles, scene.params, logs=logs,
    )  # fmt: skip
    return out


def _section(q):
    x = q / R_W
    return math.pi * R_W**2 * (1.935 * x - 0.935 * x**2)


A_OFF, Q = 0.01, 5e-4
"""The particle sits 10 mm along the log from its centre, overlapping its surface by 0.5 mm."""


def test_water_pressure_on_an_impermeable_log():
    scene = _scene("impermeable")
    assert "water-wood" in scene.system.terms
    x = CENTRE + [A_OFF, 0.0, D / 2 + R_W - Q]
    out = _forces(scene, x, [0.0, 0.0, 0.0])
    a = _section(Q)
    p = S_E * WATER_BULK_MODULUS * a * Q / (4 / 3 * math.pi * R_W**3)  # eqs 3-6
    assert float(out.pressure[0]) == pytest.approx(p, rel=1e-12)
    np.testing.assert_allclose(out.force[0], [0.0, 0.0, a * p], rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(out.log_force[0], [0.0, 0.0, -a * p], rtol=1e-12, atol=1e-15)
    # the reaction at the surface point (A_OFF, 0, R) from the centre turns the log
    np.testing.assert_allclose(out.log_torque[0], [0.0, A_OFF * a * p, 0.0], rtol=1e-12, atol=1e-18)


def test_drag_with_the_logs_surface_velocity():
    """eq 7 with r_bar = (r_w + R) / 2 and u_n = (v_w - v_surface) . n: the same drag for
    the water moving onto the log as for the log moving onto the water."""
    scene = _scene("drag")
    assert "water-wood" not in scene.system.terms and "water-wood-drag" in scene.system.terms
    x = CENTRE + [A_OFF, 0.0, D / 2 + R_W - Q]
    u = 0.2
    drag = 0.5 * ETA_G * RHO_W * math.pi * (0.5 * (R_W + D / 2)) ** 2 * u * u
    for v_water, v_log in (([0.0, 0.0, -u], [0.0, 0.0, 0.0]), ([0.0, 0.0, 0.0], [0.0, 0.0, u])):
        out = _forces(scene, x, v_water, v_log)
        assert float(out.pressure[0]) == 0.0  # drag-only: no volume loss
        np.testing.assert_allclose(out.force[0], [0.0, 0.0, drag], rtol=1e-12)
        np.testing.assert_allclose(out.log_force[0], [0.0, 0.0, -drag], rtol=1e-12)


def test_water_beyond_the_end_cap_is_pushed_along_the_axis():
    """Past the end the capsule is a hemisphere about the end sphere's centre."""
    scene = _scene("impermeable")
    x = CENTRE + [L / 2 + R_W - Q, 0.0, 0.0]
    out = _forces(scene, x, [0.0, 0.0, 0.0])
    f = out.force[0]
    assert float(f[0]) > 0 and abs(float(f[1])) + abs(float(f[2])) < 1e-12 * float(f[0])
    np.testing.assert_allclose(out.log_torque[0], 0.0, atol=1e-15)


def test_listed_water_log_pairs_equal_every_water_particle_against_every_log():
    """The "wl" list (water rows, the logs whose capsule they can reach) against the dense
    sum over every water particle and every log: the water's forces and the logs' force and
    torque, at a block of 6 mm water crossed by three moving, spinning logs (one drag-only)."""
    import dataclasses

    from jdem import neighbors
    from jdem.contact import drag, water
    from jdem.forces import log_spheres
    from jdem.geometry import capsule_distance, cross
    from jdem.system import WATER_WOOD, WATER_WOOD_DRAG

    block = {"min": [0.0, 0.0, 0.0], "max": [0.06, 0.06, 0.036]}
    aside = {"min": [0.07, 0.0, 0.0], "max": [0.2, 0.1, 0.1]}
    log = {"count": 1, "diameter": 0.008, "length": 0.04, "axis": "random", "region": aside}
    scene = jdem.load_scene(
        {
            "precision": "float64",
            "duration": 0.001,
            "dt": 1e-6,
            "domain": {"length": 0.2, "width": 0.1, "height": 0.1, "walls": []},
            "particles": [
                {"kind": "water", "diameter": 2 * R_W, "count": 200, "region": block, "seed": 3}
            ],
            "logs": [{**log, "seed": 1}, {**log, "seed": 2}, {**log, "seed": 3, "water": "drag"}],
            "water": {"eta_w": ETA_W, "eta_g": ETA_G, "s_E": S_E, "rho_w": RHO_W},
            "contact": {"wood-wood": {"kn": 1e3, "mu": 0.3}},
        }
    )
    st, system = scene.state, scene.system
    rng = np.random.default_rng(7)
    logs = st.logs.replace(
        position=jnp.asarray([[0.02, 0.03, 0.018], [0.04, 0.03, 0.02], [0.03, 0.02, 0.01]]),
        velocity=jnp.asarray(rng.normal(scale=0.1, size=(3, 3))),
        omega=jnp.asarray(rng.normal(scale=5.0, size=(3, 3))),
    )
    v = jnp.asarray(rng.normal(scale=0.1, size=st.velocity.shape))
    points = neighbors.with_log_spheres(st.position, st.particles.radius, logs, system)
    nbrs = neighbors.rebuild(st.nbrs, *points, system)
    assert not bool(neighbors.overflowed(nbrs))
    only = dataclasses.replace(system, terms=frozenset({WATER_WOOD, WATER_WOOD_DRAG}))
    out = make_force_fn(only)(
        st.position, v, None, st.history, nbrs, st.particles, scene.params, logs=logs
    )
    # the dense sum, (water, log) arrays
    s = log_spheres(logs)
    rw = st.particles.radius[:, None]
    gap, n, on_axis = capsule_distance(st.position, s.tip_a, s.tip_b, logs.radius)
    lever = on_axis + logs.radius[None, :, None] * n - logs.position[None]
    vn = jnp.sum((v[:, None] - logs.velocity[None] - cross(logs.omega[None], lever)) * n, -1)
    q, a = water.wall_section(jnp.where(logs.impermeable[None], gap, 1.0), rw)
    p = water.pressure(jnp.sum(a * q, 1), rw[:, 0], scene.params.water.modulus)
    mag = a * p[:, None] + water.damping_force(ETA_W, rw, vn, q > 0)
    wp = scene.params.water
    r_bar = 0.5 * (rw + logs.radius[None])
    mag = mag + drag.drag_force(wp.eta_g, wp.rho_w, r_bar, vn, gap < rw)
    f = mag[..., None] * n
    assert int(jnp.sum(gap < rw)) > 20 and float(jnp.max(jnp.abs(f))) > 1e-3  # in the water
    np.testing.assert_allclose(out.pressure, p, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(out.force, f.sum(1), rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(out.log_force, -f.sum(0), rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(out.log_torque, cross(lever, -f).sum(0), rtol=1e-12, atol=1e-16)
