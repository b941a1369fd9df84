"""The interaction terms of MODEL.md, declared once (DESIGN.md principle 2).

:data:`TERMS` is the one table of term -> (selector, partner, neighbour list or candidate grid,
history slots, contact law). It is read by the scene builder (:func:`select_terms`,
:func:`list_cutoffs`), by the initial state (history slots), by the force assembly (which
fixed-partner contacts and pillar grids exist), by the step-time profiler
(``benchmarks/speed.py --profile``) and by the stability estimate (:mod:`jdem.timestep`).
Adding a term is one row here plus its force function.

The choice is made once, on the host, from the particle counts, the geometry and the contact
coefficients; :class:`jdem.system.System` carries the result and the force assembly compiles
exactly those terms.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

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


@dataclasses.dataclass(frozen=True)
class SceneFacts:
    """What term selection looks at: counts, geometry and the completed contact tables."""

    n_gravel: int
    n_water: int
    planes: tuple
    pillars: tuple
    raw_contact: dict


def _friction(facts) -> bool:
    return any(
        c["mu"] > 0 and (c["kt"] > 0 or c["law"] == "hertz") for c in facts.raw_contact.values()
    )


def _rolling(facts) -> bool:
    return any(c["rolling_friction"] > 0 for c in facts.raw_contact.values())


def _pillars_of(water: str):
    return lambda facts: any(p.water == water for p in facts.pillars)


@dataclasses.dataclass(frozen=True)
class Term:
    """One interaction term.

    name: its name in ``System.terms`` (and, for gravel contacts, in ``[contact]``).
    kinds: the particle kinds it couples, "gravel" / "water" (the row kind first).
    partner: "particle" (a neighbour list), "plane", "pillar", or None (a modifier of the
      gravel contact law: tangential history, rotation, rolling resistance).
    key: the neighbour list ("gg", "ww", "wg"), pillar candidate grid ("gp", "wp", "wd") or
      gravel-plane list ("gw", :func:`jdem.neighbors.wall_search`) it reads; also the key of
      its history slots.
    law: "gravel-contact" (MODEL.md §2, contact history, stability.gravel_limits),
      "water-pressure" (§3-4, one two-pass stage: a particle's pressure sums its volume loss
      over all of them), "drag" (§5), or "modifier".
    pillar_water: the pillars it acts on by their ``water`` behaviour (None: all).
    selected: whether a scene (:class:`SceneFacts`) has it.
    """

    name: str
    kinds: tuple[str, ...]
    partner: str | None
    key: str | None
    law: str
    selected: Callable[[SceneFacts], bool]
    pillar_water: str | None = None


TERMS = (
    Term(GRAVEL_GRAVEL, ("gravel", "gravel"), "particle", "gg", "gravel-contact",
         lambda f: f.n_gravel > 1),
    Term(GRAVEL_WALL, ("gravel",), "plane", "gw", "gravel-contact",
         lambda f: f.n_gravel > 0 and bool(f.planes)),
    Term(GRAVEL_PILLAR, ("gravel",), "pillar", "gp", "gravel-contact",
         lambda f: f.n_gravel > 0 and bool(f.pillars)),
    Term(TANGENTIAL, ("gravel",), None, None, "modifier",
         lambda f: f.n_gravel > 0 and _friction(f)),
    Term(ROLLING, ("gravel",), None, None, "modifier",
         lambda f: f.n_gravel > 0 and _rolling(f)),
    Term(ROTATION, ("gravel",), None, None, "modifier",
         lambda f: f.n_gravel > 0 and (_friction(f) or _rolling(f))),
    Term(WATER_WATER, ("water", "water"), "particle", "ww", "water-pressure",
         lambda f: f.n_water > 1),
    Term(WATER_WALL, ("water",), "plane", None, "water-pressure",
         lambda f: f.n_water > 0 and bool(f.planes)),
    Term(WATER_PILLAR, ("water",), "pillar", "wp", "water-pressure",
         lambda f: f.n_water > 0 and _pillars_of("impermeable")(f), "impermeable"),
    Term(WATER_PILLAR_DRAG, ("water",), "pillar", "wd", "drag",
         lambda f: f.n_water > 0 and _pillars_of("drag")(f), "drag"),
    Term(WATER_GRAVEL, ("water", "gravel"), "particle", "wg", "drag",
         lambda f: f.n_water > 0 and f.n_gravel > 0),
)  # fmt: skip
BY_NAME = {t.name: t for t in TERMS}
MODIFIERS = frozenset(t.name for t in TERMS if t.law == "modifier")


def select_terms(ng: int, nw: int, planes, pillars, raw_contact: dict) -> frozenset:
    """The terms of a scene with ``ng`` gravel and ``nw`` water particles.

    Args:
      ng, nw: particle counts.
      planes, pillars: the scene's walls and pillars (jdem.system.Plane, Pillar).
      raw_contact: the completed contact tables per gravel pair (jdem.materials).
    """
    facts = SceneFacts(ng, nw, tuple(planes), tuple(pillars), raw_contact)
    return frozenset(t.name for t in TERMS if t.selected(facts))


def present(system, **match) -> tuple[Term, ...]:
    """The rows of ``system``'s terms whose fields equal ``match`` (e.g. ``partner="pillar"``)."""
    return tuple(
        t for t in TERMS if system.has(t.name) and all(getattr(t, k) == v for k, v in match.items())
    )


def list_cutoffs(terms, r_gravel: float, r_water: float) -> tuple[tuple[str, float], ...]:
    """Contact range of each particle-particle list the terms need [m]: "gg", "ww", "wg".

    ``r_gravel``, ``r_water``: the largest radius of each kind [m] (0 when absent).
    """
    reach = {"gravel": r_gravel, "water": r_water}
    return tuple(
        (t.key, sum(reach[k] for k in t.kinds))
        for t in TERMS
        if t.partner == "particle" and t.name in terms
    )
