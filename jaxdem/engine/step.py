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


def pair_forces(model: Model, state: State, idx: Array, omega: Array, capacity: int):
    """Forces and torques (N, 3) of all particle-particle contacts, new history and counts."""
    n = model.n
    i, j = idx[0], idx[1]
    valid = (i < n) & (j < n)
    i, j = jnp.where(valid, i, 0), jnp.where(valid, j, 0)
    xi, xj = state.x[i], state.x[j]
    cand = valid & (jnp.linalg.norm(xj - xi, axis=-1) < model.r_bound[i] + model.r_bound[j])
    if model.pp_backend == "sphere":
        g = sphere.sphere_pair(xi, xj, 0.5 * model.d_eq[i], 0.5 * model.d_eq[j])
        g["flag"] = g["flag"] & cand
        count = jnp.sum(g["flag"])
    elif model.pp_backend == "neural":
        g, count = neural.pair_geometry(model.pp_static, model.pp_params, xi, state.q[i], xj,
                                        state.q[j], model.d_eq[i], cand, capacity)
    elif model.pp_backend == "exact":
        g, count = exact.pair_geometry(*model.pp_static, xi, state.q[i], xj, state.q[j],
                                       model.d_eq[i], cand)
    else:
        raise ValueError(f"unknown particle-particle backend {model.pp_backend!r}")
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
    elastic = 0.5 * model.kn * jnp.sum(vol ** 2)  # potential of the volume law, w = kn V^2 / 2
    deep = jnp.sum(cand & (jnp.linalg.norm(xj - xi, axis=-1) < model.r_trained[i] + model.r_trained[j]))
    return force, torque, hist_j, hist_f, count, dropped, elastic, deep


def wall_forces(model: Model, state: State, omega: Array):
    """Forces and torques on particles from all walls, the reaction on each wall, new history."""
    x, wx, wn = state.x[:, None, :], state.wall_x[None], model.wall_normal[None]
    if model.pb_backend == "sphere":
        g = sphere.sphere_plane(x, 0.5 * model.d_eq[:, None], wx, wn)
    elif model.pb_backend == "neural":
        g = neural.plane_geometry(model.pb_static, model.pb_params, x, state.q[:, None, :],
                                  model.d_eq[:, None], wx, wn)
    elif model.pb_backend == "exact":
        g = exact.plane_geometry(*model.pb_static, x, state.q[:, None, :], model.d_eq[:, None], wx, wn)
    else:
        raise ValueError(f"unknown particle-wall backend {model.pb_backend!r}")
    live = g["flag"] & (state.wall_on[None] > 0)
    vol, area = jnp.where(live, g["volume"], 0.0), jnp.where(live, g["area"], 0.0)
    nrm = g["normal"]  # particle -> wall
    fn = model.kn * vol * area
    r = g["point"] - x
    v_rel = state.v[:, None, :] + jnp.cross(omega[:, None, :], r) - state.wall_v[None]
    v_t = v_rel - jnp.sum(v_rel * nrm, -1, keepdims=True) * nrm
    ft = jnp.where(live[..., None], tangential(state.hist_w, nrm, v_t, area, fn, model), 0.0)
    f = -fn[..., None] * nrm + ft  # on the particle
    elastic = 0.5 * model.kn * jnp.sum(vol ** 2)
    deep = jnp.sum((jnp.sum((state.x[:, None, :] - wx) * wn, -1) < model.r_trained[:, None])
                   & (state.wall_on[None] > 0))
    return f.sum(1), jnp.cross(r, f).sum(1), -f.sum(0), ft, jnp.sum(live), elastic, deep


def evaluate(model: Model, state: State, nbrs, capacity: int) -> State:
    """Forces at the current configuration (velocities as stored) into `state`."""
    omega = angular_velocity(state.q, state.pi, model.inertia)
    force = jnp.broadcast_to(model.mass[:, None] * model.gravity, state.x.shape)
    torque = jnp.zeros_like(state.x)
    stats = dict(state.stats)
    stats["elastic"] = jnp.zeros((), state.x.dtype)
    stats["out_of_range"] = jnp.zeros((), jnp.int32)
    new = {}
    if model.pp_backend is not None:
        f, t, hj, hf, count, dropped, e, deep = pair_forces(model, state, nbrs.idx, omega, capacity)
        force, torque = force + f, torque + t
        new.update(hist_j=hj, hist_f=hf)
        stats.update(contacts_pp=count.astype(jnp.int32), history_dropped=dropped.astype(jnp.int32),
                     elastic=stats["elastic"] + e, out_of_range=deep.astype(jnp.int32))
    if model.pb_backend is not None and model.n_walls:
        f, t, wf, hw, count, e, deep = wall_forces(model, state, omega)
        force, torque = force + f, torque + t
        new.update(hist_w=hw, wall_force=wf)
        stats.update(contacts_pb=count.astype(jnp.int32), elastic=stats["elastic"] + e,
                     out_of_range=stats["out_of_range"] + deep.astype(jnp.int32))
    force = cundall_damping(force, state.v, model.damping)
    torque = cundall_damping(torque, omega, model.damping)
    return state.replace(force=force, torque=torque, stats=stats, **new)


def servo(model: Model, state: State) -> Array:
    """Wall velocities: servo walls move along their normal at gain x (target - measured)
    compressive stress (measured from the last step's reaction); the others keep theirs."""
    stress = -jnp.sum(state.wall_force * model.wall_normal, -1) / model.servo_area
    on = jnp.isfinite(model.servo_stress)
    speed = model.servo_gain * (jnp.where(on, model.servo_stress, 0.0) - stress)
    return jnp.where(on[:, None], speed[:, None] * model.wall_normal, state.wall_v)


def step(model: Model, state: State, nbrs, capacity: int = 0):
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
        nbrs = nbrs.update(x)
    state = evaluate(model, state, nbrs, capacity)
    v = state.v + 0.5 * h * state.force / m
    pi = state.pi + 0.5 * h * to_body(state.q, state.torque)
    return state.replace(v=v, pi=pi, t=state.t + h, step=state.step + 1), nbrs
