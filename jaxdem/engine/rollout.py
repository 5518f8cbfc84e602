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

from dataclasses import dataclass, replace

import jax
import jax.numpy as jnp

from .model import Model, State
from .step import advance, carry_history, complete, step

REBUILD_MARGIN = 0.9  # the batch rebuilds a little inside the lists' own half-skin test, so
# that no member's rebuild is skipped; a member whose own test is not met keeps its list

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


def _broadcast(tree, members: int):
    return jax.tree.map(lambda a: jnp.broadcast_to(a, (members,) + jnp.shape(a)), tree)


def members_rollout(model: Model, names: tuple[str, ...], values: tuple, state: State, nbrs,
                    steps: int, caps: tuple, skin: float, fixed: bool = False
                    ) -> tuple[State, object, dict]:
    """`rollout` of every member at once (Model fields `names` set to one entry of `values`
    per member; each member from `state` and `nbrs`), with the member loop inside each step:
    the neighbour-list update and the springs' carry-over run in one batch-level `lax.cond`,
    only in steps where some member needs them (a member that does not keeps its own list, so
    every member follows its own run), instead of a vmapped cond, which becomes a select and
    rebuilds every member every step. Returns the final States, lists and needs, each with
    a leading member axis."""
    members = values[0].shape[0]

    def member(vals) -> Model:
        return model.set(**dict(zip(names, vals)))
    carry = jax.vmap(lambda a, idx: carry_history(a, idx, model.n))
    states = _broadcast(state, members)
    pairs = nbrs is not None
    if pairs:
        nbrs = _broadcast(nbrs, members)
        states = carry(states, nbrs.idx)
    x0 = states.x
    radius = (REBUILD_MARGIN * 0.5 * skin) ** 2

    def align(s, nb):
        if fixed or not pairs:
            return s, nb
        moved = jnp.sum((s.x - nb.origin[:, None, :] - nb.reference_position) ** 2, -1)
        nb = jax.lax.cond(jnp.any(moved > radius), jax.vmap(lambda b, x: b.update(x)),
                          lambda b, x: b, nb, s.x)
        s = jax.lax.cond(jnp.any(s.hist_ij != nb.idx), carry, lambda a, _: a, s, nb.idx)
        return s, nb

    def body(carry, _):
        s, nb, need = carry
        s = jax.vmap(lambda vals, a: advance(member(vals), a))(values, s)
        s, nb = align(s, nb)
        s, _ = jax.vmap(lambda vals, a, b: complete(member(vals), a, b, caps, carried=pairs))(
            values, s, nb)
        need = {k: jnp.maximum(need[k], s.stats[f"need_{k}"]) for k, _ in caps} | {
            "drift": jnp.maximum(need["drift"], jnp.max(jnp.sum((s.x - x0) ** 2, -1), -1))}
        return (s, nb, need), None

    zero = {k: jnp.zeros(members, jnp.int32) for k, _ in caps} | {"drift": jnp.zeros(members, x0.dtype)}
    (states, nbrs, need), _ = jax.lax.scan(body, (states, nbrs, zero), None, length=steps)
    need["drift"] = jnp.sqrt(need["drift"])
    need["neighbours"] = jnp.zeros(members, bool) if not pairs else nbrs.did_buffer_overflow
    return states, nbrs, need


# a Rollout's run as one program where it is called (or differentiated) outside jit: op by op,
# its set-up and transposes would each compile a program of their own (under an outer jit it
# is inlined; compiler options are the outer program's, so none are set here)
_compiled = jax.jit(rollout, static_argnums=(3, 4, 5, 6))


@dataclass(frozen=True, eq=False)  # hashed by identity: it holds arrays
class Rollout:
    """A run of `steps` steps on fixed neighbour slots and buffers (`Simulation.rollout`): a
    pure function of (Model, State) for `jax.grad`, `jax.jvp` and `jax.vmap`, and `members`
    for ensembles (`jaxdem.ensemble`). The final State's stats["overflow"] is True where a run
    outgrew the buffers or list, or, with fixed pairs, drifted beyond `drift`."""

    nbrs: object
    steps: int
    caps: tuple
    skin: float
    remat: bool = True
    fixed: bool = False
    drift: float = float("inf")

    def __call__(self, model: Model, state: State) -> State:
        final, _, need = _compiled(model, state, self.nbrs, self.steps, self.caps, self.remat,
                                   self.fixed)
        return final.replace(stats={**final.stats, "overflow": overflowed(need, self.caps, self.drift)})

    def members(self, model: Model, names: tuple[str, ...], values: tuple, state: State) -> State:
        """Final States (leading axis: member) of the run with Model fields `names` set to one
        entry of `values` per member (`members_rollout`)."""
        final, _, need = members_rollout(model, names, values, state, self.nbrs, self.steps,
                                         self.caps, self.skin, self.fixed)
        return final.replace(stats={**final.stats, "overflow": overflowed(need, self.caps, self.drift)})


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
