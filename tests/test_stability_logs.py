"""The water-log drag's stable step (eq 7 with the log's capsule the partner, docs/MODEL.md §6b):
the limit against a hand computation, and a water particle dragged against a heavy log that
stays stable just below it and blows up just above it.

The drag f = -b u|u|, b = 0.5 eta_g rho_w pi r_bar^2, explicit in the half-step relative
velocity: u' = u (1 - dt b |u| / m), m the pair's effective mass, grows once dt > 2 m / (b |u|).
The log here is heavy (1e6 kg/m^3) so that the single water particle is what the estimate's
mass is, to 0.2 %: the 5 % margins either side of the limit test the formula, not the
estimate's allowance for the many water particles that can touch a log at once.
"""

import math

import jax
import numpy as np
import pytest

import jdem
from jdem import stability

D, L, RHO_LOG = 0.01, 0.05, 1e6
"""The log: diameter, length [m], density [kg/m^3]."""
D_W, U0, ETA_G, RHO_W = 0.006, 1.0, 1000.0, 1000.0
"""The water particle's diameter [m] and speed towards the log [m/s]; eta_g [-]; rho_w."""
CENTRE = np.array([0.05, 0.05, 0.05])
"""The log's centre [m]; it lies along y."""


def _scene(**top):
    reach = np.array([D / 2, L / 2, D / 2]) + 1e-9  # the region holds the log exactly here
    d = {
        "precision": "float64",
        "gravity": 0.0,
        "duration": 30 * 1e-6,
        "output_stride": 1,
        "domain": {"length": 0.1, "width": 0.1, "height": 0.1, "walls": []},
        "particles": [
            {
                "kind": "water",
                "diameter": D_W,
                "count": 1,
                "velocity": [U0, 0.0, 0.0],
                "region": {"min": [0.0, 0.0, 0.0], "max": [D_W, D_W, D_W]},
            }
        ],
        "logs": [
            {
                "count": 1,
                "diameter": D,
                "length": L,
                "density": RHO_LOG,
                "axis": "y",
                "water": "drag",
                "region": {"min": list(CENTRE - reach), "max": list(CENTRE + reach)},
            }
        ],
        "contact": {"wood-wood": {"kn": 1e4}},
        "water": {"eta_w": 0.0, "eta_g": ETA_G, "s_E": 0.01, "rho_w": RHO_W},
    }
    d.update(top)
    return jdem.load_scene(d)


@pytest.fixture(scope="module")
def scene():
    return _scene()


def test_the_water_log_drag_limit_is_the_hand_computed_one(scene):
    r_w, r_l = D_W / 2, D / 2
    m_w = RHO_W * math.pi / 6 * D_W**3
    m_l = RHO_LOG * math.pi * r_l**2 * L
    # water centres on the capsule grown by r_w: axis L - D long, radius r_l + r_w; each
    # water particle takes (2 r_w)^2 of it
    reach = r_l + r_w
    n = (2 * math.pi * reach * (L - D) + 4 * math.pi * reach**2) / (2 * r_w) ** 2
    m_eff = 1 / (1 / m_w + n / m_l)
    b = 0.5 * ETA_G * RHO_W * math.pi * (0.5 * (r_w + r_l)) ** 2
    want = 2 * m_eff / (b * U0)
    assert scene.limit.term == "water-wood drag"
    assert scene.limit.dt == pytest.approx(want, rel=1e-12)
    assert scene.params.dt == pytest.approx(scene.config["dt_safety"] * want, rel=1e-12)
    assert abs(m_eff / m_w - 1) < 2.5e-3  # the single particle is the estimate's mass


def _half_step_speeds(scene, factor):
    """The water particle's half-step speeds |u| (the drift's, from its positions) over 30
    steps at dt = factor x the limit: placed half a water radius inside the reach of the
    log's side, moving at it at U0, its first half kick of zero force (so that the first
    half-step speed is U0: u' = u (1 - dt b |u| / m) from the start)."""
    dt = factor * scene.limit.dt
    params = scene.params.replace(dt=np.float64(dt))
    x = CENTRE - np.array([D / 2 + D_W / 4, 0.0, 0.0])
    state = scene.state.replace(position=jax.numpy.asarray([x]), step=jax.numpy.asarray(1))
    _, frames = jdem.compiled_rollout(scene.system, 30)(state, params)
    path = np.concatenate([[x[0]], np.asarray(frames.position)[:, 0, 0]])
    return np.abs(np.diff(path)) / dt


def test_the_drag_is_stable_below_its_limit_and_blows_up_above(scene):
    below = _half_step_speeds(scene, 0.95)
    assert below[0] == pytest.approx(U0, rel=1e-9)
    assert np.all(np.diff(below) < 0) and below[-1] < 0.05 * U0  # decays to rest
    above = _half_step_speeds(scene, 1.05)
    assert above[0] == pytest.approx(U0, rel=1e-9)
    assert np.all(np.diff(above[:4]) > 0)  # grows from the first step
    assert not np.all(above[:10] < 10 * U0)  # and blows up (the particle flies off)


def test_a_given_dt_above_the_drag_limit_is_refused():
    with pytest.raises(jdem.SceneError, match="water-wood drag"):
        _scene(dt=2 * _scene().limit.dt)


def test_log_drag_limit_reduces_to_the_water_particles_for_an_immovable_log():
    b = 0.5 * 0.3 * 1000 * math.pi * 0.004**2
    assert stability.log_drag_limit(0.3, 1000, 0.004, 2.0, 1e-4, np.inf, 50) == pytest.approx(
        2 * 1e-4 / (b * 2.0), rel=1e-12
    )
