"""Logs in the engine (docs/MODEL.md §6b) against physics, float64: rolling and sliding down
an incline, impacts of a gravel sphere on a log end-on and side-on; the ``[[logs]]`` block's
errors.

The log is a solid cylinder (mass and inertia) whose contact surface is a chain of spheres:
rolling about its axis it touches the bed at distance R from the axis, as the cylinder does,
so it rolls at a = g sin(theta) / (1 + I3 / (m R^2)) = 2/3 g sin(theta), and slides above
tan(theta) = 3 mu at g (sin(theta) - mu cos(theta)) while spinning up at 2 mu g cos(theta) / R.
"""

import math
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jdem
from jdem.schema import SceneError

D, L = 0.01, 0.05
"""The test log: 10 mm thick, 50 mm long [m]."""

G = 9.81


def _scene(**top):
    """One log (along y, across the flume) and one gravel sphere parked downstream."""
    d = {
        "precision": "float64",
        "duration": 0.06,
        "output_stride": 1,
        "domain": {"length": 0.3, "width": 0.1, "height": 0.05, "walls": ["bed"]},
        "particles": [
            {
                "kind": "gravel",
                "diameter": 0.006,
                "count": 1,
                "region": {"min": [0.25, 0.0, 0.0], "max": [0.256, 0.006, 0.006]},
            }
        ],
        "logs": [
            {
                "count": 1,
                "diameter": D,
                "length": L,
                "axis": "y",
                "region": {"min": [0.0, 0.0, 0.0], "max": [0.1, 0.1, 0.05]},
            }
        ],
        "contact": {"gravel-gravel": {"kn": 2e4, "zeta_n": 0.3, "mu": 0.5}},
    }
    d.update(top)
    return jdem.load_scene(d)


def _log_motion(scene, state, params, n_steps):
    """The log's centre and angular velocity at every step (n_steps, 3)."""

    def record(s, _):
        return s.logs.position[0], s.logs.omega[0]

    roll = jax.jit(jdem.make_rollout(scene.system, n_steps, checkpoint=False, record=record))
    _, (x, w) = roll(state, params)
    return np.asarray(x), np.asarray(w)


def _on_incline(slope, mu):
    """The log laid on the bed of a ``slope`` degree incline, released from rest: the fitted
    acceleration of its centre down the slope [m/s^2] and of its spin [rad/s^2], after 20 ms
    in which the start transient (settling on its contact springs) has died out."""
    scene = _scene(slope_deg=slope, contact={"gravel-gravel": {"kn": 2e4, "zeta_n": 0.3, "mu": mu}})
    logs = scene.state.logs.replace(position=jnp.asarray([[0.05, 0.05, D / 2]]))
    n = int(0.06 / scene.dt)
    x, w = _log_motion(scene, scene.state.replace(logs=logs), scene.params, n)
    t = scene.dt * np.arange(1, n + 1)
    late = t > 0.02
    return 2 * np.polyfit(t[late], x[late, 0], 2)[0], np.polyfit(t[late], w[late, 1], 1)[0]


def test_log_rolls_without_slip_at_two_thirds_g_sin_theta():
    """tan 20 deg = 0.36 < 3 mu = 1.5: rolling. Once settled, every contact force is steady
    (a static overlap, the no-slip constraint held by a steady tangential spring), which
    velocity Verlet integrates exactly: 1e-6 leaves room for the decayed start transient
    (measured 6e-13), while the sphere's 5/7 would miss by 7 %."""
    a, alpha = _on_incline(20.0, 0.5)
    expected = 2.0 / 3.0 * G * math.sin(math.radians(20.0))
    assert a == pytest.approx(expected, rel=1e-6)
    assert alpha == pytest.approx(expected / (D / 2), rel=1e-6)  # no slip: omega R = v


def test_log_slides_above_the_slip_threshold():
    """tan 30 deg = 0.58 > 3 mu = 0.3: sliding at the Coulomb limit (measured 6e-13)."""
    theta, mu = math.radians(30.0), 0.1
    a, alpha = _on_incline(30.0, mu)
    assert a == pytest.approx(G * (math.sin(theta) - mu * math.cos(theta)), rel=1e-6)
    assert alpha == pytest.approx(2 * mu * G * math.cos(theta) / (D / 2), rel=1e-6)


KN, ZETA, V0, DG = 2e4, 0.3, 0.2, 0.01
"""Impact tests: stiffness [N/m], damping ratio, approach speed [m/s], gravel diameter [m]."""


def _impact(hit: str, length: float = L):
    """A gravel sphere hits a free log of ``length`` without gravity, frictionless, unclipped
    law, dt = t_c / 400: "end" along the log's axis onto its end, "side" across it at its
    centre. Returns (restitution, force duration, e, t_c analytic)."""
    scene = _scene(
        logs=[{**_with_log(), "length": length, "axis": "y"}],
        gravity=0.0,
        domain={"length": 0.2, "width": 0.2, "height": 0.2, "walls": []},
        particles=[
            {
                "kind": "gravel",
                "diameter": DG,
                "count": 1,
                "region": {"min": [0.15, 0.15, 0.15], "max": [0.16, 0.16, 0.16]},
            }
        ],
        contact={"no_tension": False, "gravel-gravel": {"kn": KN, "zeta_n": ZETA, "mu": 0.0}},
    )
    m_g, m_l = float(scene.state.particles.mass[0]), float(scene.state.logs.mass[0])
    m_eff = m_g * m_l / (m_g + m_l)
    t_c = math.pi / math.sqrt(KN / m_eff * (1 - ZETA**2))
    dt = t_c / 400
    gap = 20.5 * V0 * dt  # contact starts between steps 20 and 21
    centre = np.array([0.05, 0.05, 0.05])
    reach = D / 2 + DG / 2
    if hit == "end":  # the log lies along y
        x_g, normal = centre + [0.0, length / 2 + DG / 2 + gap, 0.0], np.array([0.0, 1.0, 0.0])
    else:  # first touch where the nearest chain sphere is reached
        offsets = scene.state.logs.offsets[0, :, 2]
        nearest = float(jnp.min(jnp.abs(offsets)))
        rise = math.sqrt(reach**2 - nearest**2)
        x_g, normal = centre + [0.0, 0.0, rise + gap], np.array([0.0, 0.0, 1.0])
    state = scene.state.replace(
        position=jnp.asarray([x_g]),
        velocity=jnp.asarray([-V0 * normal]),
        logs=scene.state.logs.replace(position=jnp.asarray([centre])),
    )

    def record(s, _):
        return s.velocity[0] - s.logs.velocity[0]

    roll = jax.jit(jdem.make_rollout(scene.system, 840, checkpoint=False, record=record))
    _, v_rel = roll(state, scene.params.replace(dt=jnp.asarray(dt)))
    vn = np.asarray(v_rel) @ normal
    changed = np.nonzero(np.abs(np.diff(vn)) > 0)[0]
    e = math.exp(-math.pi * ZETA / math.sqrt(1 - ZETA**2))
    return vn[-1] / V0, (changed[-1] - changed[0]) * dt, e, t_c


@pytest.mark.parametrize("hit", ["end", "side"])
def test_log_sphere_impact_restitution_and_duration(hit):
    """End-on onto the end sphere, side-on onto the middle sphere: one chain sphere takes the
    hit, through the log's centre, so the classical linear spring-dashpot results hold with
    m* of the sphere and the whole log. Tolerances as for two spheres (docs/MODEL.md §6): the
    half-step dashpot's O(dt) error moves e by about 0.4 % at dt = t_c / 400 (measured
    -0.36 %), the duration is resolved to one step (0.25 %)."""
    e, duration, e_lin, t_c = _impact(hit)
    assert e == pytest.approx(e_lin, rel=0.01)
    assert duration == pytest.approx(t_c, rel=0.02)


def test_side_hit_on_a_groove_meets_two_chain_spheres():
    """The cost of the chain of spheres: a side hit midway between two chain spheres presses
    on both, along normals tilted by beta (sin beta = (pitch / 2) / (R + R_g)): a stiffness
    2 k cos^2 beta and a damping ratio sqrt(2) zeta cos beta (docs/MODEL.md §6b), so e and
    t_c are those of the stiffer, more damped contact. A log of 16 chain spheres has a groove
    at its centre, so the hit does not turn it. Tolerances as for one contact, 1 % and 2 %
    (measured -0.20 % in e and -0.27 % in t_c)."""
    pitch = D / 4
    e, duration, _, t_c = _impact("side", length=D + 15 * pitch)
    cos_b = math.sqrt(1 - (pitch / 2 / (D / 2 + DG / 2)) ** 2)
    zeta2 = math.sqrt(2) * ZETA * cos_b
    assert e == pytest.approx(math.exp(-math.pi * zeta2 / math.sqrt(1 - zeta2**2)), rel=0.01)
    stiffer = math.sqrt(2) * cos_b * math.sqrt(1 - zeta2**2) / math.sqrt(1 - ZETA**2)
    assert duration == pytest.approx(t_c / stiffer, rel=0.02)
    assert e < 0.7 * math.exp(-math.pi * ZETA / math.sqrt(1 - ZETA**2))


def _log_impact(partner: str):
    """A log along y (moving -z onto a second log along x, crossing it at both centres, or
    +x onto a pillar at its centre) without gravity, frictionless, unclipped law, dt =
    t_c / 400: one chain sphere of each touches. Returns (e, duration, e, t_c analytic)."""
    region = {"min": [0.0, 0.0, 0.0], "max": [0.2, 0.2, 0.2]}
    logs = [{**_with_log(), "axis": "y", "region": region}]
    extra = {}
    if partner == "log":
        logs.append({**_with_log(), "axis": "x", "region": region, "seed": 1})
    else:
        extra["pillars"] = [{"diameter": D, "x": 0.15, "y": [0.1]}]
    scene = _scene(
        gravity=0.0,
        domain={"length": 0.3, "width": 0.2, "height": 0.2, "walls": []},
        logs=logs,
        contact={"no_tension": False, "gravel-gravel": {"kn": KN, "zeta_n": ZETA, "mu": 0.0}},
        **extra,
    )
    m = float(scene.state.logs.mass[0])
    m_eff = m / 2 if partner == "log" else m
    t_c = math.pi / math.sqrt(KN / m_eff * (1 - ZETA**2))
    dt = t_c / 400
    gap = 20.5 * V0 * dt
    if partner == "log":
        centres = [[0.1, 0.1, 0.1 + D + gap], [0.1, 0.1, 0.1]]
        normal = np.array([0.0, 0.0, 1.0])
    else:
        centres = [[0.15 - D - gap, 0.1, 0.1]]
        normal = np.array([-1.0, 0.0, 0.0])
    v = np.zeros((len(centres), 3))
    v[0] = -V0 * normal
    logs = scene.state.logs.replace(position=jnp.asarray(centres), velocity=jnp.asarray(v))

    def record(s, _):
        rel = s.logs.velocity[0] - (s.logs.velocity[1] if partner == "log" else 0.0)
        return rel, s.logs.omega

    roll = jax.jit(jdem.make_rollout(scene.system, 840, checkpoint=False, record=record))
    _, (v_rel, omega) = roll(
        scene.state.replace(logs=logs), scene.params.replace(dt=jnp.asarray(dt))
    )
    assert float(jnp.max(jnp.abs(omega))) < 1e-9  # through the centres: nothing turns
    vn = np.asarray(v_rel) @ normal
    changed = np.nonzero(np.abs(np.diff(vn)) > 0)[0]
    e = math.exp(-math.pi * ZETA / math.sqrt(1 - ZETA**2))
    return vn[-1] / V0, (changed[-1] - changed[0]) * dt, e, t_c


@pytest.mark.parametrize("partner", ["log", "pillar"])
def test_log_impact_on_a_log_and_on_a_pillar(partner):
    """Crossed logs meet at one chain sphere each (m* = m / 2); a log side-on against a
    pillar at its middle chain sphere (m* = m, a fixed partner). Tolerances as for the
    log-sphere impacts."""
    e, duration, e_lin, t_c = _log_impact(partner)
    assert e == pytest.approx(e_lin, rel=0.01)
    assert duration == pytest.approx(t_c, rel=0.02)


def _with_log(**log):
    base = {
        "count": 1,
        "diameter": D,
        "length": L,
        "region": {"min": [0.0, 0.0, 0.0], "max": [0.1, 0.1, 0.05]},
    }
    return {**base, **log}


@pytest.mark.parametrize(
    ("log", "message"),
    [
        ({"length": 0.5 * D}, "logs[0].length = 0.005: shorter than its diameter"),
        ({"count": 0}, "logs[0].count = 0: must be > 0"),
        ({"density": -1.0}, "logs[0].density = -1.0: must be > 0"),
        ({"axis": "w"}, "logs[0].axis = 'w': must be one of"),
        ({"water": "porous"}, "logs[0].water = 'porous': must be one of"),
        ({"diameter": 1e-9}, "spheres, more than 1000; give a larger spacing"),
        ({"count": 20_000}, "logs: 20000 logs in all, more than jdem's limit of 10000"),
        ({"spacing": 2.0}, "logs[0].spacing = 2.0: must be <= 1"),
        ({"lenght": 0.03}, "logs[0].lenght: unknown key (did you mean 'length'?)"),
        ({"count": 500}, "logs[0].region: no room for log"),
        ({"region": {"min": [0, 0, 0], "max": [0.02, 0.1, 0.05]}, "axis": "x"}, "too small"),
    ],
)
def test_log_block_errors_name_the_field(log, message):
    with pytest.raises(SceneError, match=re.escape(message)):
        _scene(logs=[_with_log(**log)])


def test_a_log_mass_out_of_the_precisions_range_is_refused():
    with pytest.raises(
        SceneError, match=re.escape("logs: a mass of 3.927e+294 is 0 or inf in float32")
    ):
        _scene(precision="float32", logs=[_with_log(density=1e300)])


def test_logs_without_gravel_need_a_wood_table():
    water = {
        "kind": "water",
        "diameter": 0.006,
        "count": 1,
        "region": {"min": [0.25, 0.0, 0.0], "max": [0.256, 0.006, 0.006]},
    }
    with pytest.raises(SceneError, match="contact.wood-wood: required"):
        _scene(particles=[water], contact={}, water={"eta_w": 1.0, "eta_g": 1.0})


def test_run_file_stores_the_logs_and_their_restart_point(tmp_path):
    """jdem.run writes the logs' frames with units, and the restart point restores them
    exactly (a resumed run continues the same logs)."""
    import h5py

    from jdem import io

    scene = _scene(duration=0.004, output_stride=100, chunk_frames=2)
    path = tmp_path / "logs.h5"
    _, final = jdem.run(scene, str(path), progress=False)
    with h5py.File(path, "r") as f:
        frames = int(f.attrs["frames_written"])
        assert f["frames/log_orientation"].shape == (frames, 1, 4)
        assert f["frames/log_orientation"].attrs["units"] == "1"
        assert f["frames/log_position"].attrs["units"] == "m"
        assert f["logs/inertia"].attrs["units"] == "kg m^2"
        stored = f["frames/log_position"][-1]
        np.testing.assert_allclose(np.linalg.norm(f["frames/log_orientation"][()], axis=-1), 1.0)
    np.testing.assert_array_equal(stored, np.asarray(final.logs.position))
    restart, _ = io.read_restart(path, scene)
    for key in io.LOG_KEYS:
        np.testing.assert_array_equal(getattr(restart.logs, key), getattr(final.logs, key))


def test_forward_derivative_through_a_sliding_log_equals_finite_differences():
    """d(velocity down the slope)/d(contact.wood-wall.mu) of a sliding log over 1,000 steps:
    forward mode against central differences (float64, step 1e-6 in mu: truncation ~1e-12,
    round-off ~1e-10 relative; measured 2e-10). Sliding at the Coulomb limit it is
    -(integral of the normal force) / m = -g cos(theta) t + v_z(t), v_z the settling's
    remaining normal speed: 1e-3 (measured 1e-12)."""
    from jdem.params import get_leaf, replace_leaves

    theta = 30.0
    scene = _scene(
        slope_deg=theta, contact={"gravel-gravel": {"kn": 2e4, "zeta_n": 0.3, "mu": 0.1}}
    )
    logs = scene.state.logs.replace(position=jnp.asarray([[0.05, 0.05, D / 2]]))
    state = scene.state.replace(logs=logs)
    n = 1000
    roll = jdem.make_rollout(scene.system, n, checkpoint=False, record=lambda s, _: None)

    @jax.jit
    def speed(mu):
        params = replace_leaves(scene.params, {"contact.wood-wall.mu": mu})
        return roll(state, params)[0].logs.velocity[0, 0]

    mu = get_leaf(scene.params, "contact.wood-wall.mu")
    _, tangent = jax.jvp(speed, (mu,), (jnp.ones_like(mu),))
    h = 1e-6
    fd = (speed(mu + h) - speed(mu - h)) / (2 * h)
    assert float(tangent) == pytest.approx(float(fd), rel=1e-6)
    t = n * scene.dt
    assert float(tangent) == pytest.approx(-G * math.cos(math.radians(theta)) * t, rel=1e-3)


def test_a_log_leaving_the_domain_stops_the_run_by_name(tmp_path):
    scene = _scene(gravity=0.0, duration=0.004, output_stride=100, chunk_frames=2)
    scene.state = scene.state.replace(
        logs=scene.state.logs.replace(velocity=jnp.asarray([[0.0, 0.0, 400.0]]))
    )
    with pytest.raises(jdem.runner.SimulationError, match="log 0 left the domain"):
        jdem.run(scene, str(tmp_path / "away.h5"), progress=False)


def _lists_at(scene, position, logs):
    """The scene's contact lists rebuilt for particles at ``position`` and ``logs``."""
    from jdem import neighbors

    st, system = scene.state, scene.system
    points = neighbors.with_log_spheres(jnp.asarray(position), st.particles.radius, logs, system)
    nbrs = neighbors.rebuild(st.nbrs, *points, system)
    assert not bool(neighbors.overflowed(nbrs))
    return nbrs


def test_parallel_logs_touch_along_a_line_with_its_torque():
    """Log B lies on log A, both along x, pitched by phi about y: chain sphere i of B (at s_i
    along its axis) presses on sphere i of A with overlap q0 + s_i sin(phi), so the contact
    carries B's load along the whole overlap: the force k S q0 whatever phi, the torque
    -k sin(phi) sum s_i^2, through phi = 0 without a jump (a single closest point would
    flip the torque from +F L/2 to -F L/2 there). Linear law, frictionless: exact up to the
    tilt of the normals, of order (phi s_max / D)^2 = 1.6e-5 at the largest phi (measured
    2.0e-6)."""
    from jdem.forces import make_force_fn
    from jdem.rigid import quat_from_axis_angle

    kn, q0 = 2e4, 1e-4
    region = {"min": [0.0, 0.0, 0.0], "max": [0.2, 0.2, 0.2]}
    scene = _scene(
        gravity=0.0,
        domain={"length": 0.3, "width": 0.2, "height": 0.2, "walls": []},
        logs=[{**_with_log(), "count": 2, "axis": "x", "region": region}],
        contact={"gravel-gravel": {"kn": kn, "zeta_n": 0.3, "mu": 0.0}},
    )
    st = scene.state
    s_i = np.asarray(st.logs.offsets[0, :, 2])
    force_fn = make_force_fn(scene.system)
    centres = jnp.asarray([[0.1, 0.1, 0.1], [0.1, 0.1, 0.1 + D - q0]])
    y = jnp.asarray([0.0, 1.0, 0.0])
    for phi in (-2e-3, -1e-3, 0.0, 1e-3, 2e-3):
        q = jnp.stack(
            [quat_from_axis_angle(y, math.pi / 2), quat_from_axis_angle(y, math.pi / 2 + phi)]
        )
        logs = st.logs.replace(position=centres, orientation=q)
        nbrs = _lists_at(scene, st.position, logs)
        out = force_fn(
            st.position, st.velocity, st.omega, st.history, nbrs, st.particles, scene.params,
            logs=logs,
        )  # fmt: skip
        assert float(out.log_force[1, 2]) == pytest.approx(kn * len(s_i) * q0, rel=1e-6)
        torque = -kn * math.sin(phi) * np.sum(s_i**2)
        assert float(out.log_torque[1, 1]) == pytest.approx(torque, rel=2e-5, abs=1e-12)
        np.testing.assert_allclose(out.log_force[0], -out.log_force[1], atol=1e-12)


def _logs_alone(**top):
    """Four logs on a 10 degree bed, no [[particles]] block, rolling into three pillars."""
    d = {
        "duration": 0.2,
        "output_interval": 0.04,
        "slope_deg": 10.0,
        "domain": {"length": 0.3, "width": 0.07, "height": 0.1},
        "pillars": [{"diameter": 0.01, "x": 0.2, "count": 3, "gap": 0.01, "height": 0.05}],
        "logs": [
            {
                "count": 4,
                "diameter": 0.006,
                "length": 0.03,
                "axis": "y",
                "region": {"min": [0.02, 0.0, 0.0], "max": [0.12, 0.07, 0.03]},
            }
        ],
        "contact": {"wood-wood": {"kn": 1e4, "zeta_n": 0.3, "mu": 0.5}},
    }
    d.update(top)
    return d


def test_a_scene_of_logs_alone_loads_runs_and_writes_its_frames(tmp_path):
    """No particle at all: the logs fall onto the bed and roll downstream (+x), their frames
    written and read back."""
    import h5py

    from jdem import runner

    scene = jdem.load_scene(_logs_alone())
    assert scene.system.n == 0 and scene.system.n_logs == 4
    assert {"wood-wall", "wood-pillar", "wood-wood"} <= scene.system.terms
    path = tmp_path / "logs.h5"
    result, final = runner.run(scene, str(path), progress=False)
    assert int(final.health[0]) == -1 and result.frames_written == scene.n_frames
    with h5py.File(path, "r") as f:
        x = f["frames/log_position"][()]
        assert f["frames/log_orientation"].shape == (scene.n_frames, 4, 4)
        captured = f["profiles/captured_logs"][()]
    assert x.shape == (scene.n_frames, 4, 3)
    assert np.all(x[-1, :, 0] > x[0, :, 0] + 3e-3)  # rolled downstream
    assert np.all(x[-1, :, 2] < 0.006)  # on the bed: centre within a diameter of it
    # the logs' profiles are written (centres upstream of the dam line x = 0.2), and plotted
    np.testing.assert_array_equal(captured, np.sum(x[..., 0] < 0.2, axis=1))  # the pillars' x
    from jdem.plot import plot_run

    pictures = plot_run(path, tmp_path / "pictures")
    assert [p.name for p in pictures] == ["snapshots.png", "profiles.png"]


@pytest.mark.parametrize(
    ("top", "message"),
    [
        ({"logs": []}, r"particles = \[\], logs = \[\]: a scene needs at least one"),
        ({"contact": {}}, r"contact\.wood-wood: required for a scene with logs and no gravel"),
        ({"logs": [{"count": 1, "diameter": 0.006, "length": 0.03}]}, r"logs\[0\]\.region"),
    ],
)
def test_a_scene_of_logs_alone_names_its_bad_field(top, message):
    with pytest.raises(SceneError, match=message):
        jdem.load_scene(_logs_alone(**top))
