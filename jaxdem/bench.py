"""`jaxdem bench cundall`: the Cundall number (steps x particles / wall second) of one backend
on a dense packed state of sand grains in a box (paper parameters: d_eq 0.01 m, kn 1e14,
kt 1e5, mu 0.3, c 0.7, dt 1e-5 s). The state is made once and cached (`scenes/packed.py`).
`seconds` counts the timed steps only; compilation is reported separately. The scenes come from
`jaxdem.scenes`: "packed" (cundall, ensemble; with "collapse" and the triaxial specimen in
shear the states of `state_scene`) and "collision" (energy)."""

from __future__ import annotations

import os
import time


def limit_threads(threads: int | None) -> None:
    """Pin this process (and the XLA threads it will start) to `threads` cores; call before
    JAX's first computation, when XLA reads XLA_FLAGS and starts its threads (importing JAX
    does neither). One thread also turns off XLA's multi-threaded Eigen kernels."""
    if not threads:
        return
    cores = sorted(os.sched_getaffinity(0))
    if threads > len(cores):
        raise ValueError(f"--threads {threads}: only {len(cores)} cores are available")
    os.sched_setaffinity(0, set(cores[:threads]))
    if threads == 1:
        os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") +
                                   " --xla_cpu_multi_thread_eigen=false").strip()


def peak_rss() -> int:
    """The largest resident memory this process has held so far (bytes)."""
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


def host_devices(devices: int | None) -> None:
    """Give the CPU platform `devices` devices (unless XLA_FLAGS sets a count already); call
    before JAX's first computation. Other platforms keep their own devices."""
    flags = os.environ.get("XLA_FLAGS", "")
    if devices and "xla_force_host_platform_device_count" not in flags:
        os.environ["XLA_FLAGS"] = f"{flags} --xla_force_host_platform_device_count={devices}".strip()


def cundall(backend: str, n: int = 2400, vertices: int = 400, steps: int = 100,
            threads: int | None = None, nets: str | None = None, d_eq: float = 0.01,
            side: float = 0.1, dt: float = 1e-5, repeats: int = 1, tolerance: float = 0.0,
            state: str = "packed", dtype: str = "float64") -> dict:
    """Build, compile, then time `steps` steps in one chunk `repeats` times (the median counts:
    a few timed steps on shared cores are noisy); returns the figures. `state`: the packing at
    rest, its collapse or the triaxial specimen in shear (`state_scene`)."""
    import jax
    import numpy as np

    t0 = time.perf_counter()
    sim = state_scene(state, backend, tolerance, n=n, vertices=vertices, threads=threads, dt=dt,
                      d_eq=d_eq, side=side, nets=nets, dtype=dtype)
    n = sim.model.n
    build = time.perf_counter() - t0
    compile_s = sim.compile(steps)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = sim.run(steps, chunk=steps)
        jax.block_until_ready(sim.state.x)
        times.append(time.perf_counter() - t0)
    seconds = float(np.median(times))
    return {"backend": backend, "nets": (nets or "sand") if backend == "neural" else None,
            "state": state, "n": n, "vertices": vertices, "steps": steps, "dtype": dtype,
            "threads": threads or len(os.sched_getaffinity(0)), "seconds": seconds,
            "repeats": repeats, "seconds_all": times,
            "cundall": steps * n / seconds, "compile_seconds": compile_s,
            "build_seconds": build, "dt": float(sim.model.dt), "d_eq": d_eq, "side": side,
            "contacts_per_particle": float(np.mean(out["contacts_pp"])) * 2 / n,
            "wall_contacts": float(np.mean(out["contacts_pb"])),
            "capacity": sim.capacity, "neighbour_slots": int(sim.nbrs.idx.shape[1]),
            "tolerance": tolerance, "peak_rss_bytes": peak_rss(),
            "refresh_fraction": float(np.sum(out["refreshed"]) / max(1, np.sum(out["candidates"]))),
            "flagged_fraction": float(np.sum(out["flagged"]) / max(1, np.sum(out["candidates"])))}


def ensemble(members: int = 16, n: int = 60, steps: int = 200, nets: str | None = "sand-fast",
             side: float = 0.04, threads: int | None = None, repeats: int = 3,
             fixed: bool = False, devices: int | None = None) -> dict:
    """`jaxdem bench ensemble`: a friction ensemble (mu and wall mu from 0.1 to 0.6) of the
    cached packing of n sand grains, vmapped in one program (split over `devices`) against
    the members run one by one; speedup = sequential / ensemble seconds (medians, compile
    excluded). fixed: the initial neighbour pairs throughout (no rebuild checks; valid in a
    settled packing)."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from .ensemble import ensemble as run_ensemble
    from .ensemble import ensemble_speedup
    from .scenes import scene

    threads = threads or len(os.sched_getaffinity(0))
    with jax.enable_x64(True):
        sim = scene("packed", backend="neural", n=n, vertices=400, threads=threads, nets=nets,
                    side=side, fallback=None)
        run = sim.rollout(steps, remat=False, fixed=fixed, log=lambda *_: None)
        mus = jnp.linspace(0.1, 0.6, members)
        m = ensemble_speedup(run, sim.model, sim.state, repeats=repeats, devices=devices,
                             mu=mus, wall_mu=mus)
        final = jax.jit(lambda: run_ensemble(run, sim.model, sim.state, devices=devices, mu=mus,
                                             wall_mu=mus))()
        overflow = bool(np.any(np.asarray(final.stats["overflow"])))
    return {**m, "n": n, "steps": steps, "nets": nets, "threads": threads, "overflow": overflow,
            "fixed_neighbours": fixed, "devices": devices or 1,
            "grain_steps_per_second_ensemble": members * n * steps / m["ensemble_seconds"],
            "grain_steps_per_second_sequential": members * n * steps / m["sequential_seconds"]}


def energy(contact: str, side: int = 3, steps: int = 6000, speed: float = 0.2, seed: int = 0,
           nets: str | None = None, dt: float = 1e-5, tolerance: float = 0.0,
           dtype: str = "float64") -> dict:
    """`jaxdem bench energy`: total energy (kinetic + the volume law's elastic 1/2 k_n V^2) of
    the "collision" scene (`jaxdem.scenes.collision`) over `steps` in `dtype`; energy_drift =
    |E_end - E_0| / E_0 (the grains apart again at the end), max_deviation the largest
    |E - E_0| / E_0 on the way, the speed and the final positions."""
    import jax
    import numpy as np

    from .scenes import scene

    with jax.enable_x64(dtype == "float64"):
        sim = scene("collision", contact=contact, side=side, speed=speed, seed=seed, nets=nets,
                    dt=dt, tolerance=tolerance, dtype=float_type(dtype))
        sim.compile(1000)
        t0 = time.perf_counter()
        out = sim.run(steps, chunk=1000, log=lambda *_: None)
        jax.block_until_ready(sim.state.x)
        seconds = time.perf_counter() - t0
    e = np.asarray(out["kinetic"]) + np.asarray(out["elastic"])
    e0 = float(e[0])  # the grains start apart: all kinetic
    contacts = np.asarray(out["contacts_pp"])
    return {"contact": contact, "n": side ** 3, "steps": steps, "dt": dt, "speed": speed,
            "energy_drift": float(abs(e[-1] - e0) / e0),
            "max_deviation": float(np.max(np.abs(e - e0)) / e0),
            "contacts_final": int(contacts[-1]), "max_contacts": int(contacts.max()),
            "contact_steps": int(contacts.sum()), "seconds": seconds,
            "ms_per_step": 1e3 * seconds / steps, "dtype": dtype,
            "final_x": np.asarray(sim.state.x, np.float64).tolist()}


def force_errors(rows, ref) -> dict:
    """Normal contact forces F = fn n of pair rows against reference rows, matched by neighbour
    slot: force_error = sum |dF| / sum |F_ref| over contacts of either, force_error_p95 the 95th
    percentile of |dF| / |F_ref| over the reference's contacts, normal_error_deg the
    force-weighted mean angle between normals where both have a contact, and the contacts
    one has and the other not."""
    import numpy as np

    slots = 1 + max(int(np.max(np.asarray(r.geo.src), initial=0)) for r in (rows, ref))

    def force(r):
        live, src = np.asarray(r.geo.live), np.asarray(r.geo.src)[np.asarray(r.geo.live)]
        at = np.zeros(slots, bool)
        at[src] = True
        f, n = np.zeros((slots, 3)), np.zeros((slots, 3))
        n[src] = np.asarray(r.geo.normal)[live]
        f[src] = np.asarray(r.fn)[live][:, None] * n[src]
        return at, f, n

    la, fa, normal_a = force(rows)
    lb, fb, normal_b = force(ref)
    mag = np.linalg.norm(fb, axis=1)
    d = np.linalg.norm(fa - fb, axis=1)
    both = la & lb
    na, nb = normal_a[both], normal_b[both]
    angle = np.degrees(np.arctan2(np.linalg.norm(np.cross(na, nb), axis=1), np.sum(na * nb, 1)))
    return {"force_error": float(d[la | lb].sum() / max(mag.sum(), 1e-300)),
            "force_error_p95": float(np.percentile(d[lb] / mag[lb], 95)) if lb.any() else 0.0,
            "normal_error_deg": float(np.sum(angle * mag[both]) / max(mag[both].sum(), 1e-300)),
            "contacts": int(lb.sum()), "missed": int((lb & ~la).sum()), "extra": int((la & ~lb).sum())}


STATES = {"packed": "packed", "settled": "settled", "collapse": "collapse",
          "triaxial": "triaxial_shear"}


def state_scene(state: str, backend: str, tolerance: float = 0.0, n: int = 2400,
                vertices: int = 400, threads: int | None = None, dt: float = 1e-5,
                d_eq: float = 0.01, side: float = 0.1, nets: str | None = None,
                dtype: str = "float64", grain: str = "sand"):
    """A Simulation of `backend` at one of the benchmarks' dense states: "packed" (the cached
    packing, at rest under the nets), "settled" (that packing at rest under exact geometry,
    `jaxdem.scenes.settled`), "collapse" (the packing flowing out of its opened box,
    `jaxdem.scenes.flow`) or "triaxial" (the paper-size dense specimen in shear,
    `scenarios.triaxial.sheared`; n, vertices, d_eq and side are its own). `grain`: a grain
    other than sand, packed (state "packed" only; `jaxdem.scenes.packed.grain_shape`)."""
    from .scenes import scene

    if state not in STATES:
        raise ValueError(f"unknown state {state!r}: use {', '.join(STATES)}")
    if grain != "sand" and state != "packed":
        raise ValueError(f"the {state} state is of sand grains; {grain} grains are packed: "
                         f"use --state packed")
    threads = threads or len(os.sched_getaffinity(0))
    if state == "triaxial":
        import scenarios  # noqa: F401  (registers the specimen in shear)

        return scene(STATES[state], backend=backend, tolerance=tolerance, threads=threads,
                     nets=nets)
    if dtype != "float64" and state != "packed":
        raise ValueError(f"dtype {dtype} is measured on the packed state: use --state packed")
    extra = {} if dtype == "float64" else {"dtype": float_type(dtype)}
    if grain != "sand":
        extra["grain"] = grain
    return scene(STATES[state], backend=backend, n=n, vertices=vertices, threads=threads, dt=dt,
                 nets=nets, d_eq=d_eq, side=side, tolerance=tolerance, **extra)


def float_type(name: str):
    """The jax float type of a name the benchmarks take ("float32", "float64")."""
    import jax.numpy as jnp

    if name not in ("float32", "float64"):
        raise ValueError(f"dtype {name!r}: use float32 or float64")
    return jnp.dtype(name)


def fidelity(nets: str = "sand", state: str = "settled", threads: int | None = None,
             n: int = 2400, d_eq: float = 0.01, side: float = 0.1,
             backend: str = "neural") -> dict:
    """`jaxdem bench fidelity`: the nets (as the scenarios run them: exact geometry only for
    contacts beyond their training range), or another pure-JAX backend ("quadrature"), against
    exact geometry on every candidate pair and wall row of one dense state (`state_scene`; n,
    d_eq, side: its packing's), by `jaxdem.nets.fidelity.compare`. Nets of another grain than
    sand are audited on a packing of their own grain."""
    import jax

    threads = threads or len(os.sched_getaffinity(0))
    with jax.enable_x64(True):
        kw = dict(threads=threads, n=n, d_eq=d_eq, side=side, grain=nets_grain(nets, backend))
        ref = state_scene(state, "exact", **kw)
        sim = state_scene(state, backend, nets=nets if backend == "neural" else None, **kw)
        out = against_exact(sim, ref)
    return {"state": state, "nets": nets if backend == "neural" else backend, "backend": backend,
            **out}


def nets_grain(nets: str, backend: str = "neural") -> str:
    """The grain a fidelity audit packs for `nets` (for another backend, the grain of those
    nets): "sand" for sand's mesh (the cached sand packings), else the name of the shipped nets
    of that mesh's name (`jaxdem.scenes.packed.grain_shape`)."""
    from .nets import load_nets
    from .scenes.packed import grain_shape
    from .shapes import sand

    shape = load_nets(nets).shape
    if shape.same_mesh(sand(400)):
        return "sand"
    if not grain_shape(shape.name).same_mesh(shape):
        raise ValueError(f"no packing of the grain of {nets}: packed states are of sand or of a "
                         f"grain with shipped nets of its name; pass nets of one of those")
    return shape.name


def against_exact(sim, ref) -> dict:
    """`jaxdem.nets.fidelity.compare` of two Simulations of one scene at one state: `sim`'s
    contact rows against those of `ref` (exact geometry) on every candidate pair and wall row
    of the state; with the grain count and time."""
    import numpy as np

    from .nets.fidelity import compare, pair_candidates, wall_candidates

    m, s = ref.model, ref.state
    x, rb = np.asarray(s.x), np.asarray(m.r_bound)
    cand = {"pp": pair_candidates(x, rb, np.asarray(ref.nbrs.idx), m.n)}
    if "pb" in ref.rows:
        cand["pb"] = wall_candidates(x, rb, np.asarray(s.walls.x), np.asarray(m.walls.normal),
                                     np.asarray(s.walls.on))
    return {"n": m.n, "t": float(s.t), **compare(sim.rows, ref.rows, np.asarray(m.d_eq), cand, x)}


def tolerance(tols=(0.0, 0.01, 0.02, 0.05, 0.1, 0.2), state: str = "packed",
              backend: str = "exact", n: int = 2400, vertices: int = 400, steps: int = 50,
              threads: int | None = None, d_eq: float = 0.01, side: float = 0.1,
              dt: float = 1e-5, energy_steps: int = 3000) -> list[dict]:
    """`jaxdem bench tolerance`: incremental exact geometry (backend "exact", or "hybrid": the
    nets' classifier detects) on a dense state (`state_scene`), one row per tolerance: the
    Cundall number of `steps` steps after its first evaluation, the fraction of candidate
    pairs evaluated per step (and, hybrid, let through by the classifier), the contact forces
    of its last step against a fresh exact evaluation of the same state (`force_errors`), and
    the energy drift of the undamped collision of 8 grains over `energy_steps` (0: not run)."""
    import jax
    import numpy as np

    from .engine.step import evaluate

    threads = threads or len(os.sched_getaffinity(0))
    out = []
    with jax.enable_x64(True):
        kw = dict(n=n, vertices=vertices, threads=threads, dt=dt, d_eq=d_eq, side=side)
        ref = state_scene(state, "exact", **kw)
        ev = jax.jit(evaluate, static_argnums=3)
        for tol in tols:
            sim = state_scene(state, backend, tolerance=tol, **kw)
            compile_s = sim.compile(steps)
            t0 = time.perf_counter()
            run = sim.run(steps, chunk=steps, log=lambda *_: None)
            jax.block_until_ready(sim.state.x)
            seconds = time.perf_counter() - t0
            state_now = sim.state.replace(memory=ref.state.memory, stats=ref.state.stats)
            slots = int(sim.nbrs.idx.shape[1])
            caps = tuple(sorted({**ref.capacity, "candidates": slots}.items()))
            _, fresh = ev(ref.model, state_now, sim.nbrs, caps)
            cand = max(1, np.sum(run["candidates"]))
            row = {"state": state, "backend": backend, "tol": float(tol), "n": sim.model.n,
                   "steps": steps, "threads": threads, "seconds": seconds,
                   "cundall": steps * sim.model.n / seconds, "compile_seconds": compile_s,
                   "refresh_fraction": float(np.sum(run["refreshed"]) / cand),
                   "flagged_fraction": float(np.sum(run["flagged"]) / cand),
                   "candidates_per_step": float(np.mean(run["candidates"])),
                   "max_speed": float(np.max(run["max_speed"])),
                   **force_errors(sim.rows["pp"], fresh["pp"])}
            if energy_steps:
                row["energy_drift"] = energy(backend, side=2, steps=energy_steps,
                                             tolerance=tol)["energy_drift"]
            out.append(row)
    return out


def shard(devices: int = 4, n: int = 2400, steps: int = 20, nets: str | None = None,
          backend: str = "neural", d_eq: float = 0.01, side: float = 0.1, repeats: int = 3,
          weak: bool = True) -> list[dict]:
    """`jaxdem bench shard`: one scene's pair work split over 1, 2, 4, ... up to `devices`
    devices (`engine.partition`). Strong scaling: the cached packing of n grains on each device
    count; weak: n x d / devices grains (the box's side scaled to keep the packing's height)
    on d devices. Per row: median seconds per step of `repeats` timings of `steps` steps from
    the packing, the Cundall number, and max_abs_diff, the largest position difference (m)
    after those steps against the same run on one device."""
    import jax
    import numpy as np

    from .scenes import scene

    counts = [d for d in (1, 2, 4, 8, 16, 32, 64) if d < devices] + [devices]
    cases = [("strong", d, n, side) for d in counts]
    if weak:
        cases += [("weak", d, n * d // devices, side * (d / devices) ** 0.5) for d in counts]
    threads = len(os.sched_getaffinity(0))

    def timed(d: int, size: int, box: float):
        sim = scene("packed", backend=backend, n=size, vertices=400, threads=threads, nets=nets,
                    d_eq=d_eq, side=box, devices=None if d == 1 else d)
        start, compile_s, times = sim.state, sim.compile(steps), []
        for _ in range(repeats):
            sim.state = start
            t0 = time.perf_counter()
            sim.run(steps, chunk=steps, log=lambda *_: None)
            jax.block_until_ready(sim.state.x)
            times.append(time.perf_counter() - t0)
        return sim.model.n, float(np.median(times)) / steps, compile_s, np.asarray(sim.state.x)

    rows, one = [], {}
    with jax.enable_x64(True):
        for scaling, d, size, box in cases:
            grains, seconds, compile_s, x = timed(d, size, box)
            if d == 1:
                one[size, box] = x
            elif (size, box) not in one:
                one[size, box] = timed(1, size, box)[3]
            rows.append({"scaling": scaling, "devices": d, "n": grains, "steps": steps,
                         "backend": backend, "seconds": seconds, "cundall": grains / seconds,
                         "compile_seconds": compile_s,
                         "max_abs_diff": float(np.max(np.abs(x - one[size, box])))})
    return rows
