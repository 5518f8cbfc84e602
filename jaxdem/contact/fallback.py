"""The fallback wrappers: a kernel whose rows beyond its range (`deep`: inner spheres overlapping,
beyond the nets' training range) or unsure go to a secondary kernel, exact geometry (the
scene's `fallback="exact"`, `jaxdem.contact.table`). Pairs go to manifold3d through a host call
on a buffer of their own that starts empty; walls to the mesh clipping, in pure JAX."""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import jax
import jax.numpy as jnp

from .buffer import compact
from .kernels import PairBatch, WallBatch, buffer_name, kernel
from .rows import Geometry


@kernel("fallback")
@dataclass(frozen=True)
class FallbackPair:
    """A kernel whose rows beyond its range (`deep`) or unsure go to another kernel (exact):
    those rows are compacted into its `fallback` buffer and the secondary runs on them, in steps
    that have such rows only. The buffer starts empty, and a program with an empty one holds
    no host call (so JAX's persistent cache keeps it); the first step with such a row overflows
    it and is run again with the secondary."""

    primary: Any
    secondary: Any
    buffers: tuple[str, ...] = ()
    differentiable: bool = False

    @property
    def label(self) -> str:
        return self.primary.label

    @property
    def twists(self) -> bool:
        return getattr(self.primary, "twists", False)

    @property
    def limits(self) -> dict[str, int]:
        """First size of the fallback buffer: none (a set-up that needs it grows it)."""
        return {"fallback": 0}

    def __post_init__(self):
        object.__setattr__(self, "buffers", self.primary.buffers + ("fallback",))

    def rows(self, params, b: PairBatch, caps) -> tuple[Geometry, dict]:
        g, stats = self.primary.rows(params, b, caps)
        unsure = stats.pop("_unsure_rows")
        rows = g.live & (b.deep[g.src] | unsure)
        name = buffer_name("fallback", self.label)
        stats[f"need_{name}"] = jnp.sum(rows)
        if caps[name] == 0:
            return g, stats
        slot, at, live = compact(rows, caps[name])
        src = g.src[at]
        sub = PairBatch(mask=live, kind=b.kind[src], x_a=b.x_a[src], q_a=b.q_a[src],
                        x_b=b.x_b[src], q_b=b.q_b[src], d_a=b.d_a[src], d_b=b.d_b[src],
                        deep=b.deep[src])
        exact_rows = lambda: self.secondary.rows(None, sub, caps)[0]  # noqa: E731
        alt = jax.lax.cond(jnp.any(live), exact_rows, lambda: jax.tree.map(
            lambda s: jnp.zeros(s.shape, s.dtype), jax.eval_shape(exact_rows)))
        def scatter(a):  # the buffer's rows back onto the primary's (padding slots dropped)
            return jnp.zeros((g.rows,) + a.shape[1:], a.dtype).at[slot].set(a, mode="drop")
        done = scatter(live)
        full = Geometry(src=g.src, live=scatter(alt.live & live), volume=scatter(alt.volume),
                        area=scatter(alt.area), normal=scatter(alt.normal),
                        point=scatter(alt.point), twist=jnp.zeros_like(g.twist))
        return g.where(done, full), stats


@kernel("fallback_wall")
@dataclass(frozen=True)
class FallbackWall:
    """Wall rows beyond the primary's range or unsure go to the secondary (mesh clipping)."""

    primary: Any
    secondary: Any
    buffers: tuple[str, ...] = ("walls", "patches")
    compacted: bool = True
    differentiable: bool = True

    @property
    def label(self) -> str:
        return self.primary.label

    @property
    def limits(self) -> dict[str, int]:
        return self.secondary.limits

    def rows(self, params, b: WallBatch, caps) -> tuple[Geometry, dict]:
        g, stats = self.primary.rows(params, b, caps)
        rows = b.mask & (b.deep | stats.pop("_unsure_rows"))
        sub = replace(b, mask=rows)

        def exact_rows():
            geo, st = self.secondary.rows(None, sub, caps)
            return geo, {k: v for k, v in st.items() if not k.startswith("_")}
        empty = jax.eval_shape(exact_rows)
        alt, st = jax.lax.cond(jnp.any(rows), exact_rows, lambda: jax.tree.map(
            lambda s: jnp.zeros(s.shape, s.dtype), empty))
        return g.where(rows, alt), {**stats, **st}
