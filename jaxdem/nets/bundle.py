"""`ContactNets`: the nets of one shape (pp and/or pb) with metadata, saved and loaded by orbax.

Layout of a checkpoint directory:
    meta.json   shape hash, per-kind architecture, training description and metrics
    shape.npz   the canonical mesh the nets were trained for (the engine needs its mass properties)
    shape_b.npz pair nets between two shapes: the cue B's mesh (meta: shape_b_hash, scale_b)
    pp/, pb/    orbax checkpoints of each ContactNet's state (weights and normalisation)

Shipped nets live in `jaxdem/nets/pretrained/<name>/`; `pretrained(name)` loads them.
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import nnx

from ..contact import convex, quadrature  # modules, not names: they import this package's features
from ..shapes import Shape
from .features import PATCH_STEPS
from .model import ContactNet, NetConfig
from .potential import PotentialNet

FORMAT = "jaxdem-contact-nets/2"  # /2: features use the meshes stored in the nets


@dataclass
class ContactNets:
    """Nets for one shape (pp and pb), or pair nets (pp only) between an object of `shape` and a
    cue of `shape_b` (None: a copy of `shape`) at size ratio scale_b = d_B / d_A.
    `predict_pair` / `predict_plane` are pure JAX (jit- and vmap-able)."""

    shape: Shape
    nets: dict[str, ContactNet | PotentialNet]
    meta: dict[str, Any] = field(default_factory=dict)
    shape_b: Shape | None = None
    scale_b: float = 1.0

    @property
    def shape_hash(self) -> str:
        return self.shape.hash

    @property
    def contact(self) -> str:
        """'potential' when the pp model is an energy-conserving potential net, else 'regressor'."""
        return "potential" if isinstance(self.nets.get("pp"), PotentialNet) else "regressor"

    @property
    def is_pair(self) -> bool:
        """Nets between two species (another shape or another size)."""
        return self.shape_b is not None or self.scale_b != 1.0

    def pair_key(self) -> tuple[str, str, float]:
        """(shape A, shape B, d_B / d_A) hashes of the pairs the pp nets were trained on."""
        return (self.shape.hash, (self.shape_b or self.shape).hash, float(self.scale_b))

    def matches(self, shape_a: Shape, shape_b: Shape, scale_b: float) -> bool:
        """Whether the pp nets apply to object shape_a against cue shape_b of size ratio scale_b
        (meshes compared by `Shape.same_mesh`, so rounding noise of a rebuilt shape is no miss)."""
        return (self.shape.same_mesh(shape_a) and (self.shape_b or self.shape).same_mesh(shape_b)
                and abs(self.scale_b - scale_b) <= 1e-6 * scale_b)

    def fits(self, data: Any) -> bool:
        """Whether a dataset (`jaxdem.data.Dataset`) was made for these nets' shapes."""
        a = data.shape
        if data.kind == "pp":
            return self.matches(a, data.shape_b or a, data.scale_b)
        return self.shape.same_mesh(a)

    def check_pair(self, shape_a: Shape, shape_b: Shape | None, scale_b: float) -> None:
        if not self.matches(shape_a, shape_b or shape_a, scale_b):
            raise ValueError(f"nets were trained for pairs {self.pair_key()}, not "
                             f"{(shape_a.hash, (shape_b or shape_a).hash, scale_b)}: use nets of "
                             "the same shapes and size ratio")

    def predict_pair(self, rel_pos: jax.Array, rel_quat: jax.Array) -> dict[str, jax.Array]:
        """B's pose in A's unit frame -> flag probability, volume, area, point, normal."""
        net = self._net("pp")
        pose = jnp.concatenate([rel_pos, rel_quat], axis=-1)
        if isinstance(net, PotentialNet):
            f = net.fields(pose.reshape(-1, 7))
            out = {k: f[k].reshape(pose.shape[:-1] + f[k].shape[1:])
                   for k in ("volume", "area", "point", "normal")}
            return {"flag": (f["s"] > 0).reshape(pose.shape[:-1]).astype(pose.dtype), **out}
        return net.predict(net.features(pose))

    def predict_plane(self, normal: jax.Array, distance: jax.Array) -> dict[str, jax.Array]:
        """Plane {x . n >= d} in the particle's unit frame -> the same fields."""
        net = self._net("pb")
        x = jnp.concatenate([normal, jnp.asarray(distance)[..., None]], axis=-1)
        return net.predict(net.features(x))

    def _net(self, kind: str) -> ContactNet:
        if kind not in self.nets:
            clipped = " (scenes clip walls exactly for nets without one)" if kind == "pb" else ""
            raise ValueError(f"these nets hold no {kind!r} model (have {sorted(self.nets)}"
                             f"{clipped}): train one with `jaxdem train --kind {kind}`")
        return self.nets[kind]

    def digest(self) -> str:
        """Content hash of the weights and normalisation (16 hex), to name the nets in metadata."""
        import hashlib

        h = hashlib.sha256(self.shape_hash.encode())
        for kind in sorted(self.nets):
            for leaf in jax.tree.leaves(nnx.state(self.nets[kind])):
                h.update(np.ascontiguousarray(np.asarray(leaf)).tobytes())
        return h.hexdigest()[:16]

    def check_shape(self, shape: Shape) -> None:
        if not self.shape.same_mesh(shape):
            raise ValueError(f"nets were trained for shape {self.shape_hash}, not {shape.hash} "
                             f"({shape.name}): train nets for this shape or load the matching ones")

    def save(self, path: str | Path) -> Path:
        import orbax.checkpoint as ocp

        path = Path(path).resolve()
        path.mkdir(parents=True, exist_ok=True)
        io = ocp.StandardCheckpointer()
        for kind, net in self.nets.items():
            io.save(path / kind, nnx.state(net), force=True)
        io.wait_until_finished()
        self.shape.save(path / "shape.npz")
        if self.shape_b is not None:
            self.shape_b.save(path / "shape_b.npz")
        if self.is_pair and set(self.nets) != {"pp"}:
            raise ValueError("pair nets between two species hold a pp model only (walls see one "
                             "shape: use that shape's own nets)")
        meta = {**self.meta, "format": FORMAT, "shape_hash": self.shape_hash,
                "shape_b_hash": None if self.shape_b is None else self.shape_b.hash,
                "scale_b": float(self.scale_b),
                "kinds": {k: {**_cfgs(n), "table_shape": list(n.table_a[...].shape),
                              "table_b": n.table_b is not None}
                          for k, n in self.nets.items()}}
        tmp = path / ".meta.json.tmp"
        tmp.write_text(json.dumps(meta, indent=1, sort_keys=True))
        os.replace(tmp, path / "meta.json")
        return path

    @classmethod
    def load(cls, path: str | Path, shape: Shape | None = None) -> "ContactNets":
        """Restore; with `shape`, refuse nets trained for another shape."""
        import orbax.checkpoint as ocp

        path = Path(path).resolve()
        if not (path / "meta.json").is_file():
            raise ValueError(f"{path} is not a jaxdem nets checkpoint (no meta.json)")
        meta = json.loads((path / "meta.json").read_text())
        if meta.get("format") != FORMAT or not (path / "shape.npz").is_file():
            raise ValueError(f"{path} holds nets of format {meta.get('format')!r} (or no shape.npz), "
                             f"this version reads {FORMAT!r}: retrain with `jaxdem train`")
        stored = Shape.load(path / "shape.npz")
        stored_b = Shape.load(path / "shape_b.npz") if meta.get("shape_b_hash") else None
        io = ocp.StandardCheckpointer()
        nets = {}
        for kind, cfg in meta["kinds"].items():
            blank = np.zeros(cfg["table_shape"], np.float32)  # values come from the checkpoint
            blank_b = blank if cfg.get("table_b") else None
            if cfg.get("net") == "potential":
                p = NetConfig(**cfg["potential"])
                abstract = nnx.eval_shape(lambda: PotentialNet(p, nnx.Rngs(0), blank, blank_b))
            else:
                c, r = NetConfig(**cfg["cls"]), NetConfig(**cfg["reg"])
                quad = quadrature.Rays(**cfg["quad"]) if cfg.get("quad") else None
                rho = None if quad is None else tuple(
                    None if dims is None else np.zeros(dims, np.float32) for dims in cfg["quad_tables"])
                hull = None if "hull" not in cfg else tuple(
                    None if dims is None else np.zeros(dims, np.float32) for dims in cfg["hull"])
                abstract = nnx.eval_shape(lambda: ContactNet(kind, c, r, nnx.Rngs(0), blank, blank_b,
                                                             cfg.get("patch", 0),
                                                             cfg.get("patch_steps", PATCH_STEPS),
                                                             quad, rho,
                                                             cfg.get("detect", "classifier"),
                                                             hull))
            gdef, state = nnx.split(abstract)
            nets[kind] = nnx.merge(gdef, io.restore(path / kind, state))
        out = cls(stored, nets, meta, stored_b, float(meta.get("scale_b", 1.0)))
        if shape is not None:
            out.check_shape(shape)
        return out


def detecting_by_hull(nets: ContactNets) -> ContactNets:
    """The same nets with their pp contacts decided by GJK where the classifier is unsure
    (`ContactNet.detect` "hull"; convex meshes only, a clear error otherwise)."""
    pp = nets.nets.get("pp")
    if not isinstance(pp, ContactNet):
        raise ValueError("detect='hull' needs a pp classifier: these nets have none")
    va, vb = convex.pair_hull(nets.shape, nets.shape_b, nets.scale_b)
    hull = nnx.clone(pp)
    hull.detect = "hull"
    hull.hull_a = nnx.data(nnx.Variable(jnp.asarray(va)))  # was a static None
    hull.hull_b = None if vb is None else nnx.data(nnx.Variable(jnp.asarray(vb)))
    return ContactNets(nets.shape, {**nets.nets, "pp": hull}, dict(nets.meta), nets.shape_b,
                       nets.scale_b)


PRETRAINED_DIR = Path(__file__).parent / "pretrained"


def available_pretrained() -> list[str]:
    """Names of the nets shipped inside the package."""
    return sorted(p.name for p in PRETRAINED_DIR.glob("*") if (p / "meta.json").is_file())


def _shipped_shapes(name: str) -> tuple[dict[str, Any], Shape, Shape]:
    """(meta, shape A, shape B) of shipped nets, from their stored meshes (B is A unless pair)."""
    d = PRETRAINED_DIR / name
    meta = json.loads((d / "meta.json").read_text())
    a = Shape.load(d / "shape.npz")
    return meta, a, Shape.load(d / "shape_b.npz") if meta.get("shape_b_hash") else a


def pretrained_for(shape: Shape) -> str | None:
    """Name of the shipped regressor nets a scene of this mesh (`Shape.same_mesh`) gets when it
    names none: the ones shipped as its default (meta.json "default"), else the first by name;
    None if no shipped nets fit. Potential nets are chosen by name."""
    fits = []
    for name in available_pretrained():
        meta, a, _ = _shipped_shapes(name)
        if not meta.get("shape_b_hash") and meta.get("scale_b", 1.0) == 1.0 \
                and meta["kinds"].get("pp", {}).get("net") != "potential" \
                and a.same_mesh(shape):  # potential nets by name only
            fits.append((not meta.get("default", False), name))
    return min(fits)[1] if fits else None


def pretrained_pair(shape_a: Shape, shape_b: Shape, scale_b: float) -> tuple[str, bool] | None:
    """(name, reversed) of shipped pair nets for object shape_a against cue shape_b at size ratio
    scale_b; reversed: they were trained with the roles swapped (B the object, ratio 1/scale_b)."""
    for name in available_pretrained():
        meta, na, nb = _shipped_shapes(name)
        ns = float(meta.get("scale_b", 1.0))
        for rev, (a, b, s) in ((False, (shape_a, shape_b, scale_b)),
                               (True, (shape_b, shape_a, 1.0 / scale_b))):
            if "pp" in meta["kinds"] and abs(ns - s) <= 1e-6 * s \
                    and na.same_mesh(a) and nb.same_mesh(b):
                return name, rev
    return None


def pretrained(name: str) -> ContactNets:
    """Shipped nets by shape name ('sphere', 'sand', 'bolt'); see docs/BENCHMARKS.md for how
    each was made and how accurate it is."""
    if name not in available_pretrained():
        raise ValueError(f"no shipped nets named {name!r}: choose one of {available_pretrained()} "
                         f"or load your own with ContactNets.load(path)")
    return ContactNets.load(PRETRAINED_DIR / name)


def load_nets(spec: str | Path) -> ContactNets:
    """A nets directory (or a `jaxdem nets build` directory, whose nets/ it loads), or the name
    of shipped nets."""
    if Path(spec).is_dir():
        built = Path(spec) / "nets"
        return ContactNets.load(built if (built / "meta.json").exists()
                                and not (Path(spec) / "meta.json").exists() else spec)
    if str(spec) in available_pretrained():
        return pretrained(str(spec))
    raise ValueError(f"{spec} is neither a nets directory nor shipped nets "
                     f"({', '.join(available_pretrained()) or 'none installed'})")


def _cfgs(net) -> dict:
    """Architecture entries of one kind's net in meta.json."""
    if isinstance(net, PotentialNet):
        return {"net": "potential", "potential": _cfg(net.potential)}
    return {"net": "regressor", "cls": _cfg(net.classifier), "reg": _cfg(net.regressor),
            "patch": net.patch, "patch_steps": net.patch_steps, **_quad_cfg(net),
            **_hull_cfg(net)}


def _quad_cfg(net) -> dict:
    """meta.json entries of a net's quadrature features (none without them)."""
    if net.quad is None:
        return {}
    return {"quad": asdict(net.quad), "detect": net.detect, "quad_tables": [
        list(net.rho_a[...].shape), None if net.rho_b is None else list(net.rho_b[...].shape)]}


def _hull_cfg(net) -> dict:
    """meta.json entries of a net that detects by hull: the vertex arrays' sizes."""
    if net.detect != "hull":
        return {}
    return {"detect": "hull", "hull": [list(net.hull_a[...].shape),
                                       None if net.hull_b is None else list(net.hull_b[...].shape)]}


def _cfg(mlp) -> dict:
    return {"width": int(mlp.out.in_features), "depth": len(mlp.hidden), "activation": mlp.activation}
