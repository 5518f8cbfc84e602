"""Scene builder and Simulation runner: what a researcher uses from a notebook.

    scene = Scene(gravity=(0, 0, -9.81))
    scene.add_spheres(d_eq=0.01, positions=xyz)                  # analytic spheres
    scene.add_particles(sand(400), d_eq=0.01, positions=xyz)     # mesh particles
    scene.add_wall(point=(0, 0, 0), normal=(0, 0, 1))
    sim = Simulation(scene, dt=1e-5)                             # backends chosen from the scene
    out = sim.run(10_000, chunk=500)

Backends: a scene of spheres uses the analytic `sphere` backend; mesh particles use their
shape's `neural` nets (shipped nets are found by shape hash, or pass `nets=`). Interaction kinds
a scene lacks are not traced (no walls: no particle-wall code; one particle: no pair code).
Runs are jitted `lax.scan` chunks; between chunks the runner reallocates an overflowing
neighbour list or contact buffer and reruns the chunk, and stops with a named error on NaN/inf
or a runaway velocity.
"""

from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass, field, replace
from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from ..data.sampling import INNER_FRACTION
from ..shapes import Shape
from .law import DEFAULT as LAW
from .model import Model, State, zeros_state
from .rigid import kinetic_energy
from ..contact.table import build as kernel_table, custom_kernel
from .step import carry_history, evaluate, step


@dataclass
class _Group:
    shape: Shape | None  # None: analytic sphere
    d_eq: float
    x: np.ndarray
    q: np.ndarray
    v: np.ndarray
    w: np.ndarray
    density: float


@dataclass
class Scene:
    """Particles, walls, materials and gravity (SI units)."""

    gravity: tuple[float, float, float] = (0.0, 0.0, -9.81)
    kn: float = 1e14
    kt: float = 1e5
    mu: float = 0.3
    damping: float = 0.7
    # particle-wall friction (None: mu), one value or one per wall in the order they were added;
    # 0 for membrane-like walls
    wall_mu: float | Sequence[float] | None = None
    law: tuple[str, ...] = LAW  # contact-law parts in order (jaxdem.engine.law)
    groups: list = field(default_factory=list)
    walls: list = field(default_factory=list)

    def _add(self, shape, d_eq, positions, quats, velocities, omegas, density) -> "Scene":
        x = np.atleast_2d(np.asarray(positions, float))
        n = len(x)
        q = np.tile([1.0, 0, 0, 0], (n, 1)) if quats is None else np.atleast_2d(np.asarray(quats, float))
        v = np.zeros((n, 3)) if velocities is None else np.broadcast_to(velocities, (n, 3)).astype(float)
        w = np.zeros((n, 3)) if omegas is None else np.broadcast_to(omegas, (n, 3)).astype(float)
        if x.shape[1] != 3 or q.shape != (n, 4):
            raise ValueError(f"positions must be (n, 3) and quats (n, 4); got {x.shape}, {q.shape}")
        if d_eq <= 0 or density <= 0:
            raise ValueError(f"d_eq ({d_eq}) and density ({density}) must be positive")
        q = q / np.linalg.norm(q, axis=1, keepdims=True)
        self.groups.append(_Group(shape, float(d_eq), x, q, v, w, float(density)))
        return self

    def add_spheres(self, d_eq: float, positions, velocities=None, omegas=None,
                    density: float = 2650.0) -> "Scene":
        """Spheres of diameter d_eq (analytic contact geometry)."""
        return self._add(None, d_eq, positions, None, velocities, omegas, density)

    def add_particles(self, shape: Shape, d_eq: float, positions, quats=None, velocities=None,
                      omegas=None, density: float = 2650.0) -> "Scene":
        """Mesh particles of one shape scaled to d_eq; quats (w, x, y, z) body -> world;
        omegas are body-frame angular velocities."""
        return self._add(shape, d_eq, positions, quats, velocities, omegas, density)

    def add_wall(self, point, normal, velocity=(0.0, 0.0, 0.0), servo_stress: float | None = None,
                 servo_area: float = 1.0, servo_gain: float = 0.0, servo_span=None) -> "Scene":
        """Plane wall through `point`; `normal` points into the domain (the particles' side).
        With `servo_stress` (Pa) the wall moves along its normal to hold that compressive stress
        at `servo_gain` m/s per Pa of error, over `servo_area` or, with `servo_span` = wall
        indices (a, b, c, d), over the face |ab| x |cd| as the walls move; else at `velocity`."""
        n = np.asarray(normal, float)
        if np.linalg.norm(n) == 0:
            raise ValueError("a wall normal must be non-zero")
        if servo_stress is not None and (servo_area <= 0 or servo_gain <= 0):
            raise ValueError("a servo wall needs servo_area > 0 and servo_gain > 0")
        servo = (np.nan if servo_stress is None else float(servo_stress), float(servo_area),
                 float(servo_gain))
        span = (-1, -1, -1, -1) if servo_span is None else tuple(int(k) for k in servo_span)
        self.walls.append((np.asarray(point, float), n / np.linalg.norm(n),
                           np.asarray(velocity, float), servo, span))
        return self

    def add_box(self, lo, hi, top: bool = False, servo_stress: float | None = None,
                servo_gain: float = 0.0) -> "Scene":
        """Walls on the faces of the box [lo, hi] facing inwards (no top unless `top`), in the
        order x-, x+, y-, y+, z-, z+. A closed box measures each wall's stress over its current
        face. With `servo_stress` every wall but the floor is a servo wall holding that stress
        (needs `top`; a triaxial cell)."""
        lo, hi = np.asarray(lo, float), np.asarray(hi, float)
        if servo_stress is not None and not top:
            raise ValueError("a servo box needs its top wall: add_box(..., top=True)")
        first = len(self.walls)
        for a in range(3):
            e = np.eye(3)[a]
            for k, (point, normal) in enumerate(((lo, e), (hi, -e))):
                if a == 2 and k == 1 and not top:
                    continue
                others = [first + 2 * b + c for b in range(3) if b != a for c in (0, 1)]
                on = servo_stress is not None and not (a == 2 and k == 0)
                self.add_wall(point, normal, servo_stress=servo_stress if on else None,
                              servo_gain=servo_gain if on else 0.0, servo_span=others if top else None)
        return self

    @property
    def n(self) -> int:
        return sum(len(g.x) for g in self.groups)


def _masses(g: _Group) -> tuple[float, np.ndarray, float, float]:
    """Mass, principal inertia, bounding radius and the nets' inner-sphere radius (0.9 r_inner,
    where the training range ends; zero for analytic spheres, which have no such limit)."""
    if g.shape is None:
        m = g.density * math.pi / 6 * g.d_eq ** 3
        return m, np.full(3, 0.1 * m * g.d_eq ** 2), 0.5 * g.d_eq, 0.0
    return (g.density * g.shape.volume * g.d_eq ** 3, g.density * g.shape.inertia * g.d_eq ** 5,
            g.shape.r_bound * g.d_eq, INNER_FRACTION * g.shape.r_inner * g.d_eq)


def impact_overlap(model: Model, speed: float, k: int | None = None) -> float:
    """Peak overlap depth / d of a head-on impact of two particles like particle k (default: the
    smallest; as equal spheres) at `speed` each: kinetic energy of the reduced mass = the volume
    law's kn V^2 / 2."""
    k = int(np.argmin(np.asarray(model.mass))) if k is None else k
    d, m = float(model.d_eq[k]), float(model.mass[k])
    return lens_depth(math.sqrt(2 * 0.5 * (0.5 * m) * (2 * speed) ** 2 / float(model.kn)), d)


def lens_depth(volume: float, d: float) -> float:
    """Overlap depth / d of two equal spheres of diameter d whose lens has `volume`
    (V = pi delta^2 (3 d - delta) / 12, inverted by bisection)."""
    lo, hi = 0.0, d
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if math.pi * mid ** 2 * (3 * d - mid) / 12 < volume else (lo, mid)
    return lo / d


def critical_dt(model: Model, overlap: float = 0.05, speed: float | None = None) -> float:
    """Estimated critical step: the least over the particle species of 2 sqrt(m_eff / k), with
    k = dF/d(delta) of two equal spheres of the species' size at an overlap of `overlap` d_eq, or
    at the peak overlap of an impact at `speed` if that is deeper (F = kn V A stiffens as
    delta^2); m_eff is the pair's reduced mass m / 2 when the scene has pairs, else m. At a
    given relative overlap k / m grows with d, so the largest grains usually set the step."""
    species = np.unique(np.c_[np.asarray(model.d_eq), np.asarray(model.mass)], axis=0,
                        return_index=True)[1]
    return min(_species_dt(model, int(k), overlap, speed) for k in species)


def _species_dt(model: Model, k: int, overlap: float, speed: float | None) -> float:
    """critical_dt's estimate for particles like particle k."""
    if speed is not None:
        overlap = max(overlap, impact_overlap(model, speed, k))
    r = 0.5 * float(model.d_eq[k])
    delta = overlap * 2 * r
    area = math.pi * (r * delta - delta ** 2 / 4)
    vol = math.pi * delta ** 2 * (6 * r - delta) / 12
    stiff = float(model.kn) * (area ** 2 + vol * math.pi * (r - delta / 2))
    m = float(model.mass[k]) * (0.5 if model.pp_backend is not None else 1.0)
    return 2.0 * math.sqrt(m / stiff)


class SimulationError(RuntimeError):
    """A run stopped: the message names the step, the particle and the likely cause."""


class Simulation:
    """Model, State and neighbour list of a scene, and a chunked, jitted runner."""

    def __init__(self, scene: Scene, dt: float, backend: str = "auto", nets=None,
                 skin: float | None = None, capacity: dict | None = None,
                 max_speed: float = 100.0, workers: int = 2, dtype=jnp.float64,
                 fallback: str | None = "exact", confidence: float = 0.0):
        """backend: "auto" (spheres: sphere; meshes: neural), "neural" or "exact" (meshes), or
        the name of a registered geometry kernel (`jaxdem.contact.kernels`, docs/ARCHITECTURE.md).
        fallback: "exact" gives neural contacts beyond the nets' training range (inner spheres
        overlapping, or a wall closer than the inner sphere) exact geometry (pairs: manifold3d
        through a callback, only in steps that have such contacts; walls: mesh clipping); None
        leaves them to the nets (counted and reported) and keeps the run differentiable.
        confidence: with fallback="exact", contacts whose classifier verdict max(p, 1 - p) is
        below it (e.g. 0.9: p between 0.1 and 0.9) get exact geometry too; 0 (default): off.
        capacity: initial buffer sizes {"candidates", "contacts", "walls"}; by default sized from
        the first evaluation (x 1.15) and grown, with a rerun of the chunk, when a run outgrows them."""
        if not scene.groups:
            raise ValueError("the scene has no particles: add_spheres or add_particles first")
        self.scene, self.max_speed, self.dtype = scene, max_speed, dtype
        with jax.enable_x64(dtype == jnp.float64):
            if fallback not in ("exact", None):
                raise ValueError(f"fallback must be 'exact' or None, got {fallback!r}")
            if not 0.0 <= confidence < 1.0 or (confidence > 0 and fallback != "exact"):
                raise ValueError(f"confidence must be in [0, 1) and needs fallback='exact' (low-"
                                 f"confidence contacts go to the exact backend), got {confidence!r}")
            self.model, self.state = self._build(scene, float(dt), backend, nets, workers, fallback,
                                                 float(confidence))
            d = float(np.max(np.asarray(self.model.d_eq)))
            self.skin = 0.1 * d if skin is None else float(skin)
            self._nbr_fn, self.nbrs = self._neighbours()
            slots = 1 if self.nbrs is None else int(self.nbrs.idx.shape[1])
            pair = set(self.model.pair_buffers)
            full = {k: slots if k in pair else max(1, self.model.n * self.model.n_walls)
                    for k in self.model.buffers}
            if capacity:
                self.capacity = {k: int(capacity[k]) for k in self.model.buffers}
            else:
                need = self._evaluate(self.state, full)[0].stats
                self.capacity = {k: _bucket(int(1.15 * int(need[f"need_{k}"])) + 16) for k in full}
            self.state, self.rows = self._evaluate(self.state)
        speed = float(np.max(np.linalg.norm(np.asarray(self.state.v), axis=1)))
        est = critical_dt(self.model, speed=speed)
        if dt > est:
            warnings.warn(f"dt = {dt:g} s exceeds the estimated critical step {est:.3g} s "
                          f"(2 sqrt(m_eff/k) at the overlap of a {speed:.3g} m/s impact, at least "
                          "5 %): the run may blow up; reduce dt", stacklevel=2)
        self._chunks: dict = {}
        self.compile_seconds = 0.0  # spent compiling chunk runners so far

    # ---- construction -------------------------------------------------------------------
    def _build(self, scene: Scene, dt: float, backend: str, nets, workers: int,
               fallback: str | None, confidence: float) -> tuple[Model, State]:
        props = [_masses(g) for g in scene.groups]
        count = [len(g.x) for g in scene.groups]
        rep = lambda vals: np.repeat(np.asarray(vals), count, axis=0)  # noqa: E731
        mass, inertia, r_bound = rep([p[0] for p in props]), rep([p[1] for p in props]), rep([p[2] for p in props])
        d_eq = rep([g.d_eq for g in scene.groups])
        r_trained = rep([p[3] for p in props])
        species, group_species = _species(scene)
        n = int(sum(count))
        need_pp, need_pb = n >= 2, bool(scene.walls)  # model only what the scene requires
        custom = custom_kernel(backend)  # names the choices for an unknown backend
        spheres = [g.shape is None for g in scene.groups]
        if any(spheres) and not all(spheres):
            raise ValueError("analytic spheres cannot share a scene with mesh particles: add the "
                             "spheres as meshes, add_particles(jaxdem.shapes.sphere(400), ...)")
        if all(spheres) and backend != "auto" and custom is None:
            raise ValueError("a scene of spheres uses the analytic sphere backend: backend='auto'")
        table, pp_params, pb_params = kernel_table(species, backend, need_pp, need_pb, nets, workers,
                                                   fallback, confidence)
        f = lambda a: jnp.asarray(a, self.dtype)  # noqa: E731
        walls = scene.walls
        wall_n = f(np.array([w[1] for w in walls]).reshape(-1, 3))
        servo = np.array([w[3] for w in walls]).reshape(-1, 3)
        span = np.array([w[4] for w in walls], np.int32).reshape(-1, 4)
        if all(spheres) or backend == "exact" or custom is not None:
            r_trained = np.zeros_like(r_trained)  # only the nets have a training range
        model = Model(species=jnp.asarray(rep(group_species), jnp.int32), mass=f(mass),
                      inertia=f(inertia), d_eq=f(d_eq), r_bound=f(r_bound), r_trained=f(r_trained),
                      kn=f(scene.kn), kt=f(scene.kt), mu=f(scene.mu),
                      wall_mu=f(_wall_mu(scene.mu if scene.wall_mu is None else scene.wall_mu,
                                         len(walls))),
                      damping=f(scene.damping),
                      gravity=f(scene.gravity), dt=f(dt), wall_normal=wall_n,
                      servo_stress=f(servo[:, 0]), servo_area=f(servo[:, 1]),
                      servo_span=jnp.asarray(span, jnp.int32), servo_gain=f(servo[:, 2]),
                      domain_lo=f(np.zeros(3)),
                      pp_params=pp_params, pb_params=pb_params, table=table, law=tuple(scene.law))
        x = np.concatenate([g.x for g in scene.groups])
        _check_inside_walls(x, walls)
        q = np.concatenate([g.q for g in scene.groups])
        v = np.concatenate([g.v for g in scene.groups])
        w = np.concatenate([g.w for g in scene.groups])
        state = zeros_state(f(x), f(q), f(v), f(w), model.inertia,
                            f(np.array([w_[0] for w_ in walls]).reshape(-1, 3)),
                            f(np.array([w_[2] for w_ in walls]).reshape(-1, 3)), model.buffers)
        return model, state

    def _neighbours(self, extents=None):
        """jax-md neighbour function on a cell list over the domain box (particle extents plus
        a margin; positions are shifted by the box origin), and an allocated list."""
        from jax_md import partition, space

        if self.model.pp_backend is None:
            return None, None
        x = np.asarray(self.state.x) if extents is None else extents
        cutoff = 2 * float(np.max(np.asarray(self.model.r_bound))) + self.skin
        lo, hi = x.min(0), x.max(0)
        margin = 0.25 * (hi - lo) + 4 * cutoff
        self.domain = (lo - margin, hi + margin)
        self.model = replace(self.model, domain_lo=jnp.asarray(self.domain[0], self.dtype))
        disp, _ = space.free()
        # rebuilt only when a particle has moved half the skin; the check itself is O(N)
        fn = partition.neighbor_list(disp, jnp.asarray(self.domain[1] - self.domain[0]), cutoff,
                                     dr_threshold=self.skin, capacity_multiplier=1.5,
                                     format=partition.NeighborListFormat.OrderedSparse)
        self._nbr_fn = fn
        return fn, self.allocate_neighbours(self.state.x, self.model.n)

    def allocate_neighbours(self, x, extra: int):
        """A neighbour list of positions x with at least `extra` spare pair slots."""
        return _allocate(self._nbr_fn, x - self.model.domain_lo, extra)

    def reserve(self, candidates: int, contacts: int, walls: int, neighbour_slots: int = 0) -> None:
        """Size the contact buffers (rounded up to the runner's buckets) and give the neighbour
        list at least `neighbour_slots` spare pair slots now, before a run that will need them:
        each growth during a run costs a rerun of its chunk and a recompile."""
        self.capacity = {"candidates": _bucket(int(candidates)), "contacts": _bucket(int(contacts)),
                         "walls": _bucket(int(walls))}
        if self.nbrs is not None:
            self.nbrs = self.allocate_neighbours(self.state.x, int(neighbour_slots))

    def _inside(self, x: np.ndarray) -> bool:
        return bool(np.all((x >= self.domain[0]) & (x < self.domain[1])))

    @property
    def caps(self) -> tuple[tuple[str, int], ...]:
        """The buffer capacities as the step takes them: (name, size) pairs, hashable."""
        return tuple(sorted((k, int(v)) for k, v in self.capacity.items()))

    def _evaluate(self, state: State, capacity: dict | None = None) -> tuple[State, dict]:
        from .step import evaluate

        c = self.caps if capacity is None else tuple(sorted(capacity.items()))
        return jax.jit(evaluate, static_argnums=3)(self.model, state, self.nbrs, c)

    # ---- running ----------------------------------------------------------------------------
    def _chunk_fn(self, steps: int):
        """The compiled runner of `steps`-step chunks, cached on everything that shapes the
        program: the step count, the capacities, and the structure, shapes and dtypes of the
        Model, State and neighbour list (a per-wall friction after a scalar one is a new program)."""
        args = (self.model, self.state, self.nbrs)
        key = (steps, self.caps, jax.tree.structure(args),
               tuple((a.shape, str(a.dtype)) for a in jax.tree.leaves(args)))
        if key not in self._chunks:
            cap = self.caps

            def run(model, state, nbrs):
                if nbrs is not None:  # springs onto the slots of a reallocated list
                    state = carry_history(state, nbrs.idx, model.n)
                rows0 = jax.tree.map(lambda a: jnp.zeros(a.shape, a.dtype), jax.eval_shape(
                    lambda: evaluate(model, state, nbrs, cap)[1]))

                def body(carry, _):
                    s, nb, _ = carry
                    s, nb, rows = step(model, s, nb, cap)
                    ok = jnp.all(jnp.isfinite(s.x)) & jnp.all(jnp.isfinite(s.v))
                    out = {"ok": ok, "kinetic": kinetic_energy(model.mass, s.v, s.pi, model.inertia),
                           "potential": -jnp.sum(model.mass * (s.x @ model.gravity)),
                           "elastic": s.stats["elastic"], "contacts_pp": s.stats["contacts_pp"],
                           "contacts_pb": s.stats["contacts_pb"],
                           "out_of_range": s.stats["out_of_range"], "unsure": s.stats["unsure"],
                           **{k: v for k, v in s.stats.items() if k.startswith("need_")},
                           "max_speed": jnp.max(jnp.linalg.norm(s.v, axis=-1))}
                    return (s, nb, rows), out
                return jax.lax.scan(body, (state, nbrs, rows0), None, length=steps)

            t0 = time.perf_counter()
            self._chunks[key] = jax.jit(run).lower(self.model, self.state, self.nbrs).compile()
            self.compile_seconds += time.perf_counter() - t0
        return self._chunks[key]

    def compile(self, chunk: int) -> float:
        """Compile the runner for chunks of `chunk` steps now (ahead of time); returns seconds."""
        before = self.compile_seconds
        with jax.enable_x64(self.dtype == jnp.float64):
            self._chunk_fn(chunk)
        return self.compile_seconds - before

    def run(self, steps: int, chunk: int = 1000, progress: bool = False, log=print) -> dict:
        """Advance `steps` steps in chunks; returns per-step series (energy terms, contact counts,
        maximum speed) as NumPy arrays."""
        from tqdm import tqdm

        series: dict[str, list] = {}
        bar = tqdm(total=steps, unit="step", disable=not progress)
        done = reruns = 0
        with jax.enable_x64(self.dtype == jnp.float64):
            while done < steps:
                k = min(chunk, steps - done)
                (state, nbrs, rows), out = self._chunk_fn(k)(self.model, self.state, self.nbrs)
                if self.nbrs is not None and not self._inside(np.asarray(state.x)):
                    self._check(state, out)  # a blow-up, not a flow: do not grow the domain for it
                    ext = np.concatenate([np.asarray(self.state.x), np.asarray(state.x)])
                    ext = ext[np.isfinite(ext).all(1)]
                    self._nbr_fn, self.nbrs = self._neighbours(ext)
                    log(f"particles left the neighbour-list domain in the chunk from step "
                        f"{int(self.state.step)}: domain now {np.round(self.domain, 4).tolist()}, "
                        "rerunning the chunk")
                    continue
                if self.nbrs is not None and bool(nbrs.did_buffer_overflow):
                    cap = int(self.nbrs.idx.shape[1])
                    reruns += 1
                    if reruns > 20:
                        raise SimulationError(f"the neighbour list still overflows at capacity {cap}")
                    self.nbrs = self.allocate_neighbours(self.state.x, cap + self.model.n)
                    log(f"neighbour list overflowed in the chunk from step {int(self.state.step)}: "
                        f"capacity {cap} -> {int(self.nbrs.idx.shape[1])}, rerunning the chunk")
                    continue
                over = {k: int(np.max(out[f"need_{k}"])) for k in self.capacity
                        if int(np.max(out[f"need_{k}"])) > self.capacity[k]}
                if over:
                    for k, need in over.items():
                        self.capacity[k] = _bucket(int(1.5 * need))
                    log(f"buffer overflow ({', '.join(over)}): capacities now {self.capacity}, "
                        "rerunning the chunk")
                    continue
                self._check(state, out)
                deep = np.asarray(out["out_of_range"])
                if deep.any():
                    first = int(self.state.step) + 1 + int(np.argmax(deep > 0))
                    how = ("given exact geometry (fallback)" if self.model.fallback == "exact" else
                           "left to the nets, which extrapolate there (fallback=None)")
                    log(f"{int(deep.sum())} contact evaluations in steps {int(self.state.step) + 1}-"
                        f"{int(self.state.step) + k} lie beyond the nets' training range (inner "
                        f"spheres overlapping; first at step {first}): {how}; reduce the impact "
                        "speed or dt, or stiffen kn, to stay in range")
                unsure = int(np.sum(out["unsure"]))
                if unsure:
                    log(f"{unsure} contact evaluations in steps {int(self.state.step) + 1}-"
                        f"{int(self.state.step) + k} had a classifier verdict below confidence "
                        f"{self.model.confidence:g}: given exact geometry (fallback)")
                self.state, self.nbrs, self.rows = state, nbrs, rows
                for key, val in out.items():
                    series.setdefault(key, []).append(np.asarray(val))
                done += k
                bar.update(k)
        bar.close()
        return {k: np.concatenate(v) for k, v in series.items()}

    def rollout(self, steps: int, remat: bool = True, margin: float = 1.25, fixed: bool = False,
                log=print):
        """A pure `run(model, state) -> final State` of `steps` steps for `jax.grad`, `jax.jvp`
        and `jax.vmap` (`engine.rollout`), on this Simulation's neighbour list and buffers, sized
        now by a forward run from the current state (grown until nothing overflows, then by
        `margin`). final.stats["overflow"] is True where a run at other inputs outgrew them, or,
        with `fixed` neighbour pairs (cheaper under vmap), moved more than half the skin."""
        from .rollout import check_differentiable, overflowed, rollout

        check_differentiable(self.model)
        with jax.enable_x64(self.dtype == jnp.float64):
            fwd = jax.jit(rollout, static_argnums=(3, 4, 5, 6))
            for _ in range(20):
                final, nbrs, need = fwd(self.model, self.state, self.nbrs, steps, self.caps, False,
                                        fixed)
                self._check_final(final, steps)  # a blow-up, not a flow: do not grow the domain for it
                if self.nbrs is not None and not self._inside(np.asarray(final.x)):
                    ext = np.concatenate([np.asarray(self.state.x), np.asarray(final.x)])
                    self._nbr_fn, self.nbrs = self._neighbours(ext[np.isfinite(ext).all(1)])
                    continue
                if bool(need["neighbours"]):
                    self.nbrs = self.allocate_neighbours(self.state.x, self.nbrs.idx.shape[1])
                    continue
                over = {k: int(need[k]) for k in self.capacity if int(need[k]) > self.capacity[k]}
                if not over:
                    break
                for k, n in over.items():
                    self.capacity[k] = _bucket(int(1.5 * n))
            else:
                raise SimulationError("the rollout's buffers still overflow after 20 resizes")
            self.capacity = {k: max(c, _bucket(int(margin * int(need[k]))))
                             for k, c in self.capacity.items()}
            if self.nbrs is not None and margin > 1:
                slots = int(self.nbrs.idx.shape[1])
                self.nbrs = self.allocate_neighbours(self.state.x, int((margin - 1) * slots))
        caps, nbrs = self.caps, self.nbrs
        drift = 0.5 * self.skin if fixed else np.inf
        if fixed and float(need["drift"]) > drift:
            raise SimulationError(f"fixed neighbour pairs: particles move {float(need['drift']):.3g} m "
                                  f"in {steps} steps, more than half the skin ({drift:.3g} m): "
                                  "use fewer steps, a larger skin, or fixed=False")
        log(f"rollout of {steps} steps: buffers {self.capacity}, "
            f"{0 if nbrs is None else int(nbrs.idx.shape[1])} neighbour slots")

        def run(model: Model, state: State) -> State:
            final, _, need = rollout(model, state, nbrs, steps, caps, remat, fixed)
            return final.replace(stats={**final.stats, "overflow": overflowed(need, caps, drift)})
        return run

    def remove_wall(self, k: int) -> None:
        """Take wall k away (e.g. the gate of a column collapse); its contacts end at once."""
        if not 0 <= k < self.model.n_walls:
            raise ValueError(f"no wall {k}: the scene has {self.model.n_walls}")
        self.state = self.state.replace(wall_on=self.state.wall_on.at[k].set(0.0),
                                        wall_force=self.state.wall_force.at[k].set(0.0))

    def set_wall(self, k: int, velocity=None, servo_stress: float | None = None,
                 servo_gain: float | None = None) -> None:
        """Switch wall k between stages (no recompile): to a prescribed `velocity`, or to a servo
        holding `servo_stress` (optionally with a new gain). E.g. a triaxial test's shear stage:
        the top wall moves at a constant speed while the lateral walls keep their servo."""
        if not 0 <= k < self.model.n_walls:
            raise ValueError(f"no wall {k}: the scene has {self.model.n_walls}")
        if (velocity is None) == (servo_stress is None):
            raise ValueError("give either velocity= or servo_stress=")
        m, s = self.model, self.state
        with jax.enable_x64(self.dtype == jnp.float64):
            if velocity is not None:
                self.model = replace(m, servo_stress=m.servo_stress.at[k].set(jnp.nan))
                self.state = s.replace(wall_v=s.wall_v.at[k].set(jnp.asarray(velocity, s.wall_v.dtype)))
            else:
                gain = m.servo_gain[k] if servo_gain is None else servo_gain
                if not gain > 0:
                    raise ValueError("a servo wall needs servo_gain > 0")
                self.model = replace(m, servo_stress=m.servo_stress.at[k].set(servo_stress),
                                     servo_gain=m.servo_gain.at[k].set(gain))

    def set_material(self, mu: float | None = None, damping: float | None = None,
                     wall_mu: float | Sequence[float] | None = None) -> None:
        """Change friction or local damping between stages (no recompile), e.g. a dense triaxial
        specimen packed frictionless and sheared at mu = 0.3; springs above the new cap are
        clipped at the next step. `wall_mu`: one value, or one per wall (a recompile if the
        shape changes)."""
        if wall_mu is not None:
            wall_mu = _wall_mu(wall_mu, self.model.n_walls)
        with jax.enable_x64(self.dtype == jnp.float64):
            kw = {k: jnp.asarray(v, self.dtype) for k, v in
                  (("mu", mu), ("damping", damping), ("wall_mu", wall_mu)) if v is not None}
            self.model = replace(self.model, **kw)

    def contacts(self) -> dict[str, dict[str, np.ndarray]]:
        """The live contacts of the last evaluation as NumPy rows, from the rows the step
        returned (no geometry is recomputed): {"pp": i, j, point, normal (i -> j), fn, ft
        (tangential force on j), energy (per law part); "pb": p, w, point, normal (particle ->
        wall), fn, ft (on the particle), energy}."""
        out = {}
        for kind, r in self.rows.items():
            live = np.asarray(r.live)
            a, b = ("i", "j") if kind == "pp" else ("p", "w")
            out[kind] = {a: np.asarray(r.i)[live], b: np.asarray(r.j)[live],
                         "point": np.asarray(r.geo.point)[live],
                         "normal": np.asarray(r.geo.normal)[live], "fn": np.asarray(r.fn)[live],
                         "ft": np.asarray(r.ft)[live],
                         "energy": {k: np.asarray(v)[live] for k, v in r.energy.items()}}
        return out

    def wall_stress(self) -> np.ndarray:
        """(W,) compressive stress on each wall at the last evaluation (Pa)."""
        from .step import wall_stress

        with jax.enable_x64(self.dtype == jnp.float64):
            return np.asarray(wall_stress(self.model, self.state))

    # ---- checkpoints --------------------------------------------------------------------------
    def save(self, path) -> None:
        """Write the full State and the buffer capacities (orbax, atomic); `restore` resumes."""
        import json
        import os
        from pathlib import Path

        import orbax.checkpoint as ocp

        path = Path(path).resolve()
        path.mkdir(parents=True, exist_ok=True)
        io = ocp.StandardCheckpointer()
        io.save(path / "state", self.state, force=True)
        io.wait_until_finished()
        meta = {"capacity": self.capacity, "n": self.model.n, "dt": float(self.model.dt),
                "neighbour_capacity": None if self.nbrs is None else int(self.nbrs.idx.shape[1]),
                "history_slots": int(self.state.hist_f.shape[0])}
        tmp = path / ".sim.json.tmp"
        tmp.write_text(json.dumps(meta))
        os.replace(tmp, path / "sim.json")

    def restore(self, path) -> None:
        """Load a State saved by `save` from a Simulation of the same scene."""
        import json
        from pathlib import Path

        import orbax.checkpoint as ocp

        path = Path(path).resolve()
        meta = json.loads((path / "sim.json").read_text())
        if meta["n"] != self.model.n:
            raise ValueError(f"{path} holds {meta['n']} particles, this scene {self.model.n}: "
                             "restore into a Simulation of the same scene")
        with jax.enable_x64(self.dtype == jnp.float64):
            # restored as saved (a dict), then checked against this State field by field:
            # diagnostics added to the State since the save start at zero
            raw = ocp.StandardCheckpointer().restore(path / "state")
            fields = {}
            for name in ("x", "q", "v", "pi", "force", "torque", "hist_w", "wall_x", "wall_v",
                         "wall_force", "wall_on", "t", "step"):
                old, new = getattr(self.state, name), raw[name]
                if old.shape != new.shape:
                    raise ValueError(f"{path}: saved {name} has shape {new.shape}, this scene "
                                     f"{old.shape}: restore into a Simulation of the same scene")
                fields[name] = jnp.asarray(new, old.dtype)
            stats = {k: jnp.asarray(raw["stats"].get(k, jnp.zeros_like(v)), v.dtype)
                     for k, v in self.state.stats.items()}
            self.state = self.state.replace(  # pair springs of the saved neighbour slots
                hist_ij=jnp.asarray(raw["hist_ij"], jnp.int32),
                hist_f=jnp.asarray(raw["hist_f"], self.state.hist_f.dtype), stats=stats, **fields)
            self.capacity = {k: int(meta["capacity"].get(k, c)) for k, c in self.capacity.items()}
            if self.nbrs is not None:
                base = int(self.allocate_neighbours(self.state.x, 0).idx.shape[1])
                self.nbrs = self.allocate_neighbours(self.state.x, meta["neighbour_capacity"] - base)
            self.rows = self._stored_rows()

    def _stored_rows(self) -> dict:
        """The contact rows of the current state with the springs it stores (its last
        evaluation's), for a state that did not come out of a step (a restored one)."""
        from .step import carry_history

        _, rows = self._evaluate(self.state)
        out = dict(rows)
        if "pp" in rows:
            hist = carry_history(self.state, self.nbrs.idx, self.model.n).hist_f
            r = rows["pp"]
            out["pp"] = replace(r, ft=jnp.where(r.live[:, None], hist[r.geo.src], 0.0))
        if "pb" in rows:
            r = rows["pb"]
            out["pb"] = replace(r, ft=jnp.where(r.live[:, None], self.state.hist_w[r.i, r.j], 0.0))
        return out

    def _check_final(self, state: State, steps: int) -> None:
        """Raise a SimulationError when a rollout's final state holds NaN/inf or a runaway
        speed: a blow-up, for which the neighbour domain must not grow."""
        v = np.nan_to_num(np.asarray(state.v), nan=np.inf)
        speed = np.linalg.norm(v, axis=1)
        finite = np.isfinite(np.asarray(state.x)).all() and np.isfinite(speed).all()
        if finite and speed.max() <= self.max_speed:
            return
        who = int(np.argmax(speed))
        what = "NaN/inf in the state" if not finite else f"speed above {self.max_speed} m/s"
        raise SimulationError(
            f"{what} after a rollout of {steps} steps (particle {who}); likely causes: dt "
            f"{float(self.model.dt):g} s against the estimated critical {critical_dt(self.model):.3g} s, "
            f"a too stiff kn ({float(self.model.kn):g}), or overlapping initial positions")

    def _check(self, state: State, out: dict) -> None:
        ok = np.asarray(out["ok"])
        fast = np.asarray(out["max_speed"]) > self.max_speed
        if ok.all() and not fast.any():
            return
        first = int(np.argmax(~ok | fast))
        at = int(self.state.step) + first + 1
        v = np.asarray(state.v)
        bad = np.where(~np.isfinite(v).all(1) | (np.linalg.norm(np.nan_to_num(v, nan=np.inf), axis=1)
                                                  > self.max_speed))[0]
        who = int(bad[0]) if len(bad) else -1
        what = "NaN/inf in the state" if not ok.all() else f"speed above {self.max_speed} m/s"
        raise SimulationError(
            f"{what} at step {at} (particle {who}); likely causes: dt {float(self.model.dt):g} s "
            f"against the estimated critical {critical_dt(self.model):.3g} s, a too stiff kn "
            f"({float(self.model.kn):g}), or overlapping initial positions")



def _wall_mu(mu, n_walls: int) -> np.ndarray:
    """Particle-wall friction: a scalar, or one coefficient per wall; each >= 0."""
    m = np.asarray(mu, float)
    if m.ndim > 1 or (m.ndim == 1 and len(m) != n_walls) or not np.all(m >= 0):
        raise ValueError(f"wall_mu={mu!r}: give one friction coefficient >= 0, or one per wall "
                         f"({n_walls} here, in the order they were added)")
    return m

def _check_inside_walls(x: np.ndarray, walls: list) -> None:
    """Every centre on the domain side of every wall: a grain that starts behind a wall plane
    is pushed through it at once (a lattice taller than its box launched grains at 100 m/s)."""
    for k, (point, normal, *_) in enumerate(walls):
        depth = (x - point) @ normal
        if np.any(depth < 0):
            i = int(np.argmin(depth))
            raise ValueError(f"particle {i} starts behind wall {k} (its centre {np.round(x[i], 4).tolist()} "
                             f"is {-depth[i]:.3g} m beyond the plane through "
                             f"{np.round(point, 4).tolist()} with inward normal {np.round(normal, 3).tolist()}): "
                             "place every particle inside the walls, or move the wall")


def _bucket(n: int) -> int:
    """The smallest of 8, 9, ..., 15 x 2^k at least n: buffer sizes within 12.5 % of the need
    (the nets' cost grows with the buffer), few distinct sizes (each one compiles once)."""
    k = max(0, int(n).bit_length() - 4)
    for m in range(8, 17):
        if m << k >= n:
            return m << k
    raise AssertionError


def _allocate(fn, x, extra: int):
    """jax-md allocation with at least `extra` pair slots beyond 1.5 x the current pairs (its
    sparse formats count extra capacity per particle); its int64 -> int32 scatter under x64
    warns upstream, harmlessly."""
    per = max(0, -(-int(extra) // x.shape[0]))
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="scatter inputs have incompatible types")
        return fn.allocate(x, extra_capacity=per)


def _species(scene: Scene) -> tuple[list[tuple[Shape | None, float]], list[int]]:
    """The distinct (shape, d_eq) of a scene in order of appearance, and each group's index."""
    species: list[tuple[Shape | None, float]] = []
    index = []
    for g in scene.groups:
        key = (g.shape, g.d_eq)
        if key not in species:
            species.append(key)
        index.append(species.index(key))
    return species, index
