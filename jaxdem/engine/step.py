"""One DEM step, `step(model, state, nbrs) -> (state, nbrs)`, pure and jit-compiled by the caller.

Order (kick-drift-kick, DESIGN §3 and §5):
  1. half kick with the forces of the last evaluation; drift positions; free-rotor rotation
     (symplectic splitting); walls move with their prescribed velocity;
  2. neighbour-list update (jax-md, ordered pairs i < j: each unordered pair once);
  3. contact geometry of candidates that pass the bounding-sphere test (backend per kind), then
     the contact law: normal F = kn V A n on the line of action (meshes: at its foot nearest the
     centroids' size-weighted midpoint, walls: where it meets the wall); tangential spring with history
     stored per neighbour slot and carried by pair over rebuilds, rotated into the current tangent
     plane, Coulomb cap; equal and opposite on the pair; local (Cundall) damping per particle;
  4. second half kick.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ..contact import exact, neural, sphere
from ..contact.buffer import compact
from ..numerics import safe_norm, safe_unit
from .model import Model, State
from .rigid import angular_velocity, cundall_damping, free_rotation, to_body

Array = jax.Array


def tangential(ft_old: Array, n: Array, v_t: Array, area: Array, fn: Array, model: Model,
               mu: Array) -> Array:
    """Incremental tangential spring: the stored force is turned into the current tangent plane
    (magnitude kept), incremented by -kt A v_t dt and capped at mu |F_n|."""
    proj = ft_old - jnp.sum(ft_old * n, -1, keepdims=True) * n
    ft = safe_unit(proj) * safe_norm(ft_old, keepdims=True)
    ft = ft - (model.kt * area * model.dt)[..., None] * v_t
    mag = safe_norm(ft, keepdims=True)
    cap = (mu * fn)[..., None]
    return jnp.where(mag > cap, ft * cap / jnp.where(mag > 0, mag, 1.0), ft)


def _pair_key(ij: Array, n: int) -> Array:
    """i n + j of neighbour slots (2, P); -1 for padding slots."""
    dt = jnp.int32 if n * n < 2 ** 31 else jnp.int64
    i, j = ij[0].astype(dt), ij[1].astype(dt)
    return jnp.where((i < n) & (j < n), i * n + j, -1)


def _carried(state: State, idx: Array, n: int) -> State:
    """The springs of state.hist_ij moved to the slots of idx holding the same pair (zero where
    the pair is new): one sort, only when the neighbour list was rebuilt or reallocated."""
    if state.hist_ij.shape[1] == 0:
        return state.replace(hist_ij=idx.astype(jnp.int32),
                             hist_f=jnp.zeros((idx.shape[1], 3), state.hist_f.dtype))
    old = _pair_key(state.hist_ij, n)
    old = jnp.where((old >= 0) & jnp.any(state.hist_f != 0, -1), old, jnp.iinfo(old.dtype).max)
    order = jnp.argsort(old)
    keys, new = old[order], _pair_key(idx, n)
    pos = jnp.clip(jnp.searchsorted(keys, new), 0, keys.shape[0] - 1)
    hit = (keys[pos] == new) & (new >= 0)
    f = jnp.where(hit[:, None], state.hist_f[order[pos]], 0.0)
    return state.replace(hist_ij=idx.astype(jnp.int32), hist_f=f)


def carry_history(state: State, idx: Array, n: int) -> State:
    """Pair springs aligned with the neighbour slots idx (2, P). History is stored per slot, so
    a step looks it up and stores it by gathers and scatters; it is carried over by pair only
    when the slots change (a rebuild, a reallocation, a restart)."""
    if state.hist_ij.shape != idx.shape:
        return _carried(state, idx, n)
    return jax.lax.cond(jnp.all(state.hist_ij == idx), lambda: state,
                        lambda: _carried(state, idx, n))


def _where(mask: Array, new: dict, old: dict) -> dict:
    """Fields of `new` where mask (leading axis), else of `old`."""
    return {f: jnp.where(mask.reshape(mask.shape + (1,) * (v.ndim - 1)), v, old[f])
            for f, v in new.items()}


def _live(g: dict, live: Array) -> dict:
    """Geometry fields zeroed on rows that are not contacts."""
    return {k: jnp.where(live.reshape(live.shape + (1,) * (g[k].ndim - 1)), g[k], 0.0)
            for k in ("volume", "area", "normal", "point")}


def _cat(parts: list[dict]) -> dict:
    return parts[0] if len(parts) == 1 else {k: jnp.concatenate([p[k] for p in parts]) for k in parts[0]}


def _pair_rows(model: Model, state: State, i: Array, j: Array, cand: Array, caps):
    """Contact rows of the pair slots (P,): fields with the normal from i to j, and each row's
    i and j, plus buffer needs. The sphere and exact backends give one row per slot; the neural
    one a compacted buffer of predicted contacts per kind. The object of a pair is its lower
    species (kinds are (a <= b)), or the higher where the kind's pair nets were trained that way
    round; swapped rows flip the normal."""
    if model.pp_backend == "sphere":
        g = sphere.sphere_pair(state.x[i], state.x[j], 0.5 * model.d_eq[i], 0.5 * model.d_eq[j])
        g.update(flag=g["flag"] & cand, i=i, j=j, src=jnp.arange(cand.shape[0]))
        return g, {}
    kind = jnp.asarray(model.pp_static[0], jnp.int32)[model.species[i], model.species[j]]
    swap = model.species[i] > model.species[j]
    if model.pp_backend == "neural":  # pair nets trained with the higher species as object
        swap = swap ^ jnp.asarray(model.pp_static[4], bool)[kind]
    a, b = jnp.where(swap, j, i), jnp.where(swap, i, j)
    xa, qa, xb, qb, da = state.x[a], state.q[a], state.x[b], state.q[b], model.d_eq[a]
    need = {}
    if model.pp_backend == "exact":
        g = exact.pair_geometry(model.pp_static[1:], xa, qa, xb, qb, da, kind, cand)
        src = jnp.arange(cand.shape[0])
    elif model.pp_backend == "neural":
        deep = cand & (jnp.linalg.norm(xb - xa, axis=-1) < model.r_trained[a] + model.r_trained[b])
        parts, srcs, lives, unsure = [], [], [], []
        conf = model.confidence if model.fallback == "exact" else 0.0
        potential = model.pp_static[5]
        for k, graphdef in enumerate(model.pp_static[1]):
            if potential[k]:
                gk, sk, lk, nc, nk = neural.pair_potential(graphdef, model.pp_params[k], xa, qa, xb,
                                                           qb, da, cand & (kind == k), caps[0])
                uk = jnp.zeros_like(lk)
            else:
                gk, sk, lk, uk, nc, nk = neural.pair_kind(graphdef, model.pp_params[k], xa, qa, xb,
                                                          qb, da, cand & (kind == k), deep, caps[:2], conf)
                if any(potential):
                    gk["twist"] = jnp.zeros_like(gk["point"])
            parts.append(gk)
            srcs.append(sk)
            lives.append(lk)
            unsure.append(uk)
            need = {"candidates": jnp.maximum(need.get("candidates", 0), nc),
                    "contacts": jnp.maximum(need.get("contacts", 0), nk)}
        g, src, unsure = _cat(parts), jnp.concatenate(srcs), jnp.concatenate(unsure)
        need["unsure"] = jnp.sum(unsure)
        if model.fallback == "exact":  # beyond the training range or unsure: exact, when any
            rows = jnp.concatenate(lives) & (deep[src] | unsure)
            exact_g = jax.lax.cond(jnp.any(rows), lambda: exact.pair_geometry(
                model.pp_static[2:4], xa[src], qa[src], xb[src], qb[src], da[src], kind[src], rows),
                lambda: {k: jnp.zeros_like(v) for k, v in g.items() if k != "twist"})
            g = _where(rows, exact_g, g)
            if "twist" in g:  # exact rows carry their moment on the line of action
                g["twist"] = jnp.where(rows[:, None], 0.0, g["twist"])
    else:
        raise ValueError(f"unknown particle-particle backend {model.pp_backend!r}")
    g["normal"] = jnp.where(swap[src][:, None], -g["normal"], g["normal"])
    if "twist" in g:  # a vector of B's: seen from j it flips with the roles, as the normal
        g["twist"] = jnp.where(swap[src][:, None], -g["twist"], g["twist"])
    g.update(i=i[src], j=j[src], src=src)
    return g, need


def contact_point(point: Array, normal: Array, xi: Array, xj: Array, di: Array, dj: Array) -> Array:
    """The point of a mesh contact's line of action where forces act: the foot nearest the
    size-weighted midpoint of the centroids x_i + d_i / (d_i + d_j) (x_j - x_i). The backends
    give the foot nearest a centroid (S x G / |S|^2), which for round grains is that centroid
    itself and would give friction no lever arm there; moving along the normal leaves the
    normal force's moment unchanged."""
    mid = xi + (di / (di + dj))[..., None] * (xj - xi)
    return point + jnp.sum((mid - point) * normal, -1, keepdims=True) * normal


def wall_point(point: Array, wall_x: Array, wall_n: Array) -> Array:
    """A mesh-wall contact's line of action (along the wall normal) met with the wall plane."""
    return point - jnp.sum((point - wall_x) * wall_n, -1, keepdims=True) * wall_n


def pair_forces(model: Model, state: State, idx: Array, omega: Array, caps):
    """Forces and torques (N, 3) of all particle-particle contacts, new history and diagnostics."""
    n = model.n
    si, sj = idx[0], idx[1]
    valid = (si < n) & (sj < n)
    si, sj = jnp.where(valid, si, 0), jnp.where(valid, sj, 0)
    dist = jnp.linalg.norm(state.x[sj] - state.x[si], axis=-1)
    cand = valid & (dist < model.r_bound[si] + model.r_bound[sj])
    g, need = _pair_rows(model, state, si, sj, cand, caps)
    i, j, live, src = g["i"], g["j"], g["flag"], g["src"]
    twist = g.get("twist")
    g = _live(g, live)  # rows without a contact (padding, self slots) may hold NaN
    vol, area, nrm, c = g["volume"], g["area"], g["normal"], g["point"]
    if model.pp_backend != "sphere":
        c = contact_point(c, nrm, state.x[i], state.x[j], model.d_eq[i], model.d_eq[j])
    fn = model.kn * vol * area
    ri, rj = c - state.x[i], c - state.x[j]
    v_rel = (state.v[j] + jnp.cross(omega[j], rj)) - (state.v[i] + jnp.cross(omega[i], ri))
    v_t = v_rel - jnp.sum(v_rel * nrm, -1, keepdims=True) * nrm
    ft = tangential(state.hist_f[src], nrm, v_t, area, fn, model, model.mu)
    ft = jnp.where(live[:, None], ft, 0.0)
    f = fn[:, None] * nrm + ft  # on j
    force = jnp.zeros((n, 3), f.dtype).at[j].add(f).at[i].add(-f)
    torque = jnp.zeros((n, 3), f.dtype).at[j].add(jnp.cross(rj, f)).at[i].add(jnp.cross(ri, -f))
    if twist is not None:  # potential nets: the moment's twist about the normal, a couple
        couple = jnp.where(live[:, None], -model.kn * vol[:, None] * twist, 0.0)
        torque = torque.at[j].add(couple).at[i].add(-couple)
    hist_f = jnp.zeros_like(state.hist_f).at[jnp.where(live, src, idx.shape[1])].set(ft, mode="drop")
    diag = {"contacts_pp": jnp.sum(live),
            "elastic": 0.5 * model.kn * jnp.sum(vol ** 2),  # potential of the volume law
            "out_of_range": jnp.sum(cand & (dist < model.r_trained[si] + model.r_trained[sj])),
            "unsure": need.pop("unsure", jnp.zeros((), jnp.int32)),
            **{f"need_{k}": v for k, v in need.items()}}
    return force, torque, hist_f, diag


def _wall_rows(model: Model, state: State, caps):
    """Contact rows of the particle-wall entries: fields (normal from particle to wall) with
    each row's particle p and wall w, plus buffer needs. Spheres: every entry; meshes: the
    entries within a bounding radius, compacted per species."""
    n, w = model.n, model.n_walls
    if model.pb_backend == "sphere":
        p, k = jnp.repeat(jnp.arange(n), w), jnp.tile(jnp.arange(w), n)
        g = sphere.sphere_plane(state.x[p], 0.5 * model.d_eq[p], state.wall_x[k], model.wall_normal[k])
        g.update(p=p, w=k, flag=g["flag"] & (state.wall_on[k] > 0))
        return g, {}
    dist = jnp.sum((state.x[:, None, :] - state.wall_x[None]) * model.wall_normal[None], -1)
    near = (state.wall_on[None] > 0) & (dist < model.r_bound[:, None])
    deep = (dist < model.r_trained[:, None]).reshape(-1)
    parts, need, n_unsure = [], jnp.zeros((), jnp.int32), jnp.zeros((), jnp.int32)
    for s in range(len(model.pb_static)):
        mask = (near & (model.species == s)[:, None]).reshape(-1)
        _, at, live = compact(mask, caps[2])
        p, k = at // w, at % w
        rows = (state.x[p], state.q[p], model.d_eq[p], state.wall_x[k], model.wall_normal[k])
        if model.pb_backend == "neural":
            graphdef, shape = model.pb_static[s]
            gs = neural.plane_rows(graphdef, model.pb_params[s], *rows)
            p_contact = gs.pop("p")
            unsure = live & (jnp.abs(p_contact - 0.5) < model.confidence - 0.5)
            n_unsure = n_unsure + jnp.sum(unsure)
            if model.fallback == "exact":  # beyond the training range or unsure: clip the mesh
                ds = live & (deep[at] | unsure)
                gs = _where(ds, jax.lax.cond(jnp.any(ds), lambda: exact.plane_rows(shape, *rows),
                                             lambda: jax.tree.map(jnp.zeros_like, gs)), gs)
        elif model.pb_backend == "exact":
            gs = exact.plane_rows(model.pb_static[s], *rows)
        else:
            raise ValueError(f"unknown particle-wall backend {model.pb_backend!r}")
        gs.update(p=p, w=k, flag=gs["flag"] & live)
        parts.append(gs)
        need = jnp.maximum(need, jnp.sum(mask))
    g = _cat(parts)
    g["normal"] = -model.wall_normal[g["w"]]
    return g, {"walls": need, "unsure": n_unsure}


def wall_forces(model: Model, state: State, omega: Array, caps):
    """Forces and torques on particles from all walls, the reaction on each wall, new history."""
    n, w = model.n, model.n_walls
    g, need = _wall_rows(model, state, caps)
    p, k, live = g["p"], g["w"], g["flag"]
    g = _live(g, live)
    vol, area, nrm = g["volume"], g["area"], g["normal"]  # normal: particle -> wall
    fn = model.kn * vol * area
    point = g["point"]
    if model.pb_backend != "sphere":
        point = wall_point(point, state.wall_x[k], model.wall_normal[k])
    r = point - state.x[p]
    v_rel = state.v[p] + jnp.cross(omega[p], r) - state.wall_v[k]
    v_t = v_rel - jnp.sum(v_rel * nrm, -1, keepdims=True) * nrm
    mu = jnp.broadcast_to(model.wall_mu, (w,))[k]  # one coefficient, or one per wall
    ft = jnp.where(live[:, None], tangential(state.hist_w[p, k], nrm, v_t, area, fn, model, mu), 0.0)
    f = -fn[:, None] * nrm + ft  # on the particle
    force = jnp.zeros((n, 3), f.dtype).at[p].add(f)
    torque = jnp.zeros((n, 3), f.dtype).at[p].add(jnp.cross(r, f))
    reaction = jnp.zeros((w, 3), f.dtype).at[k].add(-f)
    hist_w = jnp.zeros_like(state.hist_w).at[p, k].add(ft)
    deep = (jnp.sum((state.x[:, None, :] - state.wall_x[None]) * model.wall_normal[None], -1)
            < model.r_trained[:, None])
    diag = {"contacts_pb": jnp.sum(live), "elastic": 0.5 * model.kn * jnp.sum(vol ** 2),
            "out_of_range": jnp.sum(deep & (state.wall_on[None] > 0)),
            "unsure": need.pop("unsure", jnp.zeros((), jnp.int32)),
            **{f"need_{k_}": v for k_, v in need.items()}}
    return force, torque, reaction, hist_w, diag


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
        state = carry_history(state, nbrs.idx, model.n)
        f, t, hf, diag = pair_forces(model, state, nbrs.idx, omega, caps)
        force, torque = force + f, torque + t
        new.update(hist_f=hf)
        add(diag)
    if model.pb_backend is not None and model.n_walls:
        f, t, wf, hw, diag = wall_forces(model, state, omega, caps)
        force, torque = force + f, torque + t
        new.update(hist_w=hw, wall_force=wf)
        add(diag)
    force = cundall_damping(force, state.v, model.damping)
    torque = cundall_damping(torque, omega, model.damping)
    return state.replace(force=force, torque=torque, stats=stats, **new)


def contact_rows(model: Model, state: State, nbrs, caps) -> dict[str, dict[str, Array]]:
    """The contacts of an evaluated state, for analysis: {"pp": i, j, point, normal (i -> j),
    fn, ft (tangential force on j), live; "pb": p, w, point, normal (particle -> wall), fn, ft
    (on the particle), live}. Geometry is recomputed at the state (what its last evaluation
    saw); tangential forces are the stored springs."""
    out = {}
    if model.pp_backend is not None:
        idx = nbrs.idx
        state = carry_history(state, idx, model.n)
        valid = (idx[0] < model.n) & (idx[1] < model.n)
        si, sj = jnp.where(valid, idx[0], 0), jnp.where(valid, idx[1], 0)
        cand = valid & (jnp.linalg.norm(state.x[sj] - state.x[si], axis=-1)
                        < model.r_bound[si] + model.r_bound[sj])
        g, _ = _pair_rows(model, state, si, sj, cand, caps)
        live = g["flag"]
        geo = _live(g, live)
        if model.pp_backend != "sphere":
            geo["point"] = contact_point(geo["point"], geo["normal"], state.x[g["i"]],
                                         state.x[g["j"]], model.d_eq[g["i"]], model.d_eq[g["j"]])
        out["pp"] = {"i": g["i"], "j": g["j"], "live": live, "point": geo["point"],
                     "normal": geo["normal"], "fn": model.kn * geo["volume"] * geo["area"],
                     "ft": jnp.where(live[:, None], state.hist_f[g["src"]], 0.0)}
    if model.pb_backend is not None and model.n_walls:
        g, _ = _wall_rows(model, state, caps)
        live = g["flag"]
        geo = _live(g, live)
        if model.pb_backend != "sphere":
            geo["point"] = wall_point(geo["point"], state.wall_x[g["w"]], model.wall_normal[g["w"]])
        out["pb"] = {"p": g["p"], "w": g["w"], "live": live, "point": geo["point"],
                     "normal": geo["normal"], "fn": model.kn * geo["volume"] * geo["area"],
                     "ft": jnp.where(live[:, None], state.hist_w[g["p"], g["w"]], 0.0)}
    return out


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


def step(model: Model, state: State, nbrs, caps=(0, 0, 0), fixed: bool = False):
    """Advance one time step; returns the new state and the updated neighbour list (`fixed`:
    the pairs as given, no update; the caller guarantees the skin covers the motion)."""
    h = model.dt
    if model.n_walls:
        state = state.replace(wall_v=servo(model, state))
    m = model.mass[:, None]
    v = state.v + 0.5 * h * state.force / m
    pi = state.pi + 0.5 * h * to_body(state.q, state.torque)
    x = state.x + h * v
    q, pi = free_rotation(state.q, pi, model.inertia, h)
    state = state.replace(x=x, q=q, v=v, pi=pi, wall_x=state.wall_x + h * state.wall_v)
    if model.pp_backend is not None and not fixed:
        nbrs = nbrs.update(x - model.domain_lo)
    state = evaluate(model, state, nbrs, caps)
    v = state.v + 0.5 * h * state.force / m
    pi = state.pi + 0.5 * h * to_body(state.q, state.torque)
    return state.replace(v=v, pi=pi, t=state.t + h, step=state.step + 1), nbrs
