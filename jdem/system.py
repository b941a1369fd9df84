"""Static description of a scene: what the compiled step contains.

A :class:`System` is frozen and hashable. It fixes the element counts, the wall
and pillar geometry, which interaction terms exist (docs/MODEL.md §3-6), the contact
law variants and the neighbour-list settings. Changing any of it recompiles;
everything a user differentiates lives in :class:`jdem.params.Params`.
"""

from __future__ import annotations

import dataclasses

# Interaction terms a scene may select (docs/ARCHITECTURE.md, principle 2); jdem.terms.TERMS
# declares each.
GRAVEL_GRAVEL = "gravel-gravel"
GRAVEL_WALL = "gravel-wall"
GRAVEL_PILLAR = "gravel-pillar"
WATER_WATER = "water-water"
WATER_WALL = "water-wall"
WATER_PILLAR = "water-pillar"  # impermeable pillars: pressure partner (docs/MODEL.md §4)
WATER_PILLAR_DRAG = "water-pillar-drag"  # drag-only pillars (docs/MODEL.md §4-5)
WATER_GRAVEL = "water-gravel-drag"
TANGENTIAL = "tangential"  # tangential spring-dashpot-slider with contact history
ROTATION = "rotation"
ROLLING = "rolling-resistance"
WOOD_GRAVEL = "wood-gravel"  # logs (docs/MODEL.md §6b): their chain spheres against gravel
WOOD_WOOD = "wood-wood"  # chain spheres of two different logs
WOOD_WALL = "wood-wall"
WOOD_PILLAR = "wood-pillar"
WATER_WOOD = "water-wood"  # impermeable logs: a pressure partner of water (docs/MODEL.md §6b)
WATER_WOOD_DRAG = "water-wood-drag"  # eq 7 between water and every log

GRAVEL, WATER = 0, 1
KIND_NAMES = ("gravel", "water")


@dataclasses.dataclass(frozen=True)
class Plane:
    """An infinite fixed plane. ``normal`` is the unit normal pointing into the domain [-]."""

    name: str
    point: tuple[float, float, float]
    normal: tuple[float, float, float]


@dataclasses.dataclass(frozen=True)
class Pillar:
    """A fixed cylinder normal to the bed (capsule-capped), axis from z0 to z1 at (x, y) [m].

    ``water`` is "impermeable" (pressure partner, docs/MODEL.md §4) or "drag" (drag-only, §5).
    """

    x: float
    y: float
    z0: float
    z1: float
    radius: float
    water: str = "impermeable"


@dataclasses.dataclass(frozen=True)
class System:
    """Static structure of a scene.

    Attributes:
      n_gravel, n_water: counts; particles are ordered gravel first, then water.
      planes, pillars: fixed geometry.
      terms: frozenset of the interaction terms compiled into the step.
      law: gravel normal/tangential law, "linear" or "hertz".
      clip_tension: clip the total normal gravel force at zero (no tension).
      domain_lo, domain_hi: the domain box [m]; a particle leaving it stops the run.
      cutoffs: largest contact range d of each list ("gg", "ww", "wg"; the logs' "lg", "ll")
        [m]; the candidate lists reach cutoff + skin.
      skin: Verlet skin [m]; lists rebuild when a particle moved more than skin/2.
      capacity_multiplier: neighbour-list capacity factor at allocation.
      min_capacity: smallest row width allocated.
      cell_list: use jax-md cell lists to build neighbour lists (large scenes).
      stride: steps per output frame.
      chunk_frames: frames per host chunk (health check, overflow check, HDF5 append).
      precision: "float32" or "float64".
      radius_max: largest gravel and water radius (gravel, water) [m]: the reach of the
        particle-pillar candidate grids.
      n_logs: logs (rigid bodies, docs/MODEL.md §6b); log_spheres: spheres of the longest
        log's chain (shorter chains padded); log_radius: largest chain-sphere radius [m].
    """

    n_gravel: int
    n_water: int
    planes: tuple[Plane, ...]
    pillars: tuple[Pillar, ...]
    terms: frozenset
    law: str = "linear"
    clip_tension: bool = True
    domain_lo: tuple[float, float, float] = (0.0, 0.0, 0.0)
    domain_hi: tuple[float, float, float] = (1.0, 1.0, 1.0)
    cutoffs: tuple[tuple[str, float], ...] = ()
    skin: float = 1e-3
    capacity_multiplier: float = 1.5
    min_capacity: int = 12
    cell_list: bool = False
    stride: int = 100
    chunk_frames: int = 10
    precision: str = "float32"
    radius_max: tuple[float, float] = (0.0, 0.0)
    n_logs: int = 0
    log_spheres: int = 0
    log_radius: float = 0.0

    @property
    def n(self) -> int:
        return self.n_gravel + self.n_water

    @property
    def n_spheres(self) -> int:
        """Chain spheres of all logs, n_logs x log_spheres (padding included)."""
        return self.n_logs * self.log_spheres

    def has(self, term: str) -> bool:
        return term in self.terms

    @property
    def lists(self) -> tuple[str, ...]:
        """Neighbour lists this scene needs: "gg", "ww", "wg", "lg", "ll"."""
        return tuple(name for name, _ in self.cutoffs)

    def cutoff(self, name: str) -> float:
        return dict(self.cutoffs)[name]
