"""One scene over several devices: the pair work split over a one-axis device mesh "pairs".

Model and State are replicated: every device holds every particle and runs the same neighbour
list update. The neighbour slots (2, P) are cut into equal contiguous shares (padded with empty
slots to a multiple of the device count); each device evaluates the candidates of its share
(bounding spheres, nets or exact calls, the contact law) with buffers of the Simulation's
capacities, and its partial per-particle forces and torques are summed over the devices
(`psum`). Springs and kernel memories live with their slots, so each device updates its share
and the shares are joined again. Wall entries (N x W) are evaluated on every device.

The sums run in another order than on one device, so results agree to round-off.
"""

from __future__ import annotations

from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from ..contact.rows import ContactRows, Geometry

Array = jax.Array
AXIS = "pairs"


def device_list(devices: int | Sequence) -> list:
    """`devices` as a list: a count of `jax.devices()` (checked against what there is) or a list."""
    if not isinstance(devices, int):
        return list(devices)
    if not 1 <= devices <= len(jax.devices()):
        raise ValueError(f"devices={devices}: this process has {len(jax.devices())} device(s) "
                         "(on a CPU, XLA_FLAGS=--xla_force_host_platform_device_count=N before "
                         "jax's first computation makes N)")
    return list(jax.devices()[:devices])


def pair_mesh(devices: int | Sequence) -> Mesh:
    """A one-axis mesh "pairs" over `devices`: a count of `jax.devices()` or a list."""
    return Mesh(np.asarray(device_list(devices)), (AXIS,))


def replicated(tree, mesh: Mesh):
    """`tree` copied onto every device of `mesh` (the form a program over the mesh takes)."""
    return jax.device_put(tree, NamedSharding(mesh, PartitionSpec()))


def _padded(a: Array, slots: int, fill, axis: int = 0) -> Array:
    """`a` extended along `axis` to `slots` entries with `fill`."""
    pad = [(0, 0)] * a.ndim
    pad[axis] = (0, slots - a.shape[axis])
    return jnp.pad(a, pad, constant_values=fill)


def _share(a: Array, k: Array, size: int, axis: int = 0) -> Array:
    return jax.lax.dynamic_slice_in_dim(a, k * size, size, axis)


def _reduced(stats: dict) -> dict:
    """Counts summed over the devices; a buffer's need is the largest share's (each device
    fills its own buffer of the Simulation's capacity)."""
    return {k: jax.lax.pmax(v, AXIS) if k.startswith("need_") else jax.lax.psum(v, AXIS)
            for k, v in stats.items()}


def pair_forces(model, state, idx: Array, omega: Array, caps: dict):
    """`engine.step.pair_forces` with the neighbour slots split over `model.mesh`: the same
    outputs (forces, torques, springs per slot, rows, counts, memories); the rows are the
    devices' buffers joined, their `src` the global slot."""
    from .step import pair_forces as local

    mesh, n, slots = model.mesh, model.n, idx.shape[1]
    shares = mesh.devices.size
    size = -(-slots // shares)
    full = size * shares
    idx_p = _padded(idx, full, n, axis=1)
    hist_p = _padded(state.hist_f, full, 0)
    mem_p = jax.tree.map(lambda a: _padded(a, full, 0), state.memory)

    def part(model, state, omega, idx_p, hist_p, mem_p):
        k = jax.lax.axis_index(AXIS)
        mine = state.replace(hist_f=_share(hist_p, k, size),
                             memory=jax.tree.map(lambda a: _share(a, k, size), mem_p))
        force, torque, hist_f, rows, stats, memory = local(model, mine, _share(idx_p, k, size, 1),
                                                           omega, caps)
        geo = rows.geo
        rows = ContactRows(i=rows.i, j=rows.j, fn=rows.fn, ft=rows.ft, energy=rows.energy,
                           geo=Geometry(src=geo.src + k * size, live=geo.live, volume=geo.volume,
                                        area=geo.area, normal=geo.normal, point=geo.point,
                                        twist=geo.twist))
        return (jax.lax.psum(force, AXIS), jax.lax.psum(torque, AXIS), hist_f, rows,
                _reduced(stats), memory)

    each, split = PartitionSpec(), PartitionSpec(AXIS)
    force, torque, hist_f, rows, stats, memory = jax.shard_map(
        part, mesh=mesh, in_specs=(each, each, each, each, each, each),
        out_specs=(each, each, split, split, each, split), check_vma=False)(
            model, state, omega, idx_p, hist_p, mem_p)
    return (force, torque, hist_f[:slots], rows, stats,
            jax.tree.map(lambda a: a[:slots], memory))

