"""Shared helpers for the jdem test suite.

The helpers are exposed as fixtures (``make_gravel``, ``restart_at``, ``with_contact``) so that
test modules never import each other. They only build scene dicts and states through the
public API; nothing here changes the physics' JAX settings (precision is chosen per scene,
one documented switch, jdem/precision.py). The session shares one fresh XLA compilation
cache between its processes, and schedules whole files (or single notebooks) on the workers.
"""

from __future__ import annotations

import copy
import dataclasses
import os
import shutil
import tempfile

import jax
import jax.numpy as jnp
import pytest

import jdem
from jdem import neighbors

CACHE = "JAX_COMPILATION_CACHE_DIR"


def pytest_configure(config):
    """One persistent compilation cache for the session, fresh as on CI: the xdist workers, the
    CLI subprocesses and the notebook kernels inherit it, so a program that several of them
    compile (a scene's step, the seed's rollout) is compiled once. Cached executables are
    XLA's own serialisation of the same program, so results are unchanged."""
    if not hasattr(config, "workerinput"):  # the controlling process (or a run without -n)
        os.environ[CACHE] = tempfile.mkdtemp(prefix="jdem-test-xla-")
        os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "0"
        config.jdem_cache = os.environ[CACHE]
    jax.config.update("jax_compilation_cache_dir", os.environ[CACHE])
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    # one CPU device, as `jdem run` has: started now, so that an ensemble command called
    # in-process (cli.main) keeps it; the cases spread over devices start their own processes
    jax.devices()


def pytest_unconfigure(config):
    if hasattr(config, "jdem_cache"):
        shutil.rmtree(config.jdem_cache, ignore_errors=True)


LONGEST_FIRST = (
    "02_sensitivity",
    "tests/test_log_buoyancy.py",
    "tests/test_joint_fit.py",
    "tests/test_driftwood_twin.py",
    "tests/test_contact_lists.py",
    "tests/test_calibrate_cli.py",
    "tests/test_calibrate_gradients.py",
    "tests/test_gradients_water.py",
    "tests/test_staging.py",
    "tests/test_members.py",
    "01_forward",
    "03_calibration",
)
"""The longest work units (``--durations``: 100-160 s each on the 2-core machine), handed out
first so that no worker is left running one of them alone at the end. A stale entry only costs
balance."""


@pytest.hookimpl(tryfirst=True)
def pytest_collection_modifyitems(items):
    """With ``--dist loadgroup`` (make test), a file is one work unit (its module fixtures are
    built once) unless its tests name their own ``xdist_group``; the longest units go first."""
    for item in items:
        if item.get_closest_marker("xdist_group") is None:
            item.add_marker(pytest.mark.xdist_group(item.nodeid.split("::")[0]))

    def rank(item):
        mark = item.get_closest_marker("xdist_group")
        unit = mark.args[0] if mark.args else mark.kwargs.get("name")
        return LONGEST_FIRST.index(unit) if unit in LONGEST_FIRST else len(LONGEST_FIRST)

    items.sort(key=rank)  # stable: collection order within a unit and among the rest


GRAVEL_DIAMETER = 0.01
"""Gravel sphere diameter used throughout the gravel tests [m] (the paper's 10 mm class)."""

GRAVEL_DENSITY = 2650.0
"""[kg/m^3]"""


def make_gravel_scene(
    *,
    count=1,
    region=None,
    walls=(),
    size=(0.1, 0.1, 0.1),
    dt=1e-5,
    duration=None,
    n_steps=None,
    stride=1,
    gravity=0.0,
    slope_deg=0.0,
    kn=1e4,
    zeta=0.2,
    mu=0.0,
    rolling=0.0,
    wall=None,
    no_tension=True,
    skin=None,
    capacity=1.5,
    packing="cubic",
    spacing=1.0,
    seed=0,
    precision="float64",
    dt_check=True,
    pillars=(),
    diameter=GRAVEL_DIAMETER,
):
    """A gravel-only scene (jdem.Scene) from a few keywords.

    ``wall`` is an optional dict of gravel-wall values that differ from the gravel-gravel
    table (which gravel-wall defaults to). ``n_steps`` sets the duration as n_steps * dt.
    """
    if duration is None:
        duration = (n_steps or stride) * dt
    if region is None:
        region = {"min": [0.0, 0.0, 0.0], "max": list(size)}
    contact = {
        "gravel-gravel": {"kn": kn, "zeta_n": zeta, "mu": mu, "rolling_friction": rolling},
        "no_tension": no_tension,
    }
    if wall is not None:
        contact["gravel-wall"] = {**contact["gravel-gravel"], **wall}
    neighbor = {"capacity_multiplier": capacity}
    if skin is not None:
        neighbor["skin"] = skin
    d = {
        "duration": duration,
        "dt": dt,
        "output_stride": stride,
        "gravity": gravity,
        "slope_deg": slope_deg,
        "precision": precision,
        "dt_check": dt_check,
        "domain": {"length": size[0], "width": size[1], "height": size[2], "walls": list(walls)},
        "particles": [
            {
                "kind": "gravel",
                "diameter": diameter,
                "count": count,
                "density": GRAVEL_DENSITY,
                "region": copy.deepcopy(region),
                "packing": packing,
                "spacing": spacing,
                "seed": seed,
            }
        ],
        "contact": contact,
        "neighbor": neighbor,
    }
    if pillars:
        d["pillars"] = [dict(p) for p in pillars]
    return jdem.load_scene(d)


def restart_state(scene, position, velocity=None, omega=None):
    """The initial State of ``scene`` moved to new centres (N, 3) [m], at rest unless given.

    The neighbour lists are rebuilt at the new centres with the update function and capacity
    the scene allocated (so the state's pytree structure, hence the compiled rollout, is
    reused), the contact history is zero, and forces are left for the rollout to prime.
    Raises if the scene's capacity (set from its lattice start) is too small for the new
    centres: give the scene a denser start or a larger ``capacity``.
    """
    st = scene.state
    dtype = st.position.dtype
    x = jnp.asarray(position, dtype)
    v = jnp.zeros_like(x) if velocity is None else jnp.asarray(velocity, dtype)
    points = neighbors.with_log_spheres(x, st.particles.radius, st.logs, scene.system)
    nbrs = neighbors.update(neighbors.force_rebuild(st.nbrs), *points, scene.system)
    if bool(neighbors.overflowed(nbrs)):
        raise ValueError("restart_state: neighbour capacity too small for the new centres")
    zeros = jax.tree_util.tree_map(jnp.zeros_like, st.history)
    st = st.replace(position=x, velocity=v, nbrs=nbrs, history=zeros, force=jnp.zeros_like(x))
    if st.omega is not None:
        w = jnp.zeros_like(st.omega) if omega is None else jnp.asarray(omega, dtype)
        st = st.replace(omega=w, torque=jnp.zeros_like(w))
    elif omega is not None:
        raise ValueError("restart_state: this scene has no rotation (frictionless)")
    return st


def replace_contact(params, pair=None, **values):
    """params with ContactParams fields replaced, for one pair name or (None) every pair."""
    contact = dict(params.contact)
    dtype = params.dt.dtype
    for name in contact if pair is None else (pair,):
        contact[name] = dataclasses.replace(
            contact[name], **{k: jnp.asarray(v, dtype) for k, v in values.items()}
        )
    return params.replace(contact=contact)


def pile_dict(counts=(6, 6), **top):
    """A small float64 gravel pile that collapses onto the bed (12 spheres of 8 and 6 mm by
    default), as a scene dict: frames every 200 steps of 2e-5 s, 2 frames per chunk. ``top``
    sets top-level keys (None deletes one)."""
    d = {
        "precision": "float64",
        "duration": 0.016,
        "output_stride": 200,
        "chunk_frames": 2,
        "dt": 2e-5,
        "domain": {"length": 0.04, "width": 0.04, "height": 0.1},
        "particles": [
            {
                "kind": "gravel",
                "diameters": [0.008, 0.006],
                "counts": list(counts),
                "region": {"min": [0.0, 0.0, 0.0], "max": [0.04, 0.04, 0.06]},
                "spacing": 1.2,
                "jitter": 0.05,
                "seed": 3,
            }
        ],
        "contact": {"gravel-gravel": {"kn": 5e3, "zeta_n": 0.3, "mu": 0.5}},
        "neighbor": {"capacity_multiplier": 4.0},
    }
    d.update(top)
    return {key: value for key, value in d.items() if value is not None}


SMALL_SEED = {
    "particles.0.counts": [3, 3, 3],
    "particles.1.count": 30,
    "duration": 0.006,
    "output_interval": 0.002,
    "chunk_frames": 2,
}
"""The shipped seed scene (gravel, water, pillars) with 9 gravel and 30 water particles."""


@pytest.fixture(scope="session")
def small_seed():
    """The seed scene with few particles (:data:`SMALL_SEED`), loaded once per session."""
    return jdem.load_scene("sabo_dam_seed", SMALL_SEED)


@pytest.fixture(scope="session")
def make_pile():
    return pile_dict


@pytest.fixture(scope="session")
def make_gravel():
    return make_gravel_scene


@pytest.fixture(scope="session")
def restart_at():
    return restart_state


@pytest.fixture(scope="session")
def with_contact():
    return replace_contact
