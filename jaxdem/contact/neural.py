"""The `neural` backend (the paper's NetDEM): contact nets in world coordinates.

Pairs of one kind (object species a, cue species b): B's pose in A's unit frame
(p = R_A^T (x_B - x_A) / d_A, q_rel = conj(q_A) q_B) -> candidates compacted into a buffer ->
base features and classifier there -> predicted contacts compacted into a second buffer -> the
patch features (nets that have them) and the regressor only there (docs/PHYSICS.md §4) ->
fields scaled back (V d^3, A d^2, point d) and rotated into the world. Planes: the wall's
solid side {(x - p_w) . n_w <= 0} seen from the particle is {y . n >= dist} with
n = -R^T n_w and dist = (x - p_w) . n_w / d; candidates (wall within the bounding sphere) are
compacted by the engine, so particles far from every wall cost nothing.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import nnx

from ..quaternions import quat_conj, quat_mul, quat_to_matrix
from .buffer import compact

Array = jax.Array


# the pose fed to padding rows (an absent pair's slot may give p = 0, whose features are NaN:
# harmless forward, but NaN gradients through the masked rows): B one d_eq away, unrotated
_IDLE = np.array([1.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0])


def world_fields(pred: dict, x_a: Array, rot_a: Array, d: Array) -> dict[str, Array]:
    """Fields in A's unit frame (V, A, point, normal) in the world: scaled by d_eq, rotated
    by A's orientation."""
    return {"volume": pred["volume"] * d ** 3, "area": pred["area"] * d ** 2,
            "point": x_a + jnp.einsum("...ij,...j->...i", rot_a, pred["point"]) * d[..., None],
            "normal": jnp.einsum("...ij,...j->...i", rot_a, pred["normal"])}


def relative_pose(x_a: Array, q_a: Array, x_b: Array, q_b: Array, d_a: Array) -> tuple[Array, Array]:
    """B's position in A's unit frame and q_rel = conj(q_A) q_B: the nets' (and host's) input."""
    rot_a = quat_to_matrix(q_a)
    rel = jnp.einsum("...ji,...j->...i", rot_a, x_b - x_a) / d_a[..., None]
    return rel, quat_mul(quat_conj(q_a), q_b)


def candidate_poses(x_a: Array, q_a: Array, x_b: Array, q_b: Array, d_a: Array, mask: Array,
                    cap: int, dtype) -> tuple[Array, Array, Array]:
    """The masked pairs compacted into `cap` rows: (their slots, live rows, the nets' raw
    inputs: B's pose in A's unit frame, an idle pose on padding rows)."""
    _, at, live = compact(mask, cap)
    rel, q_rel = relative_pose(x_a[at], q_a[at], x_b[at], q_b[at], d_a[at])
    idle = jnp.asarray(_IDLE, rel.dtype)  # typed: a float64 constant breaks float32 programs
    pose = jnp.where(live[:, None], jnp.concatenate([rel, q_rel], -1), idle)
    return at, live, pose.astype(dtype)


def contact_probability(graphdef, params, x_a: Array, q_a: Array, x_b: Array, q_b: Array,
                        d_a: Array, mask: Array, cap: int) -> Array:
    """The classifier's contact probability of each masked pair (P,), zero at the others:
    evaluated on the masked pairs compacted into `cap` rows."""
    net = nnx.merge(graphdef, params)
    at, live, pose = candidate_poses(x_a, q_a, x_b, q_b, d_a, mask, cap, net.table_a[...].dtype)
    p = jnp.exp(net.log_probs(net.features(pose, patch=False))[..., 1]).astype(x_a.dtype)
    return jnp.zeros(mask.shape[0], x_a.dtype).at[jnp.where(live, at, mask.shape[0])].set(
        p, mode="drop")


def pair_buffers(net) -> tuple[str, ...]:
    """The compacted buffers `pair_kind` fills for `net`: candidates and contacts, and the rows
    GJK decides for nets that detect by hull."""
    return ("candidates", "contacts") + (("hull",) if net.detect == "hull" else ())


def pair_kind(graphdef, params, x_a: Array, q_a: Array, x_b: Array, q_b: Array, d_a: Array,
              mask: Array, sure: Array, caps: tuple[int, ...], confidence: float = 0.0):
    """Predicted contacts of the masked pairs (P,) of one kind as a buffer of caps[1] rows:
    (world-frame fields, source slot of each row, live rows, low-confidence rows, and the rows
    each buffer needed: candidates, contacts, hull). Pairs in `sure` are contacts whatever the
    classifier says (inner spheres overlap); pairs whose verdict max(p, 1 - p) is below
    `confidence` are kept in the buffer too and flagged, for the exact fallback to decide. Nets
    that detect by rays (`ContactNet.detect`) keep the candidates the quadrature's coarse pass
    finds near overlap instead; none is unsure. Nets that detect by hull keep the classifier's
    unsure candidates too and let GJK decide them, in a buffer of caps[2] rows."""
    net = nnx.merge(graphdef, params)
    at_c, live_c, pose = candidate_poses(x_a, q_a, x_b, q_b, d_a, mask, caps[0],
                                         net.table_a[...].dtype)
    n_hull = jnp.zeros((), jnp.int32)
    if net.detect == "rays":  # the quadrature's coarse pass decides, on every candidate
        unsure = jnp.zeros_like(live_c)
        contact = live_c & (net.near(pose) | sure[at_c])
        _, at_k, live_k = compact(contact, caps[1])
        pred = net.regress(net.features(pose[at_k]))
        flag = live_k & (pred["volume"] > 0)
    else:
        feats = net.features(pose, patch=False)
        log_p = net.log_probs(feats)[..., 1]
        unsure = live_c & (jnp.abs(jnp.exp(log_p) - 0.5) < confidence - 0.5)
        ask = live_c & net.hull_unsure(log_p) if net.detect == "hull" else jnp.zeros_like(live_c)
        contact = live_c & ((log_p > jnp.log(0.5)) | sure[at_c] | unsure | ask)
        _, at_k, live_k = compact(contact, caps[1])
        pred = net.regress(net.with_patch(pose[at_k], feats[at_k]))
        flag = live_k & (pred["volume"] > 0)
        if net.detect == "hull":  # GJK decides the unsure rows (the inner spheres' stay sure)
            asked = live_k & ask[at_k] & ~sure[at_c[at_k]]
            n_hull = jnp.sum(asked)
            slot, at_h, live_h = compact(asked, caps[2])
            apart = live_h & ~net.hull_overlap(feats[at_k][at_h])
            flag = flag & ~jnp.zeros_like(flag).at[slot].set(apart, mode="drop")
    src = at_c[at_k]
    out = {k: v.astype(x_a.dtype) for k, v in
           world_fields(pred, x_a[src], quat_to_matrix(q_a[src]), d_a[src]).items()}
    out["flag"] = flag
    return (out, src, live_k, live_k & unsure[at_k],
            (jnp.sum(mask), jnp.sum(contact), n_hull))


def plane_rows(graphdef, params, x: Array, q: Array, d: Array, wall_x: Array,
               wall_n: Array) -> dict[str, Array]:
    """Fields of particle-wall rows (flat (M,) arrays, one shape); normal from particle to wall."""
    net = nnx.merge(graphdef, params)
    rot = quat_to_matrix(q)
    n_body = -jnp.einsum("...ji,...j->...i", rot, wall_n)
    dist = jnp.sum((x - wall_x) * wall_n, -1) / d
    pred = net.predict(net.features(jnp.concatenate([n_body, dist[..., None]], -1).astype(
        net.table_a[...].dtype)))
    out = {k: v.astype(x.dtype) for k, v in world_fields(pred, x, rot, d).items() if k != "normal"}
    out["flag"] = (pred["flag"] > 0.5) & (pred["volume"] > 0)
    out["p"] = pred["flag"].astype(x.dtype)  # the classifier's probability (confidence checks)
    return out


def pair_potential(graphdef, params, x_a: Array, q_a: Array, x_b: Array, q_b: Array, d_a: Array,
                   mask: Array, cap: int):
    """Contacts of the masked pairs (P,) of one kind from a potential net (nets/potential.py),
    as a buffer of `cap` candidate rows: (world-frame fields with the twist vector T, whose
    couple -k_n V T on B completes the potential's exact moment; source slot of each row; live
    rows; candidates counted; contacts counted). Every candidate is evaluated (no classifier):
    s < 0 is no contact."""
    net = nnx.merge(graphdef, params)
    _, at, live = compact(mask, cap)
    rel, q_rel = relative_pose(x_a[at], q_a[at], x_b[at], q_b[at], d_a[at])
    idle = jnp.asarray(_IDLE, rel.dtype)  # typed: a float64 constant breaks float32 programs
    pose = jnp.where(live[:, None], jnp.concatenate([rel, q_rel], -1), idle)
    f = net.fields(pose.astype(net.table_a[...].dtype))
    f = {k: v.astype(x_a.dtype) for k, v in f.items()}
    rot, d = quat_to_matrix(q_a[at]), d_a[at]
    out = world_fields(f, x_a[at], rot, d)
    out["twist"] = jnp.einsum("...ij,...j->...i", rot, f["twist"]) * (d ** 3)[:, None]
    contact = live & (f["s"] > 0)
    out["flag"] = contact
    return out, at, live, jnp.sum(mask), jnp.sum(contact)
