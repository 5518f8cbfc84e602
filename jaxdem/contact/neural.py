"""The `neural` backend (the paper's NetDEM): contact nets in world coordinates.

Pairs of one kind (object species a, cue species b): B's pose in A's unit frame
(p = R_A^T (x_B - x_A) / d_A, q_rel = conj(q_A) q_B) -> candidates compacted into a buffer ->
features and classifier there -> predicted contacts compacted into a second buffer -> the
regressor only there (DESIGN §4) -> fields scaled back (V d^3, A d^2, point d) and rotated into
the world. Planes: the wall's solid side {(x - p_w) . n_w <= 0} seen from the particle is
{y . n >= dist} with n = -R^T n_w and dist = (x - p_w) . n_w / d; candidates (wall within the
bounding sphere) are compacted, so particles far from every wall cost nothing.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import nnx

from ..quaternions import quat_conj, quat_mul, quat_to_matrix
from .buffer import compact, scatter

Array = jax.Array


def _fields(pred: dict, x_a: Array, rot_a: Array, d: Array) -> dict[str, Array]:
    return {"volume": pred["volume"] * d ** 3, "area": pred["area"] * d ** 2,
            "point": x_a + jnp.einsum("...ij,...j->...i", rot_a, pred["point"]) * d[..., None],
            "normal": jnp.einsum("...ij,...j->...i", rot_a, pred["normal"])}


def relative_pose(x_a: Array, q_a: Array, x_b: Array, q_b: Array, d_a: Array) -> tuple[Array, Array]:
    """B's position in A's unit frame and q_rel = conj(q_A) q_B: the nets' (and host's) input."""
    rot_a = quat_to_matrix(q_a)
    rel = jnp.einsum("...ji,...j->...i", rot_a, x_b - x_a) / d_a[..., None]
    return rel, quat_mul(quat_conj(q_a), q_b)


def pair_kind(graphdef, params, x_a: Array, q_a: Array, x_b: Array, q_b: Array, d_a: Array,
              mask: Array, caps: tuple[int, int]) -> tuple[dict[str, Array], Array, Array]:
    """World-frame fields of the masked pairs (P,) of one kind; returns the fields (zero where no
    contact), the candidates and the predicted contacts counted (above caps: overflow)."""
    net = nnx.merge(graphdef, params)
    dt, f, p = net.table_a[...].dtype, x_a.dtype, mask.shape[0]
    slot_c, at_c, live_c = compact(mask, caps[0])
    rel, q_rel = relative_pose(x_a[at_c], q_a[at_c], x_b[at_c], q_b[at_c], d_a[at_c])
    feats = net.features(jnp.concatenate([rel, q_rel], -1).astype(dt))
    contact = live_c & (net.log_probs(feats)[..., 1] > jnp.log(0.5))
    slot_k, at_k, live_k = compact(contact, caps[1])
    pred = net.predict(feats[at_k])
    src = at_c[at_k]
    out = _fields(pred, x_a[src], quat_to_matrix(q_a[src]), d_a[src])
    out["flag"] = live_k & (pred["volume"] > 0)
    full = scatter(out, jnp.where(live_k, slot_c[at_k], p), live_k, p, f)
    return full, jnp.sum(mask), jnp.sum(contact)


def plane_geometry(graphdef, params, x: Array, q: Array, d: Array, wall_x: Array, wall_n: Array,
                   mask: Array, capacity: int) -> tuple[dict[str, Array], Array]:
    """Fields of the masked particle-wall entries (flat (M,) arrays, one species); normal from
    particle to wall. Returns the fields and the number of masked entries."""
    net = nnx.merge(graphdef, params)
    dt, f, m = net.table_a[...].dtype, x.dtype, mask.shape[0]
    slot, at, live = compact(mask, capacity)
    xs, ws, ns, ds = x[at], wall_x[at], wall_n[at], d[at]
    rot = quat_to_matrix(q[at])
    n_body = -jnp.einsum("...ji,...j->...i", rot, ns)
    dist = jnp.sum((xs - ws) * ns, -1) / ds
    pred = net.predict(net.features(jnp.concatenate([n_body, dist[..., None]], -1).astype(dt)))
    out = _fields(pred, xs, rot, ds)
    del out["normal"]
    out["flag"] = (pred["flag"] > 0.5) & (pred["volume"] > 0)
    return scatter(out, slot, live, m, f), jnp.sum(mask)
