"""A scene compiles only the interactions it contains.

The strongest form of "a term absent from a scene costs nothing": the step's jaxpr is *identical*
when the code of the absent terms (their implementations in the table of terms, and the laws of
the other particle kind) is replaced by functions that raise, so not one operation of them is
traced, and the compiled step is the same program as in a build without that code.
"""

import dataclasses
import inspect

import jax
import numpy as np
import pytest

import jdem
from jdem import neighbors, rigid, system, terms
from jdem.contact import drag, gravel, water

LAWS = {"water": (water, drag), "gravel": (gravel,), "wood": (rigid,)}
"""The law modules of each element kind (the logs': their rigid-body kinematics, which also
place their chain spheres among the points the lists are searched on)."""

BOX = {"length": 0.05, "width": 0.03, "height": 0.05}
GRAVEL = {
    "kind": "gravel",
    "diameter": 0.006,
    "count": 8,
    "region": {"min": [0.0, 0.0, 0.0], "max": [0.05, 0.03, 0.01]},
}
WATER = {
    "kind": "water",
    "diameter": 0.006,
    "count": 8,
    "region": {"min": [0.0, 0.0, 0.02], "max": [0.05, 0.03, 0.03]},
}
CONTACT = {"gravel-gravel": {"kn": 1e4, "mu": 0.5}}
WATER_PARAMS = {"eta_w": 1e3, "eta_g": 1.0, "s_E": 0.01}


def _jaxpr_text(scene):
    step = jdem.make_step(scene.system)
    return str(jax.make_jaxpr(step)(scene.state, scene.params))


def _forbid(monkeypatch, kind):
    """Make every term that couples ``kind`` particles, and every law of that kind, raise."""

    def boom(*args, **kwargs):
        raise AssertionError("an absent term was traced")

    rows = tuple(
        dataclasses.replace(t, force=boom) if kind in t.kinds and t.force else t
        for t in terms.TERMS
    )
    assert rows != terms.TERMS
    monkeypatch.setattr(terms, "TERMS", rows)
    if kind == "gravel":
        monkeypatch.setattr(terms, "gravel_on_fixed", boom)
    if kind == "wood":  # the logs' laws, their lists' search and their points
        for module, name in (
            (terms, "wood_on_fixed"),
            (terms, "_listed_spheres"),
            (terms, "_water_log_forces"),
            (neighbors.lists, "search_log_pairs"),
        ):
            monkeypatch.setattr(module, name, boom)
    for module in LAWS[kind]:
        for name, fn in inspect.getmembers(module, inspect.isfunction):
            if fn.__module__ == module.__name__:
                monkeypatch.setattr(module, name, boom)


@pytest.fixture(scope="module")
def gravel_scene():
    return jdem.load_scene(
        {"duration": 0.01, "domain": BOX, "particles": [GRAVEL], "contact": CONTACT}
    )


@pytest.fixture(scope="module")
def water_scene():
    return jdem.load_scene(
        {"duration": 0.01, "domain": BOX, "particles": [WATER], "water": WATER_PARAMS}
    )


def test_gravel_only_scene_selects_no_water_term(gravel_scene):
    water_terms = {
        system.WATER_WATER,
        system.WATER_WALL,
        system.WATER_PILLAR,
        system.WATER_PILLAR_DRAG,
        system.WATER_GRAVEL,
    }
    assert not gravel_scene.system.terms & water_terms
    assert gravel_scene.system.lists == ("gg",)
    assert gravel_scene.params.water is None


def test_gravel_only_step_traces_no_water_code(gravel_scene, monkeypatch):
    before = _jaxpr_text(gravel_scene)
    _forbid(monkeypatch, "water")
    assert _jaxpr_text(gravel_scene) == before


WOOD_TERMS = {system.WOOD_GRAVEL, system.WOOD_WOOD, system.WOOD_WALL, system.WOOD_PILLAR}


@pytest.mark.parametrize("scene", ["gravel_scene", "water_scene"])
def test_scene_without_logs_has_no_log_term_state_or_coefficient(scene, request):
    s = request.getfixturevalue(scene)
    assert not s.system.terms & WOOD_TERMS and s.system.n_logs == 0
    assert s.state.logs is None
    assert not any(name.startswith("wood-") for name in s.params.contact)


@pytest.mark.parametrize("scene", ["gravel_scene", "water_scene"])
def test_step_without_logs_traces_no_log_code(scene, request, monkeypatch):
    s = request.getfixturevalue(scene)
    before = _jaxpr_text(s)
    _forbid(monkeypatch, "wood")
    assert _jaxpr_text(s) == before


def test_scene_with_logs_traces_them(gravel_scene):
    log = {
        "count": 2,
        "diameter": 0.004,
        "length": 0.012,
        "region": {"min": [0.0, 0.0, 0.02], "max": [0.05, 0.03, 0.04]},
    }
    scene = jdem.load_scene(
        {
            "duration": 0.01,
            "domain": BOX,
            "particles": [GRAVEL],
            "logs": [log],
            "contact": CONTACT,
        }
    )
    assert WOOD_TERMS - {system.WOOD_PILLAR} <= scene.system.terms
    assert {"wood-gravel", "wood-wood", "wood-wall"} <= set(scene.params.contact)
    assert len(_jaxpr_text(scene)) > len(_jaxpr_text(gravel_scene))


def test_water_only_scene_has_no_rotation_history_or_gravel_term(water_scene):
    s = water_scene
    assert s.state.omega is None and s.state.torque is None and s.state.history == {}
    gravel_terms = {
        system.GRAVEL_GRAVEL,
        system.GRAVEL_WALL,
        system.GRAVEL_PILLAR,
        system.TANGENTIAL,
        system.ROTATION,
        system.ROLLING,
        system.WATER_GRAVEL,
    }
    assert not s.system.terms & gravel_terms
    assert s.system.lists == ("ww",)


def test_water_only_step_traces_no_gravel_code(water_scene, monkeypatch):
    before = _jaxpr_text(water_scene)
    _forbid(monkeypatch, "gravel")
    assert _jaxpr_text(water_scene) == before


def test_mixed_scene_traces_both(gravel_scene):
    mixed = jdem.load_scene(
        {
            "duration": 0.01,
            "domain": BOX,
            "particles": [GRAVEL, WATER],
            "contact": CONTACT,
            "water": WATER_PARAMS,
        }
    )
    assert {system.WATER_GRAVEL, system.WATER_WATER, system.GRAVEL_GRAVEL} <= mixed.system.terms
    assert len(_jaxpr_text(mixed)) > len(_jaxpr_text(gravel_scene))


def test_compiled_step_is_the_rollouts_step(gravel_scene):
    """One jitted step equals a rollout of one frame of one step (same pure function)."""
    scene = jdem.load_scene(
        {
            "duration": 0.01,
            "domain": BOX,
            "particles": [GRAVEL],
            "contact": CONTACT,
            "output_stride": 1,
        }
    )
    step = jdem.compiled_step(scene.system)
    assert jdem.compiled_step(scene.system) is step  # cached per System
    state = scene.state.replace(velocity=scene.state.velocity.at[0, 0].set(0.1))
    one = step(state, scene.params)
    final, _ = jdem.compiled_rollout(scene.system, 1)(state, scene.params)
    assert int(one.step) == int(final.step) == 1
    # both prime the step-0 forces (gravity included) before the first half-kick
    np.testing.assert_allclose(
        np.asarray(one.position), np.asarray(final.position), rtol=1e-6, atol=1e-12
    )
    np.testing.assert_allclose(
        np.asarray(one.velocity), np.asarray(final.velocity), rtol=1e-5, atol=1e-9
    )
    assert float(one.velocity[1, 2]) < 0  # gravity acted in the first step
