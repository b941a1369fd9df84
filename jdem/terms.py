"""Which interaction terms a scene compiles (DESIGN.md principle 2), and the lists they need.

The choice is made once, on the host, from the particle counts, the geometry and the contact
coefficients; :class:`jdem.system.System` carries the result and the force assembly compiles
exactly those terms.
"""

from __future__ import annotations

from jdem.system import (
    GRAVEL_GRAVEL,
    GRAVEL_PILLAR,
    GRAVEL_WALL,
    ROLLING,
    ROTATION,
    TANGENTIAL,
    WATER_GRAVEL,
    WATER_PILLAR,
    WATER_PILLAR_DRAG,
    WATER_WALL,
    WATER_WATER,
)


def _friction_terms(raw_contact: dict) -> set:
    """Tangential history and rotation where a pair has friction; rolling resistance."""
    terms = set()
    if any(c["mu"] > 0 and (c["kt"] > 0 or c["law"] == "hertz") for c in raw_contact.values()):
        terms |= {TANGENTIAL, ROTATION}
    if any(c["rolling_friction"] > 0 for c in raw_contact.values()):
        terms |= {ROLLING, ROTATION}
    return terms


def select_terms(ng: int, nw: int, planes, pillars, raw_contact: dict) -> frozenset:
    """The terms of a scene with ``ng`` gravel and ``nw`` water particles.

    Args:
      ng, nw: particle counts.
      planes, pillars: the scene's walls and pillars (jdem.system.Plane, Pillar).
      raw_contact: the completed contact tables per gravel pair (jdem.materials).
    """
    terms = set()
    if ng:
        if ng > 1:
            terms.add(GRAVEL_GRAVEL)
        if planes:
            terms.add(GRAVEL_WALL)
        if pillars:
            terms.add(GRAVEL_PILLAR)
        terms |= _friction_terms(raw_contact)
    if nw:
        if nw > 1:
            terms.add(WATER_WATER)
        if planes:
            terms.add(WATER_WALL)
        if any(p.water == "impermeable" for p in pillars):
            terms.add(WATER_PILLAR)
        if any(p.water == "drag" for p in pillars):
            terms.add(WATER_PILLAR_DRAG)
        if ng:
            terms.add(WATER_GRAVEL)
    return frozenset(terms)


def list_cutoffs(terms, r_gravel: float, r_water: float) -> tuple[tuple[str, float], ...]:
    """Contact range of each particle-particle list the terms need [m]: "gg", "ww", "wg".

    ``r_gravel``, ``r_water``: the largest radius of each kind [m] (0 when absent).
    """
    cutoffs = []
    if GRAVEL_GRAVEL in terms:
        cutoffs.append(("gg", 2 * r_gravel))
    if WATER_WATER in terms:
        cutoffs.append(("ww", 2 * r_water))
    if WATER_GRAVEL in terms:
        cutoffs.append(("wg", r_water + r_gravel))
    return tuple(cutoffs)
