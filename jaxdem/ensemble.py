"""Ensembles: many runs of one scene in one compiled program over Model fields (friction,
stiffness, damping, gravity, ...), e.g. 16 friction values.

Every member starts from the Simulation's state and neighbour list and evolves its own. A
`Simulation.rollout` runs its members with the member loop inside each step
(`engine.rollout.members_rollout`): the neighbour-list rebuild and the springs' carry-over are
decided once per step for the batch, so they cost only in steps where some member needs them
(a vmapped whole run would turn their `lax.cond`s into selects that rebuild every member every
step). Any other run function is vmapped whole. With `devices` the members are split over
devices (`shard_map` over a one-axis mesh "members"): each device runs its share as above and
decides its own rebuilds, and members do not interact, so the results are those of one
device. `ensemble_speedup` measures the ensemble against its members run one by one.
"""

from __future__ import annotations

import time

from collections.abc import Sequence
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from .engine.model import Model, State
from .engine.partition import device_list
from .engine.rollout import Rollout


def ensemble(run, model: Model, state: State, devices: int | Sequence | None = None,
             **fields) -> State:
    """Final States (leading axis: member) of `run` (from `Simulation.rollout`) with the Model
    fields given as arrays of one value per member, e.g. ensemble(run, m, s, mu=mus).
    devices: a device count (the first of `jax.devices()`) or list of devices to split the
    members over, in equal shares; None: one device. Under `jax.jit`, close over model and
    state or pass them `replicated` onto those devices."""
    if not fields:
        raise ValueError("give at least one Model field per member, e.g. mu=jnp.linspace(0.1, 0.6, 16)")
    bad = [k for k in fields if k != "wall_mu" and not hasattr(model, k)]
    if bad:
        raise ValueError(f"Model has no field(s) {bad}")
    names = tuple(fields)
    values = tuple(jnp.asarray(fields[k], model.get(k).dtype) for k in names)
    if len({v.shape[0] for v in values}) != 1:
        raise ValueError("every field needs the same number of members")
    mesh = None if devices is None else member_mesh(devices, values[0].shape[0])
    return _ensemble(run, names, None if mesh is None or mesh.size == 1 else mesh, model, state,
                     values)


def _members(run, names: tuple[str, ...], m: Model, s: State, vals: tuple) -> State:
    if isinstance(run, Rollout):
        return run.members(m, names, vals, s)
    return jax.vmap(lambda v: run(m.set(**dict(zip(names, v))), s))(vals)


@partial(jax.jit, static_argnums=(0, 1, 2))
def _ensemble(run, names: tuple[str, ...], mesh: Mesh | None, model: Model, state: State,
              values: tuple) -> State:
    """The members as one program (called outside jit, their set-up would otherwise run op by
    op, each op a program of its own; under an outer jit it is inlined), split over `mesh`
    (None: one device)."""
    members = partial(_members, run, names)
    if mesh is None:
        return members(model, state, values)
    each, split = PartitionSpec(), PartitionSpec("members")  # model and state on every device
    return jax.shard_map(members, mesh=mesh, in_specs=(each, each, split), out_specs=split,
                         check_vma=False)(model, state, values)


def replicated(tree, devices: int | Sequence, members: int):
    """`tree` (e.g. (model, state)) copied onto every device of `member_mesh`: the form a
    jitted function's arguments need when it calls `ensemble` with `devices` (arguments on
    one device cannot enter a program that spans several)."""
    return jax.device_put(tree, NamedSharding(member_mesh(devices, members), PartitionSpec()))


def member_mesh(devices: int | Sequence, members: int) -> Mesh:
    """A one-axis mesh "members" over `devices` (a count of `jax.devices()`, or a list), which
    must divide the member count."""
    devs = device_list(devices)
    if members % len(devs):
        raise ValueError(f"{members} members do not split evenly over {len(devs)} devices: "
                         f"give a multiple of {len(devs)} members")
    return Mesh(np.asarray(devs), ("members",))


def ensemble_speedup(run, model: Model, state: State, repeats: int = 3,
                     devices: int | Sequence | None = None, **fields) -> dict:
    """Wall seconds of the vmapped ensemble (over `devices`, as `ensemble`) against the same
    members run one after another (one compiled single run on one device, called per member),
    medians of `repeats`; compile excluded."""
    names = list(fields)
    batched = jax.jit(lambda m, s: ensemble(run, m, s, devices=devices, **fields))
    single = jax.jit(lambda m, s, *v: run(m.set(**dict(zip(names, v))), s))
    members = [tuple(jnp.asarray(fields[k][i], model.get(k).dtype) for k in names)
               for i in range(len(fields[names[0]]))]
    on_mesh = (model, state) if devices is None else replicated((model, state), devices,
                                                                len(members))
    jax.block_until_ready(batched(*on_mesh).x)
    jax.block_until_ready(single(model, state, *members[0]).x)
    t_b, t_s = [], []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(batched(*on_mesh).x)
        t_b.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        for vals in members:
            jax.block_until_ready(single(model, state, *vals).x)
        t_s.append(time.perf_counter() - t0)
    med = lambda t: sorted(t)[len(t) // 2]  # noqa: E731
    return {"members": len(members), "ensemble_seconds": med(t_b), "sequential_seconds": med(t_s),
            "speedup": med(t_s) / med(t_b)}
