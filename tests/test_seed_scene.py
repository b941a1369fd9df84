"""The shipped seed scene ``sabo_dam_seed`` (docs/MODEL.md §8), reduced, against the paper's
qualitative Fig. 3 events: the 14 mm gravel is captured upstream of the dam, water
mixes into the gravel body, and water reaches the downstream side through the gaps.

Reduction (run through ``jdem.runner.run``, HDF5 written and read back):
- duration 0.5 s instead of 1.2 s: the events checked here happen by then. In the
  scene as shipped (eta_w = 1.49, s_E = 8.84e-3, eta_g = 0.3, water column against
  the upstream wall, dam at x = 0.15 m) the first water centres pass the dam line at
  ~0.23 s and 34 are fully downstream at 0.5 s; water enters the gravel from ~0.1 s.
- dt_safety 0.25 instead of 0.1 (dt 2.98e-5 s instead of 1.19e-5 s, still 4x below
  the estimated critical step). Checked against the shipped dt_safety = 0.1 over
  the same 0.5 s: water centres inside gravel 169 vs 174 at 0.25 s and 214 vs 203
  at 0.5 s, water fully downstream 34 vs 34 at 0.5 s, 98 % water front 0.204 vs
  0.202 m: the thresholds below hold for both.
- output every 0.025 s; neighbour lists allocated with extra room up front so that
  the runner does not replay (and recompile) a chunk after an overflow: a cost
  choice only, the runner would replay to the same result.
Cost: ~50 s of stepping plus ~30 s of compilation on 2 CPU cores.
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np
import pytest

import jdem
from jdem import io, neighbors, observe
from jdem.runner import run
from jdem.system import GRAVEL, WATER

OVERRIDES = {"duration": 0.5, "output_interval": 0.025, "dt_safety": 0.25}
EXTRA_CAPACITY = {"gg": 12, "ww": 12, "wg": 24, "gw": 0}  # wg starts empty: water far from
# gravel; gw rows hold every plane already


def _roomy(scene):
    """The scene with wider neighbour lists (and a matching zero contact history)."""
    system, st = scene.system, scene.state
    widths = {
        name: (c + EXTRA_CAPACITY[name], p + EXTRA_CAPACITY[name])
        for name, (c, p) in neighbors.capacities(st.nbrs).items()
    }
    nbrs = neighbors.allocate(
        neighbors.neighbor_fns(system), st.position, st.particles.radius, system, widths
    )
    history = dict(st.history)
    if "gg" in history:
        history["gg"] = jnp.zeros((system.n_gravel, nbrs["gg"].idx.shape[1], 3), st.position.dtype)
    return dataclasses.replace(scene, state=st.replace(nbrs=nbrs, history=history))


@pytest.fixture(scope="module")
def seed(tmp_path_factory):
    scene = jdem.load_scene("sabo_dam_seed", overrides=OVERRIDES)
    path = tmp_path_factory.mktemp("seed") / "seed.h5"
    result, _ = run(_roomy(scene), str(path), progress=False)
    assert result.frames_written == scene.n_frames
    frames = io.read_frames(str(path))
    return scene, frames


def _dam(scene):
    pillars = scene.system.pillars
    assert len(pillars) == 3
    return observe.dam_line(scene), pillars[0].radius, pillars[0].z1


def test_seed_scene_layout(seed):
    """What the checks below assume about the shipped scene (fails if it is re-laid out)."""
    scene, frames = seed
    kind, r = frames["kind"], frames["radius"]
    assert np.sum(kind == WATER) == 450 and np.sum(kind == GRAVEL) == 120
    assert np.sum((kind == GRAVEL) & np.isclose(r, 0.007)) == 40
    dam_x, r_p, _ = _dam(scene)
    x0 = np.asarray(scene.state.position)
    assert np.all(x0[kind == GRAVEL, 0] < dam_x)  # gravel starts upstream ...
    assert np.all(x0[kind == WATER, 0] < x0[kind == GRAVEL, 0].min())  # ... water further up
    assert frames["time"][-1] == pytest.approx(0.5, abs=0.03)


def test_big_gravel_captured(seed):
    """Every 14 mm sphere stays upstream of the dam line (captured fraction exactly 1)
    at every frame: the 10 mm clear gaps cannot pass a 14 mm sphere, so only an
    overtopping (pillars are 0.1 m tall), a blow-up or a hole in the pillar contact
    would let one through. The centre may enter a gap up to dam_x - 6.6 mm
    (touching two pillars 20 mm apart); measured max centre x = 0.1418 m."""
    scene, frames = seed
    dam_x, _, _ = _dam(scene)
    big = (frames["kind"] == GRAVEL) & np.isclose(frames["radius"], 0.007)
    x = frames["position"][:, big, 0]
    assert np.max(x) < dam_x - 0.006
    cf = np.array(
        [
            float(
                observe.captured_fraction(
                    jnp.asarray(p[big]),
                    jnp.asarray(frames["radius"][big]),
                    jnp.asarray(frames["kind"][big]),
                    dam_x,
                )
            )
            for p in frames["position"]
        ]
    )
    np.testing.assert_array_equal(cf, 1.0)
    # for the record: the whole gravel; the 6 mm spheres can pass the gaps
    prof = frames["profiles"]
    assert prof["captured_fraction"][-1] > 0.9


def test_water_mixes_into_gravel(seed):
    """Water centres inside gravel spheres (centre distance < the gravel radius).

    The paper's property 1 (docs/MODEL.md §1, §5): nothing pushes water out of gravel.
    None at t = 0 (separate blocks); threshold at the end 10 % of the water
    (45 particles): measured 214 (48 %) at 0.5 s; without water-gravel mixing
    (e.g. a pressure contact that expels water) it would be ~0.
    """
    scene, frames = seed
    dam_x, _, _ = _dam(scene)
    kind = frames["kind"]
    g, w = kind == GRAVEL, kind == WATER
    r_g = frames["radius"][g]

    def inside(pos):
        # gravel upstream of the dam only: the gravel body, not 6 mm strays downstream
        upstream = pos[g][:, 0] < dam_x
        d = np.linalg.norm(pos[w][:, None] - pos[g][None], axis=-1)
        return int(np.sum(np.any((d < r_g[None]) & upstream[None], axis=1)))

    assert inside(np.asarray(scene.state.position)) == 0
    counts = [inside(p) for p in frames["position"]]
    assert counts[-1] >= 45, f"water centres inside gravel per frame: {counts}"


def test_water_passes_dam(seed):
    """Water reaches the downstream side through the gaps.

    Downstream = centre past the pillars' downstream face plus one water radius
    (x > dam_x + r_pillar + r_w = 0.158 m). Threshold 5 particles (1 % of the water):
    measured 34 at 0.5 s (first ones pass the dam line at ~0.25 s). Through the gaps,
    not over the dam: no water centre is ever above the pillar tops (z1 = 0.1 m;
    the water column starts at most 0.093 m high and only collapses). The outflow
    profile (observe.outflow_volume, centres past x = dam_x) is positive and grows
    from zero.
    """
    scene, frames = seed
    dam_x, r_p, z_top = _dam(scene)
    w = frames["kind"] == WATER
    pos = frames["position"][:, w]
    down = np.sum(pos[-1, :, 0] > dam_x + r_p + 0.003)
    assert down >= 5, f"{down} water particles downstream of the dam"
    assert np.max(pos[:, :, 2]) < z_top
    out = frames["profiles"]["outflow_volume"]
    v_w = 4.0 / 3.0 * np.pi * 0.003**3
    assert out[0] == 0.0
    assert out[-1] >= 5 * v_w * (1 - 1e-6)
    # the profile agrees with a direct count of centres past the dam line
    assert out[-1] == pytest.approx(np.sum(pos[-1, :, 0] > dam_x) * v_w, rel=1e-5)
