"""Energy-conserving neural contact: a potential net whose gradient gives the contact geometry.

The net predicts a signed root volume s(pose) of B's pose in A's unit frame, and the overlap is
V = max(s, 0)^2. The exact derivatives of the overlap (docs/PHYSICS.md §2) are dV/du_B = S and
dV/dtheta_B = G, so everything the contact law needs follows from s and its gradient:

    S = 2 s+ ds/dp,   G_c = 2 s+ ds/dtheta   (theta: a small rotation of B about its centroid),
    area = |S|,   normal = -S / |S|,   line of action through B's centroid + S x G_c / |S|^2,

and the forces and moments of the potential w = 1/2 k_n V^2 are its exact gradient: the normal
force field is conservative by construction, and the moment's twist about the normal (the part a
force on the line of action cannot carry) is kept as a couple. For small overlaps s behaves like a
signed penetration depth (|S| / (2 sqrt V) stays near 0.8 over the sand data), so V = s+^2 starts
smoothly (w ~ s^4) and s < 0 is a non-contact: no classifier is needed.

Training (a Sobolev loss, in units of the targets' spread): on contacts (s - sqrt V)^2 and
|ds/dp - S / (2 sqrt V)|^2, |ds/dtheta - G_c / (2 sqrt V)|^2; on non-contacts max(s, 0)^2.
The dataset stores G about A's centroid; about B's centroid p it is G_c = G - p x S.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import nnx

from ..data import Dataset
from ..numerics import safe_norm
from ..quaternions import quat_mul
from .features import N_FEATURES, pair_features, pair_table
from .model import MLP, NetConfig
from .training import _ckpt_io, _save_train_state, split_indices


class PotentialNet(nnx.Module):
    """Signed root volume s(pose) of a pair kind; `kind` is 'pp' (walls keep their regressor)."""

    def __init__(self, cfg: NetConfig, rngs: nnx.Rngs, table, table_b=None):
        self.kind = "pp"
        self.table_a = nnx.Variable(jnp.asarray(table, jnp.float32))
        self.table_b = None if table_b is None else nnx.Variable(jnp.asarray(table_b, jnp.float32))
        self.potential = MLP(N_FEATURES["pp"], 1, cfg, rngs)

    def features(self, x: jax.Array) -> jax.Array:
        tb = None if self.table_b is None else self.table_b[...]
        return pair_features(x[..., :3], x[..., 3:7], self.table_a[...], tb)

    def signed(self, pose: jax.Array) -> jax.Array:
        """s of raw poses (..., 7): position of B in A's unit frame and q_rel."""
        return self.potential(self.features(pose))[..., 0]

    def gradients(self, pose: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
        """(s, ds/dp, ds/dtheta) of poses (M, 7); theta rotates B about its centroid in A's
        frame (q_rel -> q_rel + 1/2 (0, theta) q_rel)."""
        def one(p, q, th):
            dq = 0.5 * quat_mul(jnp.concatenate([jnp.zeros(1, th.dtype), th]), q)
            return self.signed(jnp.concatenate([p, q + dq]))

        grad = jax.vmap(jax.value_and_grad(one, argnums=(0, 2)))
        s, (gp, gt) = grad(pose[:, :3], pose[:, 3:7], jnp.zeros_like(pose[:, :3]))
        return s, gp, gt

    def fields(self, pose: jax.Array) -> dict[str, jax.Array]:
        """Contact fields in A's unit frame: volume, S, G_c (about B's centroid), area, normal
        (A -> B), point (on the line of action, nearest B's centroid) and the twist couple's
        axis component (G_c . S / |S|^2, times S: the moment the line of action cannot carry)."""
        s, gp, gt = self.gradients(pose)
        sp = jnp.maximum(s, 0.0)
        S, Gc = 2.0 * sp[:, None] * gp, 2.0 * sp[:, None] * gt
        area = safe_norm(S)
        a2 = jnp.where(area > 0, area ** 2, 1.0)[:, None]
        return {"volume": sp ** 2, "S": S, "G": Gc, "area": area, "normal": -S / jnp.where(
                    area > 0, area, 1.0)[:, None],
                "point": pose[:, :3] + jnp.cross(S, Gc) / a2,
                "twist": jnp.sum(S * Gc, -1, keepdims=True) * S / a2, "s": s}


@dataclass(frozen=True)
class PotentialConfig:
    """Training of a potential net (Adam, cosine schedule, early stopping on held-out loss)."""

    net: NetConfig = NetConfig(64, 3, "silu")
    epochs: int = 30
    batch_size: int = 512
    lr: float = 3e-3
    lr_final: float = 1e-5
    holdout: float = 0.1
    patience: int = 6
    seed: int = 0
    grad_weight: float = 1.0  # weight of the gradient (S, G) terms against the value term

    def to_dict(self) -> dict:
        return asdict(self)


def targets(ds: Dataset) -> dict[str, np.ndarray]:
    """Float32 training arrays: pose, flag, sqrt V, and the targets of ds/dp and ds/dtheta."""
    o = ds.outputs
    p = ds.inputs[:, :3]
    root = np.sqrt(o["volume"])
    inv = np.where(o["flag"], 0.5 / np.maximum(root, 1e-12), 0.0)[:, None]
    gc = o["G"] - np.cross(p, o["S"])
    f32 = lambda a: np.asarray(a, np.float32)  # noqa: E731
    return {"pose": f32(ds.inputs), "flag": f32(o["flag"]), "root": f32(root),
            "gp": f32(o["S"] * inv), "gt": f32(gc * inv)}


def _scales(t: dict[str, np.ndarray]) -> dict[str, float]:
    c = t["flag"] > 0
    return {"root": float(t["root"][c].std()) + 1e-6,
            "gp": float(np.sqrt(np.mean(t["gp"][c] ** 2))) + 1e-6,
            "gt": float(np.sqrt(np.mean(t["gt"][c] ** 2))) + 1e-6}


def _loss(params, gdef, rest, batch: dict, scales: dict, grad_weight: float):
    """Sobolev loss on a batch and its parts (value, dS, dG, non-contact)."""
    net = nnx.merge(gdef, params, rest)
    s, gp, gt = net.gradients(batch["pose"])
    c = batch["flag"]
    nc = jnp.maximum(jnp.sum(c), 1.0)
    val = jnp.sum(c * jnp.square((s - batch["root"]) / scales["root"])) / nc
    d_s = jnp.sum(c * jnp.sum(jnp.square((gp - batch["gp"]) / scales["gp"]), -1)) / (3 * nc)
    d_g = jnp.sum(c * jnp.sum(jnp.square((gt - batch["gt"]) / scales["gt"]), -1)) / (3 * nc)
    off = jnp.sum((1 - c) * jnp.square(jnp.maximum(s, 0.0) / scales["root"])) / jnp.maximum(
        jnp.sum(1 - c), 1.0)
    total = val + off + grad_weight * (d_s + d_g)
    return total, jnp.stack([val, d_s, d_g, off])


def _normalise(net: PotentialNet, pose: np.ndarray, scale: float) -> None:
    from .training import features as featurise

    f = featurise(net, pose)
    net.potential.x_mean[...] = jnp.asarray(f.mean(0))
    net.potential.x_std[...] = jnp.asarray(f.std(0) + 1e-6)
    net.potential.y_mean[...] = jnp.zeros(1, jnp.float32)  # s = 0 stays the contact boundary
    net.potential.y_std[...] = jnp.full(1, scale, jnp.float32)


def train_potential(ds: Dataset, cfg: PotentialConfig = PotentialConfig(),
                    ckpt: str | Path | None = None, progress: bool = True, log=print
                    ) -> tuple[PotentialNet, dict[str, Any]]:
    """Train a potential net on pp data with S and G; resumes from `ckpt` if it holds a run."""
    if ds.kind != "pp":
        raise ValueError("a potential net is a particle-particle model: train it on pp data "
                         "(walls keep the regressor)")
    t = targets(ds)
    net = PotentialNet(cfg.net, nnx.Rngs(cfg.seed), *pair_table(ds.shape, ds.shape_b, ds.scale_b))
    tr, va = split_indices(len(t["pose"]), cfg.holdout, cfg.seed)
    scales = _scales({k: v[tr] for k, v in t.items()})
    _normalise(net, t["pose"][tr], scales["root"])
    gdef, params, rest = nnx.split(net, nnx.Param, ...)
    n_batches = len(tr) // cfg.batch_size
    if n_batches == 0:
        raise ValueError(f"{len(tr)} training samples are fewer than one batch of {cfg.batch_size}")
    tx = optax.adam(optax.cosine_decay_schedule(cfg.lr, cfg.epochs * n_batches, cfg.lr_final / cfg.lr))
    opt_state = tx.init(params)
    state = {"epoch": 0, "best": float("inf"), "bad": 0, "history": []}
    best = params
    ckpt = Path(ckpt).resolve() if ckpt else None
    if ckpt and (ckpt / "train_state.json").exists():
        state = json.loads((ckpt / "train_state.json").read_text())
        got = _ckpt_io().restore(ckpt / "train_ckpt", {"params": params, "opt": opt_state,
                                                       "best_cls": params, "best_reg": params})
        params, opt_state, best = got["params"], got["opt"], got["best_reg"]
        log(f"resumed from {ckpt} at epoch {state['epoch']}")

    @jax.jit
    def run_epoch(params, opt_state, batches):
        def body(carry, batch):
            p, s = carry
            (loss, _), g = jax.value_and_grad(_loss, has_aux=True)(p, gdef, rest, batch, scales,
                                                                   cfg.grad_weight)
            u, s = tx.update(g, s, p)
            return (optax.apply_updates(p, u), s), loss
        (params, opt_state), losses = jax.lax.scan(body, (params, opt_state), batches)
        return params, opt_state, losses.mean()

    val = {k: jnp.asarray(v[va]) for k, v in t.items()}
    val_loss = jax.jit(lambda p, v: _loss(p, gdef, rest, v, scales, cfg.grad_weight))
    while state["epoch"] < cfg.epochs and state["bad"] < cfg.patience:
        t0 = time.perf_counter()
        rng = np.random.default_rng([cfg.seed, state["epoch"]])
        idx = rng.permutation(tr)[: n_batches * cfg.batch_size].reshape(n_batches, -1)
        params, opt_state, tl = run_epoch(params, opt_state, {k: v[idx] for k, v in t.items()})
        vl, parts = val_loss(params, val)
        rec = {"epoch": state["epoch"] + 1, "train_loss": float(tl), "val_loss": float(vl),
               **{f"val_{k}": float(x) for k, x in zip(("value", "S", "G", "off"), parts)},
               "seconds": time.perf_counter() - t0}
        state["history"].append(rec)
        state["epoch"] += 1
        if rec["val_loss"] < state["best"]:
            state["best"], state["bad"], best = rec["val_loss"], 0, params
        else:
            state["bad"] += 1
        if ckpt:
            _save_train_state(ckpt, params, opt_state, {"cls": best, "reg": best}, state)
        if progress:
            log(f"epoch {rec['epoch']}: train {rec['train_loss']:.4f} held-out {rec['val_loss']:.4f} "
                f"(value {rec['val_value']:.4f}, S {rec['val_S']:.4f}, G {rec['val_G']:.4f}, "
                f"non-contact {rec['val_off']:.4f}) {rec['seconds']:.1f} s")
    net = nnx.merge(gdef, best, rest)
    info = {"config": {**cfg.to_dict(), "net": cfg.net.to_dict()}, "epochs_run": state["epoch"],
            "best_val_loss": state["best"], "scales": scales, "history": state["history"],
            "stopped_early": state["bad"] >= cfg.patience, "train_samples": int(len(tr)),
            "holdout_samples": int(len(va)),
            "data": {k: ds.meta[k] for k in ("kind", "seed", "samples", "sampler_version",
                                             "shape_hash", "n_vertices", "parts") if k in ds.meta}}
    return net, info


def evaluate_potential(net: PotentialNet, ds: Dataset, chunk: int = 8192) -> dict[str, Any]:
    """Accuracy (%) of the sign of s as a contact classifier, and on true contacts the MAE of
    the fields the regressor also predicts (unit frame), plus the relative errors of S and G."""
    fn = jax.jit(net.fields)
    pose = np.asarray(ds.inputs, np.float32)
    n = len(pose)
    pad = np.concatenate([pose, np.repeat(pose[:1], -n % chunk, 0)])
    got = [jax.tree.map(np.asarray, fn(jnp.asarray(pad[i:i + chunk]))) for i in range(0, len(pad), chunk)]
    got = {k: np.concatenate([g[k] for g in got])[:n] for k in got[0]}
    o, c = ds.outputs, ds.outputs["flag"]
    acc = float(np.mean((got["s"] > 0) == c) * 100.0)
    gc = o["G"] - np.cross(ds.inputs[:, :3], o["S"])
    point_true = ds.inputs[:, :3] + np.cross(o["S"], gc) / np.maximum(o["area"], 1e-12)[:, None] ** 2
    mae = {"volume": float(np.mean(np.abs(got["volume"][c] - o["volume"][c]))),
           "area": float(np.mean(np.abs(got["area"][c] - o["area"][c])))}
    for j, a in enumerate("xyz"):
        mae[f"point_{a}"] = float(np.mean(np.abs(got["point"][c, j] - point_true[c, j])))
        mae[f"normal_{a}"] = float(np.mean(np.abs(got["normal"][c, j] - o["normal"][c, j])))
    rel = lambda a, b: float(np.mean(np.linalg.norm(a - b, axis=1)) / np.mean(np.linalg.norm(b, axis=1)))  # noqa: E731
    return {"accuracy": acc, "mae_mean": float(np.mean(list(mae.values()))), "mae": mae,
            "rel_error_S": rel(got["S"][c], o["S"][c]), "rel_error_G": rel(got["G"][c], gc[c]),
            "samples": int(n), "contacts": int(c.sum()),
            "note": "point: on the line of action nearest B's centroid (the regressor's is "
                    "nearest A's); the same line, so the normal moment is the same"}
