"""The neighbour list as the step sees it: jax-md's list over a cell box whose origin it
carries, so positions anywhere in the runner's domain map into the box (the domain is the
runner's to choose and grow; the Model and State know nothing of it)."""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import jax

if TYPE_CHECKING:  # jax-md takes seconds to import: only the runner's list building loads it
    from jax_md import partition

Array = jax.Array


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class Neighbours:
    """jax-md's NeighborList (ordered pairs i < j) on positions shifted by `origin`."""

    list: partition.NeighborList
    origin: Array  # (3,) the cell box's lower corner in world coordinates

    @property
    def idx(self) -> Array:
        """(2, P) pair slots; padding slots hold the particle count."""
        return self.list.idx

    @property
    def did_buffer_overflow(self) -> Array:
        return self.list.did_buffer_overflow

    @property
    def reference_position(self) -> Array:
        """Positions (box frame) of the last rebuild: it rebuilds when one moves half the skin."""
        return self.list.reference_position

    def update(self, x: Array) -> "Neighbours":
        """The list at world positions x (rebuilt only where jax-md's skin test asks)."""
        return replace(self, list=self.list.update(x - self.origin))


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class Slots:
    """The neighbour list as an evaluation reads it, its pair slots only: jax-md's list carries
    its update function, unequal between Simulations, so a program taking the whole list would
    be compiled again for every Simulation of the same scene."""

    idx: Array  # (2, P) pair slots; padding slots hold the particle count
