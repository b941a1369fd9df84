"""Fixed walls: planes and capsule-capped cylinders (dam pillars).

Each function maps particle centres (n, 3) [m] to per-(particle, wall) gaps and
unit normals pointing from the wall surface towards the particle centre.
"""

from __future__ import annotations

import jax.numpy as jnp

from jdem.system import Pillar, Plane


def safe_norm(v, axis=-1, keepdims=False):
    """Euclidean norm with a finite gradient at v = 0 (double-where pattern)."""
    sq = jnp.sum(v * v, axis=axis, keepdims=keepdims)
    positive = sq > 0
    return jnp.where(positive, jnp.sqrt(jnp.where(positive, sq, 1.0)), 0.0)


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
    distance = jnp.einsum("npk,pk->np", position[:, None, :] - points[None], normals)
    normal = jnp.broadcast_to(normals[None], (position.shape[0],) + normals.shape)
    return distance, normal


def pillar_distance(position, pillars: tuple[Pillar, ...]):
    """Distance of centres to each pillar surface and the outward surface normals.

    A pillar is the set of points within ``radius`` of its axis segment, so the
    top is a hemispherical cap.

    Args:
      position: (n, 3) centres [m].
    Returns:
      distance (n, K) from the pillar surface [m] (negative inside), normal (n, K, 3).
    """
    dtype = position.dtype
    axis_xy = jnp.asarray([[p.x, p.y] for p in pillars], dtype)
    z0 = jnp.asarray([p.z0 for p in pillars], dtype)
    z1 = jnp.asarray([p.z1 for p in pillars], dtype)
    radius = jnp.asarray([p.radius for p in pillars], dtype)
    z = jnp.clip(position[:, None, 2], z0[None], z1[None])
    closest = jnp.concatenate(
        [jnp.broadcast_to(axis_xy[None], (position.shape[0],) + axis_xy.shape), z[..., None]], -1
    )
    delta = position[:, None, :] - closest
    centre_distance = safe_norm(delta)
    positive = centre_distance > 0
    normal = delta / jnp.where(positive, centre_distance, 1.0)[..., None]
    return centre_distance - radius[None], normal
