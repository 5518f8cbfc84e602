"""Fixed-capacity compaction: run an expensive stage only on the entries a mask selects.

Shapes inside jit are static, so a stage that should see only k of P entries gets a buffer of
`capacity` slots: the indices of the selected entries (padding points past the end), the stage
runs on the gathered buffer, and its outputs are scattered back with padding dropped. The number
selected is returned too; the runner grows the capacity and reruns when it exceeds it.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

Array = jax.Array


def compact(mask: Array, capacity: int) -> tuple[Array, Array, Array]:
    """(slot indices (capacity,), in-range gather indices, live flags) of the True entries of a
    flat mask; returns also the count through `jnp.sum(mask)` by the caller."""
    (slot,) = jnp.nonzero(mask, size=capacity, fill_value=mask.shape[0])
    live = slot < mask.shape[0]
    return slot, jnp.minimum(slot, mask.shape[0] - 1), live


def scatter(values: dict[str, Array], slot: Array, live: Array, size: int, dtype) -> dict[str, Array]:
    """Buffer outputs back to `size` entries (zero elsewhere); a bool 'flag' is and-ed with live."""
    out = {}
    for k, v in values.items():
        if v.dtype == bool:
            out[k] = jnp.zeros((size,), bool).at[slot].set(v & live, mode="drop")
        else:
            keep = live.reshape(live.shape + (1,) * (v.ndim - 1))
            out[k] = jnp.zeros((size,) + v.shape[1:], dtype).at[slot].set(
                jnp.where(keep, v, 0.0).astype(dtype), mode="drop")
    return out
