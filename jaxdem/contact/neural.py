"""The `neural` backend (the paper's NetDEM): contact nets in world coordinates.

Pairs: B's pose in A's unit frame (p = R_A^T (x_B - x_A) / d, q_rel = conj(q_A) q_B) -> the
classifier on every candidate -> compaction of the predicted contacts into a fixed-capacity
buffer -> the regressor only there (DESIGN §4) -> fields scaled back (V d^3, A d^2, point d) and
rotated into the world. Planes: the wall's solid side {(x - p_w) . n_w <= 0} seen from the
particle is {y . n >= dist} with n = -R^T n_w and dist = (x - p_w) . n_w / d.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import nnx

from ..quaternions import quat_conj, quat_mul, quat_to_matrix

Array = jax.Array


def _fields(pred: dict, x_a: Array, rot_a: Array, d: Array) -> dict[str, Array]:
    return {"volume": pred["volume"] * d ** 3, "area": pred["area"] * d ** 2,
            "point": x_a + jnp.einsum("...ij,...j->...i", rot_a, pred["point"]) * d[..., None],
            "normal": jnp.einsum("...ij,...j->...i", rot_a, pred["normal"])}


def pair_geometry(graphdef, params, x_a: Array, q_a: Array, x_b: Array, q_b: Array, d: Array,
                  candidate: Array, capacity: int) -> tuple[dict[str, Array], Array]:
    """World-frame fields of candidate pairs (P,) of one shape and size d; returns the fields
    (zero where no contact) and the number of predicted contacts (> capacity: overflow)."""
    net = nnx.merge(graphdef, params)
    dt = net.table_a[...].dtype
    rot_a = quat_to_matrix(q_a)
    rel = jnp.einsum("...ji,...j->...i", rot_a, x_b - x_a) / d[..., None]
    q_rel = quat_mul(quat_conj(q_a), q_b)
    feats = net.features(jnp.concatenate([rel, q_rel], -1).astype(dt))
    contact = candidate & (net.log_probs(feats)[..., 1] > jnp.log(0.5))
    count = jnp.sum(contact)
    (slot,) = jnp.nonzero(contact, size=capacity, fill_value=contact.shape[0])
    safe = jnp.minimum(slot, contact.shape[0] - 1)
    pred = net.predict(feats[safe])
    out = _fields(pred, x_a[safe], rot_a[safe], d[safe])
    live = (slot < contact.shape[0])[:, None]
    full = {k: jnp.zeros(contact.shape + v.shape[1:], x_a.dtype).at[slot].set(
        jnp.where(live if v.ndim > 1 else live[:, 0], v, 0.0).astype(x_a.dtype), mode="drop")
        for k, v in out.items()}
    full["flag"] = jnp.zeros(contact.shape, bool).at[slot].set(live[:, 0], mode="drop")
    full["flag"] = full["flag"] & (full["volume"] > 0)
    return full, count


def plane_geometry(graphdef, params, x: Array, q: Array, d: Array, wall_x: Array,
                   wall_n: Array) -> dict[str, Array]:
    """Fields of particle-wall pairs (broadcast shapes (..., 3)); normal from particle to wall."""
    net = nnx.merge(graphdef, params)
    dt = net.table_a[...].dtype
    rot = quat_to_matrix(q)
    n_body = -jnp.einsum("...ji,...j->...i", rot, wall_n)
    dist = jnp.sum((x - wall_x) * wall_n, -1) / d
    feats = net.features(jnp.concatenate([n_body, dist[..., None]], -1).astype(dt))
    pred = net.predict(feats)
    out = {k: v.astype(x.dtype) for k, v in _fields(pred, x, rot, d).items()}
    out["normal"] = jnp.broadcast_to(-wall_n, out["point"].shape).astype(x.dtype)
    out["flag"] = (pred["flag"] > 0.5) & (out["volume"] > 0)
    for k in ("volume", "area"):
        out[k] = jnp.where(out["flag"], out[k], 0.0)
    return out
