"""Scaled copies of the paper's sabo-dam scene: the seed geometry at any particle count.

:func:`scaled_scene` returns a scene dict (the structure of a TOML scene file, for
:func:`jdem.load_scene`) with exactly ``n`` particles of one composition:

- ``"gravel"``: the seed's gravel block alone (14, 10 and 6 mm in equal thirds), on the
  15° bed of ``sabo_dam_gravel.toml`` so that it moves against the dam;
- ``"water"``: the seed's water block alone (6 mm water particles), horizontal bed;
- ``"mixed"``: both blocks in the seed's 120:450 ratio, horizontal bed (the seed).

Everything but the plan size is the seed's (``jdem/scenes/sabo_dam_seed.toml``):
particle sizes, materials, contact and water coefficients, lattice pitch and jitter,
block depths (lattice layers), pillar diameter, gap and height, and the distances
between the dam, the blocks and the upstream wall. A scale s = sqrt(n / n_seed) widens
the flume (round(3 s) pillars at the seed's pitch, the outer gaps to the side walls
kept) and the blocks grow in x to hold their counts, so both plan dimensions grow like
s while the depth, hence the contact loads, the stable time step and the neighbours
per particle, stays that of the seed. At the seed's counts the scene is the seed's
(``mixed``, n = 570: the same blocks, sites and jitter).
"""

from __future__ import annotations

import copy
import math
import tomllib
from importlib import resources

COMPOSITIONS = ("gravel", "water", "mixed")
LATTICE_GAP = 1e-3
"""Relative clearance of lattice sites (jdem.packing.GAP) [-]."""
DOWNSTREAM = 0.30
"""Flume length downstream of the dam line [m] (seed: 0.6 m flume, dam at 0.3 m)."""


def _shipped(name: str) -> dict:
    text = resources.files("jdem.scenes").joinpath(f"{name}.toml").read_text()
    return tomllib.loads(text)


def seed_scene() -> dict:
    """The shipped seed scene (``sabo_dam_seed``) as a dict."""
    return _shipped("sabo_dam_seed")


def _blocks(seed: dict) -> tuple[dict, dict]:
    kinds = {b["kind"]: b for b in seed["particles"]}
    return kinds["gravel"], kinds["water"]


def _count(block: dict) -> int:
    return int(sum(block["counts"])) if "counts" in block else int(block["count"])


def split_counts(n: int, composition: str) -> tuple[int, int]:
    """(n_gravel, n_water) of an n-particle scene of ``composition``."""
    if composition not in COMPOSITIONS:
        raise ValueError(f"composition {composition!r}: expected one of {COMPOSITIONS}")
    if composition == "gravel":
        return n, 0
    if composition == "water":
        return 0, n
    gravel, water = _blocks(seed_scene())
    n_g, n_w = _count(gravel), _count(water)
    n_gravel = round(n * n_g / (n_g + n_w))
    return n_gravel, n - n_gravel


def seed_count(composition: str) -> int:
    """Particles of the seed scene's blocks in ``composition`` (gravel 120, water 450)."""
    gravel, water = _blocks(seed_scene())
    return {
        "gravel": _count(gravel),
        "water": _count(water),
        "mixed": _count(gravel) + _count(water),
    }[composition]


class _Lattice:
    """Site arithmetic of jdem.packing.lattice_fill (cubic) for one block."""

    def __init__(self, block: dict):
        d = max(block["diameters"]) if "diameters" in block else block["diameter"]
        spacing, jitter = block.get("spacing", 1.0), block.get("jitter", 0.0)
        self.pitch = d * (1.0 + LATTICE_GAP) * spacing
        self.margin = d / 2 + jitter * self.pitch
        self.lo = [float(v) for v in block["region"]["min"]]
        self.hi = [float(v) for v in block["region"]["max"]]

    def sites(self, extent: float) -> int:
        return max(0, math.floor((extent - 2 * self.margin) / self.pitch + 1e-9) + 1)

    def seed_sites(self, axis: int) -> int:
        return self.sites(self.hi[axis] - self.lo[axis])

    def extent(self, axis: int, sites: int) -> float:
        """Region extent along ``axis`` holding ``sites`` sites (the seed's at its count)."""
        return self.hi[axis] - self.lo[axis] + (sites - self.seed_sites(axis)) * self.pitch


def _thirds(n: int, parts: int) -> list[int]:
    return [n // parts + (1 if k < n % parts else 0) for k in range(parts)]


def scaled_scene(
    n: int,
    composition: str = "mixed",
    precision: str = "float32",
    duration: float | None = None,
    output_stride: int | None = None,
    neighbor: dict | None = None,
    water: dict | None = None,
    slope_deg: float | None = None,
) -> dict:
    """Scene dict of the seed geometry scaled to ``n`` particles.

    Args:
      n: total particle count (at least one per gravel size when there is gravel).
      composition: "gravel", "water" or "mixed" (the seed's 120:450).
      precision: "float32" or "float64".
      duration: simulated time [s], default the seed's.
      output_stride: steps per frame (replaces output_interval), or None.
      neighbor: the scene's [neighbor] table (skin, capacity_multiplier, cell_list).
      water: overrides of the [water] coefficients (eta_w, eta_g, s_E, rho_w).
      slope_deg: bed slope [deg]; default 15 for "gravel" (sabo_dam_gravel.toml: the
        tilt drives the gravel against the dam), the seed's (0) otherwise.
    Returns:
      A dict for :func:`jdem.load_scene`.
    """
    n_gravel, n_water = split_counts(n, composition)
    seed = seed_scene()
    gravel, wblock = _blocks(seed)
    sizes = len(gravel["diameters"])
    if n_gravel and n_gravel < sizes:
        raise ValueError(f"n = {n}: the {composition!r} scene needs at least {sizes} gravel")
    dom, (pil,) = seed["domain"], seed["pillars"]
    pitch_p = pil["diameter"] + pil["gap"]
    seed_pillars = int(pil["count"])
    side = (dom["width"] - seed_pillars * pitch_p + pil["gap"]) / 2  # wall to outer pipe
    scale = math.sqrt(n / seed_count(composition))
    pillars = max(seed_pillars, round(seed_pillars * scale))
    width = (
        dom["width"] + (pillars - seed_pillars) * pitch_p
        if pillars > seed_pillars
        else dom["width"]
    )

    lat_g, lat_w = _Lattice(gravel), _Lattice(wblock)
    # Seed distances along x: dam line -> gravel block end, gravel -> water block, upstream.
    dam0 = float(pil["x"])
    gap_dam = dam0 - lat_g.hi[0]
    gap_blocks = lat_g.lo[0] - lat_w.hi[0]
    upstream = lat_w.lo[0]

    def columns(lat, count):
        across = lat.sites(width)
        layers = lat.seed_sites(2)
        return math.ceil(count / (across * layers))

    len_g = lat_g.extent(0, columns(lat_g, n_gravel)) if n_gravel else 0.0
    len_w = lat_w.extent(0, columns(lat_w, n_water)) if n_water else 0.0
    if n_water and n_gravel:
        need = upstream + len_w + gap_blocks + len_g + gap_dam
    elif n_gravel:
        need = (lat_g.lo[0]) + len_g + gap_dam
    else:  # water alone: where the seed has it, relative to the dam
        need = upstream + len_w + (dam0 - lat_w.hi[0])
    dam_x = dam0 if need <= dam0 + 1e-9 else need
    downstream = max(DOWNSTREAM, dom["length"] - dam0)
    length = (
        dom["length"]
        if dam_x == dam0 and downstream == dom["length"] - dam0
        else dam_x + downstream
    )

    blocks = []
    x_hi = dam_x - gap_dam
    if n_gravel:
        block = copy.deepcopy(gravel)
        block["counts"] = _thirds(n_gravel, sizes)
        block["region"] = {
            "min": [x_hi - len_g, 0.0, lat_g.lo[2]],
            "max": [x_hi, width, lat_g.hi[2]],
        }
        blocks.append(block)
        x_hi = x_hi - len_g - gap_blocks
    else:
        x_hi = dam_x - (dam0 - lat_w.hi[0])
    if n_water:
        block = copy.deepcopy(wblock)
        block["count"] = n_water
        block["region"] = {
            "min": [x_hi - len_w, 0.0, lat_w.lo[2]],
            "max": [x_hi, width, lat_w.hi[2]],
        }
        blocks.append(block)

    dropped = ("particles", "pillars", "domain", "observe")
    scene = {k: v for k, v in seed.items() if k not in dropped}
    scene.update(
        title=f"Scaled sabo dam, {composition}, N = {n} ({pillars} pillars)",
        description=f"jdem.scaling.scaled_scene({n}, {composition!r}); side gap {side:.4g} m",
        precision=precision,
        domain={**dom, "length": length, "width": width},
        pillars=[{**pil, "x": dam_x, "count": pillars}],
        particles=blocks,
    )
    if slope_deg is None:
        slope_deg = (
            _shipped("sabo_dam_gravel").get("slope_deg", 0.0)
            if composition == "gravel"
            else seed.get("slope_deg", 0.0)
        )
    scene["slope_deg"] = float(slope_deg)
    if duration is not None:
        scene["duration"] = float(duration)
    if not n_gravel:
        scene["contact"] = {
            k: v for k, v in scene.get("contact", {}).items() if not isinstance(v, dict)
        }
    if n_water:
        scene["water"] = {**seed["water"], **(water or {})}
    else:
        scene.pop("water", None)
    if output_stride is not None:
        scene["output_stride"] = int(output_stride)
        scene.pop("output_interval", None)
    if neighbor:
        scene["neighbor"] = {**scene.get("neighbor", {}), **neighbor}
    return scene
