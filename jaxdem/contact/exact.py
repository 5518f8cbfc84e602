"""The `exact` backend (the paper's GeoDEM).

Pairs: manifold3d Booleans through one `jax.pure_callback` per step for all candidate pairs of
all kinds, spread over the worker processes of `jaxdem.geometry`. Candidates are the neighbour-list
pairs that pass the bounding-sphere test; only those are computed on the host. Fields come back
in B-in-A unit coordinates and are scaled and rotated as in the neural backend. Not
differentiable: S and G are the exact derivatives of the volume, but the force kn V A n also
needs those of the area, normal and contact point, which the Booleans do not give; a derivative
through the callback raises `NotDifferentiable` naming the differentiable backends.
Planes: the mesh clipped by the wall in pure JAX (`clip.py`), exact to round-off, on the rows
the engine compacts (particle-wall entries within a bounding radius).
"""

from __future__ import annotations

from functools import lru_cache

import jax
import jax.numpy as jnp
import numpy as np

from ..geometry import exact_pair_contacts, exact_pair_expansions
from ..quaternions import quat_to_matrix
from ..shapes import Shape
from .clip import clip_rows, surface_patches
from .neural import relative_pose

Array = jax.Array
# Results cross the host boundary in float32: jax.enable_x64 is thread-local and the callback
# runs on another thread, where float64 returns would be refused; unit-frame fields need no more.
CALLBACK_DTYPE = np.float32
NAMES = ("flag", "volume", "area", "point", "normal")
FIELDS = NAMES + ("S", "G", "gap", "H")  # what an incremental evaluation keeps
TRAILING = {"point": (3,), "normal": (3,), "S": (3,), "G": (3,), "H": (6, 6)}


def _host(kinds: tuple, workers: int, dtype, search: float):
    """The host function of one call: unit-frame fields of the live rows, zero elsewhere;
    with search > 0 also S, G, the Hessian H of V and the gap of the rows without contact
    (capped at search)."""
    names = FIELDS if search > 0 else NAMES

    def run(rel, q_rel, kind, live):
        rel, q_rel = np.asarray(rel).reshape(-1, 3), np.asarray(q_rel).reshape(-1, 4)
        kind, live = np.asarray(kind).reshape(-1), np.asarray(live, bool).reshape(-1)
        out = {n: np.zeros((len(live),) + TRAILING.get(n, ()), bool if n == "flag" else float)
               for n in names}
        for k, spec in enumerate(kinds):
            sel = np.flatnonzero(live & (kind == k))
            if spec is None or not len(sel):
                continue
            shape_a, shape_b, scale = spec
            if search > 0:
                g, out["gap"][sel], out["H"][sel] = exact_pair_expansions(
                    shape_a, shape_b, rel[sel], q_rel[sel], scale_b=scale, search=search,
                    workers=workers)
            else:
                g = exact_pair_contacts(shape_a, shape_b, rel[sel], q_rel[sel], scale_b=scale,
                                        workers=workers)
            for name in names:
                if name not in ("gap", "H"):
                    out[name][sel] = getattr(g, name)
        return tuple(out[n].astype(bool if n == "flag" else dtype) for n in names)
    return run


class NotDifferentiable(TypeError):
    """A derivative was asked of exact (manifold3d) pair geometry."""


MESSAGE = ("the exact backend's pair geometry comes from manifold3d through a host callback and "
           "has no derivative (S and G give dV, but the force kn V A n also needs dA, dn and the "
           "contact point's): differentiate a run with backend='neural' and fallback=None, or "
           "with analytic spheres")


def _host_call(host, shapes, rel, q_rel, kind, live):
    """The batched host call, with a JVP rule that refuses by name (not JAX's generic error)."""
    @jax.custom_jvp
    def call(rel, q_rel):
        return jax.pure_callback(host, shapes, rel, q_rel, kind, live, vmap_method="broadcast_all")

    @call.defjvp
    def _refuse(primals, tangents):
        raise NotDifferentiable(MESSAGE)

    return call(rel, q_rel)


def unit_fields(kinds: tuple, workers: int, rel: Array, q_rel: Array, kind: Array, live: Array,
                search: float = 0.0) -> dict[str, Array]:
    """Exact fields of the live rows (R,) in A's unit frame, from one host call: flag, volume,
    area, point, normal; with search > 0 also S, G (dV/du, dV/dtheta), the Hessian H of V in
    (du, dtheta) and the gap of the rows without contact, capped at `search`. kinds[k]: (shape A, shape B, d_B / d_A) of kind k,
    None where another kernel serves it."""
    names = FIELDS if search > 0 else NAMES
    r, f, c = live.shape, rel.dtype, CALLBACK_DTYPE
    shapes = tuple(jax.ShapeDtypeStruct(r + TRAILING.get(n, ()), bool if n == "flag" else c)
                   for n in names)
    out = _host_call(_host(kinds, workers, c, search), shapes, rel, q_rel, kind, live)
    return {n: a.astype(f) if a.dtype != bool else a & live for n, a in zip(names, out)}


def to_world(g: dict[str, Array], x_a: Array, q_a: Array, d_a: Array) -> dict[str, Array]:
    """World-frame flag, volume, area, point, normal (and twist, if given) of unit-frame
    fields (A's frame)."""
    rot_a = quat_to_matrix(q_a)
    rotate = lambda v: jnp.einsum("...ij,...j->...i", rot_a, v)  # noqa: E731
    out = {"flag": g["flag"], "volume": g["volume"] * d_a ** 3, "area": g["area"] * d_a ** 2,
           "point": x_a + rotate(g["point"]) * d_a[..., None], "normal": rotate(g["normal"])}
    if "twist" in g:
        out["twist"] = rotate(g["twist"]) * (d_a ** 3)[..., None]
    return out


def pair_geometry(static, x_a: Array, q_a: Array, x_b: Array, q_b: Array, d_a: Array,
                  kind: Array, candidate: Array) -> dict[str, Array]:
    """World-frame exact fields of candidate pairs (P,); static = (kinds, workers) with kinds
    a tuple of (shape A, shape B, d_B / d_A) indexed by `kind`."""
    kinds, workers = static
    rel, q_rel = relative_pose(x_a, q_a, x_b, q_b, d_a)
    return to_world(unit_fields(kinds, workers, rel, q_rel, kind, candidate), x_a, q_a, d_a)


@lru_cache(maxsize=16)
def patches(shape: Shape) -> tuple:
    """The shape's surface patches for wall clipping (`clip.surface_patches`), made once."""
    return surface_patches(np.asarray(shape.vertices), np.asarray(shape.faces))


def plane_rows(shape: Shape, x: Array, q: Array, d: Array, wall_x: Array, wall_n: Array,
               live: Array, cap: int) -> dict[str, Array]:
    """Exact fields of the live particle-wall rows (flat (M,) arrays, one shape) by mesh
    clipping of their surface patches that reach into the wall, compacted into `cap` entries,
    and `hit`, their number (exact while hit <= cap)."""
    rot = quat_to_matrix(q)
    n_body = -jnp.einsum("...ji,...j->...i", rot, wall_n)
    dist = jnp.sum((x - wall_x) * wall_n, -1) / d
    g = clip_rows(jnp.asarray(shape.vertices, x.dtype), patches(shape), n_body, dist, live, cap)
    return {"flag": g["flag"], "volume": g["volume"] * d ** 3, "area": g["area"] * d ** 2,
            "point": x + jnp.einsum("...ij,...j->...i", rot, g["point"]) * d[..., None],
            "hit": g["hit"]}
