"""The one checked call: run from a start state, detect neighbour-list overflow, widen, replay.

Every host loop that runs a rollout (``jdem.run``, the benchmarks, every calibration estimator)
goes through :func:`call`: the pure rollout never drops a contact silently, because a call whose
lists overflowed is thrown away and redone from the same start state on lists twice as wide
(:func:`widen`), so its result equals that of a run that had ample room. A batched (ensemble)
state is widened as one: all members share row widths, so all are replayed together.
"""

from __future__ import annotations

import jax
import numpy as np

from jdem import neighbors

MAX_WIDENINGS = 6
"""Doublings tried before an overflow is reported as an error (64 x the first capacity)."""


class ListOverflowError(RuntimeError):
    """The contact lists kept overflowing after :data:`MAX_WIDENINGS` doublings."""


def batch_shape(state) -> tuple[int, ...]:
    """Leading batch axes of ``state`` (``()`` for a single state, ``(K,)`` for an ensemble)."""
    return tuple(state.position.shape[:-2])


def _member(state, index):
    return jax.tree_util.tree_map(lambda a: a[index], state)


def widen_to(state, system, widths: dict):
    """``state`` on contact lists at least ``widths`` wide ({list: (candidate slots, pair
    slots[, flat pairs[, cell capacity]])}, as :func:`jdem.neighbors.allocate` takes them).

    The wider lists are allocated on the host from the (first) member's positions; every
    member's rows, reference positions and histories are padded to those widths
    (:func:`jdem.neighbors.widen`), so its next rebuild and its contacts are those it had.
    """
    shape = batch_shape(state)
    first = _member(state, (0,) * len(shape)) if shape else state
    return _onto(state, _allocate(first, system, widths), system)


def _allocate(state, system, widths):
    fns = neighbors.neighbor_fns(system)
    points = neighbors.with_log_spheres(state.position, state.particles.radius, state.logs, system)
    return neighbors.allocate(fns, *points, system, widths)


def _onto(state, wide: dict, system):
    """``state`` (any batch shape) padded onto the allocated lists ``wide``."""

    def pad(nbrs, history):
        return neighbors.widen(nbrs, wide, history, system)

    for _ in batch_shape(state):
        pad = jax.vmap(pad)
    nbrs, history = pad(state.nbrs, state.history)
    return state.replace(nbrs=nbrs, history=history)


def widen(state, system, factor: int = 2, extra: int = 0):
    """``state`` on contact lists ``factor`` x as wide (+ ``extra`` slots), contacts unchanged."""
    return widen_to(state, system, neighbors.grown(state.nbrs, factor, extra))


def stack(states, system):
    """One batched state (leading member axis) from single states of one System.

    Members may have been allocated with different row widths or capacities (different
    packings): all are moved onto one allocation at least as wide as the widest, so that they
    share one compiled program.
    """
    caps = [neighbors.sizes(s.nbrs) for s in states]
    widest = {name: tuple(map(max, zip(*(c[name] for c in caps), strict=True))) for name in caps[0]}
    structures = {jax.tree_util.tree_structure(s) for s in states}
    if len(structures) > 1 or any(c != widest for c in caps):
        # one allocation for all: the lists' static fields (jax-md's occupancy and cell
        # capacities, the cell search's) must be equal for the members to stack
        wide = _allocate(states[0], system, widest)
        states = [_onto(s, wide, system) for s in states]
    return jax.tree_util.tree_map(lambda *a: jax.numpy.stack(a), *states)


def overflowed(final) -> bool:
    """True when any list of ``final`` (any member of a batch) ran out of room."""
    return bool(np.any(np.asarray(neighbors.overflowed(final.nbrs))))


def _final_overflowed(out) -> bool:
    return overflowed(out[0])


def call(fn, state, system, overflowed_of=_final_overflowed, max_widenings: int = MAX_WIDENINGS):
    """Run ``fn(state)`` until no list overflowed, widening ``state`` between tries.

    Args:
      fn: state -> output; usually a jitted rollout closed over its parameters. It is
        called again on each widened state (a new shape: a jitted ``fn`` recompiles).
      state: the start state (single or batched).
      overflowed_of: output -> whether a list overflowed (default: the lists of the final
        State, ``output[0]``).
    Returns:
      (output, start state actually used, number of replays).
    """
    for replays in range(max_widenings + 1):
        out = fn(state)
        if not bool(np.any(np.asarray(overflowed_of(out)))):
            return out, state, replays
        state = widen(state, system)
    raise ListOverflowError(
        f"the contact lists still overflow after {max_widenings} doublings "
        f"(row widths now {neighbors.capacities(state.nbrs)}); the particles are packed far "
        f"denser than at the start: check the scene for a collapse or an escape"
    )
