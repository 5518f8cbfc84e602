"""Checkpoints of a Simulation: the full State (orbax, written atomically) and the runner's
buffer capacities and neighbour slots (sim.json), so a long run resumes where it stopped."""

from __future__ import annotations

import json
import os
from pathlib import Path

from dataclasses import replace

import jax
import jax.numpy as jnp
import numpy as np


def save(sim, path) -> None:
    """Write the State and the buffer capacities (orbax, atomic); `restore` resumes. The
    kernels' memories are caches that `restore` evaluates afresh: one slot of each is kept
    (orbax refuses empty arrays), so a checkpoint stays the size of the particles and springs."""
    import orbax.checkpoint as ocp

    path = Path(path).resolve()
    path.mkdir(parents=True, exist_ok=True)
    io = ocp.StandardCheckpointer()
    kept = sim.state.replace(memory=jax.tree.map(lambda a: a[:1], sim.state.memory))
    io.save(path / "state", kept, force=True)
    io.wait_until_finished()
    meta = {"capacity": sim.capacity, "n": sim.model.n, "dt": float(sim.model.dt),
            "neighbour_capacity": None if sim.nbrs is None else int(sim.nbrs.idx.shape[1]),
            "history_slots": int(sim.state.hist_f.shape[0])}
    tmp = path / ".sim.json.tmp"
    tmp.write_text(json.dumps(meta))
    os.replace(tmp, path / "sim.json")


def save_leg(sim, folder) -> Path:
    """`save` into folder/checkpoint, swapped in only once complete (an interrupted write keeps
    the last leg's checkpoint), for runs made in resumable legs; returns the checkpoint."""
    import shutil

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    save(sim, folder / ".checkpoint.tmp")
    if (folder / "checkpoint").exists():
        os.replace(folder / "checkpoint", folder / ".checkpoint.old")
    os.replace(folder / ".checkpoint.tmp", folder / "checkpoint")
    shutil.rmtree(folder / ".checkpoint.old", ignore_errors=True)
    return folder / "checkpoint"


def restore(sim, path) -> None:
    """Load a State saved by `save` from a Simulation of the same scene."""
    import orbax.checkpoint as ocp

    path = Path(path).resolve()
    meta = json.loads((path / "sim.json").read_text())
    if meta["n"] != sim.model.n:
        raise ValueError(f"{path} holds {meta['n']} particles, this scene {sim.model.n}: "
                         "restore into a Simulation of the same scene")
    with jax.enable_x64(sim.dtype == jnp.float64):
        # restored as saved (a dict), then checked against this State field by field:
        # diagnostics added to the State since the save start at zero
        raw = ocp.StandardCheckpointer().restore(path / "state")
        fields = {name: _checked(path, name, getattr(sim.state, name), raw[name])
                  for name in ("x", "q", "v", "pi", "force", "torque", "hist_w", "t", "step")}
        walls = raw["walls"] if "walls" in raw else {  # checkpoints of flat wall fields
            k: raw[f"wall_{k}"] for k in ("x", "v", "force", "on")}
        fields["walls"] = replace(sim.state.walls, **{
            k: _checked(path, f"walls.{k}", getattr(sim.state.walls, k), walls[k])
            for k in ("x", "v", "force", "on")})
        stats = {k: jnp.asarray(raw["stats"].get(k, jnp.zeros_like(v)), v.dtype)
                 for k, v in sim.state.stats.items()}
        hist_ij = jnp.asarray(raw["hist_ij"], jnp.int32)
        cold = lambda a: jnp.zeros((hist_ij.shape[1],) + a.shape[1:], a.dtype)  # noqa: E731
        sim.state = sim.state.replace(  # pair springs of the saved neighbour slots; kernel
            hist_ij=hist_ij,  # memories are caches, not saved (`evaluated` makes them afresh)
            hist_f=jnp.asarray(raw["hist_f"], sim.state.hist_f.dtype),
            memory=jax.tree.map(cold, sim.state.memory), stats=stats, **fields)
        sim.capacity = {k: int(meta["capacity"].get(k, c)) for k, c in sim.capacity.items()}
        if sim.nbrs is not None:
            base = int(sim.allocate_neighbours(sim.state.x, 0).idx.shape[1])
            sim.nbrs = sim.allocate_neighbours(sim.state.x, meta["neighbour_capacity"] - base)
        sim.state, sim.rows = evaluated(sim)


def evaluated(sim) -> tuple:
    """(state, rows) of sim's current state evaluated afresh, for a state that did not come out
    of a step (a restored one): the springs as stored, aligned with the neighbour slots; the
    kernels' memories from this evaluation (so the next step needs no Boolean where nothing
    moved); rows with the stored springs. Buffers it outgrows are grown."""
    from .runner import _bucket
    from .step import carry_history

    fresh, rows, need = sim._evaluate_sized(sim.state, sim.capacity)
    sim.capacity = {k: c if need[k] <= c else _bucket(int(1.15 * need[k]) + 16)
                    for k, c in sim.capacity.items()}
    out, state = dict(rows), sim.state
    if "pp" in rows:
        state = carry_history(sim.state, sim.nbrs.idx, sim.model.n).replace(memory=fresh.memory)
        r = rows["pp"]
        out["pp"] = replace(r, ft=jnp.where(r.live[:, None], state.hist_f[r.geo.src], 0.0))
    if "pb" in rows:
        r = rows["pb"]
        out["pb"] = replace(r, ft=jnp.where(r.live[:, None], sim.state.hist_w[r.i, r.j], 0.0))
    return state, out


def _checked(path: Path, name: str, old: jax.Array, new: np.ndarray) -> jax.Array:
    """A saved field as this State's dtype, refused by name when its shape differs."""
    if old.shape != np.shape(new):
        raise ValueError(f"{path}: saved {name} has shape {np.shape(new)}, this scene "
                         f"{old.shape}: restore into a Simulation of the same scene")
    return jnp.asarray(new, old.dtype)
