"""`ContactNets`: the nets of one shape (pp and/or pb) with metadata, saved and loaded by orbax.

Layout of a checkpoint directory:
    meta.json   shape hash, per-kind architecture, training description and metrics
    shape.npz   the canonical mesh the nets were trained for (the engine needs its mass properties)
    pp/, pb/    orbax checkpoints of each ContactNet's state (weights and normalisation)

Shipped nets live in `jaxdem/nets/pretrained/<name>/`; `pretrained(name)` loads them.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import nnx

from ..shapes import Shape
from .model import ContactNet, NetConfig

FORMAT = "jaxdem-contact-nets/2"  # /2: features use the meshes stored in the nets


@dataclass
class ContactNets:
    """Nets for one shape. `predict_pair` / `predict_plane` are pure JAX (jit- and vmap-able)."""

    shape: Shape
    nets: dict[str, ContactNet]
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def shape_hash(self) -> str:
        return self.shape.hash

    def predict_pair(self, rel_pos: jax.Array, rel_quat: jax.Array) -> dict[str, jax.Array]:
        """B's pose in A's unit frame -> flag probability, volume, area, point, normal."""
        net = self._net("pp")
        return net.predict(net.features(jnp.concatenate([rel_pos, rel_quat], axis=-1)))

    def predict_plane(self, normal: jax.Array, distance: jax.Array) -> dict[str, jax.Array]:
        """Plane {x . n >= d} in the particle's unit frame -> the same fields."""
        net = self._net("pb")
        x = jnp.concatenate([normal, jnp.asarray(distance)[..., None]], axis=-1)
        return net.predict(net.features(x))

    def _net(self, kind: str) -> ContactNet:
        if kind not in self.nets:
            raise ValueError(f"these nets hold no {kind!r} model (have {sorted(self.nets)}): "
                             f"train one with `jaxdem train --kind {kind}`")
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
        if shape.hash != self.shape_hash:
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
        meta = {**self.meta, "format": FORMAT, "shape_hash": self.shape_hash,
                "kinds": {k: {"cls": _cfg(n.classifier), "reg": _cfg(n.regressor),
                              "table_shape": list(n.table_a[...].shape)}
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
        io = ocp.StandardCheckpointer()
        nets = {}
        for kind, cfg in meta["kinds"].items():
            c, r = NetConfig(**cfg["cls"]), NetConfig(**cfg["reg"])
            blank = np.zeros(cfg["table_shape"], np.float32)  # values come from the checkpoint
            abstract = nnx.eval_shape(lambda: ContactNet(kind, c, r, nnx.Rngs(0), blank))
            gdef, state = nnx.split(abstract)
            nets[kind] = nnx.merge(gdef, io.restore(path / kind, state))
        out = cls(stored, nets, meta)
        if shape is not None:
            out.check_shape(shape)
        return out


PRETRAINED_DIR = Path(__file__).parent / "pretrained"


def available_pretrained() -> list[str]:
    """Names of the nets shipped inside the package."""
    return sorted(p.name for p in PRETRAINED_DIR.glob("*") if (p / "meta.json").is_file())


def pretrained_for(shape: Shape) -> str | None:
    """Name of the shipped nets trained for this mesh (matched by content hash), if any."""
    for name in available_pretrained():
        if json.loads((PRETRAINED_DIR / name / "meta.json").read_text())["shape_hash"] == shape.hash:
            return name
    return None


def pretrained(name: str) -> ContactNets:
    """Shipped nets by shape name ('sphere', 'sand', 'bolt'); see docs/BENCHMARKS.md for how
    each was made and how accurate it is."""
    if name not in available_pretrained():
        raise ValueError(f"no shipped nets named {name!r}: choose one of {available_pretrained()} "
                         f"or load your own with ContactNets.load(path)")
    return ContactNets.load(PRETRAINED_DIR / name)


def load_nets(spec: str | Path) -> ContactNets:
    """A nets directory, or the name of shipped nets."""
    if Path(spec).is_dir():
        return ContactNets.load(spec)
    if str(spec) in available_pretrained():
        return pretrained(str(spec))
    raise ValueError(f"{spec} is neither a nets directory nor shipped nets "
                     f"({', '.join(available_pretrained()) or 'none installed'})")


def _cfg(mlp) -> dict:
    return {"width": int(mlp.out.in_features), "depth": len(mlp.hidden), "activation": mlp.activation}
