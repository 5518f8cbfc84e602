"""Net input features: pose, 6D rotation and gap features from a per-shape direction table.

The gap features describe the two surfaces along the centre line u = p/|p| (pp) or along the
plane normal (pb): the radial extent rho(u) (farthest surface crossing of the ray from the
centroid), the support value h(u) = max_v v.u, and the surface normal at the crossing. For a pair,
rho_A + rho_B - r > 0 means the surfaces cross on the centre line (contact), h_A + h_B - r < 0 that
a plane normal to u separates them (no contact); the nets learn the band between instead of the
meshes' fine relief.

Patch features (pp, `patch` = k > 0): a shallow contact is only two or three of a 400-vertex
mesh's facets across, so its volume depends on surface relief that values on the centre line
do not show. The patch adds the radial overlap of the two surfaces along k x k rays from A's
centroid, a gnomonic grid over a cap of half-angle PATCH_HALF_ANGLE about the centre line:
rho_A(u) - t_B(u), where t_B is where the ray enters B (from B's table, a few fixed-point
steps), floored at -PATCH_FLOOR. Their positive part integrated over the cap is the overlap
volume seen from A's centroid, which the nets then only have to correct.

Exact ray casts cost O(faces) per query, too slow inside a DEM step, so each shape carries a
cube-map table: rho, h and the normal at the nodes of a (TABLE_N + 1)^2 grid on each of the six
cube faces (gnomonic), bilinearly interpolated. Training and inference use the same table, so the
nets see identical features in both.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..quaternions import quat_to_matrix

TABLE_N = 48  # cells per cube-face edge: ~1.9 degrees, finer than a 400-vertex mesh's facets
CHANNELS = ("rho", "h", "nx", "ny", "nz")
N_FEATURES = {"pp": 22, "pb": 6}
PATCH_HALF_ANGLE = 25.0  # degrees: the cap covers the contact patches of off-centre contacts
PATCH_FLOOR = 0.05  # unit frame: radial gaps below -PATCH_FLOOR carry no more information
PATCH_STEPS = 3  # default fixed-point steps for where a ray enters B (converged to ~1e-6 d_eq;
# one step leaves an error of the order of the table's, which the nets absorb)
FACE_AXES = np.array([[1, 2], [0, 2], [0, 1]])  # the two in-face axes of each major axis


class MeshGeometry(NamedTuple):
    """Ray-cast constants of a mesh (exact rho and normals, used to build the table)."""

    vertices: jax.Array  # (n, 3)
    v0: jax.Array  # (m, 3) first vertex of each face
    e1: jax.Array  # (m, 3) v1 - v0
    e2: jax.Array  # (m, 3) v2 - v0
    qv: jax.Array  # (m, 3) (-v0) x e1, independent of the ray direction
    tq: jax.Array  # (m,)   e2 . qv
    vn: jax.Array  # (m, 3, 3) unit vertex normals (area-weighted) at each face's corners

    @classmethod
    def of(cls, vertices, faces) -> "MeshGeometry":
        v, f = jnp.asarray(vertices, jnp.float32), jnp.asarray(faces, jnp.int32)
        tri = v[f]
        v0, e1, e2 = tri[:, 0], tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
        qv = jnp.cross(-v0, e1)
        fn = jnp.cross(e1, e2)  # face normal times twice the area
        vn = jnp.zeros_like(v).at[f.reshape(-1)].add(jnp.repeat(fn, 3, axis=0))
        vn = vn / jnp.linalg.norm(vn, axis=-1, keepdims=True)
        return cls(v, v0, e1, e2, qv, jnp.sum(e2 * qv, -1), vn[f])


def support(g: MeshGeometry, d: jax.Array) -> jax.Array:
    """h(d) = max over vertices of v . d (exact)."""
    return jnp.max(d @ g.vertices.T, axis=-1)


def radial_hit(g: MeshGeometry, d: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Exact (distance, unit surface normal) at the farthest crossing of the ray from the
    centroid along unit d (Moller-Trumbore over all faces); the normal is interpolated from the
    vertex normals, so it is continuous across edges."""
    pv = jnp.cross(d[..., None, :], g.e2)  # (..., m, 3)
    det = jnp.sum(pv * g.e1, -1)
    inv = 1.0 / jnp.where(jnp.abs(det) < 1e-12, 1e-12, det)
    u = jnp.sum(-g.v0 * pv, -1) * inv
    v = jnp.sum(d[..., None, :] * g.qv, -1) * inv
    t = g.tq * inv
    tt = jnp.where((u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0), t, 0.0)
    k = jnp.argmax(tt, axis=-1)
    pick = lambda a: jnp.take_along_axis(a, k[..., None], axis=-1)[..., 0]  # noqa: E731
    bu, bv = pick(u), pick(v)
    vn = g.vn[k]  # (..., 3, 3)
    n = ((1 - bu - bv)[..., None] * vn[..., 0, :] + bu[..., None] * vn[..., 1, :]
         + bv[..., None] * vn[..., 2, :])
    return pick(tt), n / jnp.maximum(jnp.linalg.norm(n, axis=-1, keepdims=True), 1e-12)


def cube_directions(n: int = TABLE_N) -> np.ndarray:
    """Unit directions (6, n+1, n+1, 3) at the table nodes; face f has major axis f // 2 with
    sign + for even f, and in-face coordinates (-1 + 2i/n, -1 + 2j/n) on the other two axes."""
    g = np.linspace(-1.0, 1.0, n + 1)
    out = np.zeros((6, n + 1, n + 1, 3))
    for f in range(6):
        a, (b, c) = f // 2, FACE_AXES[f // 2]
        out[f, :, :, a] = 1.0 if f % 2 == 0 else -1.0
        out[f, :, :, b], out[f, :, :, c] = np.meshgrid(g, g, indexing="ij")
    return out / np.linalg.norm(out, axis=-1, keepdims=True)


def direction_table(vertices, faces, n: int = TABLE_N) -> np.ndarray:
    """(6, n+1, n+1, 5) float32 table of rho, h and the crossing normal, by exact ray casts."""
    g = MeshGeometry.of(vertices, faces)
    d = jnp.asarray(cube_directions(n).reshape(-1, 3), jnp.float32)

    @jax.jit
    def cast(dd):
        rho, nrm = radial_hit(g, dd)
        return jnp.concatenate([rho[:, None], support(g, dd)[:, None], nrm], axis=1)

    rows = [np.asarray(cast(d[i:i + 1024])) for i in range(0, len(d), 1024)]
    return np.concatenate(rows).reshape(6, n + 1, n + 1, len(CHANNELS)).astype(np.float32)


def scaled_table(table: np.ndarray, scale: float) -> np.ndarray:
    """The table of the same shape at `scale` times the size: rho and h scale, normals do not.
    A cue B of size d_B seen in A's unit frame has B's unit table scaled by d_B / d_A."""
    out = np.array(table, np.float32, copy=True)
    out[..., :2] *= scale
    return out


def pair_table(shape_a, shape_b=None, scale_b: float = 1.0, n: int = TABLE_N):
    """(table A, table B or None) of a pair's features; None when B is a same-size copy of A."""
    ta = direction_table(shape_a.vertices, shape_a.faces, n)
    if shape_b is None and scale_b == 1.0:
        return ta, None
    tb = ta if shape_b is None else direction_table(shape_b.vertices, shape_b.faces, n)
    return ta, scaled_table(tb, scale_b)


def pair_rho_tables(shape_a, shape_b, scale_b: float, rays) -> tuple | None:
    """(rho table of A, of B at its size in A's unit frame or None for a same-size copy) at
    the resolution of quadrature `rays` (None: no quadrature, no tables)."""
    if rays is None:
        return None
    from ..contact.quadrature import rho_table

    a = rho_table(shape_a, rays.table)
    if shape_b is None and scale_b == 1.0:
        return a, None
    return a, rho_table(shape_a if shape_b is None else shape_b, rays.table, scale_b)


def _bilinear(table: jax.Array, d: jax.Array) -> jax.Array:
    """Bilinear values (..., channels) of a (6, n+1, n+1, channels) table along unit d."""
    n = table.shape[1] - 1
    ad = jnp.abs(d)
    a = jnp.argmax(ad, axis=-1)
    major = jnp.take_along_axis(d, a[..., None], axis=-1)[..., 0]
    face = 2 * a + (major < 0)
    other = jnp.asarray(FACE_AXES)[a]  # (..., 2)
    uv = jnp.take_along_axis(d, other, axis=-1) / jnp.abs(major)[..., None]
    x = (uv + 1.0) * (0.5 * n)
    i0 = jnp.clip(jnp.floor(x), 0, n - 1).astype(jnp.int32)
    w = x - i0
    flat = table.reshape(-1, table.shape[-1])
    base = face * (n + 1) ** 2

    def at(di, dj):
        return flat[base + (i0[..., 0] + di) * (n + 1) + i0[..., 1] + dj]

    wi, wj = w[..., 0:1], w[..., 1:2]
    return ((1 - wi) * (1 - wj) * at(0, 0) + wi * (1 - wj) * at(1, 0)
            + (1 - wi) * wj * at(0, 1) + wi * wj * at(1, 1))


def lookup(table: jax.Array, d: jax.Array) -> jax.Array:
    """Bilinear table values (..., 5) along unit directions d (..., 3); the normal channels are
    renormalised."""
    val = _bilinear(table, d)
    nrm = val[..., 2:5]
    return jnp.concatenate([val[..., :2], nrm / jnp.maximum(
        jnp.linalg.norm(nrm, axis=-1, keepdims=True), 1e-12)], axis=-1)


def lookup_rho(table: jax.Array, d: jax.Array) -> jax.Array:
    """The table's rho alone (...) along unit directions d (..., 3): a fifth of the gathers."""
    return _bilinear(table[..., :1], d)[..., 0]


def n_features(kind: str, patch: int = 0) -> int:
    """Feature count of a kind's nets; pp with a k x k patch adds k^2."""
    return N_FEATURES[kind] + (patch * patch if kind == "pp" else 0)


def patch_rays(u: jax.Array, k: int) -> jax.Array:
    """(…, k^2, 3) unit rays of a k x k gnomonic grid over the cap of half-angle
    PATCH_HALF_ANGLE about unit u (…, 3), in a tangent frame fixed by u."""
    g = np.tan(np.radians(PATCH_HALF_ANGLE)) * np.linspace(-1.0, 1.0, k)
    a, b = (jnp.asarray(v.ravel(), u.dtype) for v in np.meshgrid(g, g, indexing="ij"))
    ref = jnp.where(jnp.abs(u[..., :1]) < 0.9, jnp.asarray([1.0, 0.0, 0.0], u.dtype),
                    jnp.asarray([0.0, 1.0, 0.0], u.dtype))
    e1 = jnp.cross(u, ref)
    e1 = e1 / jnp.linalg.norm(e1, axis=-1, keepdims=True)
    e2 = jnp.cross(u, e1)
    rays = u[..., None, :] + a[:, None] * e1[..., None, :] + b[:, None] * e2[..., None, :]
    return rays / jnp.linalg.norm(rays, axis=-1, keepdims=True)


def radial_overlaps(rel_pos: jax.Array, rot: jax.Array, table_a: jax.Array, table_b: jax.Array,
                    k: int, steps: int = PATCH_STEPS) -> jax.Array:
    """(…, k^2) rho_A(u) - t_B(u) along the patch rays u (`patch_rays` about the centre line),
    t_B the distance from A's centroid at which the ray enters B (B at rel_pos, rotated by rot,
    both star-shaped about their centroids): positive where the surfaces overlap; floored at
    -PATCH_FLOOR, and where a ray misses B; `steps` fixed-point steps from t_B = rho_A."""
    dist = jnp.linalg.norm(rel_pos, axis=-1, keepdims=True)
    rays = patch_rays(rel_pos / jnp.maximum(dist, 1e-12), k)
    ra = lookup_rho(table_a, rays)
    along = jnp.einsum("...ki,...i->...k", rays, rel_pos)
    off = jnp.square(dist) - jnp.square(along)  # squared distance of B's centroid from the ray
    t = ra
    for _ in range(steps):  # enter B where |t u - p| = rho_B of that direction in B's frame
        w = jnp.einsum("...ki,...ij->...kj", t[..., None] * rays - rel_pos[..., None, :], rot)
        rb = lookup_rho(table_b, w / jnp.maximum(jnp.linalg.norm(w, axis=-1, keepdims=True), 1e-12))
        disc = jnp.square(rb) - off
        t = jnp.where(disc > 0, along - jnp.sqrt(jnp.maximum(disc, 1e-12)), ra + PATCH_FLOOR)
    return jnp.maximum(ra - t, -PATCH_FLOOR)


def patch_features(rel_pos: jax.Array, rel_quat: jax.Array, table_a: jax.Array,
                   table_b: jax.Array | None, k: int, steps: int = PATCH_STEPS) -> jax.Array:
    """(…, k^2) the patch part of `pair_features` alone (B has A's table when table_b is None)."""
    r = quat_to_matrix(rel_quat / jnp.linalg.norm(rel_quat, axis=-1, keepdims=True))
    return radial_overlaps(rel_pos, r, table_a, table_a if table_b is None else table_b, k, steps)


def pair_features(rel_pos: jax.Array, rel_quat: jax.Array, table_a: jax.Array,
                  table_b: jax.Array | None = None, patch: int = 0,
                  patch_steps: int = PATCH_STEPS) -> jax.Array:
    """(…, 22 + patch^2) features of B's pose in A's unit frame: p (3), r (1), R(q) columns 0
    and 1 (6), rho_A, rho_B, h_A, h_B, radial gap, support gap (6), A's and B's crossing
    normals in A's frame (3 + 3), then the patch's radial overlaps (`radial_overlaps`). B has
    A's table when table_b is None."""
    table_b = table_a if table_b is None else table_b
    r = quat_to_matrix(rel_quat / jnp.linalg.norm(rel_quat, axis=-1, keepdims=True))
    dist = jnp.linalg.norm(rel_pos, axis=-1, keepdims=True)
    u = rel_pos / jnp.maximum(dist, 1e-12)
    ub = -jnp.einsum("...ji,...j->...i", r, u)  # -R^T u: the centre line seen from B
    ta, tb = lookup(table_a, u), lookup(table_b, ub)
    ra, ha, rb, hb = ta[..., 0], ta[..., 1], tb[..., 0], tb[..., 1]
    gaps = jnp.stack([ra, rb, ha, hb, ra + rb - dist[..., 0], ha + hb - dist[..., 0]], -1)
    nb = jnp.einsum("...ij,...j->...i", r, tb[..., 2:5])  # B's normal in A's frame
    parts = [rel_pos, dist, r[..., :, 0], r[..., :, 1], gaps, ta[..., 2:5], nb]
    if patch:
        parts.append(radial_overlaps(rel_pos, r, table_a, table_b, patch, patch_steps))
    return jnp.concatenate(parts, -1)


def plane_features(normal: jax.Array, distance: jax.Array, table: jax.Array) -> jax.Array:
    """(…, 6) features of a plane {x . n >= d}: unit normal, distance, support gap h(n) - d
    (contact iff > 0, up to interpolation) and radial gap rho(n) - d."""
    n = normal / jnp.linalg.norm(normal, axis=-1, keepdims=True)
    d = jnp.asarray(distance)
    t = lookup(table, n)
    return jnp.concatenate([n, d[..., None], (t[..., 1] - d)[..., None],
                            (t[..., 0] - d)[..., None]], axis=-1)
