"""Which particles each contact list holds, and the neighbour box they are searched in.

"gg": gravel rows, gravel partners; "ww": water rows, water partners; "wg": water rows, gravel
partners; "gw" (:data:`WALLS`): gravel rows, the scene's planes as partners.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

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


def species_positions(name: str, position, system: System):
    """Positions a candidate list is built on: gravel, water or all (shifted into the box)."""
    x = to_box(position, system)
    if name in ("gg", WALLS):
        return x[: system.n_gravel]
    if name == "ww":
        return x[system.n_gravel :]
    return x


def pad_value(name: str, system: System) -> int:
    """Index that marks an empty slot in the pair rows of list ``name``."""
    pads = {"gg": system.n_gravel, "ww": system.n_water, "wg": system.n_gravel}
    return len(system.planes) if name == WALLS else pads[name]


def rows_and_partners(name: str, system: System):
    """(row slice, partner slice) of the particle arrays for list ``name``."""
    ng, n = system.n_gravel, system.n
    return {
        "gg": (slice(0, ng), slice(0, ng)),
        "ww": (slice(ng, n), slice(ng, n)),
        "wg": (slice(ng, n), slice(0, ng)),
    }[name]
