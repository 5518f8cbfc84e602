"""Norms whose gradients stay finite at zero vectors.

`jnp.linalg.norm` has a NaN gradient at 0, and `jnp.where` does not stop it: the untaken branch's
NaN times a zero cotangent is still NaN. Padding rows, tangential springs that have not yet
formed and the slots of absent pairs are zero vectors, so every norm on the differentiable path
(`jax.grad` through a run, docs/PHYSICS.md §5) goes through these.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

Array = jax.Array


def safe_norm(v: Array, keepdims: bool = False) -> Array:
    """|v| over the last axis; 0 with a zero gradient at v = 0."""
    s = jnp.sum(v * v, axis=-1, keepdims=keepdims)
    pos = s > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, s, 1.0)), 0.0)


def safe_unit(v: Array) -> Array:
    """v / |v| over the last axis; 0 at v = 0."""
    n = safe_norm(v, keepdims=True)
    return jnp.where(n > 0, v / jnp.where(n > 0, n, 1.0), 0.0)
