"""The `quadrature` and `quadrature_fast` backends: ray quadrature of the overlap
(`jaxdem.contact.quadrature`) as pair kernels, registered by name with a `for_pair`
constructor (the table's extension point), so `Simulation(backend="quadrature")` selects them;
walls are mesh clipping, as for every custom backend.

A grain that is not star-shaped about its centroid (a bolt) is integrated part by part: its
star-shaped parts (`jaxdem.shapes.parts.star_parts`) have disjoint interiors, so a pair's V,
S = dV/dp and G = dV/dtheta are sums over the parts' pairs, each integrated from its own
centroid with its own table (G moved to B's centroid: G + r x S, r the part's offset), and the
area, normal, line of action and twist follow from the sums as for one part."""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp

from ..numerics import safe_norm
from ..quaternions import quat_to_matrix
from ..shapes.parts import star_parts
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
    # grains of several parts: elongated and flat parts want Newton started on A's surface
    # and more steps, their sharp edges a finer table and grid (docs/BENCHMARKS.md)
    part_rays = quadrature.Rays(fine=40, newton=4, table=384, from_surface=True)

    @classmethod
    def for_pair(cls, species_a, species_b, label: str) -> "QuadraturePair":
        (shape_a, d_a), (shape_b, d_b) = species_a, species_b
        if shape_a is None or shape_b is None:
            raise ValueError("backend='quadrature' integrates mesh overlaps: give every species "
                             "a mesh (Scene.add_particles), or use backend='auto' for spheres")
        pairs = len(star_parts(shape_a)) * len(star_parts(shape_b))
        kind = (shape_a, shape_b, float(d_b) / float(d_a))
        if pairs == 1:
            return cls(kind, label=label)
        return cls(kind, label=label, rays=cls.part_rays,
                   buffers=("candidates", "contacts") + tuple(f"contacts{k}" for k in range(1, pairs)))

    def tables(self) -> tuple[Array, Array]:
        """rho tables of A and of B at its size in A's unit frame (constants of the program)."""
        a, b, scale = self.kind
        n = self.rays.table
        return (jnp.asarray(quadrature.rho_table(a, n)),
                jnp.asarray(quadrature.rho_table(b, n, scale)))

    def part_pairs(self) -> list[tuple]:
        """(table of A's part, table of B's part at B's size, A's part's offset, B's part's
        offset at B's size, the parts' bounding radii summed, their vertices about their
        centroids) of each pair of parts, in A's unit frame; the grains' own tables (no
        offsets) for star-shaped grains."""
        a, b, scale = self.kind
        pa, pb = star_parts(a), star_parts(b)
        if len(pa) == len(pb) == 1:
            ta, tb = self.tables()
            return [(ta, tb, None, None, None, None)]
        n = self.rays.table
        return [(jnp.asarray(quadrature.part_rho_table(i, n)),
                 jnp.asarray(quadrature.part_rho_table(j, n, scale)), i.offset,
                 scale * j.offset, i.r_bound + scale * j.r_bound, (i.vertices, scale * j.vertices))
                for i in pa for j in pb]

    def rows(self, params, b: PairBatch, caps) -> tuple[Geometry, dict]:
        cands = buffer_name("candidates", self.label)
        pairs = self.part_pairs()
        ta = pairs[0][0]
        at_c, live_c, pose = neural.candidate_poses(b.x_a, b.q_a, b.x_b, b.q_b, b.d_a, b.mask,
                                                    caps[cands], ta.dtype)
        rot = quat_to_matrix(pose[:, 3:7] / jnp.linalg.norm(pose[:, 3:7], axis=-1, keepdims=True))
        stats = {f"need_{cands}": jnp.sum(b.mask)}
        sums = [jnp.zeros(pose.shape[0], pose.dtype)] + [jnp.zeros_like(pose[:, :3])] * 2
        for k, (ta, tb, off_a, off_b, reach, verts) in enumerate(pairs):
            near = buffer_name(f"contacts{k or ''}", self.label)
            rel, live = pose[:, :3], live_c
            if off_a is not None:  # the parts' centroids, B's seen from A's
                arm = jnp.einsum("...ij,j->...i", rot, jnp.asarray(off_b, pose.dtype))
                rel = rel + arm - jnp.asarray(off_a, pose.dtype)
                live = live & (jnp.linalg.norm(rel, axis=-1) < reach)
            if verts is None:
                centre, half, close = quadrature.chunked(
                    lambda p, r: quadrature.lens(p, r, ta, tb, self.rays), rel, rot)
            else:
                va, vb = (jnp.asarray(v, pose.dtype) for v in verts)
                centre, half, close = quadrature.chunked(
                    lambda p, r: quadrature.vertex_lens(p, r, va, vb, ta, tb, self.rays), rel, rot)
            _, at_k, live_k = compact(live & close, caps[near])
            stats[f"need_{near}"] = jnp.sum(live & close)
            f = quadrature.chunked(lambda p, c, h: quadrature.fields(p, c, h, ta, tb, self.rays),
                                   jnp.concatenate([rel, pose[:, 3:7]], -1)[at_k], centre[at_k],
                                   half[at_k])
            if off_a is None:
                return self._geometry(b, at_c[at_k], live_k & (f["volume"] > 0), f), stats
            on = jnp.where(live_k, at_k, pose.shape[0])  # padding rows add nothing
            g = f["G"] + jnp.cross(arm[at_k], f["S"])  # about B's centroid
            sums = [t.at[on].add(v.astype(t.dtype), mode="drop")
                    for t, v in zip(sums, (f["volume"], f["S"], g))]
        return self._geometry(b, at_c, live_c & (sums[0] > 0), _summed(pose[:, :3], *sums)), stats

    def _geometry(self, b: PairBatch, src: Array, live: Array, f: dict) -> Geometry:
        """Rows of the slots `src` from unit-frame fields in A's frame, in the world."""
        rot_a = quat_to_matrix(b.q_a[src])
        d = b.d_a[src]
        g = {k: v.astype(b.x_a.dtype) for k, v in
             neural.world_fields(f, b.x_a[src], rot_a, d).items()}
        twist = jnp.einsum("...ij,...j->...i", rot_a, f["twist"].astype(b.x_a.dtype)) * (
            d ** 3)[:, None]
        point = contact_point(g["point"], g["normal"], b.x_a[src], b.x_b[src], d, b.d_b[src])
        return geometry(src, live, g["volume"], g["area"], g["normal"], point, twist)


def _summed(rel: Array, volume: Array, S: Array, G: Array) -> dict[str, Array]:
    """The fields of a pair from its parts' summed V, S and G (about B's centroid at rel), as
    `quadrature.fields` derives them from one part's."""
    area = safe_norm(S)
    ok = area > 0
    a2 = jnp.where(ok, area ** 2, 1.0)[:, None]
    return {"volume": volume, "area": area, "normal": -S / jnp.where(ok, area, 1.0)[:, None],
            "point": rel + jnp.cross(S, G) / a2,
            "twist": jnp.sum(S * G, -1, keepdims=True) * S / a2}


@kernel("quadrature_fast")
@dataclass(frozen=True)
class QuadratureFastPair(QuadraturePair):
    """`QuadraturePair` on a 12 x 12 fine grid with one Newton step: faster, and about 4 %
    force error on dense states instead of 2.5 % (`Simulation(backend="quadrature_fast")`)."""

    rays: quadrature.Rays = quadrature.Rays(fine=12, newton=1)
