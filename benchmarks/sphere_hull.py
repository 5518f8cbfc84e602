#!/usr/bin/env python
"""The sphere nets with and without GJK deciding their unsure verdicts (`sphere`, `sphere-hull`):
accuracy on the held-out test poses (`jaxdem evaluate`'s measure) and the share GJK decides, and
the Cundall number on one thread, side by side, on a settled bed of 216 spheres; writes the
marked section of docs/BENCHMARKS.md.

    python benchmarks/sphere_hull.py --json out/sphere_hull.json --out docs/BENCHMARKS.md
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from common import add_results_args, heading, keep, load_results, report

MARK_BEGIN, MARK_END = "<!-- sphere-hull:start -->", "<!-- sphere-hull:end -->"
NETS = ("sphere", "sphere-hull")
TEST = Path("data/sphere400_pp_t1001")  # `python training/pretrained.py sphere-hull` makes it
SIDE, D_EQ, DT = 6, 0.01, 2e-5  # a 6 x 6 x 6 lattice of 1 cm spheres, settled for 0.3 s


def scene(positions: np.ndarray, quats: np.ndarray):
    from jaxdem.engine import Scene
    from jaxdem.shapes import sphere

    s = Scene()
    s.add_box((0, 0, 0), (SIDE * 1.1 * D_EQ, SIDE * 1.1 * D_EQ, 0.2))
    s.add_particles(sphere(400), d_eq=D_EQ, positions=positions, quats=quats)
    return s


def settled(path: Path) -> Path:
    """The bed at rest under the `sphere` nets (made once, kept at `path`)."""
    if path.exists():
        return path
    import jax

    from jaxdem.engine import Simulation
    from jaxdem.nets import pretrained
    from jaxdem.rotations import random_quaternions

    g = (0.55 + 1.1 * np.arange(SIDE)) * D_EQ
    xyz = np.stack(np.meshgrid(g, g, g + 0.1 * D_EQ, indexing="ij"), -1).reshape(-1, 3)
    with jax.enable_x64(True):
        sim = Simulation(scene(xyz, random_quaternions(np.random.default_rng(0), len(xyz))),
                         dt=DT, backend="neural", nets=pretrained("sphere"))
        sim.run(15000, chunk=2500)
        np.savez(path, x=np.asarray(sim.state.x), q=np.asarray(sim.state.q))
    return path


def time_nets(nets: str, bed: Path, steps: int = 500, repeats: int = 3) -> dict:
    """Cundall number of `nets` on the bed, one thread (run in its own process)."""
    import time

    from jaxdem.bench import limit_threads

    limit_threads(1)
    import jax

    from jaxdem.engine import Simulation
    from jaxdem.nets import pretrained

    b = np.load(bed)
    with jax.enable_x64(True):
        sim = Simulation(scene(b["x"], b["q"]), dt=DT, backend="neural", nets=pretrained(nets))
        sim.run(steps, chunk=steps)  # sizes the buffers and compiles
        times = []
        for _ in range(repeats):
            t = time.perf_counter()
            sim.run(steps, chunk=steps)
            times.append(time.perf_counter() - t)
    n = len(b["x"])
    return {"nets": nets, "n": n, "steps": steps, "seconds_all": times,
            "cundall": steps * n / float(np.median(times)), "capacity": dict(sim.capacity)}


def accuracy(nets: str) -> dict:
    import jax.numpy as jnp

    from jaxdem.data import load_dataset
    from jaxdem.nets import evaluate, pretrained
    from jaxdem.nets.model import HULL_SURE

    ds = load_dataset(TEST)
    net = pretrained(nets).nets["pp"]
    m = evaluate(net, ds)
    f = jnp.asarray(np.asarray(ds.inputs, np.float32))
    p = np.exp(np.asarray(net.log_probs(net.features(f, patch=False))[..., 1]))
    return {"accuracy": m["accuracy"], "mae_mean": m["mae_mean"], "samples": m["samples"],
            "gjk_share": float(np.mean(np.abs(p - 0.5) < HULL_SURE - 0.5))
            if net.detect == "hull" else 0.0}


def measure(nets: str, bed: Path) -> dict:
    res = subprocess.run([sys.executable, __file__, "--time", nets, "--bed", str(bed)],
                         capture_output=True, text=True, check=True)
    return {**accuracy(nets), **json.loads(res.stdout.strip().splitlines()[-1])}


def render(results: dict, command: str) -> str:
    lines = heading(MARK_BEGIN, "## Sphere contacts decided by GJK", command)
    lines += ["The shipped sphere nets (`sphere`) and the same nets with the poses their "
              "classifier is unsure of (max(p, 1 - p) < 0.999) decided by GJK on the two "
              "meshes (`sphere-hull`, the sphere's default). Accuracy on the 100,000 held-out pp "
              "poses of seed 1001 (the paper's Fig. 14 measure); speed on a bed of 216 spheres "
              "settled for 0.3 s, one thread, the two side by side (median of 3 × 500 steps).",
              "", "| nets | pp accuracy % | mean MAE | poses GJK decides | Cundall (1 thread) |",
              "|---|---:|---:|---:|---:|"]
    for r in results.values():
        lines.append(f"| {r['nets']} | {r['accuracy']:.3f} | {r['mae_mean']:.2e} | "
                     f"{100 * r['gjk_share']:.2f} % | {r['cundall']:.3g} |")
    return "\n".join(lines + ["", MARK_END]) + "\n"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--time", help=argparse.SUPPRESS)  # the timing subprocess
    ap.add_argument("--bed", type=Path, default=Path("out/sphere_bed.npz"))
    if "--time" in sys.argv:
        a, _ = ap.parse_known_args()
        print(json.dumps(time_nets(a.time, a.bed)))
        return 0
    add_results_args(ap)
    args = ap.parse_args()
    if not TEST.exists():
        raise SystemExit(f"{TEST} is missing: `python training/pretrained.py sphere-hull` makes it")
    args.bed.parent.mkdir(parents=True, exist_ok=True)
    bed = settled(args.bed)
    results = load_results(args.json)
    for nets in NETS:
        keep(results, nets, lambda: measure(nets, bed), args.json, lambda r: r)
    report(args.out, results, render, MARK_BEGIN, MARK_END)
    return 0


if __name__ == "__main__":
    sys.exit(main())
