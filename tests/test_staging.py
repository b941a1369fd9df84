"""jdem.staging.on_listed: a flat list's law evaluated on the shortest prefix (1/8, 1/4, 1/2 or
all of the list) that holds its listed entries. Leaving the padding out must change no value
and no derivative: checked on a toy law whose padding results are not zero (so what was left
out shows), under vmap, in both derivative modes on a toy law, and on the seed scene stepped
in float64 with a small threshold against the whole lists (values, reverse-mode gradient)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers.squeezed import squeezed

import jdem
from jdem import staging
from jdem.integrate import make_step, prime_at_start
from jdem.precision import set_precision

N, WHOLE = 40, 8


def _law(a, valid):
    """a + 1 on every entry, padding included (a real law gives zeros there)."""
    return (a + 1.0,), (jnp.where(valid, 2.0 * a, 0.0),)


@pytest.fixture
def small_threshold(monkeypatch):
    monkeypatch.setattr(staging, "WHOLE", WHOLE)


def test_the_law_runs_on_the_shortest_prefix_that_holds_the_listed_entries(small_threshold):
    a = jnp.arange(N, dtype=jnp.float32)
    valid = jnp.arange(N) < 13  # prefixes of 5, 10, 20 and 40 entries: 20 holds the 13
    (plus,), (twice,) = jax.jit(lambda a, v: staging.on_listed(_law, None, v, a, v))(a, valid)
    np.testing.assert_array_equal(plus[:20], np.arange(20) + 1.0)
    np.testing.assert_array_equal(plus[20:], 0.0)  # left out: zeros, not a + 1
    np.testing.assert_array_equal(twice, np.where(np.arange(N) < 13, 2.0 * np.arange(N), 0.0))


def test_a_list_under_the_threshold_is_the_law_itself():
    a = jnp.arange(N, dtype=jnp.float32)
    valid = jnp.arange(N) < 13
    (plus,), _ = staging.on_listed(_law, a[0] == a[0], valid, a, valid)  # WHOLE > N
    np.testing.assert_array_equal(plus, np.arange(N) + 1.0)


def test_an_ensemble_takes_the_prefix_its_fullest_member_needs(small_threshold):
    """With the axis name the listed count is the largest member's: member 0 (3 listed) gets
    its law on the 20 entries member 1 (20 listed) needs; without it, on its own 5."""
    a = jnp.tile(jnp.arange(N, dtype=jnp.float32), (2, 1))
    valid = jnp.arange(N)[None] < jnp.asarray([[3], [20]])

    def one(a, v, axis_name):
        return staging.on_listed(_law, None, v, a, v, axis_name=axis_name)[0][0]

    shared = jax.vmap(lambda a, v: one(a, v, "k"), axis_name="k")(a, valid)
    alone = jax.vmap(lambda a, v: one(a, v, None))(a, valid)
    for k in range(2):
        np.testing.assert_array_equal(shared[k, :20], np.arange(20) + 1.0)
        np.testing.assert_array_equal(shared[k, 20:], 0.0)
    np.testing.assert_array_equal(alone[0, :5], np.arange(5) + 1.0)
    np.testing.assert_array_equal(alone[0, 5:], 0.0)  # its own count: the 5-entry prefix
    np.testing.assert_array_equal(alone[1], shared[1])


def _real_law(a, valid):
    """A law that gives zeros on padding, nonlinear in ``a``."""
    return (jnp.where(valid, a * a, 0.0),), (jnp.where(valid, jnp.sin(a), 0.0),)


def test_both_derivative_modes_see_the_prefix_as_the_whole_list(small_threshold):
    """jvp and reverse-mode gradient of the law on the 20-entry prefix equal the law's on all
    40 entries: 2 a and cos a on the 13 listed entries, 0 on the padding (hand values)."""
    a = jnp.linspace(0.1, 2.0, N)
    valid = jnp.arange(N) < 13

    def total(a):
        (square,), (sine,) = staging.on_listed(_real_law, None, valid, a, valid)
        return square + sine

    want = np.where(np.arange(N) < 13, 2.0 * np.asarray(a) + np.cos(np.asarray(a)), 0.0)
    _, tangent = jax.jvp(total, (a,), (jnp.ones(N),))
    np.testing.assert_allclose(tangent, want, rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(jax.grad(lambda a: jnp.sum(total(a)))(a), want, rtol=1e-6, atol=1e-7)


STEPS = 40


def _seed_run(whole, monkeypatch):
    """The float64 seed stepped STEPS times with the threshold ``whole``: final state and the
    reverse-mode gradient of the summed final positions in every contact coefficient (one
    program; forward mode through the switch is the toy test's). The gravel block is
    squeezed by 10 % about its centre onto the bed (20 pairs and the bed overlap) and the water
    column moved 4 cm into it (water-gravel pairs), so that every list over the threshold has
    listed entries; random velocities of 5 cm/s make the contacts slide."""
    monkeypatch.setattr(staging, "WHOLE", whole)
    set_precision("float64")
    scene = jdem.load_scene("sabo_dam_seed", {"precision": "float64"})
    system = scene.system
    start = squeezed(scene, 2)
    step = make_step(system)

    def run(contact):
        params = scene.params.replace(contact=contact)
        s = prime_at_start(start, params, system)
        return jax.lax.scan(lambda s, _: (step(s, params), None), s, None, length=STEPS)[0]

    def loss(contact):
        final = run(contact)
        return jnp.sum(final.position), final

    grad, final = jax.jit(jax.grad(loss, has_aux=True))(scene.params.contact)
    return final, grad


@pytest.fixture(scope="module")
def seed_runs():
    with pytest.MonkeyPatch.context() as mp:
        small = _seed_run(64, mp)
        whole = _seed_run(10**9, mp)
    return small, whole


def test_seed_lists_are_over_the_threshold_and_mostly_padding(seed_runs):
    (final, _), _ = seed_runs
    pairs = final.nbrs["gg"].pairs
    listed = int(np.sum(np.asarray(pairs[1]) < 120))
    assert pairs.shape[1] > 64  # over the threshold: a prefix is chosen
    assert listed <= pairs.shape[1] // 2  # a shorter one than the whole list
    for key, least in (("gg", 10), ("gw", 3)):  # contacts with tangential springs
        assert (np.abs(np.asarray(final.history[key])).max(-1) > 0).sum() >= least, key
    assert int(np.sum(np.asarray(final.nbrs["wg"].pairs[1]) < 120)) >= 50  # drag pairs


def test_prefixes_change_no_value_and_no_derivative(seed_runs):
    """Float64, 40 steps of the seed (gravel on the bed, water, pillars): prefixes (threshold
    64 entries) against the whole lists give the same state to 1e-12 of each array's scale,
    and the same gradient to 1e-12 of its largest entry (the law evaluates the same expression
    per entry; only XLA's fusion and the order of the reverse pass's sums differ)."""
    (small, small_grad), (whole, whole_grad) = seed_runs
    leaves = zip(jax.tree_util.tree_leaves(small), jax.tree_util.tree_leaves(whole), strict=True)
    for x, y in leaves:
        x, y = np.asarray(x, float), np.asarray(y, float)
        scale = np.abs(y).max() + 1e-300
        np.testing.assert_allclose(x, y, rtol=0, atol=1e-12 * scale)
    # the gradient's entries span orders of magnitude: 1e-12 of the largest (the reverse pass
    # sums in another order; a listed entry wrongly left out changes O(1))
    grads = [np.asarray(g) for g in jax.tree_util.tree_leaves(whole_grad)]
    scale = max(np.abs(g).max() for g in grads)
    assert scale > 0
    for x, y in zip(jax.tree_util.tree_leaves(small_grad), grads, strict=True):
        np.testing.assert_allclose(np.asarray(x), y, rtol=0, atol=1e-12 * scale)
