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
shallow contact. `clip_rows` clips a batch of planes on surface patches (8 neighbouring
triangles): the (row, patch) pairs of all its rows with a corner in the wall (each vertex's
depth is one product per row) are compacted into one buffer (their count is returned; the caller grows the
buffer when it exceeds it), so a shallow contact costs a small part of the mesh.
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


def _clipped(p: Array, sf: Array, o: Array) -> tuple[Array, Array, Array]:
    """Integrals of triangles p (K, 3, 3) with corner distances sf (K, 3) clipped to sf >= 0,
    apex o (K, 3): the full triangle where two or three corners are inside, minus (two) or
    plus (one) the small triangle at the corner alone on its side."""
    inside = sf >= 0
    m = jnp.sum(inside, -1)
    lone = jnp.where(m == 1, jnp.argmax(inside, -1), jnp.argmin(inside, -1))  # its corner
    k = jnp.arange(p.shape[0])
    i, j, l = lone, (lone + 1) % 3, (lone + 2) % 3
    pi, si = p[k, i], sf[k, i]
    cut = (m == 1) | (m == 2)

    def edge(e):
        den = jnp.where(cut, si - sf[k, e], 1.0)
        return pi + (si / den)[:, None] * (p[k, e] - pi)

    full = _tri_integrals(p[:, 0], p[:, 1], p[:, 2], o)
    small = _tri_integrals(pi, edge(j), edge(l), o)
    w_full = (m >= 2).astype(p.dtype)
    w_small = (m == 1).astype(p.dtype) - (m == 2).astype(p.dtype)
    return tuple(w_full.reshape(-1, *[1] * (f.ndim - 1)) * f + w_small.reshape(-1, *[1] * (g.ndim - 1)) * g
                 for f, g in zip(full, small))


def _fields(volume: Array, S: Array, G: Array) -> dict[str, Array]:
    """flag, volume, area and line-of-action point of summed integrals (V, -S_particle, -G)."""
    volume = jnp.maximum(volume, 0.0)
    area2 = jnp.sum(S * S, -1)
    safe = jnp.where(area2 > 0, area2, 1.0)
    area = jnp.sqrt(safe) * (area2 > 0)
    point = jnp.cross(S, G) / safe[..., None]
    flag = volume > 0
    return {"flag": flag, "volume": jnp.where(flag, volume, 0.0), "area": jnp.where(flag, area, 0.0),
            "point": jnp.where(flag[..., None], point, 0.0)}


def clip_mesh(verts: Array, faces: np.ndarray, normal: Array, dist: Array) -> dict[str, Array]:
    """Overlap fields of the half-space {y . normal >= dist} with the mesh (unit frame):
    flag, volume, area, point (line of action), and `hit`, the number of triangles with a
    corner in the half-space; normal is `normal` (particle -> wall)."""
    s = verts @ normal - dist  # (V,) signed distances; inside the wall where >= 0
    sf = s[faces]
    vol, av, mom = _clipped(verts[faces], sf, jnp.broadcast_to(dist * normal, (faces.shape[0], 3)))
    out = _fields(jnp.sum(vol), -jnp.sum(av, 0), -jnp.sum(mom, 0))
    return {**out, "hit": jnp.sum(jnp.max(sf, -1) >= 0)}


PATCH = 8  # triangles per surface patch (fastest on the packing's walls: 4, 8, 16 measured)


def surface_patches(vertices: np.ndarray, faces: np.ndarray, size: int = PATCH) -> tuple:
    """The mesh's triangles in spatially compact patches of at most `size` (recursive median
    splits of their centroids along the longest extent), padded with a degenerate triangle
    (adds nothing): (patch triangles (G, size, 3), each patch's corner vertices (G, K), padded
    by repeating one)."""
    cent = vertices[faces].mean(1)

    def split(idx: np.ndarray) -> list[np.ndarray]:
        if len(idx) <= size:
            return [idx]
        ax = int(np.argmax(np.ptp(cent[idx], 0)))
        order = idx[np.argsort(cent[idx, ax], kind="stable")]
        half = -(-len(order) // size) // 2 * size  # whole patches on the first side
        return split(order[:half]) + split(order[half:])

    groups = split(np.arange(len(faces)))
    corners = [np.unique(faces[g]) for g in groups]
    tri = np.zeros((len(groups), size, 3), np.int64)
    pad = np.zeros((len(groups), max(len(c) for c in corners)), np.int64)
    for k, (g, c) in enumerate(zip(groups, corners)):
        tri[k, :len(g)] = faces[g]  # padding rows: (0, 0, 0), a point
        pad[k] = c[np.minimum(np.arange(pad.shape[1]), len(c) - 1)]
    return tri, pad


def clip_rows(verts: Array, patches: tuple, normal: Array, dist: Array, live: Array,
              cap: int) -> dict[str, Array]:
    """`clip_mesh` of one mesh against M planes (normal (M, 3), dist (M,)) at once, the live
    rows only: the (row, surface patch) pairs with a corner in the wall (the others add
    nothing), over all rows, are compacted into `cap` entries and their triangles clipped there
    (exact while their number, returned as `hit`, is at most cap), then summed per row."""
    tri, corners = (jnp.asarray(a) for a in patches)
    rows, n_patch = normal.shape[0], tri.shape[0]
    height = normal @ verts.T - dist[:, None]  # (M, V): each vertex's depth into the wall
    reach = live[:, None] & (jnp.max(height[:, corners], -1) >= 0)  # (M, G)
    (sel,) = jnp.nonzero(reach.reshape(-1), size=cap, fill_value=rows * n_patch)
    ok = sel < rows * n_patch
    r, g = jnp.where(ok, sel // n_patch, 0), jnp.where(ok, sel % n_patch, 0)
    p = verts[tri[g]]  # (cap, size, 3, 3)
    sf = height[r[:, None, None], tri[g]]
    sf = jnp.where(ok[:, None, None], sf, -1.0)  # padding: all corners outside, adds nothing
    o = jnp.broadcast_to((dist[r, None] * normal[r])[:, None], p.shape[:2] + (3,))
    vol, av, mom = _clipped(p.reshape(-1, 3, 3), sf.reshape(-1, 3), o.reshape(-1, 3))
    per = lambda a: a.reshape(p.shape[:2] + a.shape[1:]).sum(1)  # noqa: E731  (per entry)
    seg = lambda a: jnp.zeros((rows,) + a.shape[1:], a.dtype).at[r].add(per(a))  # noqa: E731
    return {**_fields(seg(vol), -seg(av), -seg(mom)), "hit": jnp.sum(reach)}
