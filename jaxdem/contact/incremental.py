"""Incremental exact geometry: a pair's last manifold3d evaluation, expanded in the pose change.

Each neighbour slot keeps the exact fields of its last evaluation (A's unit frame) and the
relative pose (u0, q0) they were taken at. Between evaluations the overlap volume follows its
second-order expansion in the pose change z = (du, dtheta), with the exact gradient
J = (S, G - u0 x S) and the exact Hessian H that the Boolean gives (from the rim where the two
surfaces meet, `jaxdem.geometry.exact`):

    V = V0 + J . z + z . H z / 2,    dV/dz = J + H z,

(dtheta: B's rotation about its own centroid; G is about A's centroid, hence the u0 x S term).
Force and moment are the exact gradient of 1/2 kn V^2 of the expanded V: area |S| and normal
-S/|S| follow S = dV/du, the line of action passes through u + S x G_c / |S|^2 (G_c =
dV/dtheta) and a twist couple carries the moment's part along S (as for the potential nets),
so the motion between evaluations is conservative (docs/PHYSICS.md §3).

The error of V is third order in the pose change against the overlap depth, so a contact is
evaluated again once the largest displacement of B's surface relative to A since then,

    m = |du| + |dtheta| r_B,

exceeds `tol` times its depth 2 V0 / A0 (exact for a shallow lens); a separated candidate
once m reaches its gap (the meshes' distance at the evaluation, from manifold3d: before that it
cannot touch); every slot when it becomes a candidate. With tol = 0 every candidate is
evaluated every step and keeps the Boolean's fields (the exact backend).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ..quaternions import quat_conj, quat_mul

Array = jax.Array


def init_memory(slots: int, dtype) -> dict[str, Array]:
    """An empty memory of `slots` neighbour slots: nothing evaluated yet."""
    z = lambda *s: jnp.zeros((slots,) + s, dtype)  # noqa: E731
    return {"ok": jnp.zeros(slots, bool), "flag": jnp.zeros(slots, bool), "rel": z(3),
            "q": z(4).at[:, 0].set(1.0), "volume": z(), "area": z(), "point": z(3),
            "normal": z(3), "S": z(3), "G": z(3), "gap": z(), "H": z(6, 6)}


def rotation_vector(q: Array) -> Array:
    """Rotation vector (axis x angle) of unit quaternions (w, x, y, z), angle in [0, pi]."""
    q = jnp.where(q[..., :1] < 0, -q, q)
    s = jnp.linalg.norm(q[..., 1:], axis=-1, keepdims=True)
    angle = 2.0 * jnp.arctan2(s, q[..., :1])
    scale = jnp.where(s > 1e-12, angle / jnp.maximum(s, 1e-300), 2.0)
    return scale * q[..., 1:]


def pose_change(mem: dict, rel: Array, q_rel: Array) -> tuple[Array, Array]:
    """(du, dtheta) of B relative to A since each slot's evaluation, in A's unit frame."""
    return rel - mem["rel"], rotation_vector(quat_mul(q_rel, quat_conj(mem["q"])))


def motion(du: Array, dtheta: Array, reach: Array) -> Array:
    """Bound on the displacement of any point of B relative to A (unit frame); `reach`: B's
    bounding radius in A's units."""
    return jnp.linalg.norm(du, axis=-1) + jnp.linalg.norm(dtheta, axis=-1) * reach


def expanded(mem: dict, du: Array, dtheta: Array) -> tuple[Array, Array, Array]:
    """(V, dV/du, dV/dtheta) at the pose change (du, dtheta): V not below zero."""
    gc = mem["G"] - jnp.cross(mem["rel"], mem["S"])
    z = jnp.concatenate([du, dtheta], -1)
    hz = jnp.einsum("...ij,...j->...i", mem["H"], z)
    vol = mem["volume"] + jnp.sum(mem["S"] * du, -1) + jnp.sum(gc * dtheta, -1) + \
        0.5 * jnp.sum(z * hz, -1)
    return jnp.maximum(vol, 0.0), mem["S"] + hz[..., :3], gc + hz[..., 3:]


def due(mem: dict, candidate: Array, moved: Array, tol: float) -> Array:
    """Slots to evaluate again: new candidates, contacts moved beyond tol x depth, separated
    pairs moved as far as their gap (all candidates with tol = 0)."""
    if tol <= 0:
        return candidate
    depth = jnp.where(mem["area"] > 0, 2.0 * mem["volume"] / jnp.maximum(mem["area"], 1e-300), 0.0)
    stale = jnp.where(mem["flag"], moved > tol * depth, moved >= mem["gap"])
    return candidate & (~mem["ok"] | stale)


def refreshed(mem: dict, fresh: dict, at: Array, live: Array, rel: Array, q_rel: Array) -> dict:
    """The memory with the fresh fields of the buffer rows `at` (live ones) stored at their
    slots, taken at the current pose."""
    slots = mem["ok"].shape[0]
    dst = jnp.where(live, at, slots)  # padding rows: dropped
    out = {k: v.at[dst].set(fresh[k].astype(v.dtype), mode="drop") for k, v in mem.items()
           if k in fresh}
    return {**mem, **out, "ok": mem["ok"].at[dst].set(True, mode="drop"),
            "rel": mem["rel"].at[dst].set(rel[at], mode="drop"),
            "q": mem["q"].at[dst].set(q_rel[at], mode="drop")}


def current(mem: dict, candidate: Array, now: Array, du: Array, dtheta: Array,
            gradient: bool) -> dict[str, Array]:
    """Unit-frame fields of every slot: the volume as evaluated where evaluated `now`, else
    expanded; a slot that is no candidate is no contact. `gradient`: area, normal, point and
    twist from the expansion's gradient (S(du), G_c), so that force and moment are the exact
    gradient of 1/2 kn V^2 (point on the line of action nearest B's centroid, twist the moment
    the line cannot carry, as the potential nets give them); else the Boolean's fields as
    evaluated (the exact backend's), no twist."""
    vol, s, gc = expanded(mem, du, dtheta)
    vol = jnp.where(now, mem["volume"], vol)
    area = jnp.linalg.norm(s, axis=-1)
    flag = candidate & mem["flag"] & (now | ((vol > 0) & (area > 0)))
    if not gradient:
        return {"flag": flag, "volume": jnp.where(flag, vol, 0.0), "area": mem["area"],
                "point": mem["point"], "normal": mem["normal"], "twist": jnp.zeros_like(s)}
    a2 = jnp.where(area > 0, area ** 2, 1.0)[:, None]
    return {"flag": flag, "volume": jnp.where(flag, vol, 0.0), "area": area,
            "normal": -s / jnp.sqrt(a2), "point": mem["rel"] + du + jnp.cross(s, gc) / a2,
            "twist": jnp.sum(s * gc, -1, keepdims=True) * s / a2}


def forget(mem: dict, candidate: Array) -> dict:
    """Slots that are no candidate hold no evaluation (evaluated afresh when they become one)."""
    return {**mem, "ok": mem["ok"] & candidate}
