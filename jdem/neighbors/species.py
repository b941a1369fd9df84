"""Which particles each contact list holds, and the neighbour box they are searched in.

"gg": gravel rows, gravel partners; "ww": water rows, water partners; "wg": water rows, gravel
partners; "gw" (:data:`WALLS`): gravel rows, the scene's planes as partners; the logs' lists
(:data:`LOG_LISTS`) have the chain spheres as rows: "lg" gravel partners, "ll" the chain spheres
of the other logs; "wl" has water rows, the logs' capsules as partners. A scene with logs
searches its lists on the particles followed by the chain
spheres (:func:`with_log_spheres`): sphere k of the flat (log, sphere) order is point N + k.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from jdem import rigid
from jdem.jaxmd import partition
from jdem.system import System


def box_margin(system: System) -> float:
    """Space around the domain box in the neighbour box: one candidate cutoff [m].

    A particle outside the domain box stops the run (health check) within the step, so one
    cutoff keeps every listed particle inside the cell grid; a larger pad only adds empty cells.
    """
    return max((c for _, c in system.cutoffs), default=0.0) + system.skin


def neighbour_box(system: System):
    size = np.subtract(system.domain_hi, system.domain_lo) + 2.0 * box_margin(system)
    return jnp.asarray(size, jnp.dtype(system.precision))


def to_box(position, system: System):
    return position + jnp.asarray(box_margin(system) - np.asarray(system.domain_lo), position.dtype)


WALLS = "gw"
"""The gravel-plane list: gravel rows, plane partners (the GRAVEL_WALL term's key)."""

LOG_LISTS = ("lg", "ll", "wl")
"""The logs' lists, searched by brute force (:func:`jdem.neighbors.search.search_log_pairs`),
the logs being few: "lg", "ll" with chain-sphere rows (the WOOD_GRAVEL and WOOD_WOOD terms'
keys), "wl" water rows and log partners (their capsules; the water-log terms' key). Their
Verlet reference holds every particle and chain sphere."""


def with_log_spheres(position, radius, logs, system: System):
    """The points the lists are searched on: the particles' centres (N, 3) [m] and radii (N,)
    [m], followed, in a scene with logs, by the chain spheres' centres and radii of
    :class:`jdem.state.Logs` ``logs`` (flat over (log, sphere), a shorter chain's padding
    included)."""
    if not set(LOG_LISTS) & set(system.lists):
        return position, radius
    centre = logs.position[:, None] + rigid.rotate(logs.orientation[:, None], logs.offsets)
    spheres = jnp.repeat(logs.radius, system.log_spheres)
    return (
        jnp.concatenate([position, centre.reshape(-1, 3).astype(position.dtype)]),
        jnp.concatenate([radius, spheres.astype(radius.dtype)]),
    )


def species_positions(name: str, position, system: System):
    """Positions a candidate list is built on (shifted into the box): gravel, water, all
    particles, or, for the logs' lists, all particles and chain spheres."""
    x = to_box(position, system)
    if name in ("gg", WALLS):
        return x[: system.n_gravel]
    if name == "ww":
        return x[system.n_gravel : system.n]
    if name in LOG_LISTS:  # every particle and chain sphere: "wl" moves with both
        return x
    return x[: system.n]


def reference_only(idx, reference):
    """A jax-md Dense NeighborList built directly, holding candidate rows ``idx`` and the
    Verlet reference positions ``reference``: never updated, only read for its reference
    (the lists whose rows jdem searches itself: "gw", the logs')."""
    return partition.NeighborList(
        idx=idx,
        reference_position=reference,
        error=partition.PartitionError(jnp.zeros((), jnp.uint8)),
        cell_list_capacity=None,
        max_occupancy=idx.shape[1],
        format=partition.Dense,
        cell_size=None,
        cell_list_fn=None,
        update_fn=None,
    )


def pad_value(name: str, system: System) -> int:
    """Index that marks an empty slot in the pair rows of list ``name``."""
    pads = {
        "gg": system.n_gravel,
        "ww": system.n_water,
        "wg": system.n_gravel,
        "lg": system.n_gravel,
        "ll": system.n_spheres,
        "wl": system.n_logs,
    }
    return len(system.planes) if name == WALLS else pads[name]


def rows_and_partners(name: str, system: System):
    """(row slice, partner slice) of the particle arrays for list ``name``."""
    ng, n = system.n_gravel, system.n
    spheres = slice(n, n + system.n_spheres)
    return {
        "gg": (slice(0, ng), slice(0, ng)),
        "ww": (slice(ng, n), slice(ng, n)),
        "wg": (slice(ng, n), slice(0, ng)),
        "lg": (spheres, slice(0, ng)),
        "ll": (spheres, spheres),
    }[name]


EACH_PAIR_ONCE = ("gg", "ww", "ll")
"""The lists whose rows and partners are of one kind, each pair held once
(:func:`lowest_partner`); "wg", "lg" and "wl" hold each pair once anyway."""


def lowest_partner(name: str, system: System):
    """Per row of a list of :data:`EACH_PAIR_ONCE`, the partner index its partners must exceed
    (n_rows,): "gg" and "ww" hold each pair once (j > i), "ll" each pair of two logs' spheres
    once (the log of j after the log of i)."""
    if name == "ll":
        s = system.log_spheres
        return (jnp.arange(system.n_spheres) // s + 1) * s - 1
    rows = rows_and_partners(name, system)[0]
    return jnp.arange(rows.stop - rows.start)
