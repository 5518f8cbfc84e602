"""Flax (nnx) contact nets: normalised MLPs and target transforms (docs/PHYSICS.md §4).

Per interaction kind a classifier (LogSoftmax over {no contact, contact}) and a regressor
(linear output) on the features of `features.py` (pose, 6D rotation, gap features from the
shape's direction table, which each net stores). Regressor targets: sqrt(V) and sqrt(A) (small
contacts span decades in V; the square root spreads them and keeps V = y^2 >= 0), contact point
(3) and, for pp, normal (3). Input and output normalisation statistics are nnx Variables, saved
with the weights.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import jax
import jax.numpy as jnp
from flax import nnx

from ..contact import convex, quadrature  # modules, not names: they import this package's features
from ..numerics import safe_unit
from ..quaternions import quat_to_matrix
from .features import (N_FEATURES, PATCH_STEPS, n_features, pair_features, patch_features,
                       plane_features)

ACTIVATIONS = {"relu": nnx.relu, "tanh": jnp.tanh, "silu": nnx.silu, "gelu": nnx.gelu,
               "softplus": nnx.softplus}
TARGETS = {"pp": ["sqrt_volume", "sqrt_area", "point_x", "point_y", "point_z",
                  "normal_x", "normal_y", "normal_z"],
           "pb": ["sqrt_volume", "sqrt_area", "point_x", "point_y", "point_z"]}
QUAD_FEATURES = len(TARGETS["pp"])  # the quadrature estimate, in the targets' layout
# what decides contact: the classifier, the quadrature's rays, or (convex meshes) the classifier
# where it is sure and GJK where its verdict max(p, 1 - p) is below HULL_SURE
DETECT = ("classifier", "rays", "hull")
HULL_SURE = 0.999


@dataclass(frozen=True)
class NetConfig:
    """Architecture of one MLP (paper Table 1: cls 5x32, reg pp 5x128, reg pb 5x64)."""

    width: int
    depth: int
    activation: str = "silu"

    def to_dict(self) -> dict:
        return asdict(self)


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
    """Classifier + regressor for one interaction kind ('pp' or 'pb'), with the direction
    table(s) its features need (pp between two shapes: B's table as `table_b`); pp `patch` = k
    adds the k x k patch of radial overlaps to the regressor's features
    (`features.radial_overlaps`, with `patch_steps` fixed-point steps). pp `quad` (a
    `quadrature.Rays`, with the rho tables `quad_tables` at its resolution) adds the ray
    quadrature's estimate of the targets (`quadrature.estimate`), and the regressor learns only
    its error: output = estimate + MLP. The classifier sees the base features alone: it runs on
    every candidate, and the rays are worth their cost only on the contacts whose geometry the
    regressor resolves. `detect` "rays" (quad nets only) lets the quadrature decide contact
    instead of the classifier: a pair is a contact where its rays find an overlap, the
    quadrature's verdict, ten times fewer wrong flags at rest than a classifier's. `detect`
    "hull" (pp nets of convex meshes, `hull` their unit-frame vertices, B's scaled; None for B
    when B is A) decides the poses the classifier is unsure of by GJK (`convex.overlap`), the
    exact verdict: the sphere's contacts turn on facets that a classifier of the pose cannot
    resolve."""

    def __init__(self, kind: str, cls: NetConfig, reg: NetConfig, rngs: nnx.Rngs,
                 table, table_b=None, patch: int = 0, patch_steps: int = PATCH_STEPS,
                 quad: quadrature.Rays | None = None, quad_tables: tuple | None = None,
                 detect: str = "classifier", hull: tuple | None = None):
        if kind not in N_FEATURES:
            raise ValueError(f"unknown kind {kind!r}: use 'pp' or 'pb'")
        if patch < 0 or (patch and kind != "pp"):
            raise ValueError(f"patch={patch}: a patch of k x k rays (k >= 2) is for pp nets only; "
                             "0 for none")
        if quad is not None and (kind != "pp" or quad_tables is None):
            raise ValueError("quad: the quadrature estimate is a pp feature and needs the rho "
                             "tables of both shapes at its resolution (quad_tables)")
        if detect not in DETECT or (detect == "rays" and quad is None):
            raise ValueError(f"detect={detect!r}: use 'classifier', 'rays' for nets with "
                             "quadrature features (quad), or 'hull' for pp nets of convex meshes")
        if (detect == "hull") != (hull is not None) or (hull is not None and kind != "pp"):
            raise ValueError("detect='hull' is for pp nets and needs the meshes' vertices "
                             "(hull, from convex.hull_vertices), which no other detection uses")
        self.kind, self.patch, self.patch_steps = kind, int(patch), int(patch_steps)
        self.quad, self.detect = quad, detect
        self.table_a = nnx.Variable(jnp.asarray(table, jnp.float32))
        self.table_b = None if table_b is None else nnx.Variable(jnp.asarray(table_b, jnp.float32))
        ta, tb = quad_tables if quad is not None else (None, None)
        self.rho_a = None if ta is None else nnx.Variable(jnp.asarray(ta, jnp.float32))
        self.rho_b = None if tb is None else nnx.Variable(jnp.asarray(tb, jnp.float32))
        ha, hb = hull if hull is not None else (None, None)
        self.hull_a = None if ha is None else nnx.Variable(jnp.asarray(ha, jnp.float32))
        self.hull_b = None if hb is None else nnx.Variable(jnp.asarray(hb, jnp.float32))
        self.classifier = MLP(N_FEATURES[kind], 2, cls, rngs)
        self.regressor = MLP(n_features(kind, self.patch) + (QUAD_FEATURES if quad else 0),
                             len(TARGETS[kind]), reg, rngs)

    def features(self, x: jax.Array, patch: bool = True) -> jax.Array:
        """Raw inputs (pp: position 3 + quaternion 4; pb: normal 3 + distance 1) -> features;
        `patch` False: the base features alone (what the classifier reads)."""
        if self.kind != "pp":
            return plane_features(x[..., :3], x[..., 3], self.table_a[...])
        base = pair_features(x[..., :3], x[..., 3:7], self.table_a[...], self._table_b())
        return self.with_patch(x, base) if patch else base

    def with_patch(self, x: jax.Array, base: jax.Array) -> jax.Array:
        """The base features `base` of raw inputs x completed by the patch and the quadrature
        estimate (the regressor's input), for the rows the classifier found in contact."""
        parts = [base]
        if self.patch:
            parts.append(patch_features(x[..., :3], x[..., 3:7], self.table_a[...],
                                        self._table_b(), self.patch, self.patch_steps))
        if self.quad is not None:
            rho_b = self.rho_a[...] if self.rho_b is None else self.rho_b[...]
            est = quadrature.chunked(lambda p: quadrature.estimate(
                p, self.rho_a[...], rho_b, self.quad), x.reshape(-1, x.shape[-1]))
            parts.append(est.reshape(x.shape[:-1] + (QUAD_FEATURES,)))
        return parts[0] if len(parts) == 1 else jnp.concatenate(parts, -1)

    def baseline(self, feats: jax.Array) -> jax.Array:
        """What the regressor's MLP adds to: the quadrature estimate in the features' last
        columns, or zero."""
        if self.quad is None:
            return jnp.zeros(feats.shape[:-1] + (len(TARGETS[self.kind]),), feats.dtype)
        return feats[..., -QUAD_FEATURES:]

    def near(self, pose: jax.Array) -> jax.Array:
        """Whether the quadrature's coarse pass finds each pose (M, 7) near overlap: the
        candidates whose fine pass may find a contact (`detect` "rays")."""
        rho_b = self.rho_a[...] if self.rho_b is None else self.rho_b[...]
        q = pose[:, 3:7] / jnp.linalg.norm(pose[:, 3:7], axis=-1, keepdims=True)
        _, _, close = quadrature.chunked(lambda p, r: quadrature.lens(
            p, r, self.rho_a[...], rho_b, self.quad), pose[:, :3], quat_to_matrix(q))
        return close

    def hull_overlap(self, feats: jax.Array) -> jax.Array:
        """GJK's verdict (bool) on the poses whose base features are `feats` (position and
        rotation columns 0 and 1 are the leading features; `detect` "hull")."""
        # float64 where enabled (float32 GJK errs within 1e-7 of touching); no derivative: a
        # verdict has none, and reverse mode cannot pass GJK's while loop
        f = jax.lax.stop_gradient(feats).astype(jnp.result_type(float))
        c0, c1 = f[..., 4:7], f[..., 7:10]
        rot = jnp.stack([c0, c1, jnp.cross(c0, c1)], -1)
        va = self.hull_a[...].astype(f.dtype)
        vb = va if self.hull_b is None else self.hull_b[...].astype(f.dtype)
        return convex.overlaps(f[..., :3], rot, va, vb)

    def hull_unsure(self, log_p: jax.Array) -> jax.Array:
        """Where `detect` "hull" asks GJK: the classifier's verdict below HULL_SURE."""
        return jnp.abs(jnp.exp(log_p) - 0.5) < HULL_SURE - 0.5

    def _table_b(self) -> jax.Array | None:
        return None if self.table_b is None else self.table_b[...]

    def log_probs(self, feats: jax.Array) -> jax.Array:
        """Log probabilities of {no contact, contact} from base (or full) features."""
        return jax.nn.log_softmax(self.classifier.raw(feats[..., :N_FEATURES[self.kind]]), axis=-1)

    def regress(self, feats: jax.Array) -> dict[str, jax.Array]:
        """Contact fields in the unit frame (same names as the exact geometry), without the
        classifier: for rows already classified as contacts."""
        base = self.baseline(feats)
        y = self.regressor(feats) + base
        if self.detect == "rays":  # no overlap where the rays find none
            y = y.at[..., 0].set(jnp.where(base[..., 0] > 0, y[..., 0], 0.0))
        out = {"volume": jnp.square(jnp.maximum(y[..., 0], 0.0)),
               "area": jnp.square(jnp.maximum(y[..., 1], 0.0)), "point": y[..., 2:5]}
        if self.kind == "pp":
            n = y[..., 5:8]
            out["normal"] = safe_unit(n)
        else:
            out["normal"] = feats[..., :3]  # a plane contact's normal is the plane's, exactly
        return out

    def predict(self, feats: jax.Array) -> dict[str, jax.Array]:
        """Contact probability ("flag": the classifier's, 1 where the rays find an overlap, or
        GJK's verdict where the classifier is unsure) and fields in the unit frame."""
        out = self.regress(feats)
        if self.detect == "rays":
            flag = (out["volume"] > 0).astype(feats.dtype)
        else:
            log_p = self.log_probs(feats)[..., 1]
            flag = jnp.exp(log_p)
            if self.detect == "hull":
                flag = jnp.where(self.hull_unsure(log_p), self.hull_overlap(feats).astype(
                    feats.dtype), flag)
        return {"flag": flag, **out}


def default_configs(kind: str) -> tuple[NetConfig, NetConfig]:
    """Table 1 sizes: classifier 5x32; regressor 5x128 (pp) or 5x64 (pb)."""
    return NetConfig(32, 5), NetConfig(128 if kind == "pp" else 64, 5)
