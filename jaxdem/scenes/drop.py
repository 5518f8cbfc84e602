"""A few sand grains dropped on a plane: the smallest end-to-end run of the engine, used by
`jaxdem run drop` to compare the neural and exact backends on the same scene."""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np

from ..rotations import random_quaternions
from ..shapes import sand
from .registry import register_scene


def drop_scene(backend: str = "neural", n: int = 4, dt: float = 1e-5, d_eq: float = 0.01,
               seed: int = 0):
    """The Simulation (float64) of n randomly oriented sand grains of d_eq (paper parameters)
    at rest on a grid of pitch 1.4 d_eq, their centres 0.8 to 1.3 d_eq above a plane."""
    import jax

    from ..engine import Scene, Simulation

    rng = np.random.default_rng(seed)
    side = int(np.ceil(np.sqrt(n)))
    grid = np.array([(i % side, i // side) for i in range(n)], float) * 1.4 * d_eq
    x = np.c_[grid, np.full(n, 0.8 * d_eq) + rng.random(n) * 0.5 * d_eq]
    with jax.enable_x64(True):
        scene = Scene()
        scene.add_particles(sand(400), d_eq, x, random_quaternions(rng, n))
        scene.add_wall((0, 0, 0), (0, 0, 1))
        return Simulation(scene, dt=dt, backend=backend)


register_scene("drop", drop_scene)


def drop(backend: str, out: str | Path, n: int = 4, steps: int = 20_000, dt: float = 1e-5,
         d_eq: float = 0.01, seed: int = 0, chunk: int = 2000) -> dict:
    """Drop n sand grains (`drop_scene`) from rest on a plane; write out/metrics.json
    (atomically) and return it. build_seconds: making the scene and its Simulation."""
    import jax

    with jax.enable_x64(True):
        t0 = time.perf_counter()
        sim = drop_scene(backend, n=n, dt=dt, d_eq=d_eq, seed=seed)
        build = time.perf_counter() - t0
        t0 = time.perf_counter()
        series = sim.run(steps, chunk=chunk)
        seconds = time.perf_counter() - t0
        s = sim.state
        weight = float(np.sum(np.asarray(sim.model.mass))) * 9.81
        metrics = {
            "backend": backend, "n": n, "steps": steps, "dt": dt, "d_eq": d_eq, "seed": seed,
            "build_seconds": build, "seconds": seconds,
            "steps_per_second": steps / seconds, "cundall": steps * n / seconds,
            "final_kinetic_energy": float(series["kinetic"][-1]),
            "max_speed": float(series["max_speed"][-1]),
            "contacts_pb": int(series["contacts_pb"][-1]), "contacts_pp": int(series["contacts_pp"][-1]),
            "wall_force_over_weight": -float(s.walls.force[0, 2]) / weight,
            "z": np.asarray(s.x[:, 2]).tolist(),
        }
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    tmp = out / ".metrics.json.tmp"
    tmp.write_text(json.dumps(metrics, indent=1))
    os.replace(tmp, out / "metrics.json")
    return metrics
