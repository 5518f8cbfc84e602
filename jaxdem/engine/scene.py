"""The scene builder and the functional core: what a scene holds, and the pure pieces made
from it.

    scene = Scene(gravity=(0, 0, -9.81))
    scene.add_spheres(d_eq=0.01, positions=xyz)                  # analytic spheres
    scene.add_particles(sand(400), d_eq=0.01, positions=xyz)     # mesh particles
    scene.add_wall(point=(0, 0, 0), normal=(0, 0, 1))
    model, init_fn, step_fn = functional(scene, dt=1e-5)         # pure: jit, vmap, grad
    sim = Simulation(scene, dt=1e-5)                             # or the runner (runner.py)

Backends: a scene of spheres uses the analytic `sphere` kernels; mesh particles use their
shape's `neural` nets (shipped nets are found by mesh, or pass `nets=`), `exact` geometry, the
`hybrid` of both (the nets' classifier detects, exact geometry resolves), or a registered kernel. Interaction kinds a scene lacks are not traced (no walls: no particle-wall
code; one particle: no pair code).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import partial
from typing import Callable, Sequence

import jax.numpy as jnp
import numpy as np

from ..contact.table import build as kernel_table, custom_kernel
from ..data.sampling import INNER_FRACTION
from ..shapes import Shape
from .law import DEFAULT as LAW
from .model import Model, State, zeros_state
from .step import step
from .walls import WallSpec, build as build_walls


PAPER_KT = 1e5  # the paper's printed tangential stiffness, taken as N/m^3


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
    """Particles, walls, materials and gravity (SI units). The defaults are the values every
    scenario uses: the paper's kn, mu and damping, and kt = 3e9 N/m^3, the paper's k_t = 1e5
    read as N/m over a 1 cm grain's contact area (literally, in this law's N/m^3, it never
    mobilises friction); `Scene.paper()` has the paper's printed k_t."""

    gravity: tuple[float, float, float] = (0.0, 0.0, -9.81)
    kn: float = 1e14  # N/m^5: F = kn V A
    kt: float = 3e9  # N/m^3: dF_t = -kt A v_t dt
    mu: float = 0.3
    damping: float = 0.7

    @classmethod
    def paper(cls, **kw) -> "Scene":
        """A Scene with the paper's printed constants (kn 1e14, k_t 1e5, mu 0.3, damping 0.7),
        the rest as given."""
        return cls(**{"kn": 1e14, "kt": PAPER_KT, "mu": 0.3, "damping": 0.7, **kw})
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
                 servo_area: float = 1.0, servo_gain: float = 0.0, servo_span=None,
                 controller: str = "prescribed", params: Sequence[float] = ()) -> "Scene":
        """Plane wall through `point`; `normal` points into the domain (the particles' side).
        With `servo_stress` (Pa) the wall moves along its normal to hold that compressive stress
        at `servo_gain` m/s per Pa of error, over `servo_area` or, with `servo_span` = wall
        indices (a, b, c, d), over the face |ab| x |cd| as the walls move; else at `velocity`,
        or as a registered `controller` (jaxdem.engine.walls) with its `params` decides."""
        n = np.asarray(normal, float)
        if np.linalg.norm(n) == 0:
            raise ValueError("a wall normal must be non-zero")
        if servo_stress is not None and (servo_area <= 0 or servo_gain <= 0):
            raise ValueError("a servo wall needs servo_area > 0 and servo_gain > 0")
        span = (-1, -1, -1, -1) if servo_span is None else tuple(int(k) for k in servo_span)
        if controller != "prescribed" and servo_stress is not None:
            raise ValueError("give servo_stress= (the servo controller) or controller=, not both")
        name = "servo" if servo_stress is not None else controller
        self.walls.append(WallSpec(np.asarray(point, float), n / np.linalg.norm(n),
                                   np.asarray(velocity, float), name,
                                   0.0 if servo_stress is None else float(servo_stress),
                                   float(servo_area), float(servo_gain), span,
                                   tuple(float(p) for p in params)))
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


def build(scene: Scene, dt: float, backend: str = "auto", nets=None, workers: int = 2,
          fallback: str | None = "exact", confidence: float = 0.0,
          dtype=jnp.float64, tolerance: float = 0.0) -> tuple[Model, State]:
    """The static Model and the initial State of a scene (call under `jax.enable_x64` for
    float64): masses and inertia per particle, the kernel tables of the chosen backend
    (`jaxdem.contact.table`), materials, walls. Interactions the scene lacks get no kernels.
    tolerance > 0 (exact backend): pairs evaluated again only where the pose change since
    their last evaluation exceeds it (`jaxdem.contact.incremental`)."""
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
                                               fallback, confidence, tolerance)
    f = lambda a: jnp.asarray(a, dtype)  # noqa: E731
    walls, wall_state = build_walls(scene.walls, _wall_mu(scene.mu if scene.wall_mu is None else
                                                          scene.wall_mu, len(scene.walls)), dtype)
    if all(spheres) or backend == "exact" or custom is not None:
        r_trained = np.zeros_like(r_trained)  # only the nets have a training range
    model = Model(species=jnp.asarray(rep(group_species), jnp.int32), mass=f(mass),
                  inertia=f(inertia), d_eq=f(d_eq), r_bound=f(r_bound), r_trained=f(r_trained),
                  kn=f(scene.kn), kt=f(scene.kt), mu=f(scene.mu),
                  damping=f(scene.damping),
                  gravity=f(scene.gravity), dt=f(dt), walls=walls,
                  pp_params=pp_params, pb_params=pb_params, table=table, law=tuple(scene.law))
    x = np.concatenate([g.x for g in scene.groups])
    _check_inside_walls(x, scene.walls)
    q = np.concatenate([g.q for g in scene.groups])
    v = np.concatenate([g.v for g in scene.groups])
    w = np.concatenate([g.w for g in scene.groups])
    state = zeros_state(f(x), f(q), f(v), f(w), model.inertia, wall_state, model.buffers,
                        model.table.pair)
    return model, state


def functional(scene: Scene, dt: float, **kw) -> tuple[Model, Callable[[], State], Callable]:
    """(model, init_fn, step_fn) of a scene, in the manner of jax-md's (init_fn, apply_fn):
    init_fn() -> the initial State; step_fn(state, nbrs, caps=(), fixed=False) -> (state,
    nbrs, contact rows), pure. The neighbour list and the buffer capacities are the caller's
    (`Simulation` owns them for chunked runs); keywords as `build`."""
    model, state = build(scene, dt, **kw)
    return model, lambda: state, partial(step, model)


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
    for k, spec in enumerate(walls):
        point, normal = spec.point, spec.normal
        depth = (x - point) @ normal
        if np.any(depth < 0):
            i = int(np.argmin(depth))
            raise ValueError(f"particle {i} starts behind wall {k} (its centre {np.round(x[i], 4).tolist()} "
                             f"is {-depth[i]:.3g} m beyond the plane through "
                             f"{np.round(point, 4).tolist()} with inward normal {np.round(normal, 3).tolist()}): "
                             "place every particle inside the walls, or move the wall")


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
