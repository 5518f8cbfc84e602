"""The one currency of contact geometry: `Geometry` rows made by a geometry kernel, and the
`ContactRows` the step returns (geometry, the two bodies, the forces of the law and each law
part's stored energy).

A kernel fills a fixed number of rows (its compacted buffer, or one per neighbour slot); `live`
marks the rows that are contacts and every other row is zero, so sums over rows need no mask.
Pair rows: normal from body i to body j. Wall rows: i is the particle, j the wall, normal from
the particle into the wall.
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace

import jax
import jax.numpy as jnp

Array = jax.Array


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class Geometry:
    """Contact geometry of R rows, as a kernel returns it (world frame, SI units)."""

    src: Array  # (R,) int32: the source entry of each row (neighbour slot, or wall entry p W + w)
    live: Array  # (R,) bool: the row is a contact
    volume: Array  # (R,) overlap volume V
    area: Array  # (R,) contact area |S|
    normal: Array  # (R, 3) unit normal
    point: Array  # (R, 3) where the force acts
    twist: Array  # (R, 3) potential nets: the moment's part off the line of action, per unit kn V

    def masked(self) -> "Geometry":
        """Fields zeroed on rows that are not contacts (padding rows may hold NaN)."""
        def zero(a):
            return jnp.where(self.live.reshape(self.live.shape + (1,) * (a.ndim - 1)), a, 0.0)
        return replace(self, volume=zero(self.volume), area=zero(self.area),
                       normal=zero(self.normal), point=zero(self.point), twist=zero(self.twist))

    def where(self, rows: Array, other: "Geometry") -> "Geometry":
        """`other`'s fields on `rows`, these elsewhere (the fallback's substitution)."""
        pick = lambda a, b: jnp.where(rows.reshape(rows.shape + (1,) * (a.ndim - 1)), b, a)  # noqa: E731
        return Geometry(**{f.name: pick(getattr(self, f.name), getattr(other, f.name))
                           for f in fields(self)})

    @property
    def rows(self) -> int:
        return self.src.shape[0]


def geometry(src: Array, live: Array, volume: Array, area: Array, normal: Array, point: Array,
             twist: Array | None = None) -> Geometry:
    """A Geometry, with a zero twist unless given."""
    return Geometry(src=src.astype(jnp.int32), live=live, volume=volume, area=area, normal=normal,
                    point=point, twist=jnp.zeros_like(point) if twist is None else twist)


def concat(parts: list[Geometry]) -> Geometry:
    """The rows of several kernels, one after another."""
    if len(parts) == 1:
        return parts[0]
    return jax.tree.map(lambda *a: jnp.concatenate(a), *parts)


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class ContactRows:
    """The contacts of one evaluation: geometry, bodies, forces, and each law part's energy."""

    i: Array  # (R,) first body: particle
    j: Array  # (R,) second body: particle (pairs) or wall index (walls)
    geo: Geometry
    fn: Array  # (R,) normal force magnitude
    ft: Array  # (R, 3) tangential force on j (pairs) / on the particle (walls)
    energy: dict  # law part name -> (R,) stored elastic energy

    @property
    def live(self) -> Array:
        return self.geo.live
