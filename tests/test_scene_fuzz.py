"""Property-based fuzzing of the scene loader: a mutated shipped scene loads or raises SceneError.

Mutations of the shipped scene files: deleted keys, wrong types, out-of-range values, NaN,
inf, huge counts, empty lists and nested garbage, one to three at a time. No rollout runs; a
load that succeeds builds its initial contact lists, which is why the examples are bounded.
"""

import math
import tomllib
from importlib import resources

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import jdem
from jdem import SceneError

SHIPPED = {
    name: tomllib.loads(resources.files("jdem.scenes").joinpath(f"{name}.toml").read_text())
    for name in jdem.shipped_scenes()
}


def node_paths(node, prefix=()):
    """Every key path of a nested scene dict (tables and list elements), parents first."""
    out = []
    items = node.items() if isinstance(node, dict) else enumerate(node)
    for key, value in items:
        out.append(prefix + (key,))
        if isinstance(value, dict | list):
            out += node_paths(value, prefix + (key,))
    return out


PATHS = {name: node_paths(raw) for name, raw in SHIPPED.items()}

SPECIAL = [
    math.nan,
    math.inf,
    -math.inf,
    0,
    -1,
    -1e-9,
    1e-30,
    1e30,
    1e300,
    10**9,
    10**12,
    2**63 - 1,
    0.5,
    True,
    "",
    "auto",
    [],
    {},
    [0],
    [math.nan, 1.0, 2.0],
    [10**9, 10**9],
]
garbage = st.recursive(
    st.one_of(
        st.sampled_from(SPECIAL),
        st.floats(allow_nan=True, allow_infinity=True),
        st.integers(min_value=-(2**63), max_value=2**63 - 1),
        st.text(max_size=6),
        st.booleans(),
    ),
    lambda inner: st.one_of(
        st.lists(inner, max_size=3), st.dictionaries(st.text(max_size=5), inner, max_size=3)
    ),
    max_leaves=6,
)


def mutate(raw, path, action, value):
    """A copy of ``raw`` with the node at ``path`` deleted, replaced, emptied or duplicated."""
    import copy

    out = copy.deepcopy(raw)
    parent = out
    for key in path[:-1]:
        parent = parent[key]
    key = path[-1]
    if action == "delete":
        del parent[key]
    elif action == "empty":
        parent[key] = type(parent[key])() if isinstance(parent[key], dict | list) else []
    elif action == "duplicate" and isinstance(parent, list):
        parent.append(copy.deepcopy(parent[key]))
    else:
        parent[key] = value
    return out


@st.composite
def mutated_scene(draw):
    name = draw(st.sampled_from(sorted(SHIPPED)))
    raw = SHIPPED[name]
    for _ in range(draw(st.integers(1, 3))):
        paths = node_paths(raw)
        if not paths:
            break
        path = draw(st.sampled_from(paths))
        action = draw(st.sampled_from(["delete", "replace", "replace", "empty", "duplicate"]))
        raw = mutate(raw, path, action, draw(garbage))
    return raw


@settings(
    max_examples=100,
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
@given(mutated_scene())
def test_a_mutated_shipped_scene_loads_or_raises_scene_error(raw):
    try:
        scene = jdem.load_scene(raw)
    except SceneError as err:
        assert str(err)  # a message, never empty
        return
    assert scene.n_frames >= 1 and scene.dt > 0 and math.isfinite(scene.dt)


@pytest.mark.parametrize("name", sorted(SHIPPED))
def test_every_shipped_scene_has_paths_to_mutate(name):
    assert len(PATHS[name]) > 20
