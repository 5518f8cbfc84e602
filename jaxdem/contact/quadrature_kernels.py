"""The `quadrature` and `quadrature_fast` backends: ray quadrature of the overlap
(`jaxdem.contact.quadrature`) as pair kernels, registered by name with a `for_pair`
constructor (the table's extension point), so `Simulation(backend="quadrature")` selects them;
walls are mesh clipping, as for every custom backend."""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp

from ..quaternions import quat_to_matrix
from . import neural, quadrature
from .buffer import compact
from .kernels import PairBatch, buffer_name, contact_point, kernel
from .rows import Geometry, geometry

Array = jax.Array


@kernel("quadrature")
@dataclass(frozen=True)
class QuadraturePair:
    """Ray quadrature of the overlap on the shapes' direction tables (`jaxdem.contact.
    quadrature`): the coarse pass on the compacted candidates, the fine pass with its
    derivatives on the compacted pairs it finds near contact; rows with the twist couple.
    `Simulation(backend="quadrature")`; walls by mesh clipping. kind: (shape A, shape B,
    d_B / d_A)."""

    kind: tuple
    rays: quadrature.Rays = quadrature.Rays()
    buffers: tuple[str, ...] = ("candidates", "contacts")
    differentiable: bool = True
    label: str = ""
    twists: bool = True  # its rows carry a twist couple

    @classmethod
    def for_pair(cls, species_a, species_b, label: str) -> "QuadraturePair":
        (shape_a, d_a), (shape_b, d_b) = species_a, species_b
        if shape_a is None or shape_b is None:
            raise ValueError("backend='quadrature' integrates mesh overlaps: give every species "
                             "a mesh (Scene.add_particles), or use backend='auto' for spheres")
        return cls((shape_a, shape_b, float(d_b) / float(d_a)), label=label)

    def tables(self) -> tuple[Array, Array]:
        """rho tables of A and of B at its size in A's unit frame (constants of the program)."""
        a, b, scale = self.kind
        n = self.rays.table
        return (jnp.asarray(quadrature.rho_table(a, n)),
                jnp.asarray(quadrature.rho_table(b, n, scale)))

    def rows(self, params, b: PairBatch, caps) -> tuple[Geometry, dict]:
        cands, near = buffer_name("candidates", self.label), buffer_name("contacts", self.label)
        ta, tb = self.tables()
        at_c, live_c, pose = neural.candidate_poses(b.x_a, b.q_a, b.x_b, b.q_b, b.d_a, b.mask,
                                                    caps[cands], ta.dtype)
        rot = quat_to_matrix(pose[:, 3:7] / jnp.linalg.norm(pose[:, 3:7], axis=-1, keepdims=True))
        centre, half, close = quadrature.chunked(
            lambda p, r: quadrature.lens(p, r, ta, tb, self.rays), pose[:, :3], rot)
        _, at_k, live_k = compact(live_c & close, caps[near])
        f = quadrature.chunked(lambda p, c, h: quadrature.fields(p, c, h, ta, tb, self.rays),
                               pose[at_k], centre[at_k], half[at_k])
        src = at_c[at_k]
        rot_a = quat_to_matrix(b.q_a[src])
        d = b.d_a[src]
        g = {k: v.astype(b.x_a.dtype) for k, v in
             neural.world_fields(f, b.x_a[src], rot_a, d).items()}
        twist = jnp.einsum("...ij,...j->...i", rot_a, f["twist"].astype(b.x_a.dtype)) * (
            d ** 3)[:, None]
        point = contact_point(g["point"], g["normal"], b.x_a[src], b.x_b[src], d, b.d_b[src])
        out = geometry(src, live_k & (f["volume"] > 0), g["volume"], g["area"], g["normal"],
                       point, twist)
        return out, {f"need_{cands}": jnp.sum(b.mask), f"need_{near}": jnp.sum(live_c & close)}


@kernel("quadrature_fast")
@dataclass(frozen=True)
class QuadratureFastPair(QuadraturePair):
    """`QuadraturePair` on a 12 x 12 fine grid with one Newton step: faster, and about 4 %
    force error on dense states instead of 2.5 % (`Simulation(backend="quadrature_fast")`)."""

    rays: quadrature.Rays = quadrature.Rays(fine=12, newton=1)
