"""Analytic contact geometry of spheres (the `sphere` backend, docs/PHYSICS.md §5): the lens of two
overlapping spheres and the cap a plane cuts off a sphere, in pure JAX.

Fields match the exact and neural backends: volume V, contact area A = |S| (the area of the
intersection disc, so dV/dd = -A exactly), unit normal from the first body to the second, and
the contact point (centre of the disc, which lies on the line of action S x G / |S|^2 by symmetry).
Non-overlapping inputs give zeros; the formulas are written so that gradients stay finite there.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ..numerics import safe_norm

Array = jax.Array


def lens(r1: Array, r2: Array, d: Array) -> tuple[Array, Array, Array]:
    """(volume, disc area, distance of the disc from centre 1) for spheres at centre distance d.
    Only for partial overlap, |r1 - r2| < d < r1 + r2; zero volume and area outside it."""
    on = (d < r1 + r2) & (d > jnp.abs(r1 - r2))
    ds = jnp.where(on, d, 0.5 * (r1 + r2 + jnp.abs(r1 - r2)))  # a safe d where off
    depth = jnp.maximum(r1 + r2 - ds, 0.0)
    vol = jnp.pi * depth ** 2 * (ds ** 2 + 2 * ds * (r1 + r2) - 3 * (r1 - r2) ** 2) / (12 * ds)
    x = (ds ** 2 - r2 ** 2 + r1 ** 2) / (2 * ds)
    area = jnp.pi * jnp.maximum(r1 ** 2 - x ** 2, 0.0)
    return jnp.where(on, vol, 0.0), jnp.where(on, area, 0.0), jnp.where(on, x, 0.0)


def cap(r: Array, dist: Array) -> tuple[Array, Array]:
    """(volume, disc area) of the cap a plane at distance `dist` from the centre cuts off a
    sphere of radius r (-r <= dist < r); zero when the plane misses, the whole sphere (and no
    area) once it has passed through: never a negative area, which would pull it further in."""
    depth = jnp.clip(r - dist, 0.0, 2.0 * r)
    return (jnp.pi * depth ** 2 * (3 * r - depth) / 3.0, jnp.pi * depth * (2 * r - depth))


def sphere_pair(x1: Array, x2: Array, r1: Array, r2: Array) -> dict[str, Array]:
    """Contact fields of spheres at x1, x2 (world frame), normal from 1 to 2."""
    dx = x2 - x1
    d = safe_norm(dx)
    n = dx / jnp.maximum(d, 1e-300)[..., None]
    vol, area, x = lens(r1, r2, d)
    return {"flag": vol > 0, "volume": vol, "area": area, "normal": n, "point": x1 + x[..., None] * n}


def sphere_plane(x: Array, r: Array, point: Array, normal: Array) -> dict[str, Array]:
    """Contact of a sphere with the half-space behind a wall: the wall's unit `normal` points
    into the domain, `point` lies on it. Normal from the sphere to the wall (= -normal)."""
    dist = jnp.sum((x - point) * normal, axis=-1)
    vol, area = cap(r, dist)
    shape = jnp.broadcast_shapes(x.shape, normal.shape)
    return {"flag": vol > 0, "volume": vol, "area": area, "normal": jnp.broadcast_to(-normal, shape),
            "point": x - dist[..., None] * normal}
