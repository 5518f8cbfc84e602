"""One DEM step, `step(model, state, nbrs) -> (state, nbrs, rows)`, pure and jit-compiled by
the caller; `rows` are the contacts it evaluated (`ContactRows` per interaction, "pp" and "pb"),
so analysis and recording never recompute geometry.

Order (kick-drift-kick, docs/PHYSICS.md §2 and §5):
  1. half kick with the forces of the last evaluation; drift positions; free-rotor rotation
     (symplectic splitting); walls move at the velocity their controller gives;
  2. neighbour-list update (jax-md, ordered pairs i < j: each unordered pair once);
  3. contact geometry of the candidates that pass the bounding-sphere test, from the Model's
     kernel tables (each distinct kernel called once); then the contact law's parts
     (jaxdem.engine.law) on every row, equal and opposite on a pair; springs stored per
     neighbour slot and carried by pair over rebuilds; local (Cundall) damping per body;
  4. second half kick.
"""

from __future__ import annotations

from dataclasses import replace

import jax
import jax.numpy as jnp

from ..contact.buffer import compact
from ..contact.kernels import PairBatch, WallBatch, buffer_name
from ..contact.rows import ContactRows, Geometry, concat
from . import law, partition, walls
from .model import Model, State
from .rigid import angular_velocity, free_rotation, to_body

Array = jax.Array


def _pair_key(ij: Array, n: int) -> Array:
    """i n + j of neighbour slots (2, P); -1 for padding slots."""
    dt = jnp.int32 if n * n < 2 ** 31 else jnp.int64
    i, j = ij[0].astype(dt), ij[1].astype(dt)
    return jnp.where((i < n) & (j < n), i * n + j, -1)


def _carried(state: State, idx: Array, n: int) -> State:
    """The per-slot arrays of state.hist_ij (springs, kernel memories) moved to the slots of idx
    holding the same pair (zero where the pair is new): one sort, only when the neighbour list
    was rebuilt or reallocated."""
    slots = idx.shape[1]
    fresh = lambda a: jnp.zeros((slots,) + a.shape[1:], a.dtype)  # noqa: E731
    if state.hist_ij.shape[1] == 0:
        return state.replace(hist_ij=idx.astype(jnp.int32), hist_f=fresh(state.hist_f),
                             memory=jax.tree.map(fresh, state.memory))
    old = _pair_key(state.hist_ij, n)
    keep = jnp.any(state.hist_f != 0, -1)
    for m in state.memory:
        if m is not None:
            keep = keep | m["ok"]
    old = jnp.where((old >= 0) & keep, old, jnp.iinfo(old.dtype).max)
    order = jnp.argsort(old)
    keys, new = old[order], _pair_key(idx, n)
    pos = jnp.clip(jnp.searchsorted(keys, new), 0, keys.shape[0] - 1)
    hit = (keys[pos] == new) & (new >= 0)
    src = order[pos]

    def move(a: Array) -> Array:
        return jnp.where(hit.reshape(hit.shape + (1,) * (a.ndim - 1)), a[src], jnp.zeros((), a.dtype))
    return state.replace(hist_ij=idx.astype(jnp.int32), hist_f=move(state.hist_f),
                         memory=jax.tree.map(move, state.memory))


def carry_history(state: State, idx: Array, n: int) -> State:
    """Pair springs and kernel memories aligned with the neighbour slots idx (2, P). They are
    stored per slot, so a step looks them up and stores them by gathers and scatters; they are
    carried over by pair only when the slots change (a rebuild, a reallocation, a restart)."""
    if state.hist_ij.shape != idx.shape:
        return _carried(state, idx, n)
    return jax.lax.cond(jnp.all(state.hist_ij == idx), lambda: state,
                        lambda: _carried(state, idx, n))


def _count(stats: dict, add: dict) -> dict:
    """Accumulate kernel counts: buffer needs by maximum, the rest by sum; private rows dropped."""
    out = dict(stats)
    for k, v in add.items():
        if k.startswith("_"):
            continue
        out[k] = jnp.maximum(out[k], v) if k.startswith("need_") and k in out else out.get(k, 0) + v
    return out


def _served(of: tuple[int, ...], g: int, key: Array) -> Array | bool:
    """Rows whose kind (or species) `key` uses distinct kernel g; True when all do."""
    mine = [k for k, x in enumerate(of) if x == g]
    if len(mine) == len(of):
        return True
    return jnp.isin(key, jnp.asarray(mine, key.dtype))


def pair_geometry(model: Model, state: State, idx: Array, caps: dict):
    """Geometry of the neighbour slots idx (2, P) from the pair kernels, normal from i to j:
    (Geometry, i, j of each row, counts, the kernels' new memories). The object of a pair is its
    lower species (kinds are a <= b), or the higher where the kind's nets were trained that way
    round; swapped rows flip the normal and twist back."""
    n, tb = model.n, model.table
    si, sj = idx[0], idx[1]
    valid = (si < n) & (sj < n)
    si, sj = jnp.where(valid, si, 0), jnp.where(valid, sj, 0)
    dist = jnp.linalg.norm(state.x[sj] - state.x[si], axis=-1)
    cand = valid & (dist < model.r_bound[si] + model.r_bound[sj])
    spi, spj = model.species[si], model.species[sj]
    kind = jnp.asarray(tb.kind, jnp.int32)[spi, spj]
    swap = spi > spj
    if any(tb.reversed):
        swap = swap ^ jnp.asarray(tb.reversed, bool)[kind]
    a, b = jnp.where(swap, sj, si), jnp.where(swap, si, sj)
    deep = cand & (dist < model.r_trained[a] + model.r_trained[b])
    parts, memory = [], list(state.memory)
    stats = {"out_of_range": jnp.sum(deep), "unsure": jnp.zeros((), jnp.int32),
             "candidates": jnp.sum(cand)}
    for g, kern in enumerate(tb.pair):
        batch = PairBatch(mask=cand & _served(tb.pair_of, g, kind), kind=kind, x_a=state.x[a],
                          q_a=state.q[a], x_b=state.x[b], q_b=state.q[b], d_a=model.d_eq[a],
                          d_b=model.d_eq[b], deep=deep)
        if memory[g] is None:
            geo, st = kern.rows(model.pp_params[g], batch, caps)
        else:  # a kernel that keeps a memory per neighbour slot
            geo, st, memory[g] = kern.rows(model.pp_params[g], batch, caps, memory[g])
        parts.append(geo)
        stats = _count(stats, st)
    geo = concat(parts)
    flip = swap[geo.src][:, None]
    geo = Geometry(src=geo.src, live=geo.live, volume=geo.volume, area=geo.area,
                   normal=jnp.where(flip, -geo.normal, geo.normal), point=geo.point,
                   twist=jnp.where(flip, -geo.twist, geo.twist))
    return geo.masked(), si[geo.src], sj[geo.src], stats, tuple(memory)


def pair_forces(model: Model, state: State, idx: Array, omega: Array, caps: dict):
    """Forces and torques (N, 3) of all particle-particle contacts, new springs, the contact
    rows, counts and the kernels' new memories."""
    n = model.n
    geo, i, j, stats, memory = pair_geometry(model, state, idx, caps)
    c = geo.point
    nrm = geo.normal
    ri, rj = c - state.x[i], c - state.x[j]
    v_rel = (state.v[j] + jnp.cross(omega[j], rj)) - (state.v[i] + jnp.cross(omega[i], ri))
    v_t = v_rel - jnp.sum(v_rel * nrm, -1, keepdims=True) * nrm
    f, energy = law.apply(model.law, law.Contact(
        volume=geo.volume, area=geo.area, normal=nrm, v_t=v_t, spring=state.hist_f[geo.src],
        live=geo.live, kn=model.kn, kt=model.kt, mu=model.mu, dt=model.dt))
    force_j = f.fn[:, None] * nrm + f.ft
    force = jnp.zeros((n, 3), force_j.dtype).at[j].add(force_j).at[i].add(-force_j)
    torque = jnp.zeros((n, 3), force_j.dtype).at[j].add(jnp.cross(rj, force_j)).at[i].add(
        jnp.cross(ri, -force_j))
    if any(getattr(k, "twists", False) for k in model.table.pair):  # potential nets: the moment's twist about the normal, a couple
        couple = -model.kn * geo.volume[:, None] * geo.twist
        torque = torque.at[j].add(couple).at[i].add(-couple)
    hist_f = jnp.zeros_like(state.hist_f).at[jnp.where(geo.live, geo.src, idx.shape[1])].set(
        f.ft, mode="drop")
    rows = ContactRows(i=i, j=j, geo=geo, fn=f.fn, ft=f.ft, energy=energy)
    stats = {**stats, "contacts_pp": jnp.sum(geo.live), "elastic": jnp.sum(energy.get("normal", 0.0))}
    return force, torque, hist_f, rows, stats, memory


def wall_geometry(model: Model, state: State, caps: dict):
    """Geometry of the particle-wall entries from the wall kernels (normal from particle to
    wall): (Geometry, particle and wall of each row, counts). Compacting kernels see the entries
    within a bounding radius of their species, the others every entry."""
    n, w, tb = model.n, model.n_walls, model.table
    wx, wn = state.walls.x, model.walls.normal
    dist = jnp.sum((state.x[:, None, :] - wx[None]) * wn[None], -1)
    on = jnp.broadcast_to(state.walls.on[None] > 0, (n, w))
    near = on & (dist < model.r_bound[:, None])
    deep = (dist < model.r_trained[:, None]).reshape(-1)
    species = jnp.repeat(model.species, w)
    parts, stats = [], {"out_of_range": jnp.sum(deep & on.reshape(-1)),
                        "unsure": jnp.zeros((), jnp.int32)}
    for g, kern in enumerate(tb.wall):
        mine = _served(tb.wall_of, g, species)
        if kern.compacted:
            mask = near.reshape(-1) & mine
            name = buffer_name(kern.buffers[0], kern.label)
            _, at, live = compact(mask, caps[name])
            stats = _count(stats, {f"need_{name}": jnp.sum(mask)})
        else:
            at = jnp.arange(n * w)
            live = on.reshape(-1) & mine
        p, k = at // w, at % w
        batch = WallBatch(mask=live, x=state.x[p], q=state.q[p], d=model.d_eq[p],
                          wall_x=wx[k], wall_n=wn[k], deep=deep[at])
        geo, st = kern.rows(model.pb_params[g], batch, caps)
        parts.append(Geometry(src=at.astype(jnp.int32), live=geo.live, volume=geo.volume,
                              area=geo.area, normal=geo.normal, point=geo.point, twist=geo.twist))
        stats = _count(stats, st)
    geo = concat(parts).masked()
    return geo, geo.src // w, geo.src % w, stats


def wall_forces(model: Model, state: State, omega: Array, caps: dict):
    """Forces and torques on particles from all walls, the reaction on each wall, new springs,
    the contact rows and counts."""
    n, w = model.n, model.n_walls
    geo, p, k, stats = wall_geometry(model, state, caps)
    nrm = geo.normal  # particle -> wall
    r = geo.point - state.x[p]
    v_rel = state.v[p] + jnp.cross(omega[p], r) - state.walls.v[k]
    v_t = v_rel - jnp.sum(v_rel * nrm, -1, keepdims=True) * nrm
    mu = jnp.broadcast_to(model.walls.mu, (w,))[k]  # one coefficient, or one per wall
    f, energy = law.apply(model.law, law.Contact(
        volume=geo.volume, area=geo.area, normal=nrm, v_t=v_t, spring=state.hist_w[p, k],
        live=geo.live, kn=model.kn, kt=model.kt, mu=mu, dt=model.dt))
    force_p = -f.fn[:, None] * nrm + f.ft  # on the particle
    force = jnp.zeros((n, 3), force_p.dtype).at[p].add(force_p)
    torque = jnp.zeros((n, 3), force_p.dtype).at[p].add(jnp.cross(r, force_p))
    reaction = jnp.zeros((w, 3), force_p.dtype).at[k].add(-force_p)
    hist_w = jnp.zeros_like(state.hist_w).at[p, k].add(f.ft)
    rows = ContactRows(i=p, j=k, geo=geo, fn=f.fn, ft=f.ft, energy=energy)
    stats = {**stats, "contacts_pb": jnp.sum(geo.live), "elastic": jnp.sum(energy.get("normal", 0.0))}
    return force, torque, reaction, hist_w, rows, stats


def evaluate(model: Model, state: State, nbrs, caps: tuple = (),
             carried: bool = False) -> tuple[State, dict]:
    """Forces at the current configuration (velocities as stored) into `state`, and the contact
    rows {"pp", "pb"} of the interactions the scene has; `caps`: the buffer capacities as
    (name, size) pairs; `carried`: the springs are aligned with nbrs' slots already (else they
    are carried over here when the slots changed)."""
    cap = dict(caps)
    omega = angular_velocity(state.q, state.pi, model.inertia)
    force = jnp.broadcast_to(model.mass[:, None] * model.gravity, state.x.shape)
    torque = jnp.zeros_like(state.x)
    stats = {k: jnp.zeros_like(v) for k, v in state.stats.items()}
    new, rows = {}, {}

    def add(diag):
        for k, v in diag.items():
            v = v.astype(stats[k].dtype)
            stats[k] = jnp.maximum(stats[k], v) if k.startswith("need_") else stats[k] + v

    if model.table.pair:
        if not carried:
            state = carry_history(state, nbrs.idx, model.n)
        pairs = pair_forces if model.mesh is None else partition.pair_forces
        f, t, hf, rows["pp"], diag, memory = pairs(model, state, nbrs.idx, omega, cap)
        force, torque = force + f, torque + t
        new.update(hist_f=hf, memory=memory)
        add(diag)
    if model.table.wall and model.n_walls:
        f, t, wf, hw, rows["pb"], diag = wall_forces(model, state, omega, cap)
        force, torque = force + f, torque + t
        new.update(hist_w=hw, walls=replace(state.walls, force=wf))
        add(diag)
    force = law.local_damping(force, state.v, model.damping)
    torque = law.local_damping(torque, omega, model.damping)
    return state.replace(force=force, torque=torque, stats=stats, **new), rows


def advance(model: Model, state: State) -> State:
    """The step's first half (1. above): walls' velocities from their controllers, half kick,
    drift, free-rotor rotation; the forces are still the last evaluation's."""
    h = model.dt
    if model.n_walls:  # each wall's controller sets its velocity
        state = state.replace(walls=replace(state.walls, v=walls.velocities(model.walls, state.walls, state.t)))
    v = state.v + 0.5 * h * state.force / model.mass[:, None]
    pi = state.pi + 0.5 * h * to_body(state.q, state.torque)
    q, pi = free_rotation(state.q, pi, model.inertia, h)
    return state.replace(x=state.x + h * v, q=q, v=v, pi=pi,
                         walls=replace(state.walls, x=state.walls.x + h * state.walls.v))


def complete(model: Model, state: State, nbrs, caps: tuple = (),
             carried: bool = False) -> tuple[State, dict]:
    """The step's second half (3. and 4.) on the updated neighbour list: evaluation and the
    second half kick; `carried`: the springs are already aligned with the list's slots."""
    h = model.dt
    state, rows = evaluate(model, state, nbrs, caps, carried)
    v = state.v + 0.5 * h * state.force / model.mass[:, None]
    pi = state.pi + 0.5 * h * to_body(state.q, state.torque)
    return state.replace(v=v, pi=pi, t=state.t + h, step=state.step + 1), rows


def step(model: Model, state: State, nbrs, caps: tuple = (), fixed: bool = False):
    """Advance one time step; returns the new state, the updated neighbour list and the contact
    rows of the step's evaluation (`fixed`: the pairs as given, no update; the caller
    guarantees the skin covers the motion)."""
    state = advance(model, state)
    if model.table.pair and not fixed:
        nbrs = nbrs.update(state.x)
    state, rows = complete(model, state, nbrs, caps)
    return state, nbrs, rows
