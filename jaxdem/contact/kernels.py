"""Geometry kernels: the one interface between the engine and every way of computing contacts.

A kernel is a frozen (hashable, static) dataclass; its arrays (the nets' weights) travel as a
separate `params` pytree. The scene builds two tables (`jaxdem.contact.table`): pair kinds
(species a <= b) -> pair kernel, and species -> wall kernel. The step calls each distinct pair
kernel once, with the candidate slots of all the kinds it serves, and each wall kernel with the
wall entries of its species; no name of a backend is compared in traced code.

    pair kernel:  rows(params, batch: PairBatch, caps) -> (Geometry, stats)
    wall kernel:  rows(params, batch: WallBatch, caps) -> (Geometry, stats)

`stats` holds counts: "need_<buffer>" (entries a compacted buffer had to hold: the runner grows
it and reruns the chunk when a need exceeds its capacity), "unsure" (low-confidence verdicts).
A new kernel is a class here (or anywhere) with these attributes and `rows`, registered with
`@kernel("name")`; `buffers` names the capacities it needs, `differentiable` says whether a
run through it has a derivative (False for a kernel that calls the host), and `twists` (default
False) that its rows carry a twist couple.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any, Callable

import jax
import jax.numpy as jnp

from . import exact, incremental, neural, sphere
from .buffer import compact
from .neural import relative_pose
from .rows import Geometry, geometry

Array = jax.Array
KERNELS: dict[str, type] = {}


def kernel(name: str) -> Callable[[type], type]:
    """Register a kernel class under `name` (its `name` attribute)."""
    def wrap(cls: type) -> type:
        cls.name = name
        KERNELS[name] = cls
        return cls
    return wrap


@dataclass(frozen=True)
class PairBatch:
    """The neighbour slots (P,) a pair kernel sees, oriented object a -> cue b."""

    mask: Array  # (P,) candidates of this kernel's kinds (bounding spheres overlap)
    kind: Array  # (P,) kind index of each slot
    x_a: Array
    q_a: Array
    x_b: Array
    q_b: Array
    d_a: Array
    d_b: Array
    deep: Array  # (P,) candidates whose inner spheres overlap (beyond the nets' training range)


@dataclass(frozen=True)
class WallBatch:
    """Wall entries (M,) of one species: particle pose, size, and the wall's point and normal."""

    mask: Array  # (M,) entries to evaluate (the wall within a bounding radius)
    x: Array
    q: Array
    d: Array
    wall_x: Array
    wall_n: Array  # unit normal into the domain
    deep: Array  # (M,) the wall closer than the inner sphere (beyond the nets' training range)


def buffer_name(buffer: str, label: str) -> str:
    """The runner's capacity key of a kernel's buffer; `label` is empty for a scene's only kind."""
    return f"{buffer}:{label}" if label else buffer


def contact_point(point: Array, normal: Array, xa: Array, xb: Array, da: Array, db: Array) -> Array:
    """The point of a mesh contact's line of action where forces act: the foot nearest the
    size-weighted midpoint of the centroids x_a + d_a / (d_a + d_b) (x_b - x_a). The geometry
    gives the foot nearest a centroid (S x G / |S|^2), which for round grains is that centroid
    itself and would give friction no lever arm there; moving along the normal leaves the
    normal force's moment unchanged. Symmetric in a and b."""
    mid = xa + (da / (da + db))[..., None] * (xb - xa)
    return point + jnp.sum((mid - point) * normal, -1, keepdims=True) * normal


def wall_point(point: Array, wall_x: Array, wall_n: Array) -> Array:
    """A mesh-wall contact's line of action (along the wall normal) met with the wall plane."""
    return point - jnp.sum((point - wall_x) * wall_n, -1, keepdims=True) * wall_n


# ---- pair kernels -----------------------------------------------------------------------------
@kernel("sphere")
@dataclass(frozen=True)
class SpherePair:
    """Analytic lens of two spheres; one row per slot."""

    buffers: tuple[str, ...] = ()
    differentiable: bool = True
    label: str = ""

    def rows(self, params, b: PairBatch, caps) -> tuple[Geometry, dict]:
        g = sphere.sphere_pair(b.x_a, b.x_b, 0.5 * b.d_a, 0.5 * b.d_b)
        return geometry(jnp.arange(b.mask.shape[0]), g["flag"] & b.mask, g["volume"], g["area"],
                        g["normal"], g["point"]), {}


def _exact_rows(kinds: tuple, workers: int, b: PairBatch, at: Array, live: Array, rel: Array,
                q_rel: Array, search: float = 0.0) -> dict[str, Array]:
    """Unit-frame exact fields of the buffer rows `at` (live ones) from one host call, or zeros
    without a call in a step where no row is live."""
    def call():
        return exact.unit_fields(kinds, workers, rel[at], q_rel[at], b.kind[at], live, search)
    empty = jax.eval_shape(call)
    return jax.lax.cond(jnp.any(live), call,
                        lambda: jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), empty))


def _scatter(fields: dict[str, Array], at: Array, live: Array, slots: int) -> dict[str, Array]:
    """Buffer rows back at their slots (P,), zero at the others."""
    dst = jnp.where(live, at, slots)
    return {k: jnp.zeros((slots,) + v.shape[1:], v.dtype).at[dst].set(v, mode="drop")
            for k, v in fields.items()}


def _slot_rows(unit: dict[str, Array], b: PairBatch) -> Geometry:
    """One world-frame row per slot from unit-frame exact fields."""
    g = exact.to_world(unit, b.x_a, b.q_a, b.d_a)
    point = contact_point(g["point"], g["normal"], b.x_a, b.x_b, b.d_a, b.d_b)
    return geometry(jnp.arange(b.mask.shape[0]), g["flag"], g["volume"], g["area"], g["normal"],
                    point, g.get("twist"))


def _contact_rows(unit: dict[str, Array], b: PairBatch, cap: int) -> Geometry:
    """World-frame rows of the slots that are contacts only, compacted into `cap` rows (the
    law and the force sums then run over the contacts, not every neighbour slot)."""
    _, at, live = compact(unit["flag"], cap)
    g = exact.to_world({k: v[at] for k, v in unit.items()}, b.x_a[at], b.q_a[at], b.d_a[at])
    point = contact_point(g["point"], g["normal"], b.x_a[at], b.x_b[at], b.d_a[at], b.d_b[at])
    return geometry(at, live & g["flag"], g["volume"], g["area"], g["normal"], point,
                    g.get("twist"))


@kernel("exact")
@dataclass(frozen=True)
class ExactPair:
    """manifold3d Booleans through one host call per step for all the kinds it serves, on the
    candidates compacted into its `candidates` buffer (with no buffer: on the masked rows as
    given, e.g. a fallback's); one row per slot. kinds[k]: (shape A, shape B, d_B / d_A) of
    kind k, None where another kernel does."""

    kinds: tuple
    workers: int = 2
    buffers: tuple[str, ...] = ("candidates",)
    differentiable: bool = False
    label: str = ""

    def rows(self, params, b: PairBatch, caps) -> tuple[Geometry, dict]:
        slots = b.mask.shape[0]
        rel, q_rel = relative_pose(b.x_a, b.q_a, b.x_b, b.q_b, b.d_a)
        if not self.buffers:
            at, live, stats = jnp.arange(slots), b.mask, {}
        else:
            name = buffer_name("candidates", self.label)
            _, at, live = compact(b.mask, caps[name])
            stats = {f"need_{name}": jnp.sum(b.mask), "refreshed": jnp.sum(b.mask)}
        unit = _scatter(_exact_rows(self.kinds, self.workers, b, at, live, rel, q_rel), at, live,
                        slots)
        return _slot_rows(unit, b), stats


@kernel("incremental")
@dataclass(frozen=True)
class IncrementalExact:
    """Exact geometry evaluated again only where the pose change since a pair's last
    evaluation could matter (`jaxdem.contact.incremental`); the others follow the expansion of
    their volume. Keeps a memory per neighbour slot; the due slots go to the host compacted in
    its `refresh` buffer, in one call, and a step with none due makes no call. tol = 0
    evaluates every candidate every step (the exact backend); `search`: the largest gap
    measured for a separated candidate (units of d_eq of the pair's object)."""

    kinds: tuple
    tol: float
    workers: int = 2
    search: float = 0.05
    buffers: tuple[str, ...] = ("refresh", "contacts")
    differentiable: bool = False
    label: str = ""

    @property
    def twists(self) -> bool:
        """Rows carry the twist couple of the expansion's gradient (tol > 0)."""
        return self.tol > 0

    def init_memory(self, slots: int, dtype) -> dict[str, Array]:
        return incremental.init_memory(slots, dtype)

    def rows(self, params, b: PairBatch, caps, memory) -> tuple[Geometry, dict, dict]:
        rel, q_rel = relative_pose(b.x_a, b.q_a, b.x_b, b.q_b, b.d_a)
        reach = jnp.asarray([0.0 if k is None else k[2] * k[1].r_bound for k in self.kinds],
                            rel.dtype)[b.kind]
        mem = incremental.forget(memory, b.mask)
        du, dtheta = incremental.pose_change(mem, rel, q_rel)
        due = incremental.due(mem, b.mask, incremental.motion(du, dtheta, reach), self.tol)
        name = buffer_name("refresh", self.label)
        _, at, live = compact(due, caps[name])
        fresh = _exact_rows(self.kinds, self.workers, b, at, live, rel, q_rel,
                            self.search if self.tol > 0 else 0.0)
        mem = incremental.refreshed(mem, fresh, at, live, rel, q_rel)
        du, dtheta = incremental.pose_change(mem, rel, q_rel)  # zero where just evaluated
        unit = incremental.current(mem, b.mask, due, du, dtheta, gradient=self.tol > 0)
        contacts = buffer_name("contacts", self.label)
        return _contact_rows(unit, b, caps[contacts]), {
            f"need_{name}": jnp.sum(due), f"need_{contacts}": jnp.sum(unit["flag"]),
            "refreshed": jnp.sum(due)}, mem


@kernel("hybrid")
@dataclass(frozen=True)
class HybridPair:
    """Neural detection, exact resolution: the classifier, on the compacted candidates, sends
    the pairs it gives a contact probability of at least `threshold` to the incremental exact
    kernel `secondary`, with every pair whose inner spheres overlap and every pair that was a
    contact at its last exact evaluation (so a contact ends when its Boolean says so, not when
    the classifier loses it); the others are no contact, and the exact memory forgets them. The
    cheap classifier spares the Booleans of the separated candidates, the exact kernel gives
    the contacts' geometry."""

    graphdef: Any
    secondary: IncrementalExact
    threshold: float = 0.05
    buffers: tuple[str, ...] = ("candidates", "refresh", "contacts")
    differentiable: bool = False
    label: str = ""

    @property
    def twists(self) -> bool:
        return self.secondary.twists

    def init_memory(self, slots: int, dtype) -> dict[str, Array]:
        return self.secondary.init_memory(slots, dtype)

    def rows(self, params, b: PairBatch, caps, memory) -> tuple[Geometry, dict, dict]:
        name = buffer_name("candidates", self.label)
        p = neural.contact_probability(self.graphdef, params, b.x_a, b.q_a, b.x_b, b.q_b, b.d_a,
                                       b.mask, caps[name])
        tracked = memory["ok"] & memory["flag"]
        flagged = b.mask & ((p >= self.threshold) | b.deep | tracked)
        geo, stats, memory = self.secondary.rows(None, replace(b, mask=flagged), caps, memory)
        return geo, {**stats, f"need_{name}": jnp.sum(b.mask), "flagged": jnp.sum(flagged)}, memory


@kernel("neural")
@dataclass(frozen=True)
class NeuralPair:
    """The paper's nets for one kind: classifier on the compacted candidates, regressor on the
    compacted predicted contacts. Candidates in `deep` count as contacts whatever the classifier
    says; with `confidence` > 0, verdicts max(p, 1 - p) below it are kept and flagged unsure.
    `buffers`: `neural.pair_buffers` of the nets (those that detect by hull add GJK's rows)."""

    graphdef: Any
    confidence: float = 0.0
    buffers: tuple[str, ...] = ("candidates", "contacts")
    differentiable: bool = True
    label: str = ""

    def rows(self, params, b: PairBatch, caps) -> tuple[Geometry, dict]:
        names = [buffer_name(n, self.label) for n in self.buffers]
        g, src, live, unsure, needs = neural.pair_kind(self.graphdef, params, b.x_a, b.q_a, b.x_b,
                                                       b.q_b, b.d_a, b.mask, b.deep,
                                                       tuple(caps[n] for n in names),
                                                       self.confidence)
        point = contact_point(g["point"], g["normal"], b.x_a[src], b.x_b[src], b.d_a[src], b.d_b[src])
        out = geometry(src, g["flag"], g["volume"], g["area"], g["normal"], point)
        return out, {**{f"need_{n}": k for n, k in zip(names, needs)},
                     "unsure": jnp.sum(unsure), "_unsure_rows": unsure}


@kernel("potential")
@dataclass(frozen=True)
class PotentialPair:
    """A potential net for one kind: V = max(s, 0)^2 and its exact derivatives on every
    compacted candidate (no classifier), with the twist couple of its moment."""

    graphdef: Any
    buffers: tuple[str, ...] = ("candidates",)
    differentiable: bool = True
    label: str = ""
    twists: bool = True  # its rows carry a twist couple

    def rows(self, params, b: PairBatch, caps) -> tuple[Geometry, dict]:
        cap = caps[buffer_name("candidates", self.label)]
        g, src, live, nc, nk = neural.pair_potential(self.graphdef, params, b.x_a, b.q_a, b.x_b,
                                                     b.q_b, b.d_a, b.mask, cap)
        point = contact_point(g["point"], g["normal"], b.x_a[src], b.x_b[src], b.d_a[src], b.d_b[src])
        out = geometry(src, g["flag"], g["volume"], g["area"], g["normal"], point, g["twist"])
        return out, {f"need_{buffer_name('candidates', self.label)}": nc,
                     "_unsure_rows": jnp.zeros_like(live)}


# ---- wall kernels -----------------------------------------------------------------------------
@kernel("sphere_wall")
@dataclass(frozen=True)
class SphereWall:
    """Analytic cap a plane cuts off a sphere; every entry, no buffer."""

    buffers: tuple[str, ...] = ()
    compacted: bool = False
    differentiable: bool = True
    label: str = ""

    def rows(self, params, b: WallBatch, caps) -> tuple[Geometry, dict]:
        g = sphere.sphere_plane(b.x, 0.5 * b.d, b.wall_x, b.wall_n)
        return geometry(jnp.arange(b.mask.shape[0]), g["flag"] & b.mask, g["volume"], g["area"],
                        -b.wall_n, g["point"]), {}


@kernel("exact_wall")
@dataclass(frozen=True)
class ExactWall:
    """The mesh clipped by the plane in pure JAX (exact to round-off), on compacted entries:
    only their surface patches that reach into the wall, compacted over all entries into its
    `patches` buffer."""

    shape: Any
    buffers: tuple[str, ...] = ("walls", "patches")
    compacted: bool = True
    differentiable: bool = True
    label: str = ""

    @property
    def limits(self) -> dict[str, int]:
        """First size of the patches buffer: four meshes' patches (the runner grows it)."""
        return {"patches": 4 * len(exact.patches(self.shape)[0])}

    def rows(self, params, b: WallBatch, caps) -> tuple[Geometry, dict]:
        name = buffer_name("patches", self.label)
        g = exact.plane_rows(self.shape, b.x, b.q, b.d, b.wall_x, b.wall_n, b.mask, caps[name])
        point = wall_point(g["point"], b.wall_x, b.wall_n)
        return geometry(jnp.arange(b.mask.shape[0]), g["flag"] & b.mask, g["volume"], g["area"],
                        -b.wall_n, point), {f"need_{name}": g["hit"],
                                            "_unsure_rows": jnp.zeros_like(b.mask)}


@kernel("neural_wall")
@dataclass(frozen=True)
class NeuralWall:
    """The particle-wall nets on compacted entries; verdicts max(p, 1 - p) below `confidence`
    are flagged unsure."""

    graphdef: Any
    confidence: float = 0.0
    buffers: tuple[str, ...] = ("walls",)
    compacted: bool = True
    differentiable: bool = True
    label: str = ""

    def rows(self, params, b: WallBatch, caps) -> tuple[Geometry, dict]:
        g = neural.plane_rows(self.graphdef, params, b.x, b.q, b.d, b.wall_x, b.wall_n)
        unsure = b.mask & (jnp.abs(g["p"] - 0.5) < self.confidence - 0.5)
        point = wall_point(g["point"], b.wall_x, b.wall_n)
        return geometry(jnp.arange(b.mask.shape[0]), g["flag"] & b.mask, g["volume"], g["area"],
                        -b.wall_n, point), {"unsure": jnp.sum(unsure), "_unsure_rows": unsure}
