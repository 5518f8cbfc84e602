"""The `exact` backend (the paper's GeoDEM): manifold3d Booleans through one `jax.pure_callback`
per step for all candidate pairs, spread over the worker processes of `jaxdem.geometry`.

Candidates are the neighbour-list pairs that pass the bounding-sphere test; only those reach the
host. Fields come back in B-in-A unit coordinates and are scaled and rotated as in the neural
backend. Not differentiable (a custom JVP from S and G is future work).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from ..quaternions import quat_conj, quat_mul, quat_to_matrix
from ..geometry import exact_pair_contacts
from ..shapes import Shape

Array = jax.Array
# Results cross the host boundary in float32: jax.enable_x64 is thread-local and the callback
# runs on another thread, where float64 returns would be refused; unit-frame fields need no more.
CALLBACK_DTYPE = np.float32


def _host(shape: Shape, workers: int, dtype):
    def run(rel, q_rel, cand):
        rel, q_rel, cand = np.asarray(rel), np.asarray(q_rel), np.asarray(cand, bool)
        shp = cand.shape
        rel, q_rel, cand = rel.reshape(-1, 3), q_rel.reshape(-1, 4), cand.reshape(-1)
        out = {"flag": np.zeros(len(cand), bool), "volume": np.zeros(len(cand)),
               "area": np.zeros(len(cand)), "point": np.zeros((len(cand), 3)),
               "normal": np.zeros((len(cand), 3))}
        k = np.flatnonzero(cand)
        if len(k):
            g = exact_pair_contacts(shape, shape, rel[k], q_rel[k], workers=workers)
            for name in out:
                out[name][k] = getattr(g, name)
        return tuple(out[n].reshape(shp + out[n].shape[1:]).astype(
            bool if n == "flag" else dtype) for n in ("flag", "volume", "area", "point", "normal"))
    return run


def pair_geometry(shape: Shape, workers: int, x_a: Array, q_a: Array, x_b: Array, q_b: Array,
                  d: Array, candidate: Array) -> tuple[dict[str, Array], Array]:
    """World-frame exact fields of candidate pairs (P,) of one shape and size d."""
    rot_a = quat_to_matrix(q_a)
    rel = jnp.einsum("...ji,...j->...i", rot_a, x_b - x_a) / d[..., None]
    q_rel = quat_mul(quat_conj(q_a), q_b)
    p, f, c = candidate.shape, x_a.dtype, CALLBACK_DTYPE
    shapes = (jax.ShapeDtypeStruct(p, bool), jax.ShapeDtypeStruct(p, c), jax.ShapeDtypeStruct(p, c),
              jax.ShapeDtypeStruct(p + (3,), c), jax.ShapeDtypeStruct(p + (3,), c))
    flag, vol, area, point, normal = (
        a.astype(f) if a.dtype != bool else a for a in jax.pure_callback(
            _host(shape, workers, c), shapes, rel, q_rel, candidate, vmap_method="broadcast_all"))
    out = {"flag": flag & candidate, "volume": vol * d ** 3, "area": area * d ** 2,
           "point": x_a + jnp.einsum("...ij,...j->...i", rot_a, point) * d[..., None],
           "normal": jnp.einsum("...ij,...j->...i", rot_a, normal)}
    return out, jnp.sum(out["flag"])


def _host_plane(shape: Shape, workers: int, dtype):
    from ..geometry import exact_plane_contacts

    def run(n_body, dist):
        n_body, dist = np.asarray(n_body), np.asarray(dist)
        shp = dist.shape
        g = exact_plane_contacts(shape, n_body.reshape(-1, 3), dist.reshape(-1), workers=workers)
        return (np.asarray(g.flag, bool).reshape(shp), g.volume.reshape(shp).astype(dtype),
                g.area.reshape(shp).astype(dtype), g.point.reshape(shp + (3,)).astype(dtype))
    return run


def plane_geometry(shape: Shape, workers: int, x: Array, q: Array, d: Array, wall_x: Array,
                   wall_n: Array) -> dict[str, Array]:
    """Exact particle-wall fields (broadcast shapes (..., 3)); normal from particle to wall.
    Through the host like the pairs (a pure-JAX mesh clipping is future work)."""
    rot = quat_to_matrix(q)
    n_body = -jnp.einsum("...ji,...j->...i", rot, wall_n)
    dist = jnp.sum((x - wall_x) * wall_n, -1) / d
    shp, f, c = dist.shape, x.dtype, CALLBACK_DTYPE
    shapes = (jax.ShapeDtypeStruct(shp, bool), jax.ShapeDtypeStruct(shp, c),
              jax.ShapeDtypeStruct(shp, c), jax.ShapeDtypeStruct(shp + (3,), c))
    flag, vol, area, point = (
        a.astype(f) if a.dtype != bool else a for a in jax.pure_callback(
            _host_plane(shape, workers, c), shapes, jnp.broadcast_to(n_body, shp + (3,)), dist,
            vmap_method="broadcast_all"))
    return {"flag": flag, "volume": vol * d ** 3, "area": area * d ** 2,
            "point": x + jnp.einsum("...ij,...j->...i", rot, point) * d[..., None],
            "normal": jnp.broadcast_to(-wall_n, shp + (3,)).astype(f)}
