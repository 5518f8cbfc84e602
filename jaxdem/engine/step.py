"""One DEM step, `step(model, state, nbrs) -> (state, nbrs)`, pure and jit-compiled by the caller.

Order (kick-drift-kick, DESIGN §3 and §5):
  1. half kick with the forces of the last evaluation; drift positions; free-rotor rotation
     (symplectic splitting); walls move with their prescribed velocity;
  2. neighbour-list update (jax-md, ordered pairs i < j: each unordered pair once);
  3. contact geometry of candidates that pass the bounding-sphere test (backend per kind), then
     the contact law: normal F = kn V A n at the contact point; tangential spring with history
     keyed by partner id (survives neighbour-list rebuilds), rotated into the current tangent
     plane, Coulomb cap; equal and opposite on the pair; local (Cundall) damping per particle;
  4. second half kick.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ..contact import exact, neural, sphere
from .model import Model, State
from .rigid import angular_velocity, cundall_damping, free_rotation, to_body

Array = jax.Array


def _safe_unit(v: Array) -> Array:
    n = jnp.linalg.norm(v, axis=-1, keepdims=True)
    return jnp.where(n > 0, v / jnp.where(n > 0, n, 1.0), 0.0)


def tangential(ft_old: Array, n: Array, v_t: Array, area: Array, fn: Array, model: Model) -> Array:
    """Incremental tangential spring: the stored force is turned into the current tangent plane
    (magnitude kept), incremented by -kt A v_t dt and capped at mu |F_n|."""
    proj = ft_old - jnp.sum(ft_old * n, -1, keepdims=True) * n
    ft = _safe_unit(proj) * jnp.linalg.norm(ft_old, axis=-1, keepdims=True)
    ft = ft - (model.kt * area * model.dt)[..., None] * v_t
    mag = jnp.linalg.norm(ft, axis=-1, keepdims=True)
    cap = (model.mu * fn)[..., None]
    return jnp.where(mag > cap, ft * cap / jnp.where(mag > 0, mag, 1.0), ft)


def _lookup_history(state: State, i: Array, j: Array) -> Array:
    match = state.hist_j[i] == j[:, None]  # (P, K)
    return jnp.sum(jnp.where(match[..., None], state.hist_f[i], 0.0), axis=1)


def _store_history(n: int, slots: int, i: Array, j: Array, ft: Array, live: Array):
    """Per-particle history of the live pairs' springs, slot = rank of the pair among i's."""
    key = jnp.where(live, i, n)
    order = jnp.argsort(key, stable=True)
    ki, kj, kf = key[order], j[order], ft[order]
    rank = (jnp.arange(ki.shape[0]) - jnp.searchsorted(ki, ki, side="left")).astype(jnp.int32)
    keep = (ki < n) & (rank < slots)
    row, col = jnp.where(keep, ki, n).astype(jnp.int32), jnp.where(keep, rank, 0)
    hist_j = jnp.full((n + 1, slots), -1, jnp.int32).at[row, col].set(kj.astype(jnp.int32))
    hist_f = jnp.zeros((n + 1, slots, 3), ft.dtype).at[row, col].set(kf)
    dropped = jnp.sum((ki < n) & (rank >= slots))
    return hist_j[:n], hist_f[:n], dropped


def _where(mask: Array, new: dict, old: dict) -> dict:
    """Fields of `new` where mask (leading axis), else of `old`."""
    return {f: jnp.where(mask.reshape(mask.shape + (1,) * (v.ndim - 1)), v, old[f])
            for f, v in new.items()}


def _pair_geometry(model: Model, state: State, i: Array, j: Array, cand: Array, caps):
    """Backend fields of the slots (P,) with the normal from i to j, and buffer needs.
    The object of a pair is its lower species (kinds are (a <= b)); swapped slots flip the normal."""
    if model.pp_backend == "sphere":
        g = sphere.sphere_pair(state.x[i], state.x[j], 0.5 * model.d_eq[i], 0.5 * model.d_eq[j])
        g["flag"] = g["flag"] & cand
        return g, {}
    swap = model.species[i] > model.species[j]
    a, b = jnp.where(swap, j, i), jnp.where(swap, i, j)
    table = jnp.asarray(model.pp_static[0], jnp.int32)
    kind = table[model.species[a], model.species[b]]
    xa, qa, xb, qb, da = state.x[a], state.q[a], state.x[b], state.q[b], model.d_eq[a]
    need = {}
    if model.pp_backend == "neural":
        g = None
        for k, graphdef in enumerate(model.pp_static[1]):
            gk, nc, nk = neural.pair_kind(graphdef, model.pp_params[k], xa, qa, xb, qb, da,
                                          cand & (kind == k), caps[:2])
            g = gk if g is None else _where(kind == k, gk, g)
            need = {"candidates": jnp.maximum(need.get("candidates", 0), nc),
                    "contacts": jnp.maximum(need.get("contacts", 0), nk)}
        if model.fallback == "exact":  # beyond the training range: exact geometry, when any
            deep = cand & (jnp.linalg.norm(xb - xa, axis=-1) < model.r_trained[a] + model.r_trained[b])
            g = _where(deep, jax.lax.cond(
                jnp.any(deep), lambda: exact.pair_geometry(model.pp_static[2:], xa, qa, xb, qb, da,
                                                           kind, deep),
                lambda: jax.tree.map(jnp.zeros_like, g)), g)
    elif model.pp_backend == "exact":
        g = exact.pair_geometry(model.pp_static[1:], xa, qa, xb, qb, da, kind, cand)
    else:
        raise ValueError(f"unknown particle-particle backend {model.pp_backend!r}")
    g["normal"] = jnp.where(swap[:, None], -g["normal"], g["normal"])
    return g, need


def pair_forces(model: Model, state: State, idx: Array, omega: Array, caps):
    """Forces and torques (N, 3) of all particle-particle contacts, new history and diagnostics."""
    n = model.n
    i, j = idx[0], idx[1]
    valid = (i < n) & (j < n)
    i, j = jnp.where(valid, i, 0), jnp.where(valid, j, 0)
    xi, xj = state.x[i], state.x[j]
    dist = jnp.linalg.norm(xj - xi, axis=-1)
    cand = valid & (dist < model.r_bound[i] + model.r_bound[j])
    g, need = _pair_geometry(model, state, i, j, cand, caps)
    live = g["flag"]
    vol, area = jnp.where(live, g["volume"], 0.0), jnp.where(live, g["area"], 0.0)
    nrm, c = g["normal"], g["point"]
    fn = model.kn * vol * area
    ri, rj = c - xi, c - xj
    v_rel = (state.v[j] + jnp.cross(omega[j], rj)) - (state.v[i] + jnp.cross(omega[i], ri))
    v_t = v_rel - jnp.sum(v_rel * nrm, -1, keepdims=True) * nrm
    ft = tangential(_lookup_history(state, i, j), nrm, v_t, area, fn, model)
    ft = jnp.where(live[:, None], ft, 0.0)
    f = fn[:, None] * nrm + ft  # on j
    force = jnp.zeros((n, 3), f.dtype).at[j].add(f).at[i].add(-f)
    torque = jnp.zeros((n, 3), f.dtype).at[j].add(jnp.cross(rj, f)).at[i].add(jnp.cross(ri, -f))
    hist_j, hist_f, dropped = _store_history(n, model.history_slots, i, j, ft, live)
    diag = {"contacts_pp": jnp.sum(live), "history_dropped": dropped,
            "elastic": 0.5 * model.kn * jnp.sum(vol ** 2),  # potential of the volume law
            "out_of_range": jnp.sum(cand & (dist < model.r_trained[i] + model.r_trained[j])),
            **{f"need_{k}": v for k, v in need.items()}}
    return force, torque, hist_j, hist_f, diag


def _wall_geometry(model: Model, state: State, caps):
    """Backend fields of all particle-wall entries, flattened to (N W,), and buffer needs."""
    n, w = model.n, model.n_walls
    x = jnp.repeat(state.x, w, axis=0)
    q = jnp.repeat(state.q, w, axis=0)
    d = jnp.repeat(model.d_eq, w)
    wx, wn = jnp.tile(state.wall_x, (n, 1)), jnp.tile(model.wall_normal, (n, 1))
    if model.pb_backend == "sphere":
        return sphere.sphere_plane(x, 0.5 * d, wx, wn), {}
    dist = jnp.sum((x - wx) * wn, -1)
    on = jnp.tile(state.wall_on, n) > 0
    cand = on & (dist < jnp.repeat(model.r_bound, w))
    species = jnp.repeat(model.species, w)
    g, need = None, jnp.zeros((), jnp.int32)
    deep = cand & (dist < jnp.repeat(model.r_trained, w))
    for s in range(len(model.pb_static)):
        mask = cand & (species == s)
        if model.pb_backend == "neural":
            graphdef, shape = model.pb_static[s]
            gs, cnt = neural.plane_geometry(graphdef, model.pb_params[s], x, q, d, wx, wn, mask, caps[2])
            if model.fallback == "exact":  # beyond the training range: clip the mesh, when any
                ds = deep & (species == s)
                gs = _where(ds, jax.lax.cond(
                    jnp.any(ds), lambda: exact.plane_geometry(shape, x, q, d, wx, wn, ds, caps[2])[0],
                    lambda: jax.tree.map(jnp.zeros_like, gs)), gs)
        elif model.pb_backend == "exact":
            gs, cnt = exact.plane_geometry(model.pb_static[s], x, q, d, wx, wn, mask, caps[2])
        else:
            raise ValueError(f"unknown particle-wall backend {model.pb_backend!r}")
        g = gs if g is None else _where(mask, gs, g)
        need = jnp.maximum(need, cnt)
    g["normal"] = -wn
    return g, {"walls": need}


def wall_forces(model: Model, state: State, omega: Array, caps):
    """Forces and torques on particles from all walls, the reaction on each wall, new history."""
    n, w = model.n, model.n_walls
    g, need = _wall_geometry(model, state, caps)
    g = {k: v.reshape((n, w) + v.shape[1:]) for k, v in g.items()}
    x = state.x[:, None, :]
    live = g["flag"] & (state.wall_on[None] > 0)
    vol, area = jnp.where(live, g["volume"], 0.0), jnp.where(live, g["area"], 0.0)
    nrm = g["normal"]  # particle -> wall
    fn = model.kn * vol * area
    r = g["point"] - x
    v_rel = state.v[:, None, :] + jnp.cross(omega[:, None, :], r) - state.wall_v[None]
    v_t = v_rel - jnp.sum(v_rel * nrm, -1, keepdims=True) * nrm
    ft = jnp.where(live[..., None], tangential(state.hist_w, nrm, v_t, area, fn, model), 0.0)
    f = -fn[..., None] * nrm + ft  # on the particle
    deep = (jnp.sum((x - state.wall_x[None]) * model.wall_normal[None], -1) < model.r_trained[:, None])
    diag = {"contacts_pb": jnp.sum(live), "elastic": 0.5 * model.kn * jnp.sum(vol ** 2),
            "out_of_range": jnp.sum(deep & (state.wall_on[None] > 0)),
            **{f"need_{k}": v for k, v in need.items()}}
    return f.sum(1), jnp.cross(r, f).sum(1), -f.sum(0), ft, diag


def evaluate(model: Model, state: State, nbrs, caps) -> State:
    """Forces at the current configuration (velocities as stored) into `state`; `caps` are the
    buffer capacities (candidates, contacts, walls)."""
    omega = angular_velocity(state.q, state.pi, model.inertia)
    force = jnp.broadcast_to(model.mass[:, None] * model.gravity, state.x.shape)
    torque = jnp.zeros_like(state.x)
    stats = {k: jnp.zeros_like(v) for k, v in state.stats.items()}
    new = {}

    def add(diag):
        for k, v in diag.items():
            v = v.astype(stats[k].dtype)
            stats[k] = jnp.maximum(stats[k], v) if k.startswith("need_") else stats[k] + v

    if model.pp_backend is not None:
        f, t, hj, hf, diag = pair_forces(model, state, nbrs.idx, omega, caps)
        force, torque = force + f, torque + t
        new.update(hist_j=hj, hist_f=hf)
        add(diag)
    if model.pb_backend is not None and model.n_walls:
        f, t, wf, hw, diag = wall_forces(model, state, omega, caps)
        force, torque = force + f, torque + t
        new.update(hist_w=hw, wall_force=wf)
        add(diag)
    force = cundall_damping(force, state.v, model.damping)
    torque = cundall_damping(torque, omega, model.damping)
    return state.replace(force=force, torque=torque, stats=stats, **new)


def servo_area(model: Model, state: State) -> Array:
    """(W,) areas the servo stresses act on: fixed, or a box face's current side lengths (the
    separations of the wall pairs in servo_span), so the stress stays right as the box deforms."""
    sp = jnp.maximum(model.servo_span, 0)
    sep = lambda a, b: jnp.abs(jnp.sum((state.wall_x[a] - state.wall_x[b]) * model.wall_normal[a], -1))  # noqa: E731
    face = sep(sp[:, 0], sp[:, 1]) * sep(sp[:, 2], sp[:, 3])
    return jnp.where(model.servo_span[:, 0] >= 0, face, model.servo_area)


def wall_stress(model: Model, state: State) -> Array:
    """(W,) compressive stress on each wall from the last evaluation's reaction (Pa)."""
    return -jnp.sum(state.wall_force * model.wall_normal, -1) / servo_area(model, state)


def servo(model: Model, state: State) -> Array:
    """Wall velocities: servo walls move along their normal at gain x (target - measured)
    compressive stress (measured from the last step's reaction); the others keep theirs."""
    on = jnp.isfinite(model.servo_stress)
    speed = model.servo_gain * (jnp.where(on, model.servo_stress, 0.0) - wall_stress(model, state))
    return jnp.where(on[:, None], speed[:, None] * model.wall_normal, state.wall_v)


def step(model: Model, state: State, nbrs, caps=(0, 0, 0)):
    """Advance one time step; returns the new state and the updated neighbour list."""
    h = model.dt
    if model.n_walls:
        state = state.replace(wall_v=servo(model, state))
    m = model.mass[:, None]
    v = state.v + 0.5 * h * state.force / m
    pi = state.pi + 0.5 * h * to_body(state.q, state.torque)
    x = state.x + h * v
    q, pi = free_rotation(state.q, pi, model.inertia, h)
    state = state.replace(x=x, q=q, v=v, pi=pi, wall_x=state.wall_x + h * state.wall_v)
    if model.pp_backend is not None:
        nbrs = nbrs.update(x - model.domain_lo)
    state = evaluate(model, state, nbrs, caps)
    v = state.v + 0.5 * h * state.force / m
    pi = state.pi + 0.5 * h * to_body(state.q, state.torque)
    return state.replace(v=v, pi=pi, t=state.t + h, step=state.step + 1), nbrs
