"""The runner's compiled programs, shared by every Simulation of the process: the set-up
evaluation, the springs' carry onto a reallocated list, the chunk runners (a bounded cache by
signature), and the jax-md neighbour functions their lists carry (one set per box, cutoff, skin
and dtype), so that equal scenes have equal program signatures and a second Simulation of a
scene compiles nothing. How hard XLA works on each program is `effort`'s choice."""

from __future__ import annotations

import time
from collections import OrderedDict
from functools import lru_cache

import jax
import jax.numpy as jnp

from . import effort
from .rigid import kinetic_energy
from .step import carry_history, evaluate, step

# one compiled evaluation per signature (Model structure, shapes, capacities); it runs once per
# set-up, so it is compiled for compile speed
evaluate_program = jax.jit(evaluate, static_argnums=3, compiler_options=effort.FAST)
# the springs carried onto a reallocated list's slots, once per reallocation: compiled fast
carry_program = jax.jit(carry_history, static_argnums=2, compiler_options=effort.FAST)
# compiled chunk runners by signature and effort, least recently used first
_CHUNKS: OrderedDict = OrderedDict()
_CHUNKS_KEPT = 16


def chunk_program(steps: int, caps: tuple, args: tuple, work: float | None):
    """(compiled runner of `steps`-step chunks for args = (model, state, nbrs), seconds spent
    compiling it now). Cached on everything that shapes the program: the step count, the
    capacities, and the structure, shapes and dtypes of the arguments (a per-wall friction
    after a scalar one is a new program). `work`: the grain-steps the caller will run (None:
    unknown); a small run takes or compiles a program compiled fast, a large one an optimised
    program."""
    key = (steps, caps, jax.tree.structure(args),
           tuple((a.shape, str(a.dtype)) for a in jax.tree.leaves(args)))
    fast = effort.options(work, args[0]) is not None
    found = [k for k in ((key, False), (key, True)) if k in _CHUNKS and (fast or not k[1])]
    if found:
        _CHUNKS.move_to_end(found[0])
        return _CHUNKS[found[0]], 0.0
    t0 = time.perf_counter()
    _CHUNKS[key, fast] = jax.jit(chunk_runner(steps, caps)).lower(*args).compile(
        compiler_options=effort.options(work, args[0]))
    seconds = time.perf_counter() - t0
    if len(_CHUNKS) > _CHUNKS_KEPT:
        _CHUNKS.popitem(last=False)
    return _CHUNKS[key, fast], seconds


def chunk_runner(steps: int, cap: tuple):
    """run(model, state, nbrs) -> ((state, nbrs, rows), per-step series) of `steps` steps with
    buffer capacities `cap`, for jit."""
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
                   "candidates": s.stats["candidates"], "refreshed": s.stats["refreshed"],
                   "flagged": s.stats["flagged"],
                   **{k: v for k, v in s.stats.items() if k.startswith("need_")},
                   "max_speed": jnp.max(jnp.linalg.norm(s.v, axis=-1))}
            return (s, nb, rows), out
        return jax.lax.scan(body, (state, nbrs, rows0), None, length=steps)
    return run


@lru_cache(maxsize=32)
def neighbour_fns(box: tuple[float, ...], cutoff: float, skin: float, dtype: str):
    """jax-md's neighbour-list functions on a cell list over a box of side lengths `box`, one
    object per parameters, and a slot for the cell-list functions of its first allocation
    (every allocation makes equal ones): lists of equal parameters then have equal static
    parts, so the compiled programs that carry a list are shared. The list is rebuilt only when
    a particle has moved half the skin (the check itself is O(N))."""
    from jax_md import partition, space

    disp, _ = space.free()
    return (partition.neighbor_list(disp, jnp.asarray(box, dtype), cutoff, dr_threshold=skin,
                                    capacity_multiplier=1.5,
                                    format=partition.NeighborListFormat.OrderedSparse), {})
