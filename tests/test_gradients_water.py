"""Gradients of measured quantities with respect to the water coefficients (eta_w, eta_g, s_E)
through the whole scanned rollout, forward and reverse mode, against central finite differences
(float64)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jdem
import jdem.neighbors
from jdem import observe
from jdem.params import replace_leaves

SCENE = {
    "precision": "float64",
    "dt": 2e-5,
    "dt_check": False,
    "duration": 0.03,
    "output_stride": 100,
    "domain": {"length": 0.06, "width": 0.02, "height": 0.08},
    "particles": [
        {
            "kind": "gravel",
            "diameter": 0.008,
            "count": 4,
            "density": 2650.0,
            "region": {"min": [0.02, 0.0, 0.0], "max": [0.04, 0.02, 0.012]},
        },
        {
            "kind": "water",
            "diameter": 0.006,
            "count": 18,
            "density": 1000.0,
            "region": {"min": [0.015, 0.0, 0.013], "max": [0.045, 0.02, 0.03]},
            "velocity": [0.3, 0.0, -0.5],
            "packing": "cubic",
        },
    ],
    "contact": {"gravel-gravel": {"kn": 2e3, "zeta_n": 0.2, "mu": 0.4}},
    "water": {"eta_w": 5e3, "eta_g": 2.0, "s_E": 1e-3},
    "observe": {"dam_x": 0.035},
}
N_FRAMES = 15


NAMES = ("water.eta_w", "water.eta_g", "water.s_E")


@pytest.fixture(scope="module")
def problem():
    scene = jdem.load_scene(SCENE)
    rollout = jdem.make_rollout(scene.system, N_FRAMES)
    # the one definition of the profiles (as the runner and the calibration use it), smooth
    profiles = observe.make_profiles_fn(
        scene, width=1e-3, names=["water_front", "captured_fraction"]
    )

    def measured(theta):
        """The water front and the smooth captured fraction (dam line x = 0.035 m) at the end."""
        params = replace_leaves(scene.params, dict(zip(NAMES, theta, strict=True)))
        final, _ = rollout(scene.state, params)
        p = profiles(final)
        return jnp.stack([p["water_front"], p["captured_fraction"]])

    theta0 = jnp.asarray([5e3, 2.0, 1e-3])
    return scene, jax.jit(measured), theta0


def test_the_run_has_water_gravel_and_water_water_contacts(problem):
    scene, _, _ = problem
    final, frames = jdem.compiled_rollout(scene.system, N_FRAMES)(scene.state, scene.params)
    assert int(final.health[0]) == -1
    assert not bool(jdem.neighbors.overflowed(final.nbrs))  # the pure rollout saw every contact
    x = np.asarray(frames.position)
    gap = np.linalg.norm(x[:, 4:, None] - x[:, None, :4], axis=-1)  # water-gravel distances
    assert np.any(gap < 0.007)  # water overlapped gravel (r_w + r_g = 7 mm): drag acted
    assert float(jnp.max(frames.pressure)) > 0  # water-water / wall contacts loaded


def test_forward_and_reverse_mode_agree_with_finite_differences(problem):
    _, measured, theta0 = problem
    jac_fwd = np.asarray(jax.jacfwd(measured)(theta0))
    jac_rev = np.asarray(jax.jacrev(measured)(theta0))
    assert np.all(np.isfinite(jac_fwd)) and np.all(np.isfinite(jac_rev))
    # forward and reverse differentiate the same program: equal to round-off
    np.testing.assert_allclose(jac_rev, jac_fwd, rtol=1e-8, atol=1e-14)
    # The response is only piecewise smooth (contacts open and close, the water section clips),
    # so a finite difference must not straddle a kink: at h = 1e-4 relative it does here (off by
    # 5x for eta_w), while h = 1e-5, 1e-6 and 1e-7 agree with each other and with AD to ~1e-6.
    for k in range(3):
        h = 1e-6 * float(theta0[k])
        e = jnp.zeros(3).at[k].set(h)
        fd = (np.asarray(measured(theta0 + e)) - np.asarray(measured(theta0 - e))) / (2 * h)
        # round-off of the difference quotient is ~1e-16 * |f| / h ~ 1e-10 * |f| / theta here;
        # 1e-4 relative to the column scale bounds it with a wide margin
        scale = np.max(np.abs(fd)) + 1e-12
        np.testing.assert_allclose(jac_fwd[:, k], fd, rtol=1e-4, atol=1e-4 * scale)
    # every coefficient matters for the water front in this scene
    assert np.all(np.abs(jac_fwd[0]) > 0)
