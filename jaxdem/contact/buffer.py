"""Fixed-capacity compaction: run an expensive stage only on the entries a mask selects.

Shapes inside jit are static, so a stage that should see only k of P entries gets a buffer of
`capacity` rows: the indices of the selected entries (clamped into range for gathering) and a
live flag per row. The caller counts the selected entries; the runner grows the capacity and
reruns the chunk when the count exceeds it.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

Array = jax.Array


def compact(mask: Array, capacity: int) -> tuple[Array, Array, Array]:
    """(slot indices (capacity,), padding = len(mask); the same clamped for gathering; live
    flags) of the True entries of a flat mask, in order."""
    (slot,) = jnp.nonzero(mask, size=capacity, fill_value=mask.shape[0])
    live = slot < mask.shape[0]
    return slot, jnp.minimum(slot, mask.shape[0] - 1), live
