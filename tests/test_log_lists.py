"""The logs' pair lists ("lg": chain spheres against gravel, "ll": chain spheres of two logs)
against every pair (docs/MODEL.md §6b): the same forces and history, a rollout with rebuilds
equal to one whose lists hold every pair, history carried across a rebuild, an overflow
replayed on wider lists to the result of ample ones.

The scene: 3 logs dropped in a cross stack onto a bed of gravel, float64.
"""

import dataclasses
import types

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jdem
from jdem import checked, forces, integrate, neighbors, rigid, terms
from jdem.neighbors.lists import flat_pairs
from jdem.system import ROLLING, ROTATION, TANGENTIAL, WOOD_GRAVEL, WOOD_WOOD

D = 0.005
"""Log diameter [m]; two logs 20 mm long side by side, a 35 mm one across them, the gravel
6 mm."""


def _scene(**overrides):
    gravel = {
        "kind": "gravel",
        "diameter": 0.006,
        "count": 24,
        "region": {"min": [0.0, 0.0, 0.0], "max": [0.04, 0.04, 0.007]},
        "spacing": 1.1,
        "jitter": 0.04,
        "seed": 1,
    }
    log = {"diameter": D, "length": 0.02, "density": 700.0, "seed": 2}
    crossed = {"min": [0.0, 0.012, 0.028], "max": [0.04, 0.028, 0.036]}
    logs = [
        {**log, "count": 2, "axis": "y", "region": {"min": [0.012, 0.0, 0.012], "max": [0.028, 0.04, 0.026]}},  # noqa: E501
        {**log, "count": 1, "axis": "x", "length": 0.035, "region": crossed},
    ]  # fmt: skip
    d = {
        "precision": "float64",
        "duration": 0.1,
        "output_stride": 500,
        "domain": {"length": 0.04, "width": 0.04, "height": 0.06},
        "particles": [gravel],
        "logs": logs,
        "contact": {"gravel-gravel": {"kn": 1e4, "zeta_n": 0.3, "mu": 0.5}},
    }
    return jdem.load_scene(d, overrides)


@pytest.fixture(scope="module")
def scene():
    return _scene()


@pytest.fixture(scope="module")
def settled(scene):
    """The state after the logs fell onto the gravel and onto each other (0.1 s)."""
    roll = jdem.compiled_rollout(scene, scene.n_frames)
    final, _ = jax.block_until_ready(roll(scene.state, scene.params))
    assert int(final.health[0]) == -1 and not checked.overflowed(final)
    return final


def _points(state, system):
    return neighbors.with_log_spheres(state.position, state.particles.radius, state.logs, system)


def _dense_rows(idx, values, pad, n_partners):
    """Per-slot values (n, C, 3) in rows ``idx`` as a dense (n, n_partners, 3) array."""
    idx, values = np.asarray(idx), np.asarray(values)
    out = np.zeros((idx.shape[0], n_partners, 3))
    i, c = np.nonzero(idx < pad)
    out[i, idx[i, c]] = values[i, c]
    return out


def test_log_rows_hold_every_pair_within_reach_once(scene, settled):
    system = scene.system
    x, r = (np.asarray(a) for a in _points(settled, system))
    lists = neighbors.rebuild(settled.nbrs, *_points(settled, system), system)
    assert not bool(neighbors.overflowed(lists))
    n, ns, s = system.n, system.n_spheres, system.log_spheres
    spheres = np.arange(n, n + ns)
    for name, partners, other_log in (
        ("lg", np.arange(system.n_gravel), lambda i, j: True),
        ("ll", spheres, lambda i, j: (j - n) // s > (i - n) // s),
    ):
        want = set()
        for a, i in enumerate(spheres):
            for b, j in enumerate(partners):
                near = np.linalg.norm(x[i] - x[j]) < r[i] + r[j] + system.skin
                if near and other_log(i, j):
                    want.add((a, b))
        idx = np.asarray(lists[name].idx)
        pad = neighbors.pad_value(name, system)
        got = [(a, int(b)) for a in range(ns) for b in idx[a] if b < pad]
        assert len(got) == len(set(got)) and set(got) == want, name
        assert want, f"no {name} pair within reach: the test scene does not test it"


def _dense_wood(scene, state, logs, history):
    """wood-gravel and wood-wood summed densely over every chain sphere and partner: the
    force and torque on each log and each gravel sphere, and the history per (chain sphere,
    partner) (ns, ng, 3) and (ns, ns, 3)."""
    system = scene.system
    ng, ns = system.n_gravel, system.n_spheres
    s = forces.log_spheres(logs)
    c = types.SimpleNamespace(params=scene.params, system=system)
    rows = tuple(a[:, None] for a in terms._chain(s))
    p = state.particles
    gravel = (
        state.position[None],
        state.velocity[None],
        state.omega[None],
        p.radius[None],
        p.mass[None],
    )
    valid = jnp.broadcast_to(s.present[:, None], (ns, ng))
    f_g, t_gi, t_gj, h_g = terms._sphere_contacts(
        rows, gravel, valid, (history["lg"], None), terms.BY_NAME[WOOD_GRAVEL], c
    )
    log_of = jnp.arange(ns) // system.log_spheres
    later = log_of[None, :] > log_of[:, None]
    valid = later & s.present[:, None] & s.present[None, :]
    cols = tuple(a[None] for a in terms._chain(s))
    f_w, t_wi, t_wj, h_w = terms._sphere_contacts(
        rows, cols, valid, (history["ll"], None), terms.BY_NAME[WOOD_WOOD], c
    )
    f_s = f_g.sum(1) + f_w.sum(1) - f_w.sum(0)
    t_s = t_gi.sum(1) + t_wi.sum(1) + t_wj.sum(0)
    shape = s.arm.shape
    log_force, log_torque = rigid.body_load(f_s.reshape(shape), t_s.reshape(shape), s.arm)
    return log_force, log_torque, -f_g.sum(0), t_gj.sum(0), h_g[0], h_w[0]


def test_listed_log_contacts_equal_the_dense_sum(scene, settled):
    """Forces, torques and new history of the listed wood-gravel and wood-wood contacts
    equal those of every chain sphere against every partner, at a state where logs press on
    gravel and on each other, sliding, with history in every listed slot."""
    system = scene.system
    only = frozenset({WOOD_GRAVEL, WOOD_WOOD, TANGENTIAL, ROTATION} & system.terms)
    assert {WOOD_GRAVEL, WOOD_WOOD} <= only and ROLLING not in system.terms
    rng = np.random.default_rng(4)
    logs = settled.logs.replace(
        velocity=settled.logs.velocity + jnp.asarray(rng.normal(scale=0.02, size=(3, 3))),
        omega=settled.logs.omega + jnp.asarray(rng.normal(scale=2.0, size=(3, 3))),
    )
    nbrs = settled.nbrs
    history = {}
    dense_history = {}
    for key, n_partners in (("lg", system.n_gravel), ("ll", system.n_spheres)):
        idx = nbrs[key].idx
        pad = neighbors.pad_value(key, system)
        slots = jnp.asarray(rng.uniform(-2e-6, 2e-6, size=idx.shape + (3,)))
        history[key] = jnp.where((idx < pad)[..., None], slots, 0.0)
        dense_history[key] = jnp.asarray(_dense_rows(idx, history[key], pad, n_partners))
    out = forces.make_force_fn(dataclasses.replace(system, terms=only))(
        settled.position, settled.velocity, settled.omega, history, nbrs, settled.particles,
        scene.params, logs=logs,
    )  # fmt: skip
    want = _dense_wood(scene, settled, logs, dense_history)
    assert float(jnp.max(jnp.abs(want[0]))) > 0.01  # the logs do press [N]
    assert float(jnp.max(jnp.abs(want[5]))) > 0  # and on each other
    got = (out.log_force, out.log_torque, out.force[: system.n_gravel], out.torque)
    for a, b, what in zip(
        got, want[:4], ("log force", "log torque", "gravel force", "torque"), strict=True
    ):
        np.testing.assert_allclose(
            a, b, rtol=1e-12, atol=1e-15 * float(jnp.max(jnp.abs(b))), err_msg=what
        )
    for key, dense in (("lg", want[4]), ("ll", want[5])):
        pad = neighbors.pad_value(key, system)
        listed = _dense_rows(nbrs[key].idx, out.history[key], pad, dense.shape[1])
        np.testing.assert_allclose(listed, dense, rtol=0, atol=1e-18, err_msg=key)


def _frames_of(scene, state, n_frames):
    roll = jdem.compiled_rollout(scene.system, n_frames)
    return jax.block_until_ready(roll(state, scene.params))


def test_rollout_with_rebuilds_equals_the_rollout_with_every_pair_listed(scene, settled):
    """The logs' fall, impact and settling (0.1 s) on the scene's lists (rebuilt as the logs
    move, histories carried) and on lists whose skin holds every pair (never rebuilt: the
    dense sum): the same trajectories to round-off."""
    wide = _scene(**{"neighbor.skin": 1.0})
    assert wide.system.terms == scene.system.terms
    for k in ("lg", "ll"):  # every pair a candidate from the start
        rows, partners = neighbors.species.rows_and_partners(k, wide.system)
        assert int(jnp.sum(wide.state.nbrs[k].idx < neighbors.pad_value(k, wide.system))) == (
            (rows.stop - rows.start) * (partners.stop - partners.start)
            if k == "lg"
            else 3 * wide.system.log_spheres**2
        )
    listed, f_listed = _frames_of(scene, scene.state, scene.n_frames)
    every, f_every = _frames_of(wide, wide.state, wide.n_frames)
    assert not checked.overflowed(listed) and not checked.overflowed(every)
    rebuilt = np.asarray(listed.nbrs["lg"].candidates.reference_position) != np.asarray(
        scene.state.nbrs["lg"].candidates.reference_position
    )
    assert rebuilt.any(), "the logs' lists never rebuilt: the test tests nothing"
    for key in ("log_position", "log_orientation", "log_omega", "position", "velocity"):
        a, b = np.asarray(getattr(f_listed, key)), np.asarray(getattr(f_every, key))
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-11 * np.max(np.abs(b)), err_msg=key)
    assert min(float(jnp.max(jnp.abs(listed.history[k]))) for k in ("lg", "ll")) > 0


def _reversed_rows(cl, history, pad):
    """List ``cl`` with each row's listed partners in reverse order, ``history`` (n, C, 3)
    moved with them: the same contacts in other slots."""
    idx, hist = np.asarray(cl.idx).copy(), np.asarray(history).copy()
    for row in range(idx.shape[0]):
        k = int(np.sum(idx[row] < pad))
        idx[row, :k], hist[row, :k] = idx[row, :k][::-1], hist[row, :k][::-1]
    pairs, _ = flat_pairs(jnp.asarray(idx), cl.pairs.shape[1], pad)
    return dataclasses.replace(cl, idx=jnp.asarray(idx), pairs=pairs), jnp.asarray(hist)


def test_history_of_the_log_contacts_survives_a_rebuild(scene, settled):
    """The settled state's log lists with every row's partners in reverse slot order, then a
    forced rebuild (partners in index order again): each (chain sphere, partner) keeps its
    history."""
    system = scene.system
    nbrs, history = dict(settled.nbrs), dict(settled.history)
    for key in ("lg", "ll"):
        pad = neighbors.pad_value(key, system)
        nbrs[key], history[key] = _reversed_rows(nbrs[key], history[key], pad)
    new, carried = integrate._update_lists(
        neighbors.force_rebuild(nbrs), history, settled.position, settled.particles.radius,
        system, logs=settled.logs,
    )  # fmt: skip
    for key, n_partners in (("lg", system.n_gravel), ("ll", system.n_spheres)):
        pad = neighbors.pad_value(key, system)
        before = _dense_rows(nbrs[key].idx, history[key], pad, n_partners)
        after = _dense_rows(new[key].idx, carried[key], pad, n_partners)
        assert np.abs(before).max() > 0, key
        assert np.any(np.asarray(new[key].idx) != np.asarray(nbrs[key].idx)), key  # other slots
        np.testing.assert_array_equal(after, before, err_msg=key)


def test_an_overflowing_log_list_is_replayed_to_the_result_of_ample_lists(scene):
    """Lists sized for the start (logs in the air: no log pair) overflow once the logs land;
    the checked call widens and replays to the trajectory of lists with ample room."""
    small = _scene(**{"neighbor.capacity_multiplier": 1.0, "neighbor.min_capacity": 1})
    roll = jdem.compiled_rollout(small.system, small.n_frames)
    final, _ = roll(small.state, small.params)
    over = {k: bool(cl.overflow) for k, cl in final.nbrs.items()}
    assert over["lg"] or over["ll"], over
    (out, _), _, replays = checked.call(lambda s: roll(s, small.params), small.state, small.system)
    assert replays >= 1 and not checked.overflowed(out)
    ample = checked.widen(scene.state, scene.system, 4)
    want, _ = _frames_of(scene, ample, scene.n_frames)
    for key in ("position", "orientation", "velocity", "omega"):
        a, b = np.asarray(getattr(out.logs, key)), np.asarray(getattr(want.logs, key))
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-11 * np.max(np.abs(b)), err_msg=key)
    np.testing.assert_allclose(out.position, want.position, rtol=0, atol=1e-13)
