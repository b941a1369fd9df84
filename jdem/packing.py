"""Initial particle placement: lattices and random non-overlapping fills (NumPy, host side)."""

from __future__ import annotations

import numpy as np

GAP = 1e-3
"""Relative clearance between lattice neighbours, so a lattice start has no overlap [-]."""

FCC_BASIS = np.array([[0, 0, 0], [0.5, 0.5, 0], [0.5, 0, 0.5], [0, 0.5, 0.5]])


MAX_LAYER_SITES = 10**8
"""Most lattice sites per layer of a region (more means a region far too large to fill)."""


class PackingError(ValueError):
    """The region cannot hold the requested particles."""


def _layers_cap(lo, hi, pitch, kind, n) -> np.ndarray:
    """``hi`` lowered to the layers that ``n`` sites need (+1): the sites fill the bottom
    layers first, so the first ``n`` are the same, and a tall region allocates no more."""
    step = pitch if kind == "cubic" else pitch * np.sqrt(2.0)
    across = np.floor(np.maximum(hi[:2] - lo[:2], 0) / step + 1e-9) + 1
    per_layer = float(np.prod(across))  # a lower bound of the sites per layer of height step
    if per_layer > MAX_LAYER_SITES:
        raise PackingError(
            f"holds {per_layer:.3g} lattice sites of pitch {pitch:.4g} m per layer: far more "
            f"than {n} particles need; shrink the region"
        )
    layers = np.ceil(n / per_layer) + 1
    return np.array([hi[0], hi[1], min(hi[2], lo[2] + layers * step)])


def lattice_sites(lo, hi, pitch, kind="cubic"):
    """Sites of a simple-cubic or face-centred-cubic lattice inside [lo, hi] [m].

    ``pitch`` is the nearest-neighbour distance. Sites fill the bottom layer first
    (x fastest, then y, then z).
    """
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    if kind == "cubic":
        counts = np.floor((hi - lo) / pitch + 1e-9).astype(int) + 1
        grids = [lo[k] + pitch * np.arange(max(counts[k], 0)) for k in range(3)]
        z, y, x = np.meshgrid(grids[2], grids[1], grids[0], indexing="ij")
        sites = np.stack([x.ravel(), y.ravel(), z.ravel()], 1)
    else:
        cell = pitch * np.sqrt(2.0)
        counts = np.floor((hi - lo) / cell + 1e-9).astype(int) + 1
        k, j, i = np.meshgrid(*(np.arange(c) for c in counts[::-1]), indexing="ij")
        corners = np.stack([i.ravel(), j.ravel(), k.ravel()], 1)
        sites = (corners[:, None, :] + FCC_BASIS[None]).reshape(-1, 3) * cell + lo
        order = np.lexsort((sites[:, 0], sites[:, 1], np.round(sites[:, 2] / pitch, 6)))
        sites = sites[order]
    inside = np.all((sites >= lo - 1e-12) & (sites <= hi + 1e-12), axis=1)
    return sites[inside]


def lattice_fill(radii, lo, hi, kind="cubic", spacing=1.0, jitter=0.0, rng=None):
    """Centres for ``radii`` on a lattice of pitch spacing * (1 + GAP) * max diameter.

    ``jitter`` displaces each site uniformly by up to jitter * pitch per axis (breaks
    the metastable symmetry of a perfect stack); it must leave the sites apart:
    spacing * (1 - 2 jitter) >= 1. Raises PackingError if the region has too few sites.
    """
    r_max = float(np.max(radii))
    pitch = 2.0 * r_max * (1.0 + GAP) * spacing
    margin = r_max + jitter * pitch
    lo, hi = np.asarray(lo, float) + margin, np.asarray(hi, float) - margin
    sites = lattice_sites(lo, _layers_cap(lo, hi, pitch, kind, len(radii)), pitch, kind)
    if len(sites) < len(radii):
        raise PackingError(
            f"holds {len(sites)} lattice sites of pitch {pitch:.4g} m, "
            f"{len(radii)} particles requested"
        )
    sites = sites[: len(radii)]
    if jitter:
        sites = sites + rng.uniform(-jitter * pitch, jitter * pitch, sites.shape)
    return sites


def random_fill(radii, lo, hi, rng, attempts=2000):
    """Random sequential addition, largest first, without overlap (O(N^2); for N <~ 10^4)."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    order = np.argsort(-np.asarray(radii))
    centres = np.zeros((len(radii), 3))
    placed_x, placed_r = np.zeros((0, 3)), np.zeros(0)
    for count, i in enumerate(order):
        r = radii[i]
        if np.any(hi - lo < 2 * r):
            raise PackingError(f"is smaller than a particle of diameter {2 * r:.4g} m")
        for _ in range(attempts // 50 + 1):
            trial = rng.uniform(lo + r, hi - r, size=(50, 3))
            dist = np.linalg.norm(trial[:, None] - placed_x[None], axis=-1)
            free = np.all(dist >= (r + placed_r)[None] * (1.0 + GAP), axis=1)
            if free.any():
                centres[i] = trial[np.argmax(free)]
                break
        else:
            raise PackingError(
                f"could place only {count} of {len(radii)} particles at random "
                f"({attempts} attempts for the next)"
            )
        placed_x = np.vstack([placed_x, centres[i]])
        placed_r = np.append(placed_r, r)
    return centres


def first_overlap(position, radius, tolerance):
    """First pair (i, j, overlap) whose overlap exceeds ``tolerance`` x the smallest radius.

    Row-major order (smallest i, then smallest j); None when there is none. A k-d tree keeps it
    O(N log N): a 50,000-particle scene is checked in about a second.
    """
    from scipy.spatial import cKDTree

    position, radius = np.asarray(position, float), np.asarray(radius, float)
    if len(radius) < 2:
        return None
    limit = tolerance * float(np.min(radius))
    pairs = cKDTree(position).query_pairs(2.0 * float(np.max(radius)), output_type="ndarray")
    if not len(pairs):
        return None
    i, j = pairs[:, 0], pairs[:, 1]
    q = radius[i] + radius[j] - np.linalg.norm(position[i] - position[j], axis=1)
    bad = q > limit
    if not bad.any():
        return None
    rows = np.concatenate([i[bad], j[bad]])
    cols = np.concatenate([j[bad], i[bad]])
    first = np.lexsort((cols, rows))[0]
    return int(rows[first]), int(cols[first]), float(np.concatenate([q[bad], q[bad]])[first])
