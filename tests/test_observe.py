"""The observables a lab adds, on tiny hand-made states whose answers are known by hand: the
exact form, the smooth form in its sharp limit, a finite gradient, and the registry the data
format reads."""

from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jdem import observe
from jdem.data.format import OBSERVABLES, Series
from jdem.system import GRAVEL, WATER

R_W, R_G = 0.01, 0.02  # water and gravel radii [m]

# x, z, vx, kind, radius; y = 0 for all
PARTICLES = [
    (0.200, 0.010, 1.0, WATER, R_W),  # gauge / section at x = 0.2: a column of three
    (0.200, 0.035, 2.0, WATER, R_W),
    (0.205, 0.050, 3.0, WATER, R_W),  # the surface there: top 0.06; the top layer 0.04-0.06
    (0.230, 0.500, 9.0, WATER, R_W),  # a splash 3 cm downstream: outside every window
    (0.600, 0.010, -0.5, WATER, R_W),  # x = 0.6: one particle, top 0.02
    (0.600, 0.200, 0.0, GRAVEL, R_G),  # gravel above it: not water
    (0.300, 0.020, 0.0, GRAVEL, R_G),  # upstream of the dam (x = 0.5), d = 0.04
    (0.350, 0.060, 0.0, GRAVEL, 0.01),  # upstream, d = 0.02
    (0.700, 0.020, 0.0, GRAVEL, R_G),  # downstream, d = 0.04
]


def _scene():
    kind = np.array([p[3] for p in PARTICLES], np.int32)
    radius = jnp.asarray([p[4] for p in PARTICLES], jnp.float32)
    return SimpleNamespace(
        name="hand",
        kind=kind,
        state=SimpleNamespace(particles=SimpleNamespace(radius=radius)),
        config={
            "observe": {"dam_x": 0.5, "front_quantile": 0.98, "deposit_bin": 0.1},
            "domain": {"length": 1.0},
        },
        system=SimpleNamespace(
            n_gravel=int(np.sum(kind == GRAVEL)),
            n_water=int(np.sum(kind == WATER)),
            n_logs=0,
            pillars=[],
            planes=(),
        ),
    )


def _frame(shift=0.0):
    pos = jnp.asarray([[p[0] + shift, 0.0, p[1]] for p in PARTICLES], jnp.float32)
    vel = jnp.asarray([[p[2], 0.0, 0.0] for p in PARTICLES], jnp.float32)
    zero = jnp.zeros((0, 3))
    return SimpleNamespace(position=pos, velocity=vel, pillar_force=zero, wall_force=zero)


AT = {
    "water_depth": [0.2, 0.6, 0.9],
    "surface_velocity": [0.2, 0.6, 0.9],
    "captured_volume": [[0.03, 0.05], [0.015, 0.025], [0.1, 0.2]],
}
NAMES = ("water_depth", "surface_velocity", "captured_volume", "deposit_height")
EDGES = np.array([0.25, 0.325, 0.4])  # deposit profile upstream of the dam: two bins
V = 4.0 / 3.0 * np.pi


def _hand():
    """The answers by hand."""
    return {
        # gauge 0.2: the column's top 0.05 + 0.01 (the splash at 0.23 lies outside +-0.01);
        # gauge 0.6: 0.01 + 0.01 (the gravel above is not water); gauge 0.9: dry
        "water_depth": [0.06, 0.02, 0.0],
        # section 0.2: the surface at 0.06, the top layer (one diameter, 0.02) holds the tops
        # 0.06 and 0.045 (vx 3 and 2; the bottom one's top 0.02 is below 0.04): mean 2.5
        "surface_velocity": [2.5, -0.5, 0.0],
        # upstream of x = 0.5: d = 0.04 -> one sphere of r 0.02, d = 0.02 -> one of r 0.01
        "captured_volume": [V * R_G**3, V * 0.01**3, 0.0],
        # the bins [0.25, 0.325) and [0.325, 0.4): gravel tops 0.04 and 0.07
        "deposit_height": [0.04, 0.07],
    }


def test_the_located_observables_match_the_hand_answers_exactly():
    fn = observe.make_profiles_fn(_scene(), None, NAMES, edges=EDGES, at=AT)
    out = fn(_frame())
    for name, expected in _hand().items():
        np.testing.assert_allclose(out[name], expected, rtol=1e-6, atol=1e-9, err_msg=name)


@pytest.mark.parametrize("width", [1e-4, 1e-5])
def test_the_smooth_forms_agree_with_the_exact_ones_in_the_sharp_limit(width):
    """The heights and velocities within a few widths, the volumes to round-off: the smooth
    forms carry an error of order the width (the Boltzmann operator's, sigmoid tails)."""
    fn = observe.make_profiles_fn(_scene(), width, NAMES, edges=EDGES, at=AT)
    out = fn(_frame())
    for name, expected in _hand().items():
        np.testing.assert_allclose(out[name], expected, atol=20 * width, err_msg=name)


@pytest.mark.parametrize(
    "name, index, shift",
    [
        ("water_depth", 0, 0.006),  # the column leaving the gauge's window at x = 0.2
        ("surface_velocity", 0, 0.006),
        ("captured_volume", 1, 0.148),  # the d = 0.02 sphere crossing the dam line
        ("deposit_height", 0, 0.02),
    ],
)
def test_the_smooth_forms_have_the_gradients_of_their_values(name, index, shift):
    """Every particle moved downstream by s: d profile / d s by jax.grad against central
    differences of the smooth profile (width 5 mm), non-zero where the answer moves."""
    fn = observe.make_profiles_fn(_scene(), 5e-3, NAMES, edges=EDGES, at=AT)

    def value(s):
        return fn(_frame(s))[name][index]

    g = float(jax.grad(value)(jnp.float32(shift)))
    h = 2e-4
    fd = (float(value(jnp.float32(shift + h))) - float(value(jnp.float32(shift - h)))) / (2 * h)
    assert g != 0.0 and g == pytest.approx(fd, rel=0.02)


def test_located_profiles_need_their_places_and_existing_material():
    scene = _scene()
    with pytest.raises(ValueError, match="need their places"):
        observe.make_profiles_fn(scene, None, ["water_depth"])
    with pytest.raises(ValueError, match="d_min < d_max"):
        observe.make_profiles_fn(scene, None, ["captured_volume"], at={"captured_volume": [[2, 1]]})
    with pytest.raises(ValueError, match="gauge positions"):
        observe.make_profiles_fn(scene, None, ["water_depth"], at={"water_depth": [[0.1, 0.2]]})
    dry = _scene()
    dry.system.n_water = 0
    with pytest.raises(ValueError, match="do not exist"):
        observe.make_profiles_fn(dry, None, ["surface_velocity"], at=AT)
    # a run file stores only the profiles that need no place
    assert not set(observe.available_profiles(scene)) & set(observe.LOCATED)


def test_the_one_registry_names_the_profiles_of_located_observables():
    places = {"water_depth": 0.04, "surface_velocity": 0.04, "captured_volume": (1e-3, 2e-3)}
    for name, at in places.items():
        obs = OBSERVABLES[name]
        assert obs.parameter and obs.profile in observe.LOCATED
        assert obs.units == observe.PROFILE_UNITS[obs.profile]
        series = Series(
            observable=name,
            coordinate=[0.0, 0.01],
            value=[1.0, 2.0],
            sigma=0.1,
            units=obs.units,
            coordinate_units="s",
            at=at,
        )
        assert series.coordinate_name == "time"


def test_a_series_finer_than_the_output_interval_is_refused():
    """A 1 kHz force needs frames every 1 ms: with 5 ms frames it is refused, naming the
    series and the interval; frames of a whole number of steps within one step pass."""
    times = np.arange(0.0, 0.05, 1e-3)
    problem = observe.sampling_problem("impact", times, 5e-3)
    assert "0.005 s apart, coarser than the 0.001 s spacing of series 'impact'" in problem
    assert not observe.sampling_problem("impact", times, 1e-3)
    assert not observe.sampling_problem("impact", times, 1.0004e-3, tolerance=5e-7)
