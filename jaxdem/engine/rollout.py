"""Differentiable runs: a whole run as one pure function of (Model, State) for `jax.grad`,
`jax.jvp` and `jax.vmap` (docs/PHYSICS.md §5).

`rollout` is a `lax.scan` of the step over a neighbour list and contact buffers of fixed size
(inside a traced program they cannot grow: the runner's reallocate-and-rerun loop is replaced
by a sizing pass before differentiating, `Simulation.rollout`, and an overflow flag after it).
With `remat` the step is `jax.checkpoint`-ed: reverse mode then stores one State per step and
recomputes the step's intermediates, so memory grows with the state size times the steps,
not with the contact pipeline's temporaries.

Differentiable backends: spheres, and the nets with `fallback=None` (the exact fallback and
the exact backend call manifold3d on the host, which has no derivative). Every parameter held
in the Model as an array (kn, kt, mu, wall_mu, damping, gravity, masses, the nets' weights) and
every State field can be differentiated. Non-smooth points of the contact law (contact onset,
the Coulomb cap, the classifier's threshold, the sign in local damping) give a gradient of
each piece, not of the jump between pieces: finite differences agree only while no step
crosses such a point (measured in docs/BEYOND.md).
"""

from __future__ import annotations

from dataclasses import replace

import jax
import jax.numpy as jnp

from .model import Model, State
from .step import carry_history, step

def check_differentiable(model: Model) -> None:
    """Raise a ValueError naming the fix when a run of `model` has no derivative (a kernel
    that calls the host: manifold3d)."""
    for k in model.table.pair + model.table.wall:
        if k.differentiable:
            continue
        if hasattr(k, "secondary"):
            raise ValueError("fallback='exact' sends out-of-range contacts to manifold3d on the "
                             "host, which has no derivative: build the Simulation with fallback=None")
        raise ValueError("the exact backend is not differentiable (manifold3d runs on the host): "
                         "use backend='neural' with fallback=None, or analytic spheres")


def rollout(model: Model, state: State, nbrs, steps: int, caps: tuple,
            remat: bool = True, fixed: bool = False) -> tuple[State, object, dict]:
    """(final State, neighbour list, needs) after `steps` steps. needs: the largest buffer
    needs over the run per buffer, the neighbour list's overflow flag and the largest
    displacement from the start ("drift"); a run whose needs exceed `caps` (or that
    overflowed) dropped contacts and must be resized. fixed: keep the initial neighbour pairs
    (no update, no rebuild check), valid while drift stays under half the skin (`overflowed`):
    under `jax.vmap` the update's rebuild `cond` becomes a select that rebuilds every step."""
    f = jax.checkpoint(step, static_argnums=(3, 4)) if remat else step
    if nbrs is not None:
        state = carry_history(state, nbrs.idx, model.n)
    x0 = state.x

    def body(carry, _):
        s, nb, need = carry
        s, nb, _ = f(model, s, nb, caps, fixed)
        need = {k: jnp.maximum(need[k], s.stats[f"need_{k}"]) for k, _ in caps} | {
            "drift": jnp.maximum(need["drift"], jnp.max(jnp.sum((s.x - x0) ** 2, -1)))}
        return (s, nb, need), None

    zero = {k: jnp.zeros((), jnp.int32) for k, _ in caps} | {"drift": jnp.zeros((), x0.dtype)}
    (state, nbrs, need), _ = jax.lax.scan(body, (state, nbrs, zero), None, length=steps)
    need["drift"] = jnp.sqrt(need["drift"])
    need["neighbours"] = jnp.asarray(False) if nbrs is None else nbrs.did_buffer_overflow
    return state, nbrs, need


def overflowed(need: dict, caps: tuple, max_drift: float = jnp.inf) -> jax.Array:
    """True where a rollout outgrew its buffers or neighbour list, or (fixed pairs) drifted
    beyond `max_drift`: its result is then wrong."""
    over = jnp.asarray(need["neighbours"], bool) | (need["drift"] > max_drift)
    for k, c in caps:
        over = over | (need[k] > c)
    return over


def cast_nets(model: Model, dtype) -> Model:
    """The Model with its nets' floating weights and tables in `dtype` (float64 for derivative
    checks against finite differences: float32 nets round at 1e-7, which finite differences
    of a long run amplify)."""
    cast = lambda tree: jax.tree.map(  # noqa: E731
        lambda a: a.astype(dtype) if jnp.issubdtype(a.dtype, jnp.floating) else a, tree)
    return replace(model, pp_params=cast(model.pp_params), pb_params=cast(model.pb_params))
