"""Flax (nnx) contact nets: input features, normalised MLPs, target transforms (DESIGN §4).

Per interaction kind a classifier (LogSoftmax over {no contact, contact}) and a regressor
(linear output). Inputs are featurised in the object's canonical frame:
  pp: cue position p (3), centre distance r = |p| (1), rotation as the first two columns of
      R(q_rel) (a continuous 6D representation: quaternions have the q/-q seam the nets would
      have to learn), and 6 gap features along the centre line u = p/r: the meshes' radial
      extents rho_A(u), rho_B(-R^T u) (ray casts from the centroids) and support values
      h_A(u), h_B(-R^T u), with the gaps rho_A + rho_B - r and h_A + h_B - r. A positive radial
      gap means the surfaces cross on the centre line (contact, exactly); a negative support
      gap means a plane normal to u separates them (no contact, exactly); the nets learn the band
      between, instead of the meshes' fine relief. Last, the surface normals where the centre
      line crosses A and B (interpolated vertex normals, in A's frame; 3 + 3), a prior for the
      contact normal.
  pb: plane normal n (3), distance d (1), support gap h(n) - d (contact iff > 0, exactly) and
      radial gap rho(n) - d.
The meshes the features need are stored in each ContactNet (nnx Variables, saved with weights).
Regressor targets: sqrt(V) and sqrt(A) (small contacts span decades in V; the square root
spreads them and keeps V = y^2 >= 0), contact point (3) and, for pp, normal (3).
Input and output normalisation statistics are nnx Variables, saved with the weights.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
from flax import nnx

ACTIVATIONS = {"relu": nnx.relu, "tanh": jnp.tanh, "silu": nnx.silu, "gelu": nnx.gelu,
               "softplus": nnx.softplus}
N_FEATURES = {"pp": 22, "pb": 6}
TARGETS = {"pp": ["sqrt_volume", "sqrt_area", "point_x", "point_y", "point_z",
                  "normal_x", "normal_y", "normal_z"],
           "pb": ["sqrt_volume", "sqrt_area", "point_x", "point_y", "point_z"]}


@dataclass(frozen=True)
class NetConfig:
    """Architecture of one MLP (paper Table 1: cls 5x32, reg pp 5x128, reg pb 5x64)."""

    width: int
    depth: int
    activation: str = "silu"

    def to_dict(self) -> dict:
        return asdict(self)


def quat_to_matrix(q: jax.Array) -> jax.Array:
    q = q / jnp.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return jnp.stack([
        jnp.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        jnp.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        jnp.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


class MeshGeometry(NamedTuple):
    """What the features need of a mesh: vertices (support function) and ray-cast constants."""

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
    """h(d) = max over vertices of v . d."""
    return jnp.max(d @ g.vertices.T, axis=-1)


def radial(g: MeshGeometry, d: jax.Array) -> jax.Array:
    """Distance from the centroid to the farthest surface crossing along unit d (Moller-Trumbore
    over all faces; rays start at the centroid)."""
    return radial_hit(g, d)[0]


def radial_hit(g: MeshGeometry, d: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(distance, unit surface normal) at the farthest crossing along unit d; the normal is
    interpolated from the vertex normals (continuous across edges, unlike face normals)."""
    pv = jnp.cross(d[..., None, :], g.e2)  # (..., m, 3)
    det = jnp.sum(pv * g.e1, -1)
    inv = 1.0 / jnp.where(jnp.abs(det) < 1e-12, 1e-12, det)
    u = jnp.sum(-g.v0 * pv, -1) * inv
    v = jnp.sum(d[..., None, :] * g.qv, -1) * inv
    t = g.tq * inv
    hit = (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0)
    tt = jnp.where(hit, t, 0.0)
    k = jnp.argmax(tt, axis=-1)
    pick = lambda a: jnp.take_along_axis(a, k[..., None], axis=-1)[..., 0]  # noqa: E731
    bu, bv = pick(u), pick(v)
    vn = g.vn[k]  # (..., 3, 3)
    n = (1 - bu - bv)[..., None] * vn[..., 0, :] + bu[..., None] * vn[..., 1, :] + bv[..., None] * vn[..., 2, :]
    return pick(tt), n / jnp.maximum(jnp.linalg.norm(n, axis=-1, keepdims=True), 1e-12)


def pair_features(rel_pos: jax.Array, rel_quat: jax.Array, ga: MeshGeometry,
                  gb: MeshGeometry | None = None) -> jax.Array:
    """(…, 22) features of B's pose in A's unit frame (B = A's mesh when gb is None)."""
    gb = ga if gb is None else gb
    r = quat_to_matrix(rel_quat)
    dist = jnp.linalg.norm(rel_pos, axis=-1, keepdims=True)
    u = rel_pos / jnp.maximum(dist, 1e-12)
    ub = -jnp.einsum("...ji,...j->...i", r, u)  # -R^T u: the centre line seen from B
    (ra, na), (rb, nb) = radial_hit(ga, u), radial_hit(gb, ub)
    ha, hb = support(ga, u), support(gb, ub)
    gaps = jnp.stack([ra, rb, ha, hb, ra + rb - dist[..., 0], ha + hb - dist[..., 0]], -1)
    nb = jnp.einsum("...ij,...j->...i", r, nb)  # B's surface normal in A's frame
    return jnp.concatenate([rel_pos, dist, r[..., :, 0], r[..., :, 1], gaps, na, nb], axis=-1)


def plane_features(normal: jax.Array, distance: jax.Array, g: MeshGeometry) -> jax.Array:
    """(…, 6) features of a plane {x . n >= d}: unit normal, distance, support and radial gaps."""
    n = normal / jnp.linalg.norm(normal, axis=-1, keepdims=True)
    d = jnp.asarray(distance)
    return jnp.concatenate([n, d[..., None], (support(g, n) - d)[..., None],
                            (radial(g, n) - d)[..., None]], axis=-1)


class MLP(nnx.Module):
    """depth hidden layers of `width`, normalised inputs and outputs."""

    def __init__(self, n_in: int, n_out: int, cfg: NetConfig, rngs: nnx.Rngs):
        dims = [n_in] + [cfg.width] * cfg.depth
        self.hidden = nnx.List([nnx.Linear(a, b, rngs=rngs) for a, b in zip(dims[:-1], dims[1:])])
        self.out = nnx.Linear(dims[-1], n_out, rngs=rngs)
        self.activation = cfg.activation
        f32 = jnp.float32  # explicit: under jax_enable_x64 the defaults would be float64
        self.x_mean, self.x_std = nnx.Variable(jnp.zeros(n_in, f32)), nnx.Variable(jnp.ones(n_in, f32))
        self.y_mean, self.y_std = nnx.Variable(jnp.zeros(n_out, f32)), nnx.Variable(jnp.ones(n_out, f32))

    def raw(self, x: jax.Array) -> jax.Array:
        """Output in normalised units (what the loss sees)."""
        act = ACTIVATIONS[self.activation]
        h = (x - self.x_mean[...]) / self.x_std[...]
        for layer in self.hidden:
            h = act(layer(h))
        return self.out(h)

    def __call__(self, x: jax.Array) -> jax.Array:
        return self.raw(x) * self.y_std[...] + self.y_mean[...]


class ContactNet(nnx.Module):
    """Classifier + regressor for one interaction kind ('pp' or 'pb') of one mesh (pp: a pair of
    meshes, B = A unless `faces_b` is given), with the meshes the features need."""

    def __init__(self, kind: str, cls: NetConfig, reg: NetConfig, rngs: nnx.Rngs,
                 vertices, faces, vertices_b=None, faces_b=None):
        if kind not in N_FEATURES:
            raise ValueError(f"unknown kind {kind!r}: use 'pp' or 'pb'")
        self.kind = kind
        self.verts_a = nnx.Variable(jnp.asarray(vertices, jnp.float32))
        self.faces_a = nnx.Variable(jnp.asarray(faces, jnp.int32))
        same = vertices_b is None
        self.verts_b = None if same else nnx.Variable(jnp.asarray(vertices_b, jnp.float32))
        self.faces_b = None if same else nnx.Variable(jnp.asarray(faces_b, jnp.int32))
        self.classifier = MLP(N_FEATURES[kind], 2, cls, rngs)
        self.regressor = MLP(N_FEATURES[kind], len(TARGETS[kind]), reg, rngs)

    def features(self, x: jax.Array) -> jax.Array:
        """Raw inputs (pp: position 3 + quaternion 4; pb: normal 3 + distance 1) -> features."""
        ga = MeshGeometry.of(self.verts_a[...], self.faces_a[...])
        if self.kind == "pp":
            gb = (None if self.verts_b is None
                  else MeshGeometry.of(self.verts_b[...], self.faces_b[...]))
            return pair_features(x[..., :3], x[..., 3:7], ga, gb)
        return plane_features(x[..., :3], x[..., 3], ga)

    def log_probs(self, feats: jax.Array) -> jax.Array:
        return jax.nn.log_softmax(self.classifier.raw(feats), axis=-1)

    def predict(self, feats: jax.Array) -> dict[str, jax.Array]:
        """Contact fields in the unit frame (same names as the exact geometry)."""
        p = jnp.exp(self.log_probs(feats)[..., 1])
        y = self.regressor(feats)
        out = {"flag": p, "volume": jnp.square(jnp.maximum(y[..., 0], 0.0)),
               "area": jnp.square(jnp.maximum(y[..., 1], 0.0)), "point": y[..., 2:5]}
        if self.kind == "pp":
            n = y[..., 5:8]
            out["normal"] = n / jnp.maximum(jnp.linalg.norm(n, axis=-1, keepdims=True), 1e-12)
        else:
            out["normal"] = feats[..., :3]  # a plane contact's normal is the plane's, exactly
        return out


def default_configs(kind: str) -> tuple[NetConfig, NetConfig]:
    """Table 1 sizes: classifier 5x32; regressor 5x128 (pp) or 5x64 (pb)."""
    return NetConfig(32, 5), NetConfig(128 if kind == "pp" else 64, 5)
