"""Static Model and dynamic State of a DEM scene (the MJX split, docs/PHYSICS.md §5), both pytrees.

Model: what does not change during a run — per-particle mass, principal inertia, size d_eq and
bounding radius, materials, gravity, dt, wall normals, and the static choice of contact backends
(meta fields: changing them recompiles). State: positions, quaternions (body -> world), velocities,
body-frame angular momenta, the forces of the last evaluation (kick-drift-kick), tangential
spring history per neighbour slot (carried by pair over rebuilds), wall positions and velocities, time and step count.
SI units throughout; float64 state (positions ~0.1 m move by ~1e-7 m per step).
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields, replace
from typing import Any

import jax
import jax.numpy as jnp

from ..contact.kernels import buffer_name
from ..contact.table import Table
from .law import DEFAULT as LAW
from .walls import Walls, WallState

Array = jax.Array


def _pytree(data: tuple[str, ...]):
    """Register a dataclass as a pytree whose `data` fields are leaves and the rest static."""
    def wrap(cls):
        names = [f.name for f in fields(cls)]
        return jax.tree_util.register_dataclass(
            cls, data_fields=[n for n in names if n in data], meta_fields=[n for n in names if n not in data])
    return wrap


@_pytree(data=("species", "mass", "inertia", "d_eq", "r_bound", "r_trained", "kn", "kt", "mu", "damping",
               "gravity", "dt", "walls", "pp_params",
               "pb_params"))
@dataclass(frozen=True)
class Model:
    """Static scene description; the kernel tables are empty for an interaction a scene lacks
    (it is then neither traced nor evaluated)."""

    species: Array  # (N,) int32 index into the scene's species (shape, d_eq)
    mass: Array  # (N,)
    inertia: Array  # (N, 3) principal moments (the canonical frame's axes)
    d_eq: Array  # (N,)
    r_bound: Array  # (N,) bounding radius in metres
    r_trained: Array  # (N,) 0.9 r_inner in metres: the nets' training range ends where these overlap
    kn: Array  # N/m^5: F = kn V A
    kt: Array  # N/m^3: dF_t = -kt A v_t dt
    mu: Array  # particle-particle friction coefficient
    damping: Array  # local (Cundall) damping coefficient c
    gravity: Array  # (3,)
    dt: Array
    walls: Walls  # normals, friction and controllers of the plane walls (engine/walls.py)
    pp_params: Any = None  # per distinct pair kernel: its parameters (the nets' weights), a pytree
    pb_params: Any = None  # per distinct wall kernel
    table: Table = Table()  # the kernel tables (jaxdem.contact.table): static, hashable
    law: tuple[str, ...] = LAW  # contact-law parts in order (jaxdem.engine.law)
    mesh: Any = None  # a device mesh "pairs" the pair work is split over (engine.partition)

    @property
    def n(self) -> int:
        return self.mass.shape[0]

    def get(self, name: str) -> Any:
        """A field by name; "wall_mu" is the walls' friction (walls.mu)."""
        return self.walls.mu if name == "wall_mu" else getattr(self, name)

    def set(self, **fields) -> "Model":
        """The Model with fields replaced (e.g. one ensemble member's); "wall_mu" sets walls.mu."""
        if "wall_mu" in fields:
            fields["walls"] = replace(self.walls, mu=fields.pop("wall_mu"))
        return replace(self, **fields)

    @property
    def n_walls(self) -> int:
        return self.walls.n

    @property
    def pp_backend(self) -> str | None:
        """The family of the pair kernels ("sphere", "neural", "exact"); None: no pair code."""
        return _family(self.table.pair)

    @property
    def pb_backend(self) -> str | None:
        """The family of the wall kernels; None: no wall code."""
        return _family(self.table.wall)

    @property
    def fallback(self) -> str | None:
        """"exact" where some kernels send rows beyond their range to exact geometry."""
        return "exact" if any(hasattr(k, "secondary") for k in self.table.pair + self.table.wall) else None

    @property
    def confidence(self) -> float:
        """The classifier confidence below which rows go to the fallback (0: off)."""
        ks = [getattr(k, "primary", k) for k in self.table.pair + self.table.wall]
        return max([getattr(k, "confidence", 0.0) for k in ks], default=0.0)

    @property
    def buffers(self) -> tuple[str, ...]:
        """The capacity names of the kernels' compacted buffers (the runner sizes them)."""
        out = [buffer_name(b, k.label) for k in self.table.pair + self.table.wall for b in k.buffers]
        return tuple(dict.fromkeys(out))

    @property
    def pair_buffers(self) -> tuple[str, ...]:
        return tuple(dict.fromkeys(buffer_name(b, k.label) for k in self.table.pair for b in k.buffers))

    def full_sizes(self, slots: int) -> dict[str, int]:
        """The first size of each buffer: a pair buffer every one of the `slots` neighbour
        slots, a wall buffer every particle-wall entry (the most they can need), and a buffer a
        kernel sizes itself its `limits` (e.g. a mesh's triangle count; grown if outgrown)."""
        pair = set(self.pair_buffers)
        out = {k: slots if k in pair else max(1, self.n * self.n_walls) for k in self.buffers}
        for k in self.table.pair + self.table.wall:
            out.update({buffer_name(b, k.label): m for b, m in getattr(k, "limits", {}).items()})
        return out


_FAMILY = {"sphere": "sphere", "sphere_wall": "sphere", "exact": "exact", "incremental": "exact",
           "exact_wall": "exact", "hybrid": "hybrid"}


def _family(kernels: tuple) -> str | None:
    """What a user chose for these kernels: analytic spheres, exact geometry or nets."""
    if not kernels:
        return None
    return _FAMILY.get(kernels[0].name, "neural")


@_pytree(data=("x", "q", "v", "pi", "force", "torque", "hist_ij", "hist_f", "hist_w", "memory",
               "walls", "t", "step", "stats"))
@dataclass(frozen=True)
class State:
    x: Array  # (N, 3) centroid positions
    q: Array  # (N, 4) body -> world quaternions
    v: Array  # (N, 3)
    pi: Array  # (N, 3) body-frame angular momentum
    force: Array  # (N, 3) last evaluated total force (gravity and local damping included)
    torque: Array  # (N, 3) world frame
    hist_ij: Array  # (2, P) the pair (i, j) of each neighbour slot whose spring hist_f holds
    hist_f: Array  # (P, 3) pair springs: tangential force on j
    hist_w: Array  # (N, W, 3) particle-wall springs: tangential force on the particle
    memory: tuple  # per distinct pair kernel: its memory per neighbour slot (None: keeps none)
    walls: WallState  # points, velocities, reactions and presence of the walls
    t: Array
    step: Array
    stats: dict = field(default_factory=dict)  # per-step diagnostics (contacts, overflow counts)

    def replace(self, **kw) -> "State":
        return replace(self, **kw)


def zeros_state(x: Array, q: Array, v: Array, omega_body: Array, inertia: Array,
                walls: WallState, buffers: tuple[str, ...] = (), pair_kernels: tuple = ()) -> State:
    """A State at rest in its history; angular momentum from a body-frame angular velocity;
    `buffers`: the Model's capacity names, whose needs each step reports; `pair_kernels`: the
    Model's (those with `init_memory` get an empty memory)."""
    n, w = x.shape[0], walls.x.shape[0]
    z = jnp.zeros((n, 3), x.dtype)
    stats = {"contacts_pp": jnp.zeros((), jnp.int32), "contacts_pb": jnp.zeros((), jnp.int32),
             "elastic": jnp.zeros((), x.dtype),
             "out_of_range": jnp.zeros((), jnp.int32), "unsure": jnp.zeros((), jnp.int32),
             "candidates": jnp.zeros((), jnp.int32), "refreshed": jnp.zeros((), jnp.int32),
             "flagged": jnp.zeros((), jnp.int32),
             **{f"need_{k}": jnp.zeros((), jnp.int32) for k in buffers}}
    return State(x=x, q=q, v=v, pi=omega_body * inertia, force=z, torque=z,
                 hist_ij=jnp.full((2, 1), n, jnp.int32), hist_f=jnp.zeros((1, 3), x.dtype),
                 hist_w=jnp.zeros((n, w, 3), x.dtype),
                 memory=tuple(k.init_memory(1, x.dtype) if hasattr(k, "init_memory") else None
                              for k in pair_kernels),
                 walls=walls,
                 t=jnp.zeros((), x.dtype), step=jnp.zeros((), jnp.int32), stats=stats)
