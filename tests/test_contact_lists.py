"""The pair rows and the pillar grid against brute force.

The derived structures must not change the physics: every pair that can touch before the next
rebuild is listed exactly once, and the pillar lookup gives the same gaps and normals as testing
every pillar. Checked on the shipped seed scene (three species lists, three pillars) after a
random displacement, and on a scaled wide flume (19 pillars).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jdem
from jdem import checked, neighbors, terms
from jdem.contact.gravel import ROLL_SUFFIX, history_of
from jdem.forces import make_force_fn
from jdem.geometry import pillar_distance, pillar_grid, plane_distance
from jdem.integrate import compiled_rollout
from jdem.neighbors.cells import cell_order, cell_table, count_bits
from jdem.neighbors.lists import flat_pairs
from jdem.scaling import scaled_scene
from jdem.system import GRAVEL_WALL


def _brute_pairs(x, r, rows, partners, skin, half):
    """Set of (row, partner) pairs, local indices, with d < r_i + r_j + skin."""
    xr, xp = x[rows], x[partners]
    d = np.linalg.norm(xr[:, None] - xp[None], axis=-1)
    near = d < r[rows][:, None] + r[partners][None] + skin
    if half:
        near &= np.arange(len(xr))[:, None] < np.arange(len(xp))[None]
    return {(int(i), int(j)) for i, j in zip(*np.nonzero(near), strict=True)}


REBUILD = jax.jit(neighbors.rebuild, static_argnums=3)
"""The step's rebuild (compiled: op by op it takes a minute)."""


@pytest.fixture(scope="module", params=["off", "on"])
def seed_state(request):
    """The displaced seed scene's lists as the step rebuilds them: brute-force search
    (cell lists off, the seed's default) or cell search (on, large scenes)."""
    # a 1.5 mm skin (the seed's own is 0.75 mm): more pairs in reach, fuller rows to check
    overrides = {"precision": "float64", "neighbor.cell_list": request.param}
    overrides["neighbor.skin"] = 1.5e-3
    scene = jdem.load_scene("sabo_dam_seed", overrides)
    rng = np.random.default_rng(4)
    x = np.asarray(scene.state.position) + rng.normal(0.0, 1.5e-3, scene.state.position.shape)
    x[scene.system.n_gravel :, 0] += 0.04  # water column into the gravel block: wg pairs too
    r = scene.state.particles.radius
    fns = neighbors.neighbor_fns(scene.system)
    lists = neighbors.allocate(fns, x, r, scene.system, neighbors.grown(scene.state.nbrs, 3))
    return scene, x, REBUILD(lists, jnp.asarray(x), r, scene.system)


def test_pair_rows_hold_every_pair_within_reach_once(seed_state):
    scene, x, lists = seed_state
    system = scene.system
    r = np.asarray(scene.state.particles.radius)
    ng, n = system.n_gravel, system.n
    species = {"gg": (slice(0, ng), slice(0, ng), True), "ww": (slice(ng, n), slice(ng, n), True)}
    species["wg"] = (slice(ng, n), slice(0, ng), False)
    assert not bool(neighbors.overflowed(lists))
    for name, (rows, partners, half) in species.items():
        idx = np.asarray(lists[name].idx)
        pad = neighbors.pad_value(name, system)
        filled = idx < pad
        assert np.all(filled[:, :-1] >= filled[:, 1:]), f"{name}: rows not compacted"
        listed = [(i, int(j)) for i, row in enumerate(idx) for j in row if j < pad]
        if name == "ww" and system.cell_list:
            # the half-stencil search: a pair in either row (water has no contact history)
            assert all(i != j for i, j in listed), "ww: a particle paired with itself"
            listed = [(min(p), max(p)) for p in listed]
        assert len(listed) == len(set(listed)), f"{name}: a pair listed twice"
        expected = _brute_pairs(x, r, rows, partners, system.skin, half)
        assert set(listed) == expected, name
        assert len(expected) > 20, name  # the displaced seed has contacts of every kind
        if system.cell_list and name == "ww":  # both orientations occur: the stencil is half
            oriented = [(i, int(j)) for i, row in enumerate(idx) for j in row if j < pad]
            assert any(i > j for i, j in oriented) and any(i < j for i, j in oriented)


def test_wall_rows_hold_every_plane_within_reach_once(seed_state):
    """The "gw" rows: plane k in column k exactly where gap < r + skin; the flat list holds
    those (particle, plane) entries once each, in row order, slot particle x planes + plane."""
    scene, x, lists = seed_state
    system = scene.system
    ng, k = system.n_gravel, len(system.planes)
    r = np.asarray(scene.state.particles.radius)[:ng]
    normal = np.asarray([p.normal for p in system.planes])
    point = np.asarray([p.point for p in system.planes])
    near = np.einsum("ikc,kc->ik", x[:ng, None] - point[None], normal) < r[:, None] + system.skin
    np.testing.assert_array_equal(np.asarray(lists["gw"].idx), np.where(near, np.arange(k), k))
    i, j, slot = np.asarray(lists["gw"].pairs)
    used = j < k
    assert np.all(used[:-1] >= used[1:]), "gw: padding before an entry"
    listed = list(zip(i[used].tolist(), j[used].tolist(), strict=True))
    assert listed == [(int(a), int(b)) for a, b in zip(*np.nonzero(near), strict=True)]
    np.testing.assert_array_equal(slot[used], i[used] * k + j[used])
    assert near.sum() > 10  # the displaced gravel block near the bed and walls


def test_cell_search_rows_give_the_brute_force_forces(seed_state):
    """The half-stencil rows hold "ww" pairs in either orientation and in cell order: the
    pressure model must not care. Forces, torques and pressures on the displaced seed
    (float64, random velocities and spins) from the cell search's rows and from brute-force
    rows agree to summation order: 1e-10 of the largest value (a float64 sum of a few
    hundred terms reordered moves by ~1e-14)."""
    scene, x, lists = seed_state
    system = scene.system
    if not system.cell_list:
        pytest.skip("the cell search exists only with cell lists")
    r = scene.state.particles.radius
    brute = REBUILD(lists, jnp.asarray(x), r, dataclasses.replace(system, cell_list=False))
    assert not bool(neighbors.overflowed(brute))
    rng = np.random.default_rng(5)
    v = jnp.asarray(rng.normal(0.0, 0.3, x.shape))
    w = jnp.asarray(rng.normal(0.0, 30.0, (system.n_gravel, 3)))
    force_fn = jax.jit(make_force_fn(system))
    s = scene.state
    got, want = (
        force_fn(jnp.asarray(x), v, w, s.history, nb, s.particles, scene.params)
        for nb in (lists, brute)
    )
    assert float(jnp.max(jnp.abs(want.pressure))) > 0.0  # water is compressed: ww acts
    for key in ("force", "torque", "pressure", "wall_force"):
        a, b = np.asarray(getattr(got, key)), np.asarray(getattr(want, key))
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-10 * np.abs(b).max(), err_msg=key)


def test_listed_wall_law_equals_the_dense_law(seed_state):
    """The gravel-wall law on the "gw" entries against the same law on every (particle,
    plane) entry (the dense law the pillars use, on every plane): forces, torques, the force
    on each plane and the new history on the displaced seed, float64, with random
    velocities, spins and tangential history. Equal to summation order: 1e-12 of the
    largest value (the listed law sums a particle's planes in another order)."""
    scene, x, lists = seed_state
    system = scene.system
    if system.cell_list:
        pytest.skip("the wall rows do not depend on the cell search")
    ng, k = system.n_gravel, len(system.planes)
    s, params = scene.state, scene.params
    walls = dataclasses.replace(
        system, terms=frozenset({GRAVEL_WALL}) | (terms.MODIFIERS & system.terms)
    )
    rng = np.random.default_rng(6)
    x = jnp.asarray(x)
    v = jnp.asarray(rng.normal(0.0, 0.3, x.shape))
    w = jnp.asarray(rng.normal(0.0, 30.0, (ng, 3)))
    history = {key: jnp.asarray(rng.normal(0.0, 1e-5, (ng, k, 3))) for key in s.history}
    history = {key: h for key, h in history.items() if key.startswith("gw")}
    assert history  # the seed's gravel has friction: the wall contacts carry history
    got = jax.jit(make_force_fn(walls))(x, v, w, history, lists, s.particles, params)
    gap, n = plane_distance(x[:ng], system.planes)
    touching = int(np.sum(np.asarray(gap) < np.asarray(s.particles.radius[:ng, None])))
    assert touching > 5
    f, t, hist = terms.gravel_on_fixed(
        gap, n, x, v, w, s.particles, history_of(history, "gw"),
        params.contact[GRAVEL_WALL], params, walls,
    )  # fmt: skip
    want = {"force": f.sum(1), "torque": t.sum(1), "wall_force": -f.sum(0)}
    keys = ("gw", "gw" + ROLL_SUFFIX)
    want.update({key: h for key, h in zip(keys, hist, strict=True) if h is not None})
    gotten = {"force": got.force[:ng], "torque": got.torque, "wall_force": got.wall_force}
    gotten.update(got.history)
    assert set(gotten) == set(want)
    for key, b in want.items():
        a, b = np.asarray(gotten[key]), np.asarray(b)
        assert np.abs(b).max() > 0, key
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12 * np.abs(b).max(), err_msg=key)


def test_full_wall_list_is_an_overflow_and_a_wider_allocation_holds_it(seed_state):
    """A "gw" flat list with room for one entry overflows at the rebuild (the displaced seed
    has more than 10); the runner's wider allocation holds them all again."""
    scene, x, lists = seed_state
    if scene.system.cell_list:
        pytest.skip("the wall rows do not depend on the cell search")
    narrow = dict(lists, gw=dataclasses.replace(lists["gw"], pairs=lists["gw"].pairs[:, :1]))
    r = scene.state.particles.radius
    assert bool(neighbors.overflowed(REBUILD(narrow, jnp.asarray(x), r, scene.system)))
    fns = neighbors.neighbor_fns(scene.system)
    wide = neighbors.allocate(fns, x, r, scene.system, neighbors.grown(narrow))
    again = REBUILD(wide, jnp.asarray(x), r, scene.system)
    assert not bool(neighbors.overflowed(again))
    np.testing.assert_array_equal(np.asarray(again["gw"].idx), np.asarray(lists["gw"].idx))


def test_full_cell_is_an_overflow_and_a_wider_allocation_holds_it(seed_state):
    scene, x, lists = seed_state
    if not scene.system.cell_list:
        pytest.skip("cell capacity exists only with cell lists")
    particle_lists = scene.system.lists
    assert all(lists[name].cell_capacity >= 2 for name in particle_lists)
    narrow = {k: dataclasses.replace(cl, cell_capacity=1) for k, cl in lists.items()}
    r = scene.state.particles.radius
    assert bool(neighbors.overflowed(REBUILD(narrow, jnp.asarray(x), r, scene.system)))
    # the runner's widen-and-replay: allocate wider from the overflowed lists, rebuild again
    fns = neighbors.neighbor_fns(scene.system)
    wide = neighbors.allocate(fns, x, r, scene.system, neighbors.grown(narrow))
    assert all(wide[name].cell_capacity >= 2 for name in particle_lists)
    again = REBUILD(wide, jnp.asarray(x), r, scene.system)
    assert not bool(neighbors.overflowed(again))


def test_pillar_grid_equals_dense_test():
    """Scaled 5,000-particle gravel flume: 19 pillars, each sphere sees <= 2 candidates."""
    scene = jdem.load_scene(scaled_scene(5000, "gravel", "float64"))
    system = scene.system
    pillars = system.pillars
    assert len(pillars) == 19
    reach = system.radius_max[0]
    grid = pillar_grid(pillars, system.domain_lo, system.domain_hi, reach)
    assert grid.width == 2
    rng = np.random.default_rng(0)
    lo, hi = np.asarray(system.domain_lo), np.asarray(system.domain_hi)
    x = rng.uniform(lo, hi, (20000, 3))
    x[:, 0] = rng.uniform(pillars[0].x - 0.02, pillars[0].x + 0.02, len(x))  # near the dam line
    cand, gap, normal = (np.asarray(a) for a in pillar_distance(x, grid))
    # brute force: every pillar (capsule: distance to the axis segment minus radius)
    axis = np.asarray([[p.x, p.y] for p in pillars])
    z0, z1 = np.asarray([p.z0 for p in pillars]), np.asarray([p.z1 for p in pillars])
    closest = np.concatenate(
        [
            np.broadcast_to(axis, (len(x), len(pillars), 2)),
            np.clip(x[:, None, 2], z0, z1)[..., None],
        ],
        -1,
    )
    delta = x[:, None] - closest
    dist = np.linalg.norm(delta, axis=-1) - np.asarray([p.radius for p in pillars])
    touching = dist < reach
    assert touching.sum() > 1000
    for i, k in zip(*np.nonzero(touching), strict=True):
        (slot,) = np.nonzero(cand[i] == k)[0]
        np.testing.assert_allclose(gap[i, slot], dist[i, k], rtol=0, atol=1e-15)
        np.testing.assert_allclose(normal[i, slot], delta[i, k] / (dist[i, k] + pillars[k].radius))
    # every pillar lives in one table column only, so its history slot never moves
    for k in range(len(pillars)):
        assert len(set(np.nonzero(grid.table == k)[1].tolist())) == 1


def test_cell_list_members_stack_into_one_batch_that_steps_like_each_member():
    """Packings of a cell-list scene differ in their lists' static capacities (jax-md's
    occupancy, the cell search's cell capacity); stacked onto one allocation they step as one
    vmapped batch, each member as it steps alone. In float64, where the batch and the single
    program agree to rounding (1e-16): in float32 the batch's flat segment sums
    (jdem.batching) are fused differently from the single program's, and 300 steps with
    contacts grow that rounding to a few float32 ulps of the velocities (6e-7 m/s at 0.85 m/s
    measured)."""
    rng = np.random.default_rng(0)
    scenes, states = [], []
    for seed in (1, 2, 3):
        scene = jdem.load_scene(
            {
                "duration": 0.01,
                "domain": {"length": 0.05, "width": 0.03, "height": 0.05},
                "particles": [
                    {
                        "kind": "gravel",
                        "diameter": 0.006,
                        "count": 20,
                        "region": {"min": [0.0, 0.0, 0.0], "max": [0.05, 0.03, 0.02]},
                        "spacing": 1.2,
                        "jitter": 0.08,
                        "seed": seed,
                    }
                ],
                "contact": {"gravel-gravel": {"kn": 1e4, "mu": 0.5}},
                "neighbor": {"cell_list": "on"},
                "precision": "float64",
            }
        )
        v = rng.normal(0.0, 0.5, scene.state.velocity.shape)  # relative motion: contacts
        scenes.append(scene)
        states.append(scene.state.replace(velocity=jnp.asarray(v, scene.state.velocity.dtype)))
    system, params = scenes[0].system, scenes[0].params
    step = jdem.make_step(system)

    def run(s):
        return jax.lax.fori_loop(0, 300, lambda _, s: step(s, params), s)

    batch = checked.stack(states, system)
    batched = jax.jit(jax.vmap(run))(batch)
    assert not bool(np.any(np.asarray(neighbors.overflowed(batched.nbrs))))
    for k, s in enumerate(states):
        alone = jax.jit(run)(s)
        np.testing.assert_allclose(batched.position[k], alone.position, rtol=0, atol=1e-12)
        np.testing.assert_allclose(batched.velocity[k], alone.velocity, rtol=1e-10, atol=1e-12)
        # contacts acted: velocities are not those of free flight under gravity
        free = np.asarray(s.velocity) + np.asarray(params.gravity) * 300 * float(params.dt)
        assert np.abs(np.asarray(alone.velocity) - free).max() > 0.1


def _flat_pairs_by_definition(idx, capacity, pad):
    """Every listed slot (partner < pad) in row-major order, the first ``capacity`` of them,
    padded with (n_rows, pad, n_rows * C); overflow when more are listed."""
    n_rows, width = idx.shape
    slots = [r * width + c for r in range(n_rows) for c in range(width) if idx[r, c] < pad]
    out = np.array([[n_rows, pad, n_rows * width]] * capacity).T
    for k, slot in enumerate(slots[:capacity]):
        out[:, k] = slot // width, idx.flat[slot], slot
    return out, len(slots) > capacity


def test_flat_list_holds_the_listed_slots_in_row_order():
    """The row-mark construction against its definition: compacted rows (as every search
    gives them), empty rows first, last and between, lists short of, at and over their
    capacity."""
    rng = np.random.default_rng(7)
    assert flat_pairs(jnp.asarray([[9, 9], [1, 9], [0, 2]]), 4, 9)[0].tolist() == [
        [1, 2, 2, 3], [1, 0, 2, 9], [2, 4, 5, 6]
    ]  # fmt: skip
    flat = jax.jit(flat_pairs, static_argnums=(1, 2))
    seen = set()
    for n_rows, width, pad, capacities in ((7, 5, 11, (4, 17)), (40, 12, 30, (90, 240))):
        for case in range(16):
            idx = rng.integers(0, pad, (n_rows, width))
            idx[rng.random((n_rows, width)) < rng.random()] = pad
            idx[rng.random(n_rows) < 0.2 * (case % 3)] = pad  # some empty rows
            idx = np.sort(idx, axis=1)  # compacted: partners first, then empty slots
            for capacity in capacities:
                pairs, over = flat(jnp.asarray(idx, jnp.int32), capacity, pad)
                want, want_over = _flat_pairs_by_definition(idx, capacity, pad)
                np.testing.assert_array_equal(pairs, want)
                assert bool(over) == want_over
                seen.add(want_over)
    assert seen == {True, False}  # lists over and within their capacity were both met


def test_the_skin_changes_no_contact_of_the_seed_run():
    """The Verlet skin is numerical: with the seed's 0.75 mm and with 1.5 mm the lists differ
    in length and in when they rebuild, but every touching pair is evaluated at every step, in
    row order (a listed pair out of contact adds an exact zero), so the runs agree bit for bit.
    0.02 s of the dam break: 1,880 steps, both skins rebuild."""
    runs = []
    for skin in (0.75e-3, 1.5e-3):
        scene = jdem.load_scene("sabo_dam_seed", {"duration": 0.02, "neighbor.skin": skin})
        rollout = compiled_rollout(scene.system, scene.n_frames)
        final, frames = rollout(scene.state, scene.params)
        start = scene.state.nbrs["ww"].candidates.reference_position
        moved = final.nbrs["ww"].candidates.reference_position
        assert not np.array_equal(np.asarray(start), np.asarray(moved)), "no rebuild"
        runs.append((neighbors.sizes(final.nbrs), final, frames))
    (sizes_small, small, frames_small), (sizes_large, large, frames_large) = runs
    assert sizes_small["ww"][2] < sizes_large["ww"][2]  # the smaller skin lists fewer pairs
    for a, b in (
        (small.position, large.position),
        (small.velocity, large.velocity),
        (small.omega, large.omega),
        (frames_small.position, frames_large.position),
    ):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


@pytest.mark.parametrize("n_cells", [50, 2**31 // 64 + 1])  # the int32 key, argsort's fallback
def test_cell_order_sorts_stably(n_cells):
    cells = np.random.default_rng(3).integers(0, min(n_cells, 50), 64).astype(np.int32)
    order, sorted_cells = cell_order(jnp.asarray(cells), n_cells)
    np.testing.assert_array_equal(order, np.argsort(cells, kind="stable"))
    np.testing.assert_array_equal(sorted_cells, np.sort(cells))


@pytest.mark.parametrize("cap", [1, 2, 3, 5])
def test_cell_table_words_hold_each_cells_first_partner_and_count(cap):
    """Decoded by hand: word >> bits is the cell's first place in the sorted order, the low
    bits its count up to the capacity; empty cells hold 0; the fullest count is uncapped."""
    n_cells = 40  # cells 10-39 left empty, each of the others fuller than every cap
    cells = np.random.default_rng(5).integers(0, 10, 90).astype(np.int32)
    order, table, fullest = cell_table(jnp.asarray(cells), cap, n_cells)
    bits = count_bits(cap)
    assert (1 << bits) > cap  # the count field holds the capacity
    np.testing.assert_array_equal(order, np.argsort(cells, kind="stable"))
    counts = np.bincount(cells, minlength=n_cells)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    table = np.asarray(table)
    np.testing.assert_array_equal(table & ((1 << bits) - 1), np.minimum(counts, cap))
    np.testing.assert_array_equal((table >> bits)[counts > 0], starts[counts > 0])
    np.testing.assert_array_equal(table[counts == 0], 0)
    assert int(fullest) == counts.max() > cap


def test_cell_table_refuses_words_beyond_int32():
    with pytest.raises(ValueError, match="cell capacity 268435456"):
        cell_table(jnp.zeros((10,), jnp.int32), 2**28, 4)
