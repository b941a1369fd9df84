"""Fixed walls: planes and capsule-capped cylinders (dam pillars).

Each function maps particle centres (n, 3) [m] to per-(particle, wall) gaps and
unit normals pointing from the wall surface towards the particle centre.
"""

from __future__ import annotations

import dataclasses
import functools

import jax.numpy as jnp
import numpy as np

from jdem.system import Pillar, Plane


def safe_norm(v, axis=-1, keepdims=False):
    """Euclidean norm with a finite gradient at v = 0 (double-where pattern)."""
    sq = jnp.sum(v * v, axis=axis, keepdims=keepdims)
    positive = sq > 0
    return jnp.where(positive, jnp.sqrt(jnp.where(positive, sq, 1.0)), 0.0)


def cross(a, b):
    """Cross product over the last axis, component by component.

    Same values as ``jnp.cross``, which moves the axis and restacks it: on XLA:CPU that
    costs a transpose of every (rows, slots, 3) operand (measured: 0.45 ms of a 2.5 ms step).
    """
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return jnp.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


def plane_arrays(planes: tuple[Plane, ...], dtype):
    """Points (P, 3) and inward unit normals (P, 3) of the planes [m, -]."""
    points = jnp.asarray([p.point for p in planes], dtype).reshape(-1, 3)
    normals = jnp.asarray([p.normal for p in planes], dtype).reshape(-1, 3)
    return points, normals


def plane_distance(position, planes: tuple[Plane, ...]):
    """Signed distance of centres to each plane and the plane normals.

    Args:
      position: (n, 3) centres [m].
    Returns:
      distance (n, P) [m], normal (n, P, 3) pointing into the domain.
    """
    points, normals = plane_arrays(planes, position.dtype)
    # component by component: an einsum is a dot on XLA:CPU, with a transpose of its operand
    offset = jnp.sum(points * normals, -1)
    distance = sum(position[:, k, None] * normals[None, :, k] for k in range(3)) - offset
    normal = jnp.broadcast_to(normals[None], (position.shape[0],) + normals.shape)
    return distance, normal


@dataclasses.dataclass(frozen=True, eq=False)
class PillarGrid:
    """Candidate pillars per plan-view cell (built once per scene, on the host).

    A particle in cell c can touch only the pillars in ``table[c]`` (pad = number of
    pillars): those whose axis is within radius + ``reach`` of the cell. This replaces the
    dense N x K particle-pillar test by N x M with M (2 for a dam line) independent of the
    number of pillars K. Column m of the table only ever holds pillars of colour m (pillars
    that share a cell have different colours), so a pillar keeps its slot while a particle
    crosses cells and per-slot contact history needs no remapping: a pillar leaves the slot
    only when the particle is out of its reach, where its history is zero.
    """

    pillars: tuple[Pillar, ...]
    origin: tuple[float, float]
    cell: float
    shape: tuple[int, int]
    table: np.ndarray

    @property
    def width(self) -> int:
        return self.table.shape[1]


MAX_GRID_CELLS = 1 << 22


@functools.lru_cache(maxsize=64)
def pillar_grid(pillars: tuple[Pillar, ...], lo, hi, reach: float) -> PillarGrid:
    """The candidate table of ``pillars`` over the plan box [lo, hi] for particles of radius
    up to ``reach`` [m]. Cell edge: half the smallest pillar radius + reach."""
    xy = np.asarray([[p.x, p.y] for p in pillars], float).reshape(-1, 2)
    radius = np.asarray([p.radius for p in pillars], float)
    lo, hi = np.asarray(lo[:2], float), np.asarray(hi[:2], float)
    cell = 0.5 * float(np.min(radius + reach))
    while np.prod(np.ceil((hi - lo) / cell)) > MAX_GRID_CELLS:
        cell *= 2.0
    shape = tuple(int(s) for s in np.maximum(np.ceil((hi - lo) / cell), 1))
    ix, iy = np.meshgrid(np.arange(shape[0]), np.arange(shape[1]), indexing="ij")
    cell_lo = lo + cell * np.stack([ix.ravel(), iy.ravel()], 1)
    # distance from each pillar axis to each cell rectangle, (cells, K)
    nearest = np.clip(xy[None], cell_lo[:, None], cell_lo[:, None] + cell)
    gap = np.linalg.norm(xy[None] - nearest, axis=-1)
    near = gap <= (radius + reach) * (1.0 + 1e-6)
    colour = _colour(near)
    table = np.full((near.shape[0], int(colour.max(initial=0)) + 1), len(pillars), np.int32)
    cells, ks = np.nonzero(near)
    table[cells, colour[ks]] = ks
    return PillarGrid(pillars, tuple(lo), cell, shape, table)


def _colour(near):
    """Greedy colouring of pillars so that pillars sharing a cell (row of ``near``) differ."""
    shared = (near.T.astype(np.int64) @ near.astype(np.int64)) > 0
    colour = np.full(near.shape[1], -1, np.int64)
    for k in range(near.shape[1]):
        used = set(colour[shared[k]].tolist())
        colour[k] = next(c for c in range(near.shape[1] + 1) if c not in used)
    return colour


def pillar_candidates(position, grid: PillarGrid):
    """Candidate pillar indices (n, M) of each centre (pad = number of pillars)."""
    origin = jnp.asarray(grid.origin, position.dtype)
    cell = jnp.floor((position[:, :2] - origin) / grid.cell).astype(jnp.int32)
    cell = jnp.clip(cell, 0, jnp.asarray(grid.shape, jnp.int32) - 1)
    return jnp.asarray(grid.table)[cell[:, 0] * grid.shape[1] + cell[:, 1]]


def pillar_distance(position, grid: PillarGrid):
    """Distance of centres to their candidate pillars' surfaces, and the outward normals.

    A pillar is the set of points within ``radius`` of its axis segment, so the
    top is a hemispherical cap.

    Args:
      position: (n, 3) centres [m].
    Returns:
      candidates (n, M) pillar indices (pad = K), distance (n, M) from the pillar surface
      [m] (negative inside; 1 m for an empty slot), normal (n, M, 3).
    """
    dtype = position.dtype
    cand = pillar_candidates(position, grid)
    pillars = grid.pillars
    pad = [0.0]

    def column(values):
        return jnp.asarray(list(values) + pad, dtype)[cand]

    axis_xy = jnp.stack([column(p.x for p in pillars), column(p.y for p in pillars)], -1)
    z = jnp.clip(position[:, None, 2], column(p.z0 for p in pillars), column(p.z1 for p in pillars))
    closest = jnp.concatenate([axis_xy, z[..., None]], -1)
    delta = position[:, None, :] - closest
    centre_distance = safe_norm(delta)
    valid = (cand < len(pillars)) & (centre_distance > 0)
    normal = delta / jnp.where(valid, centre_distance, 1.0)[..., None]
    gap = jnp.where(valid, centre_distance - column(p.radius for p in pillars), 1.0)
    return cand, gap, normal


def _ratio(num, den):
    """num / den clamped to [0, 1], 0 where den = 0 (finite gradients: double where)."""
    ok = den > 0
    return jnp.where(ok, jnp.clip(num / jnp.where(ok, den, 1.0), 0.0, 1.0), 0.0)


def segment_distance(p1, q1, p2, q2):
    """Shortest distance between segments p1-q1 and p2-q2 (..., 3) [m], and the parameters
    s, t in [0, 1] of a closest pair of points p1 + s (q1 - p1), p2 + t (q2 - p2).

    Ericson's clamped solution (Real-Time Collision Detection, 5.1.9): the closest points of
    the infinite lines, s clamped, t from s and clamped, s again from the clamped t. Parallel
    segments (a e - b^2 below 1e-12 a e, where the lines' solution is not unique) start from
    s = 0; the distance is exact there too. Degenerate (point) segments are handled.
    """
    d1, d2, r = q1 - p1, q2 - p2, p1 - p2
    a, e = jnp.sum(d1 * d1, -1), jnp.sum(d2 * d2, -1)
    b, c, f = jnp.sum(d1 * d2, -1), jnp.sum(d1 * r, -1), jnp.sum(d2 * r, -1)
    den = a * e - b * b
    s = jnp.where(den > 1e-12 * a * e, _ratio(b * f - c * e, den), 0.0)
    t_free = jnp.where(e > 0, (b * s + f) / jnp.where(e > 0, e, 1.0), 0.0)
    t = jnp.clip(t_free, 0.0, 1.0)
    s = jnp.where(t_free < 0, _ratio(-c, a), jnp.where(t_free > 1, _ratio(b - c, a), s))
    gap = p1 + s[..., None] * d1 - p2 - t[..., None] * d2
    return safe_norm(gap), s, t


def capsule_gap(x, a, b, radius):
    """Distance of points x (..., 3) from the surfaces of capsules (axis segments a-b
    (..., 3), radius (...,) [m]), all broadcast together. Returns the gap (...) [m] (negative
    inside; 1 on the axis itself, where no normal exists), the outward normal (..., 3) at the
    nearest surface point and the nearest axis point (..., 3) [m]."""
    x, a, b = jnp.broadcast_arrays(x, a, b)
    d, _, t = segment_distance(x, x, a, b)
    axis_point = a + t[..., None] * (b - a)
    valid = d > 0
    normal = (x - axis_point) / jnp.where(valid, d, 1.0)[..., None]
    return jnp.where(valid, d - radius, 1.0), normal, axis_point


def capsule_distance(position, a, b, radius):
    """:func:`capsule_gap` of centres (n, 3) against every capsule (k): gap (n, k) [m],
    normal and nearest axis point (n, k, 3)."""
    return capsule_gap(position[:, None], a[None], b[None], radius[None])
