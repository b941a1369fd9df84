"""Contact lists (jax-md's ``partition`` in jdem's terms): per species pair, Verlet candidates
and the size-aware pair rows and flat pair list derived from them.

- :mod:`~jdem.neighbors.lists`: the :class:`ContactList`, the Verlet check and rebuild, the
  flat pair list the forces run on;
- :mod:`~jdem.neighbors.species`: which particles (and the logs' chain spheres) each list
  holds, the neighbour box;
- :mod:`~jdem.neighbors.search`: the brute-force search (small scenes);
- :mod:`~jdem.neighbors.cells`: the cell search (large scenes);
- :mod:`~jdem.neighbors.walls`: the gravel-plane list "gw";
- :mod:`~jdem.neighbors.history`: contact history carried across a rebuild;
- :mod:`~jdem.neighbors.allocation`: allocation on the host, growth after an overflow.

This package's names are the interface the engine, the runner and the calibration use.
"""

from jdem.neighbors.allocation import allocate, grown, neighbor_fns, widen
from jdem.neighbors.history import carry_history, remap_history, slot_histories
from jdem.neighbors.lists import (
    ContactList,
    capacities,
    force_rebuild,
    overflowed,
    rebuild,
    sizes,
    stale,
    update,
)
from jdem.neighbors.species import LOG_LISTS, WALLS, pad_value, with_log_spheres

__all__ = [
    "LOG_LISTS",
    "WALLS",
    "ContactList",
    "allocate",
    "capacities",
    "carry_history",
    "force_rebuild",
    "grown",
    "neighbor_fns",
    "overflowed",
    "pad_value",
    "rebuild",
    "remap_history",
    "sizes",
    "slot_histories",
    "stale",
    "update",
    "widen",
    "with_log_spheres",
]
