"""The runner: a Simulation owns what a pure step cannot (buffer capacities, the neighbour
list and its domain, a compile cache) and runs chunks of steps, growing what overflowed.

    sim = Simulation(scene, dt=1e-5)            # Model and State from scene.build
    out = sim.run(10_000, chunk=500)            # per-step series
    run = sim.rollout(1000)                     # a pure run(model, state) for grad / vmap

Runs are jitted `lax.scan` chunks, compiled once per program: the cache key is the step count,
the capacities and the structure, shapes and dtypes of Model, State and neighbour list. One
regrowth rule serves `run` and `rollout` (and so ensembles): a particle outside the neighbour
domain grows the domain (unless the state blew up: a named error), an overflowing neighbour list
is reallocated, an outgrown buffer is resized, and the chunk is run again.
"""

from __future__ import annotations

import warnings
from dataclasses import replace
from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from . import checkpoint, effort, partition, programs
from .model import Model, State
from .neighbours import Neighbours, Slots
from .scene import Scene, _wall_mu, build
from .timestep import critical_dt



class SimulationError(RuntimeError):
    """A run stopped: the message names the step, the particle and the likely cause."""


class Simulation:
    """Model, State and neighbour list of a scene, and a chunked, jitted runner."""

    def __init__(self, scene: Scene, dt: float, backend: str = "auto", nets=None,
                 skin: float | None = None, capacity: dict | None = None,
                 max_speed: float = 100.0, workers: int = 2, dtype=jnp.float64,
                 fallback: str | None = "exact", confidence: float = 0.0,
                 tolerance: float = 0.0, devices: int | Sequence | None = None):
        """backend: "auto" (spheres: sphere; meshes: neural), "neural", "exact" or "hybrid"
        (meshes; hybrid: the nets' classifier picks the candidates that may touch, exact geometry
        resolves them), or the name of a registered geometry kernel (`jaxdem.contact.kernels`,
        docs/ARCHITECTURE.md).
        fallback: "exact" gives neural contacts beyond the nets' training range (inner spheres
        overlapping, or a wall closer than the inner sphere) exact geometry (pairs: manifold3d
        through a callback, only in steps that have such contacts; walls: mesh clipping); None
        leaves them to the nets (counted and reported) and keeps the run differentiable.
        confidence: with fallback="exact", contacts whose classifier verdict max(p, 1 - p) is
        below it (e.g. 0.9: p between 0.1 and 0.9) get exact geometry too; 0 (default): off.
        tolerance (exact and hybrid backends): 0 evaluates every candidate pair every step; > 0 evaluates
        a pair again only once its motion since the last evaluation exceeds tolerance x its
        overlap depth (a separated one: its gap), the volume expanded in between
        (`jaxdem.contact.incremental`, docs/PHYSICS.md).
        devices: split each step's pair work over this many devices (a count of
        `jax.devices()`, or a list; `engine.partition`), state replicated; None: one device.
        capacity: initial sizes of the kernels' buffers by name (`Model.buffers`: "candidates",
        "contacts", "walls", "patches", or per kind "candidates:0-1", ...), at least what the
        first evaluation needs; the others are sized from that evaluation (x 1.15); all grow,
        with a rerun of the chunk, when a run outgrows them."""
        if not scene.groups:
            raise ValueError("the scene has no particles: add_spheres or add_particles first")
        self.scene, self.max_speed, self.dtype = scene, max_speed, dtype
        with jax.enable_x64(dtype == jnp.float64):
            if fallback not in ("exact", None):
                raise ValueError(f"fallback must be 'exact' or None, got {fallback!r}")
            if not 0.0 <= confidence < 1.0 or (confidence > 0 and fallback != "exact"):
                raise ValueError(f"confidence must be in [0, 1) and needs fallback='exact' (low-"
                                 f"confidence contacts go to the exact backend), got {confidence!r}")
            if tolerance < 0 or (tolerance > 0 and backend not in ("exact", "hybrid")):
                raise ValueError(f"tolerance must be >= 0 and applies to backend='exact' or "
                                 f"'hybrid' (their pairs evaluated incrementally), got "
                                 f"{tolerance!r} with backend={backend!r}")
            self.model, self.state = build(scene, float(dt), backend, nets, workers, fallback,
                                           float(confidence), dtype, float(tolerance))
            if devices is not None:
                self.model = replace(self.model, mesh=partition.pair_mesh(devices))
            d = float(np.max(np.asarray(self.model.d_eq)))
            self.skin = 0.1 * d if skin is None else float(skin)
            self._nbr_fn, self.nbrs = self._neighbours()
            slots = 1 if self.nbrs is None else int(self.nbrs.idx.shape[1])
            full = self.model.full_sizes(slots)
            given = dict(capacity or {})
            # an evaluation at full size (exact whatever the capacities), which sizes them; a
            # buffer that starts empty (full size 0: the exact fallback's) stays so until needed
            self.state, self.rows, need = self._evaluate_sized(self.state, full)
            self.capacity = {k: max(int(given[k]), need[k]) if k in given else
                             0 if full[k] == need[k] == 0 else _bucket(int(1.15 * need[k]) + 16)
                             for k in full}
        speed = float(np.max(np.linalg.norm(np.asarray(self.state.v), axis=1)))
        est = critical_dt(self.model, speed=speed)
        if dt > est:
            warnings.warn(f"dt = {dt:g} s exceeds the estimated critical step {est:.3g} s "
                          f"(2 sqrt(m_eff/k) at the overlap of a {speed:.3g} m/s impact, at least "
                          "5 %): the run may blow up; reduce dt", stacklevel=2)
        self.compile_seconds = 0.0  # spent compiling chunk runners so far

    def _neighbours(self, extents=None):
        """jax-md neighbour function on a cell list over the domain box (particle extents plus
        a margin; positions are shifted by the box origin), and an allocated list."""
        if self.model.pp_backend is None:
            return None, None
        x = np.asarray(self.state.x) if extents is None else extents
        cutoff = 2 * float(np.max(np.asarray(self.model.r_bound))) + self.skin
        lo, hi = x.min(0), x.max(0)
        margin = 0.25 * (hi - lo) + 4 * cutoff
        self.domain = (lo - margin, hi + margin)
        box = tuple(float(s) for s in self.domain[1] - self.domain[0])
        fn, self._cell_fn = programs.neighbour_fns(box, cutoff, self.skin, jnp.dtype(self.dtype).name)
        self._nbr_fn = fn
        return fn, self.allocate_neighbours(self.state.x, self.model.n)

    @property
    def nbrs(self):
        """The neighbour list (None: no pair kernels)."""
        return self._nbrs

    @nbrs.setter
    def nbrs(self, nl) -> None:
        """Set the list and carry the pair springs and kernel memories onto its slots now, so
        that a chunk always starts from a history of its list's size: otherwise the first chunk
        after every reallocation would compile a program of its own."""
        self._nbrs = nl
        if nl is not None and self.state.hist_ij.shape != nl.idx.shape:
            with jax.enable_x64(self.dtype == jnp.float64):
                self.state = programs.carry_program(self.state, nl.idx, self.model.n)

    def allocate_neighbours(self, x, extra: int):
        """A neighbour list of positions x with at least `extra` spare pair slots."""
        origin = jnp.asarray(self.domain[0], self.dtype)
        nl = _allocate(self._nbr_fn, x - origin, extra)
        if nl.cell_list_fn is not None:  # the first allocation's cell-list functions, shared
            nl = replace(nl, cell_list_fn=self._cell_fn.setdefault("fn", nl.cell_list_fn))
        return Neighbours(nl, origin)

    def reserve(self, candidates: int, contacts: int, walls: int, neighbour_slots: int = 0) -> None:
        """Size the contact buffers (rounded up to the runner's buckets) and give the neighbour
        list at least `neighbour_slots` spare pair slots now, before a run that will need them:
        each growth during a run costs a rerun of its chunk and a recompile. With several kinds,
        each kind's buffer gets the size given for its buffer type."""
        size = {"candidates": candidates, "contacts": contacts, "walls": walls,
                "refresh": candidates}
        self.capacity = {b: _bucket(int(size[b.split(":")[0]])) if b.split(":")[0] in size
                         else self.capacity[b] for b in self.model.buffers}
        if self.nbrs is not None:
            self.nbrs = self.allocate_neighbours(self.state.x, int(neighbour_slots))

    def _inside(self, x: np.ndarray) -> bool:
        return bool(np.all((x >= self.domain[0]) & (x < self.domain[1])))

    @property
    def caps(self) -> tuple[tuple[str, int], ...]:
        """The buffer capacities as the step takes them: (name, size) pairs, hashable."""
        return tuple(sorted((k, int(v)) for k, v in self.capacity.items()))

    def _evaluate(self, state: State, capacity: dict | None = None) -> tuple[State, dict]:
        c = self.caps if capacity is None else tuple(sorted(capacity.items()))
        slots = None if self.nbrs is None else Slots(self.nbrs.idx)
        return programs.evaluate_program(*self._placed(self.model, state, slots), c)

    def _placed(self, *args):
        """`args` replicated onto the devices the pair work is split over (as they are)."""
        return args if self.model.mesh is None else partition.replicated(args, self.model.mesh)

    def _evaluate_sized(self, state: State, capacity: dict) -> tuple[State, dict, dict]:
        """An evaluation of `state` with buffers of at least `capacity` that held every row it
        needed (evaluated again at a grown size where one overflowed): (state, rows, needs)."""
        for _ in range(4):
            out, rows = self._evaluate(state, capacity)
            need = {k: int(out.stats[f"need_{k}"]) for k in capacity}
            over = {k: _bucket(int(1.15 * n) + 16) for k, n in need.items() if n > capacity[k]}
            if not over:
                return out, rows, need
            capacity = {**capacity, **over}
        raise SimulationError(f"the evaluation still overflows its buffers at {capacity}")

    # ---- running ----------------------------------------------------------------------------
    def _chunk_fn(self, steps: int, work: float | None = None):
        """The compiled runner of `steps`-step chunks for this Simulation's signature
        (`programs.chunk_program`); `work`: the grain-steps the caller will run (None: unknown,
        an optimised program)."""
        run, seconds = programs.chunk_program(
            steps, self.caps, self._placed(self.model, self.state, self.nbrs), work)
        self.compile_seconds += seconds
        return run

    def compile(self, chunk: int) -> float:
        """Compile the runner for chunks of `chunk` steps now (ahead of time: optimised for
        execution, unless the scene's steps run as fast either way, `engine.effort`); returns
        seconds."""
        before = self.compile_seconds
        with jax.enable_x64(self.dtype == jnp.float64):
            self._chunk_fn(chunk)
        return self.compile_seconds - before

    def run(self, steps: int, chunk: int = 1000, progress: bool = False, log=print,
            work: float | None = None) -> dict:
        """Advance `steps` steps in chunks; returns per-step series (energy terms, contact counts,
        maximum speed) as NumPy arrays. `work`: the grain-steps of the whole run this call is
        part of (default: this call's), which sets how hard its program is compiled
        (`engine.effort`): a long run advanced a few steps per call still gets optimised code."""
        from tqdm import tqdm

        series: dict[str, list] = {}
        bar = tqdm(total=steps, unit="step", disable=not progress)
        done = reruns = 0
        with jax.enable_x64(self.dtype == jnp.float64):
            while done < steps:
                k = min(chunk, steps - done)
                (state, nbrs, rows), out = self._chunk_fn(
                    k, steps * self.model.n if work is None else work)(
                    *self._placed(self.model, self.state, self.nbrs))
                need = {b: int(np.max(out[f"need_{b}"])) for b in self.capacity}
                overflow = self.nbrs is not None and bool(nbrs.did_buffer_overflow)
                if self._regrow(state, overflow, need, lambda: self._check(state, out), log,
                                f"the chunk from step {int(self.state.step)}"):
                    reruns += 1
                    if reruns > 20:
                        raise SimulationError(f"the chunk from step {int(self.state.step)} still "
                                              f"overflows after 20 regrowths: {self.capacity}")
                    continue
                self._check(state, out)
                deep = np.asarray(out["out_of_range"])
                if deep.any():
                    first = int(self.state.step) + 1 + int(np.argmax(deep > 0))
                    how = ("given exact geometry (fallback)" if self.model.fallback == "exact" else
                           "left to the nets, which extrapolate there (fallback=None)")
                    log(f"{int(deep.sum())} contact evaluations in steps {int(self.state.step) + 1}-"
                        f"{int(self.state.step) + k} lie beyond the nets' training range (inner "
                        f"spheres overlapping; first at step {first}): {how}; reduce the impact "
                        "speed or dt, or stiffen kn, to stay in range")
                unsure = int(np.sum(out["unsure"]))
                if unsure:
                    log(f"{unsure} contact evaluations in steps {int(self.state.step) + 1}-"
                        f"{int(self.state.step) + k} had a classifier verdict below confidence "
                        f"{self.model.confidence:g}: given exact geometry (fallback)")
                self.state, self.nbrs, self.rows = state, nbrs, rows
                for key, val in out.items():
                    series.setdefault(key, []).append(np.asarray(val))
                done += k
                bar.update(k)
        bar.close()
        return {k: np.concatenate(v) for k, v in series.items()}

    def rollout(self, steps: int, remat: bool = True, margin: float = 1.25, fixed: bool = False,
                log=print):
        """A pure `run(model, state) -> final State` of `steps` steps for `jax.grad`, `jax.jvp`
        and `jax.vmap` (`engine.rollout`), on this Simulation's neighbour list and buffers, sized
        now by a forward run from the current state (grown until nothing overflows, then by
        `margin`). final.stats["overflow"] is True where a run at other inputs outgrew them, or,
        with `fixed` neighbour pairs (cheaper under vmap), moved more than half the skin."""
        from .rollout import Rollout, check_differentiable, rollout

        check_differentiable(self.model)
        with jax.enable_x64(self.dtype == jnp.float64):
            fwd = jax.jit(rollout, static_argnums=(3, 4, 5, 6),
                          compiler_options=effort.options(steps * self.model.n, self.model))
            for _ in range(20):
                final, nbrs, need = fwd(*self._placed(self.model, self.state, self.nbrs), steps,
                                        self.caps, False, fixed)
                if not self._regrow(final, bool(need["neighbours"]),
                                    {b: int(need[b]) for b in self.capacity},
                                    lambda: self._check_final(final, steps), log,
                                    f"a rollout of {steps} steps"):
                    break
            else:
                raise SimulationError("the rollout's buffers still overflow after 20 resizes")
            self.capacity = {k: max(c, _bucket(int(margin * int(need[k]))))
                             for k, c in self.capacity.items()}
            if self.nbrs is not None and margin > 1:
                slots = int(self.nbrs.idx.shape[1])
                self.nbrs = self.allocate_neighbours(self.state.x, int((margin - 1) * slots))
        caps, nbrs = self.caps, self.nbrs
        drift = 0.5 * self.skin if fixed else np.inf
        if fixed and float(need["drift"]) > drift:
            raise SimulationError(f"fixed neighbour pairs: particles move {float(need['drift']):.3g} m "
                                  f"in {steps} steps, more than half the skin ({drift:.3g} m): "
                                  "use fewer steps, a larger skin, or fixed=False")
        log(f"rollout of {steps} steps: buffers {self.capacity}, "
            f"{0 if nbrs is None else int(nbrs.idx.shape[1])} neighbour slots")

        return Rollout(nbrs, steps, caps, self.skin, remat, fixed, drift)

    def _regrow(self, final: State, overflow: bool, need: dict[str, int], check, log,
                where: str) -> bool:
        """The one regrowth rule of run and rollout, applied to a stretch of steps from the
        current state that ended in `final`: True when something was grown and the stretch must
        be run again. An outgrown buffer gets 1.5 x its need (first: rows it dropped may have
        set grains flying, which is no blow-up of the state); a particle outside the neighbour
        domain grows the domain, unless `check()` finds a blow-up (it raises: a runaway grain
        must not size the cell list); an overflowing neighbour list gets n more slots."""
        over = {b: n for b, n in need.items() if n > self.capacity[b]}
        for b, n in over.items():
            self.capacity[b] = _bucket(int(1.5 * n))
        if over:
            log(f"buffer overflow ({', '.join(over)}) in {where}: capacities now {self.capacity}, "
                "rerunning")
            return True
        if self.nbrs is not None and not self._inside(np.asarray(final.x)):
            check()
            ext = np.concatenate([np.asarray(self.state.x), np.asarray(final.x)])
            self._nbr_fn, self.nbrs = self._neighbours(ext[np.isfinite(ext).all(1)])
            log(f"particles left the neighbour-list domain in {where}: domain now "
                f"{np.round(self.domain, 4).tolist()}, rerunning")
            return True
        if self.nbrs is not None and overflow:
            cap = int(self.nbrs.idx.shape[1])
            self.nbrs = self.allocate_neighbours(self.state.x, cap + self.model.n)
            log(f"neighbour list overflowed in {where}: capacity {cap} -> "
                f"{int(self.nbrs.idx.shape[1])}, rerunning")
            return True
        return False

    def remove_wall(self, k: int) -> None:
        """Take wall k away (e.g. the gate of a column collapse); its contacts end at once."""
        if not 0 <= k < self.model.n_walls:
            raise ValueError(f"no wall {k}: the scene has {self.model.n_walls}")
        ws = self.state.walls
        self.state = self.state.replace(walls=replace(ws, on=ws.on.at[k].set(0.0),
                                                      force=ws.force.at[k].set(0.0)))

    def set_wall(self, k: int, velocity=None, servo_stress: float | None = None,
                 servo_gain: float | None = None) -> None:
        """Switch wall k between stages (no recompile): to a prescribed `velocity`, or to a servo
        holding `servo_stress` (optionally with a new gain). E.g. a triaxial test's shear stage:
        the top wall moves at a constant speed while the lateral walls keep their servo."""
        if not 0 <= k < self.model.n_walls:
            raise ValueError(f"no wall {k}: the scene has {self.model.n_walls}")
        if (velocity is None) == (servo_stress is None):
            raise ValueError("give either velocity= or servo_stress=")
        w, ws = self.model.walls, self.state.walls
        with jax.enable_x64(self.dtype == jnp.float64):
            if velocity is not None:
                w = replace(w, control=w.control.at[k].set(w.controllers.index("prescribed")))
                self.state = self.state.replace(walls=replace(ws, v=ws.v.at[k].set(
                    jnp.asarray(velocity, ws.v.dtype))))
            else:
                gain = w.gain[k] if servo_gain is None else servo_gain
                if not gain > 0:
                    raise ValueError("a servo wall needs servo_gain > 0")
                w = replace(w, control=w.control.at[k].set(w.controllers.index("servo")),
                            stress=w.stress.at[k].set(servo_stress), gain=w.gain.at[k].set(gain))
            self.model = replace(self.model, walls=w)

    def set_material(self, mu: float | None = None, damping: float | None = None,
                     wall_mu: float | Sequence[float] | None = None) -> None:
        """Change friction or local damping between stages (no recompile), e.g. a dense triaxial
        specimen packed frictionless and sheared at mu = 0.3; springs above the new cap are
        clipped at the next step. `wall_mu`: one value, or one per wall (a recompile if the
        shape changes)."""
        if wall_mu is not None:
            wall_mu = _wall_mu(wall_mu, self.model.n_walls)
        with jax.enable_x64(self.dtype == jnp.float64):
            kw = {k: jnp.asarray(v, self.dtype) for k, v in
                  (("mu", mu), ("damping", damping)) if v is not None}
            if wall_mu is not None:
                kw["walls"] = replace(self.model.walls, mu=jnp.asarray(wall_mu, self.dtype))
            self.model = replace(self.model, **kw)

    def contacts(self) -> dict[str, dict[str, np.ndarray]]:
        """The live contacts of the last evaluation as NumPy rows, from the rows the step
        returned (no geometry is recomputed): {"pp": i, j, point, normal (i -> j), fn, ft
        (tangential force on j), energy (per law part); "pb": p, w, point, normal (particle ->
        wall), fn, ft (on the particle), energy}."""
        out = {}
        for kind, r in self.rows.items():
            live = np.asarray(r.live)
            a, b = ("i", "j") if kind == "pp" else ("p", "w")
            out[kind] = {a: np.asarray(r.i)[live], b: np.asarray(r.j)[live],
                         "point": np.asarray(r.geo.point)[live],
                         "normal": np.asarray(r.geo.normal)[live], "fn": np.asarray(r.fn)[live],
                         "ft": np.asarray(r.ft)[live],
                         "energy": {k: np.asarray(v)[live] for k, v in r.energy.items()}}
        return out

    def wall_stress(self) -> np.ndarray:
        """(W,) compressive stress on each wall at the last evaluation (Pa)."""
        from .walls import stress

        with jax.enable_x64(self.dtype == jnp.float64):
            return np.asarray(stress(self.model.walls, self.state.walls))

    # ---- checkpoints --------------------------------------------------------------------------
    def save(self, path) -> None:
        """Write the full State and the buffer capacities (orbax, atomic); `restore` resumes."""
        checkpoint.save(self, path)

    def restore(self, path) -> None:
        """Load a State saved by `save` from a Simulation of the same scene."""
        checkpoint.restore(self, path)

    def _check_final(self, state: State, steps: int) -> None:
        """Raise a SimulationError when a rollout's final state holds NaN/inf or a runaway
        speed: a blow-up, for which the neighbour domain must not grow."""
        v = np.nan_to_num(np.asarray(state.v), nan=np.inf)
        speed = np.linalg.norm(v, axis=1)
        finite = np.isfinite(np.asarray(state.x)).all() and np.isfinite(speed).all()
        if finite and speed.max() <= self.max_speed:
            return
        who = int(np.argmax(speed))
        what = "NaN/inf in the state" if not finite else f"speed above {self.max_speed} m/s"
        raise SimulationError(
            f"{what} after a rollout of {steps} steps (particle {who}); likely causes: dt "
            f"{float(self.model.dt):g} s against the estimated critical {critical_dt(self.model):.3g} s, "
            f"a too stiff kn ({float(self.model.kn):g}), or overlapping initial positions")

    def _check(self, state: State, out: dict) -> None:
        ok = np.asarray(out["ok"])
        fast = np.asarray(out["max_speed"]) > self.max_speed
        if ok.all() and not fast.any():
            return
        first = int(np.argmax(~ok | fast))
        at = int(self.state.step) + first + 1
        v = np.asarray(state.v)
        bad = np.where(~np.isfinite(v).all(1) | (np.linalg.norm(np.nan_to_num(v, nan=np.inf), axis=1)
                                                  > self.max_speed))[0]
        who = int(bad[0]) if len(bad) else -1
        what = "NaN/inf in the state" if not ok.all() else f"speed above {self.max_speed} m/s"
        raise SimulationError(
            f"{what} at step {at} (particle {who}); likely causes: dt {float(self.model.dt):g} s "
            f"against the estimated critical {critical_dt(self.model):.3g} s, a too stiff kn "
            f"({float(self.model.kn):g}), or overlapping initial positions")



def _bucket(n: int) -> int:
    """The smallest of 8, 9, ..., 15 x 2^k at least n: buffer sizes within 12.5 % of the need
    (the nets' cost grows with the buffer), few distinct sizes (each one compiles once)."""
    k = max(0, int(n).bit_length() - 4)
    for m in range(8, 17):
        if m << k >= n:
            return m << k
    raise AssertionError


def _allocate(fn, x, extra: int):
    """jax-md allocation with at least `extra` pair slots beyond 1.5 x the current pairs (its
    sparse formats count extra capacity per particle); its int64 -> int32 scatter under x64
    warns upstream, harmlessly."""
    per = max(0, -(-int(extra) // x.shape[0]))
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="scatter inputs have incompatible types")
        return fn.allocate(x, extra_capacity=per)
