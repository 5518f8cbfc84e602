#!/usr/bin/env python
"""Where a run breaks: sweeps of the time step, the stiffness, the impact speed, the precision
of the state and grazing / deep contacts, each on a small undamped, frictionless collision
(two bodies, so energy must be conserved and the overlap is the pair's). For every case: whether
it stays bounded (no NaN or runaway, |energy drift| < 5 %, penetration depth < 20 % of d_eq),
the energy drift, the maximum overlap, and the step where it failed. Writes docs/STABILITY.md.

    python benchmarks/stability.py --out docs/STABILITY.md [--quick]
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import math
import time
from pathlib import Path

import jax
import numpy as np

from common import machine

from jaxdem.engine import Scene, Simulation, SimulationError, critical_dt, lens_depth
from jaxdem.shapes import sand

D = 0.01
DRIFT_OK, DEPTH_OK = 0.05, 0.2


def collide(body: str, speed: float, kn: float = 1e14, dt: float | None = None,
            dt_factor: float | None = None, offset: float = 0.0, dtype=jax.numpy.float64,
            fallback: str | None = "exact", backend: str = "auto", travel: float = 3.0) -> dict:
    """Two bodies (spheres or sand grains, d_eq 1 cm) approach at relative speed 2 x `speed`
    with lateral `offset` (in d_eq); run until they have passed `travel` x their gap."""
    sc = Scene(gravity=(0, 0, 0), kn=kn, kt=0.0, damping=0.0)
    reach = 1.0 if body == "sphere" else 2 * sand(400).r_bound
    x = [[0, 0, 0], [(reach + 0.02) * D, offset * D, 0]]
    v = [[speed, 0, 0], [-speed, 0, 0]]
    if body == "sphere":
        sc.add_spheres(D, x, velocities=v)
    else:
        sc.add_particles(sand(400), D, x, velocities=v)
    with jax.enable_x64(dtype == jax.numpy.float64):
        probe = Simulation(sc, dt=1e-5, backend=backend, fallback=fallback, dtype=dtype)
    crit = critical_dt(probe.model, speed=speed)
    step = dt if dt is not None else dt_factor * crit
    contact_time = 0.3 * D / speed  # generous: the pairs here separate well before this
    steps = int(min(100_000, max(2000, (0.04 * D / (2 * speed) + contact_time) / step)))
    row = {"body": body, "speed": speed, "kn": kn, "dt": step, "dt_over_critical": step / crit,
           "offset": offset, "dtype": jax.numpy.dtype(dtype).name, "fallback": fallback,
           "steps": steps}
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the critical-dt warning is the point of the sweep
        with jax.enable_x64(dtype == jax.numpy.float64):
            sim = Simulation(sc, dt=step, backend=backend, fallback=fallback, dtype=dtype)
    t0 = time.perf_counter()
    try:
        out = sim.run(steps, chunk=min(steps, 20_000), log=lambda m: None)
    except SimulationError as exc:
        row.update(bounded=False, failure=str(exc).split(";")[0], seconds=time.perf_counter() - t0)
        print(json.dumps(row), flush=True)
        return row
    e = out["kinetic"] + out["elastic"]
    drift = float(np.max(np.abs(e / e[0] - 1)))
    vol = float(np.asarray(sim.model.mass[0])) / 2650.0
    vmax = math.sqrt(2 * float(np.max(out["elastic"])) / kn)  # one contact: E = kn V^2 / 2
    gap = np.linalg.norm(np.asarray(sim.state.x[1] - sim.state.x[0]))
    depth = lens_depth(vmax, D)  # an equivalent depth for grains
    row.update(bounded=bool(drift < DRIFT_OK and depth < DEPTH_OK and np.isfinite(e).all()),
               energy_drift=drift, max_overlap_volume_fraction=vmax / vol, depth_over_d=depth,
               out_of_range=int(out["out_of_range"].sum()), separated=bool(gap > reach * D),
               seconds=time.perf_counter() - t0)
    print(json.dumps(row), flush=True)
    return row


def sweeps(quick: bool) -> dict[str, list[dict]]:
    f64, f32 = jax.numpy.float64, jax.numpy.float32
    dt_factors = [0.1, 0.5, 1.0, 1.5] if quick else [0.1, 0.25, 0.5, 0.75, 1.0, 1.25, 1.5]
    kns = [1e12, 1e14, 1e16] if quick else [1e12, 1e13, 1e14, 1e15, 1e16]
    speeds = [0.1, 1.0, 10.0] if quick else [0.1, 0.3, 1.0, 3.0, 10.0]
    out: dict[str, list[dict]] = {}
    out["dt"] = [collide(b, 1.0, dt_factor=f) for b in ("sphere", "grain") for f in dt_factors]
    out["kn"] = [collide("sphere", 1.0, kn=k, dt=1e-5) for k in kns]
    out["speed"] = [collide(b, s, dt=1e-6 if b == "sphere" else 2e-6, fallback=fb)
                    for b, fb in (("sphere", None), ("grain", "exact"), ("grain", None)) for s in speeds]
    out["precision"] = [collide(b, s, dt=1e-6, dtype=p) for b in ("sphere", "grain")
                        for s in (0.1, 1.0) for p in (f64, f32)]
    out["deep"] = [collide("grain", s, kn=1e12, dt=2e-6, fallback=fb)
                   for fb in ("exact", None) for s in (1.0, 3.0)]
    offsets = [0.0, 0.6, 1.1] if quick else [0.0, 0.4, 0.8, 1.0, 1.1, 1.2]
    out["grazing"] = [collide("grain", 0.3, dt=2e-6, offset=o) for o in offsets]
    return out


COLUMNS = {"dt": ("body", "dt_over_critical", "dt"), "kn": ("kn", "dt_over_critical"),
           "speed": ("body", "speed", "fallback", "dt_over_critical"),
           "precision": ("body", "speed", "dtype"), "grazing": ("offset",),
           "deep": ("speed", "fallback")}
TITLES = {
    "dt": "Time step: 0.1 to 1.5 x the estimated critical step (1 m/s each, kn 1e14)",
    "kn": "Stiffness kn at the paper's dt = 1e-5 s (spheres, 1 m/s)",
    "speed": "Impact speed (each body at `speed`, kn 1e14; grains with and without the exact fallback)",
    "precision": "float64 against float32 state (dt 1e-6 s, kn 1e14)",
    "deep": "Deep contacts beyond the nets' training range (inner spheres overlapping): soft kn "
            "1e12 grains, dt 2e-6 s, with the exact fallback and without (the depth bound is "
            "exceeded by design here; the energy column is the point)",
    "grazing": "Grazing to head-on: lateral offset of two grains in d_eq (0.3 m/s, dt 2e-6 s); "
               "the bounding spheres touch at 2 r_bound = 1.26 d_eq",
}


def fmt(v) -> str:
    if isinstance(v, float):
        return f"{v:.3g}"
    return str(v)


def table(rows: list[dict], keys: tuple) -> str:
    cols = list(keys) + ["bounded", "energy_drift", "depth_over_d", "out_of_range", "failure"]
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for r in rows:
        lines.append("| " + " | ".join(fmt(r.get(c, "")) for c in cols) + " |")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default="docs/STABILITY.md")
    ap.add_argument("--json", default="out/stability.json")
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    t0 = time.perf_counter()
    res = sweeps(args.quick)
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(res, indent=1))
    parts = [f"# Stability at the extremes\n\nMeasured by `python benchmarks/stability.py --out "
             f"{args.out}{' --quick' if args.quick else ''}` on {dt.date.today()} ({machine()}; {time.perf_counter() - t0:.0f} s). "
             f"Bounded = no NaN or runaway, |energy drift| < {DRIFT_OK:g}, equivalent penetration "
             f"depth < {DEPTH_OK:g} d_eq. Undamped, frictionless two-body collisions, d_eq 1 cm, "
             "2650 kg/m3.\n"]
    for k, rows in res.items():
        parts.append(f"## {TITLES[k]}\n\n{table(rows, COLUMNS[k])}\n")
    Path(args.out).write_text("\n".join(parts) + "\n<!-- findings -->\n")


if __name__ == "__main__":
    main()
