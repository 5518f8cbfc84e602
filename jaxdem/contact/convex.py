"""Whether two convex meshes overlap, exactly, by GJK (Gilbert-Johnson-Keerthi), in pure JAX.

A and B overlap iff the origin lies in their Minkowski difference D = A - B, whose support point
along d is s_D(d) = s_A(d) - s_B(-d) (s: the vertex farthest along d). GJK walks a simplex of
support points towards the origin: v, the point of the simplex nearest the origin, gives the
next search direction -v. Two verdicts are exact: a support point that does not pass the origin
(v · s_D(-v) > 0) proves a separating plane, and a tetrahedron that holds the origin proves an
overlap. The nearest point of a simplex of up to four points is found over all 15 of its
faces at once (each face's affine nearest point, kept where its barycentric weights are all
positive), so the loop has no branches and vectorises over pairs.

For convex meshes this replaces a classifier's guess at the contact flag with the flag itself
where the classifier is unsure (`ContactNet.detect` "hull"): a 400-vertex sphere's facets
decide contact within a band 1 % of d_eq wide that a classifier of the pose cannot resolve.
"""

from __future__ import annotations

import itertools

import jax
import jax.numpy as jnp
import numpy as np

Array = jax.Array

MAX_ITERATIONS = 48  # GJK on 400-vertex near-spheres settles in under 20
# the faces of a 4-point simplex by size: 4 points, 6 edges, 4 triangles, the tetrahedron
EDGES = np.array(list(itertools.combinations(range(4), 2)), np.int32)
TRIANGLES = np.array(list(itertools.combinations(range(4), 3)), np.int32)


def _support(v: Array, d: Array) -> Array:
    """The vertex of v (n, 3) farthest along d (3,)."""
    return v[jnp.argmax(v @ d)]


def _edge_weights(a: Array, b: Array) -> Array:
    """Barycentric weights (…, 2) of the origin's projection on the line through a and b."""
    e = b - a
    t = -jnp.sum(a * e, -1) / jnp.sum(e * e, -1)
    return jnp.stack([1.0 - t, t], -1)


def _triangle_weights(a: Array, b: Array, c: Array) -> Array:
    """Barycentric weights (…, 3) of the origin's projection on the plane through a, b, c."""
    e1, e2 = b - a, c - a
    d11, d12, d22 = jnp.sum(e1 * e1, -1), jnp.sum(e1 * e2, -1), jnp.sum(e2 * e2, -1)
    r1, r2 = -jnp.sum(a * e1, -1), -jnp.sum(a * e2, -1)
    det = d11 * d22 - d12 * d12
    u, v = (r1 * d22 - r2 * d12) / det, (r2 * d11 - r1 * d12) / det
    return jnp.stack([1.0 - u - v, u, v], -1)


def _tetra_weights(w: Array) -> Array:
    """Barycentric weights (4,) of the origin in the tetrahedron w (4, 3), by Cramer's rule."""
    a, b, c, d = w

    def vol(p, q, r, s):  # six times the signed volume of (p, q, r, s)
        return jnp.dot(q - p, jnp.cross(r - p, s - p))

    o = jnp.zeros_like(a)
    return jnp.stack([vol(o, b, c, d), vol(a, o, c, d), vol(a, b, o, d), vol(a, b, c, o)]) \
        / vol(a, b, c, d)


def _nearest(w: Array, live: Array) -> tuple[Array, Array, Array]:
    """The point of the simplex conv(w[live]) (w: (4, 3)) nearest the origin, the mask of the
    face it lies on, and whether the origin is inside the full tetrahedron: each face's affine
    nearest point, where its weights are all positive, and the nearest of those."""
    def weigh(idx, lam):  # (F, k) indices and weights -> (F, 4) weights and validity
        full = jnp.einsum("fk,fkj->fj", lam, np.eye(4)[idx].astype(w.dtype))
        ok = jnp.all(live[idx], -1) & jnp.all(lam > 0, -1) & jnp.all(jnp.isfinite(lam), -1)
        return jnp.where(ok[:, None], full, 0.0), ok

    lam = [weigh(np.arange(4, dtype=np.int32)[:, None], jnp.ones((4, 1), w.dtype)),
           weigh(EDGES, _edge_weights(w[EDGES[:, 0]], w[EDGES[:, 1]])),
           weigh(TRIANGLES, _triangle_weights(*(w[TRIANGLES[:, i]] for i in range(3)))),
           weigh(np.arange(4, dtype=np.int32)[None, :], _tetra_weights(w)[None, :])]
    weights = jnp.concatenate([x[0] for x in lam])  # (15, 4)
    good = jnp.concatenate([x[1] for x in lam])
    pts = weights @ w
    k = jnp.argmin(jnp.where(good, jnp.sum(pts * pts, -1), jnp.inf))
    return pts[k], weights[k] > 0, good[-1]


def overlap(pos: Array, rot: Array, va: Array, vb: Array) -> Array:
    """Whether convex A (vertices va, its frame) and convex B (vertices vb, placed in A's frame by
    rotation rot (3, 3) and position pos (3,)) overlap: GJK's verdict (bool); a pair still undecided after MAX_ITERATIONS
    (within round-off of touching) counts as overlapping."""
    def s_d(d):
        return _support(va, d) - (pos + rot @ _support(vb, -(rot.T @ d)))

    tiny = 1e-12 * jnp.max(jnp.sum(va * va, -1))
    v0 = s_d(-pos + jnp.asarray([1e-9, 0.0, 0.0], pos.dtype))
    w0 = jnp.zeros((4, 3), pos.dtype).at[0].set(v0)
    live0 = jnp.zeros(4, bool).at[0].set(True)

    def step(c):
        i, w, live, v, _, _ = c
        s = s_d(-v)
        apart = jnp.dot(v, s) > 0.0  # s_D(-v) does not pass the origin: a separating plane
        stalled = jnp.dot(v, v) - jnp.dot(v, s) <= 1e-10 * jnp.dot(v, v)
        slot = jnp.argmin(live)
        w2, live2 = w.at[slot].set(s), live.at[slot].set(True)
        v2, keep, inside = _nearest(w2, live2)
        touching = inside | (jnp.dot(v2, v2) <= tiny)
        done = apart | stalled | touching
        return (i + 1, jnp.where(done, w, w2), jnp.where(done, live, keep),
                jnp.where(done, v, v2), done, ~apart & ~(stalled & (jnp.dot(v, v) > tiny)))

    def more(c):
        return (c[0] < MAX_ITERATIONS) & ~c[4]

    init = (jnp.zeros((), jnp.int32), w0, live0, v0, jnp.dot(v0, v0) <= tiny, jnp.dot(v0, v0) <= tiny)
    *_, verdict = jax.lax.while_loop(more, step, init)
    return verdict


def overlaps(pos: Array, rot: Array, va: Array, vb: Array) -> Array:
    """`overlap` over leading axes of pos (..., 3) and rot (..., 3, 3)."""
    flat = jax.vmap(lambda p, r: overlap(p, r, va, vb))(pos.reshape(-1, 3), rot.reshape(-1, 3, 3))
    return flat.reshape(pos.shape[:-1])


def hull_vertices(shape, scale: float = 1.0) -> np.ndarray:
    """A convex mesh's vertices in its unit frame times `scale` (float32), for `overlap`;
    a clear error for a mesh that is not convex (GJK would test its hull instead)."""
    if not shape.mesh.is_convex:
        excess = shape.mesh.convex_hull.volume / shape.volume - 1.0
        raise ValueError(f"detect='hull' needs convex meshes: {shape.name!r} is not convex (its "
                         f"hull holds {100 * excess:.2g} % more volume); use detect='classifier'")
    return (np.asarray(shape.vertices) * scale).astype(np.float32)


def pair_hull(shape_a, shape_b=None, scale_b: float = 1.0) -> tuple:
    """(A's vertices, B's scaled or None when B is A at its size): `ContactNet`'s hull."""
    va = hull_vertices(shape_a)
    same = shape_b is None or (shape_b.hash == shape_a.hash and scale_b == 1.0)
    return va, None if same else hull_vertices(shape_b, scale_b)
