"""Scaled copies of the paper's sabo-dam geometry (MODEL.md §8) for benchmarks.

:func:`scaled_scene` returns a scene dict (the structure of a TOML scene file, for
:func:`jdem.load_scene`) with about ``n`` particles of one composition:

- ``"gravel"``: gravel only (14, 10 and 6 mm in equal thirds, as the seed's 120);
- ``"water"``: water only (6 mm water particles, as the seed's 450);
- ``"mixed"``: gravel and water in the seed's 120:450 ratio.

The particle sizes, materials, contact parameters, pillar size and pitch, bed slope
and block depths are the seed's (``jdem/scenes/sabo_dam_gravel.toml``); only the plan
size grows. A scale factor s = sqrt(n / n_seed) widens the flume (more pillars at the
same 10 mm diameter and 10 mm gap) and lengthens the blocks by about s each, so the
depth of the particle blocks, hence the contact loads, the stable time step and the
number of neighbours per particle, stays that of the seed. At n = n_seed the geometry
is the seed's: 3 pillars in a 70 mm flume, gravel block 8 x 4 sites in plan next to
the dam, water block upstream of it.

Counts are exact: the scene has ``n`` particles (split by :func:`split_counts`).
"""

from __future__ import annotations

import copy
import math
import tomllib
from importlib import resources

SEED_GRAVEL = 120
SEED_WATER = 450
COMPOSITIONS = ("gravel", "water", "mixed")

PILLAR_DIAMETER = 0.010
"""Steel pipe diameter [m] (MODEL.md §8)."""
PILLAR_GAP = 0.010
"""Clear gap between pipes, and between the outer pipes and the side walls [m]."""
PILLAR_HEIGHT = 0.08
SEED_PILLARS = 3
DAM_X = 0.30
"""Dam line of the seed [m]; moved downstream when the blocks need more room."""
DOWNSTREAM = 0.20
"""Flume length downstream of the dam [m] (seed: 0.5 m flume, dam at 0.3 m)."""
CLEARANCE = 0.010
"""Gap between the gravel block and the dam, the blocks, and the upstream wall [m]."""
HEIGHT = 0.20
GRAVEL_LAYERS = 4
"""Lattice layers of the gravel block (seed: z 0..0.06 m at 14 mm pitch)."""
WATER_LAYERS = 5
"""Lattice layers of the water block [-]."""
WATER_DIAMETER = 0.006
WATER = {"eta_w": 2.0e4, "eta_g": 1.0, "s_E": 0.01}
"""Seed water coefficients (calibration parameters; MODEL.md §3-5)."""
LATTICE_GAP = 1e-3
"""Relative clearance of lattice sites (jdem.packing.GAP) [-]."""


def seed_gravel_scene() -> dict:
    """The shipped gravel-only seed scene as a dict (materials, contact, slope)."""
    text = resources.files("jdem.scenes").joinpath("sabo_dam_gravel.toml").read_text()
    return tomllib.loads(text)


def split_counts(n: int, composition: str) -> tuple[int, int]:
    """(n_gravel, n_water) of an n-particle scene of ``composition``."""
    if composition not in COMPOSITIONS:
        raise ValueError(f"composition {composition!r}: expected one of {COMPOSITIONS}")
    if composition == "gravel":
        return n, 0
    if composition == "water":
        return 0, n
    n_gravel = round(n * SEED_GRAVEL / (SEED_GRAVEL + SEED_WATER))
    return n_gravel, n - n_gravel


def seed_count(composition: str) -> int:
    return {"gravel": SEED_GRAVEL, "water": SEED_WATER, "mixed": SEED_GRAVEL + SEED_WATER}[
        composition
    ]


def _sites(extent: float, diameter: float, pitch: float) -> int:
    """Lattice sites along one axis of a region ``extent`` long (jdem.packing)."""
    return max(0, math.floor((extent - diameter) / pitch + 1e-9) + 1)


def _block_length(columns: int, diameter: float, pitch: float) -> float:
    """Region length that holds exactly ``columns`` lattice sites [m]."""
    return (columns - 1) * pitch + diameter + 1e-6


def _thirds(n: int) -> list[int]:
    return [n // 3 + (1 if k < n % 3 else 0) for k in range(3)]


def scaled_scene(
    n: int,
    composition: str = "mixed",
    precision: str = "float32",
    duration: float = 0.5,
    output_stride: int | None = None,
    neighbor: dict | None = None,
    water: dict | None = None,
) -> dict:
    """Scene dict of a scaled seed geometry with ``n`` particles.

    Args:
      n: total particle count (>= 3 gravel when the composition has gravel).
      composition: "gravel", "water" or "mixed" (120:450).
      precision: "float32" or "float64".
      duration: simulated time [s] (the scene's; a benchmark may run fewer frames).
      output_stride: steps per frame, or None for the scene's output_interval.
      neighbor: the scene's [neighbor] table (skin, capacity_multiplier, cell_list).
      water: overrides of the [water] coefficients (eta_w, eta_g, s_E).
    Returns:
      A dict for :func:`jdem.load_scene`.
    """
    n_gravel, n_water = split_counts(n, composition)
    if n_gravel and n_gravel < 3:
        raise ValueError(f"n = {n}: the {composition!r} scene needs at least 3 gravel spheres")
    seed = seed_gravel_scene()
    (gblock,) = seed["particles"]
    d_g = max(gblock["diameters"])
    pitch_g = d_g * (1 + LATTICE_GAP)
    pitch_w = WATER_DIAMETER * (1 + LATTICE_GAP)

    scale = math.sqrt(n / seed_count(composition))
    pillars = max(SEED_PILLARS, round(SEED_PILLARS * scale))
    width = pillars * (PILLAR_DIAMETER + PILLAR_GAP) + PILLAR_GAP
    z_g = _block_length(GRAVEL_LAYERS, d_g, pitch_g)
    z_w = _block_length(WATER_LAYERS, WATER_DIAMETER, pitch_w)

    # Gravel block against the dam, water block upstream of it; columns along x.
    blocks = []
    length_g = length_w = 0.0
    if n_gravel:
        per_column = _sites(width, d_g, pitch_g) * GRAVEL_LAYERS
        length_g = _block_length(math.ceil(n_gravel / per_column), d_g, pitch_g)
    if n_water:
        per_column = _sites(width, WATER_DIAMETER, pitch_w) * WATER_LAYERS
        length_w = _block_length(math.ceil(n_water / per_column), WATER_DIAMETER, pitch_w)
    upstream = CLEARANCE + length_w + (CLEARANCE if n_water and n_gravel else 0.0) + length_g
    dam_x = max(DAM_X, upstream + CLEARANCE + PILLAR_DIAMETER / 2)
    x_hi = dam_x - PILLAR_DIAMETER / 2 - CLEARANCE
    if n_gravel:
        block = copy.deepcopy(gblock)
        block.update(counts=_thirds(n_gravel), packing="cubic",
                     region={"min": [x_hi - length_g, 0.0, 0.0], "max": [x_hi, width, z_g]})
        blocks.append(block)
        x_hi -= length_g + CLEARANCE
    if n_water:
        blocks.append({
            "kind": "water", "diameter": WATER_DIAMETER, "count": n_water, "density": 1000.0,
            "packing": "cubic",
            "region": {"min": [x_hi - length_w, 0.0, 0.0], "max": [x_hi, width, z_w]},
        })

    scene = {k: v for k, v in seed.items() if k not in ("particles", "pillars", "domain")}
    scene.update(
        title=f"Scaled sabo dam, {composition}, N = {n} ({pillars} pillars)",
        precision=precision,
        duration=duration,
        domain={"length": dam_x + DOWNSTREAM, "width": width, "height": HEIGHT,
                "walls": ["bed", "left", "right", "upstream", "downstream"]},
        pillars=[{"diameter": PILLAR_DIAMETER, "x": dam_x, "count": pillars, "gap": PILLAR_GAP,
                  "height": PILLAR_HEIGHT}],
        particles=blocks,
    )
    if not n_gravel:
        scene.pop("contact", None)
    if n_water:
        scene["water"] = {**WATER, **(water or {})}
    if output_stride is not None:
        scene["output_stride"] = int(output_stride)
        scene.pop("output_interval", None)
    if neighbor:
        scene["neighbor"] = dict(neighbor)
    return scene
