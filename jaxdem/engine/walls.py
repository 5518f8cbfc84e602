"""Walls: plane boundaries as pytrees, moved by controllers.

`Walls` (in the Model) holds each wall's inward unit normal, friction and controller with its
parameters; `WallState` (in the State) its point, velocity, the force the particles exert on
it, and whether it is present (a removed wall, the gate of a column collapse, has on = 0 and
no contacts). Before each step every wall's velocity comes from its controller:

    prescribed   keeps the velocity it has (set by `Simulation.set_wall(k, velocity=...)`)
    servo        moves along its normal at gain x (target - measured) compressive stress, the
                 stress measured over a fixed area or, for a box face, over the current face

A new controller is a function `(walls, state, t) -> (W, 3) velocities` registered with
`@controller("name")`; walls choose it by name (`Scene.add_wall(..., controller="name",
params=(...))`, four free parameters per wall). Planes today; a mesh wall would be another
geometry kernel over the same state.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np

Array = jax.Array
CONTROLLERS: dict[str, Callable] = {}
BUILT_IN = ("prescribed", "servo")
N_PARAMS = 4


def _pytree(meta: tuple[str, ...] = ()):
    def wrap(cls):
        names = [f.name for f in fields(cls)]
        return jax.tree_util.register_dataclass(
            cls, data_fields=[n for n in names if n not in meta], meta_fields=list(meta))
    return wrap


@_pytree(meta=("controllers",))
@dataclass(frozen=True)
class Walls:
    """The walls' static description (W walls)."""

    normal: Array  # (W, 3) unit normals pointing into the domain
    mu: Array  # particle-wall friction: () or (W,)
    control: Array  # (W,) int32: index of each wall's controller in `controllers`
    stress: Array  # (W,) servo: target compressive stress (Pa)
    area: Array  # (W,) servo: area the stress acts on (m^2), unless `span` is set
    span: Array  # (W, 4) int32 servo: walls (a, b, c, d) with area |ab| |cd| (a box face); -1: none
    gain: Array  # (W,) servo: wall speed per unit stress error (m / (s Pa))
    params: Array  # (W, N_PARAMS) free parameters of registered controllers
    controllers: tuple[str, ...] = BUILT_IN

    @property
    def n(self) -> int:
        return self.normal.shape[0]


@_pytree()
@dataclass(frozen=True)
class WallState:
    """The walls' dynamic state."""

    x: Array  # (W, 3) a point of each wall
    v: Array  # (W, 3) velocities
    force: Array  # (W, 3) force the particles exert on each wall (last evaluation)
    on: Array  # (W,) 1.0 for a present wall, 0.0 once removed


@dataclass
class WallSpec:
    """A wall as a scene holds it, before the Model is built."""

    point: np.ndarray
    normal: np.ndarray  # unit, into the domain
    velocity: np.ndarray
    controller: str = "prescribed"
    stress: float = 0.0
    area: float = 1.0
    gain: float = 0.0
    span: tuple[int, int, int, int] = (-1, -1, -1, -1)
    params: tuple[float, ...] = ()


def controller(name: str):
    """Register a wall controller `(walls, state, t) -> (W, 3) velocities` under `name`."""
    def wrap(fn: Callable) -> Callable:
        CONTROLLERS[name] = fn
        return fn
    return wrap


def servo_area(walls: Walls, ws: WallState) -> Array:
    """(W,) areas the servo stresses act on: fixed, or a box face's current side lengths (the
    separations of the wall pairs in `span`), so the stress stays right as the box deforms."""
    sp = jnp.maximum(walls.span, 0)
    sep = lambda a, b: jnp.abs(jnp.sum((ws.x[a] - ws.x[b]) * walls.normal[a], -1))  # noqa: E731
    face = sep(sp[:, 0], sp[:, 1]) * sep(sp[:, 2], sp[:, 3])
    return jnp.where(walls.span[:, 0] >= 0, face, walls.area)


def stress(walls: Walls, ws: WallState) -> Array:
    """(W,) compressive stress on each wall from the last evaluation's reaction (Pa)."""
    return -jnp.sum(ws.force * walls.normal, -1) / servo_area(walls, ws)


@controller("prescribed")
def prescribed(walls: Walls, ws: WallState, t: Array) -> Array:
    """The velocity as set."""
    return ws.v


@controller("servo")
def servo(walls: Walls, ws: WallState, t: Array) -> Array:
    """Along the normal at gain x (target - measured) compressive stress (measured from the
    last step's reaction)."""
    speed = walls.gain * (walls.stress - stress(walls, ws))
    return speed[:, None] * walls.normal


def velocities(walls: Walls, ws: WallState, t: Array) -> Array:
    """(W, 3) each wall's velocity from its controller."""
    v = ws.v
    for c, name in enumerate(walls.controllers):
        v = jnp.where((walls.control == c)[:, None], CONTROLLERS[name](walls, ws, t), v)
    return v


def build(specs: Sequence[WallSpec], mu, dtype) -> tuple[Walls, WallState]:
    """The Walls and initial WallState of a scene's walls; `mu`: one friction or one per wall."""
    f = lambda a: jnp.asarray(np.asarray(a, float), dtype)  # noqa: E731
    names = list(BUILT_IN) + sorted({s.controller for s in specs} - set(BUILT_IN))
    unknown = [n for n in names if n not in CONTROLLERS]
    if unknown:
        raise ValueError(f"unknown wall controller(s) {unknown}: registered are {sorted(CONTROLLERS)} "
                         "(add one with jaxdem.engine.walls.controller)")
    par = np.zeros((len(specs), N_PARAMS))
    for k, s in enumerate(specs):
        if len(s.params) > N_PARAMS:
            raise ValueError(f"wall {k}: at most {N_PARAMS} controller params, got {len(s.params)}")
        par[k, :len(s.params)] = s.params
    walls = Walls(normal=f(np.array([s.normal for s in specs]).reshape(-1, 3)), mu=f(mu),
                  control=jnp.asarray([names.index(s.controller) for s in specs], jnp.int32),
                  stress=f([s.stress for s in specs]), area=f([s.area for s in specs]),
                  span=jnp.asarray(np.array([s.span for s in specs], np.int32).reshape(-1, 4)),
                  gain=f([s.gain for s in specs]), params=f(par), controllers=tuple(names))
    x = f(np.array([s.point for s in specs]).reshape(-1, 3))
    state = WallState(x=x, v=f(np.array([s.velocity for s in specs]).reshape(-1, 3)),
                      force=jnp.zeros_like(x), on=jnp.ones((len(specs),), dtype))
    return walls, state
