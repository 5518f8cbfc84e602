"""Exact particle-wall contact geometry in pure JAX: a closed triangle mesh clipped by a plane.

The overlap O = {y in particle : y . n >= dist} (unit canonical frame). Every field is an
integral over the particle's surface triangles clipped to the half-space, so each triangle
contributes its clipped part alone and the whole is a sum (no polygon assembly):
  V = sum det(a - o, b - o, c - o) / 6 with o on the plane, so the flat cap (in the plane)
      adds nothing; S_wall = -sum area vectors and G_wall = -sum centroid x area vector, because
      the closed surface of O has zero total area vector and moment (as the host code uses);
  point = S x G / |S|^2 (line of action, as in jaxdem.geometry).
A triangle with one corner on the far side of the plane is the full triangle minus that corner's
small triangle; with two, it is the remaining corner's small triangle. Differentiable in the pose
(the clipped corners move with the plane), jit- and vmap-able; matches manifold3d's trim_by_plane.

Only triangles with a corner in the half-space contribute, a few dozen of a mesh's hundreds in a
shallow contact, so `faces` may cap how many are clipped: the hit triangles are compacted into
that many rows (the count is returned; the caller grows the cap when it exceeds it).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

Array = jax.Array


def _tri_integrals(a: Array, b: Array, c: Array, o: Array) -> tuple[Array, Array, Array]:
    """(signed tetra volume with apex o, area vector, moment centroid x area vector)."""
    av = 0.5 * jnp.cross(b - a, c - a)
    vol = jnp.sum((a - o) * jnp.cross(b - o, c - o), -1) / 6.0
    return vol, av, jnp.cross((a + b + c) / 3.0, av)


def clip_mesh(verts: Array, faces: np.ndarray, normal: Array, dist: Array,
              cap: int | None = None) -> dict[str, Array]:
    """Overlap fields of the half-space {y . normal >= dist} with the mesh (unit frame):
    flag, volume, area, point (line of action), and `hit`, the number of triangles with a
    corner in the half-space; normal is `normal` (particle -> wall). `cap`: clip only the first
    `cap` hit triangles (exact while hit <= cap); None: all."""
    s = verts @ normal - dist  # (V,) signed distances; inside the wall where >= 0
    sf = s[faces]  # (F, 3)
    touched = jnp.max(sf, -1) >= 0
    if cap is not None and cap < faces.shape[0]:
        (sel,) = jnp.nonzero(touched, size=cap, fill_value=0)
        live = jnp.arange(cap) < jnp.sum(touched)  # padding rows: face 0 again, all outside
        faces, sf = jnp.asarray(faces)[sel], jnp.where(live[:, None], sf[sel], -1.0)
    p = verts[faces]  # (F, 3, 3)
    o = dist * normal
    inside = sf >= 0
    m = jnp.sum(inside, -1)
    vol = jnp.zeros(faces.shape[0], verts.dtype)
    av = jnp.zeros((faces.shape[0], 3), verts.dtype)
    mom = jnp.zeros_like(av)
    full = _tri_integrals(p[:, 0], p[:, 1], p[:, 2], o)
    w_full = ((m == 3) | (m == 2)).astype(verts.dtype)
    vol, av, mom = vol + w_full * full[0], av + w_full[:, None] * full[1], mom + w_full[:, None] * full[2]
    for r in range(3):
        i, j, k = r, (r + 1) % 3, (r + 2) % 3
        alone_in = inside[:, i] & ~inside[:, j] & ~inside[:, k]
        alone_out = ~inside[:, i] & inside[:, j] & inside[:, k]
        cut = alone_in | alone_out

        def edge(e):
            den = jnp.where(cut, sf[:, i] - sf[:, e], 1.0)
            return p[:, i] + (sf[:, i] / den)[:, None] * (p[:, e] - p[:, i])

        t = _tri_integrals(p[:, i], edge(j), edge(k), o)
        w = alone_in.astype(verts.dtype) - alone_out.astype(verts.dtype)
        vol, av, mom = vol + w * t[0], av + w[:, None] * t[1], mom + w[:, None] * t[2]
    volume = jnp.maximum(jnp.sum(vol), 0.0)
    S, G = -jnp.sum(av, 0), -jnp.sum(mom, 0)
    area2 = jnp.sum(S * S)
    area = jnp.sqrt(jnp.where(area2 > 0, area2, 1.0)) * (area2 > 0)
    point = jnp.cross(S, G) / jnp.where(area2 > 0, area2, 1.0)
    flag = volume > 0
    return {"flag": flag, "volume": jnp.where(flag, volume, 0.0), "area": jnp.where(flag, area, 0.0),
            "point": jnp.where(flag, point, 0.0), "hit": jnp.sum(touched)}
