#!/usr/bin/env python
"""The cached 2400-grain packing settled again from the same start by each contact model:
exact geometry (incremental, tolerance 0.05) and the shipped nets, each with the scenarios'
material (kt 3e9), in resumable legs (`jaxdem.scenes.settled`); then porosity, contacts and
force distribution of each at rest, every state's contacts from its own contact model. Prints
one JSON row per model and, with --out, writes the marked section of docs/REPRODUCTION.md.

    python benchmarks/settled_packings.py --json out/settled_packings.json \
        [--models exact sand sand-fast sand-potential] [--hours H] [--out docs/REPRODUCTION.md]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from common import add_results_args, heading, load_results, save_json, write_results

MARK_BEGIN, MARK_END = "<!-- settled_packings:start -->", "<!-- settled_packings:end -->"
D_EQ, SIDE, N = 0.01, 0.1, 2400
PAPER = (("NetDEM", "0.452", "0.354", "0.638"), ("GeoDEM", "0.445", "0.347", "0.645"))  # Sec. 4.1


def metrics(folder: Path, nets: str | None, threads: int) -> dict:
    """Porosity (wall to wall, floor to the mean free surface, and the interior one d_eq from
    the walls and two below the surface), contacts per grain, weak / strong contacts and speeds
    of the state in `folder`, its contacts from the model that settled it."""
    import jax
    import numpy as np

    from jaxdem import analysis
    from jaxdem.scenes.settled import restored
    from jaxdem.shapes import sand

    with jax.enable_x64(True):
        sim = restored(folder, "exact" if nets is None else "neural", threads=threads, nets=nets)
        s, m = sim.state, sim.model
        x, q = np.asarray(s.x), np.asarray(s.q)
        sp, d = np.asarray(m.species), np.asarray(m.d_eq)
        shapes = [sand(400)]
        top = analysis.tops(shapes, sp, d, x, q)
        surface = analysis.surface_height(x, top, (0, 0), (SIDE, SIDE), D_EQ)
        pp = sim.contacts()["pp"]
        dist = analysis.force_distribution(pp["fn"])
        speed = np.linalg.norm(np.asarray(s.v), axis=1)
        inner = (D_EQ, D_EQ, D_EQ), (SIDE - D_EQ, SIDE - D_EQ, surface - 2 * D_EQ)
        return {"porosity": analysis.porosity(shapes, sp, d, x, q, (0, 0, 0), (SIDE, SIDE, surface)),
                "porosity_interior": analysis.porosity(shapes, sp, d, x, q, *inner),
                "surface": surface, "contacts_per_grain": 2 * len(pp["fn"]) / N,
                "weak_fraction": dist["weak_fraction"], "strong_fraction": dist["strong_fraction"],
                "fn_mean": dist["mean"], "speed_mean": float(speed.mean()),
                "speed_max": float(speed.max()), "t": float(s.t)}


def main() -> int:
    from jaxdem.scenes.settled import default_folder, settle

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--models", nargs="+", default=["exact", "sand", "sand-fast", "sand-potential"])
    ap.add_argument("--hours", type=float, default=None, help="per model, then resumable")
    add_results_args(ap)
    args = ap.parse_args()
    results = load_results(args.json)
    for model in args.models:
        nets = None if model == "exact" else model
        folder = default_folder(N, D_EQ, SIDE, 1e-5, nets)
        prog = settle(folder, n=N, d_eq=D_EQ, side=SIDE, hours=args.hours, workers=args.threads,
                      nets=nets)
        if not prog["done"]:
            print(f"{model}: not at rest yet (t = {prog['legs'][-1]['t']:.3f} s); rerun to resume")
            continue
        legs = prog["legs"]
        results[model] = {"model": model, **metrics(folder, nets, args.threads),
                          "settle_seconds": sum(r["seconds"] for r in legs),
                          "settle_steps": legs[-1]["step"], "at_rest": prog.get("at_rest", True)}
        print(json.dumps(results[model]), flush=True)
        save_json(args.json, results)
    write_results(args.out, results, render, MARK_BEGIN, MARK_END)
    return 0


def render(results: dict, command: str) -> str:
    lines = heading(MARK_BEGIN, "### The packing at rest under each contact model, from one start",
                    command) + [
             "Start: the cached packing of 2400 sand grains (0.1 m box, d_eq 0.01 m), settled "
             "again by each model with μ = 0.3, k_t = 3e9, damping 0.7, until the mean grain "
             "speed is below 2e-4 m/s (or, marked *, until t = 0.41 s, the time exact geometry took: still creeping); contacts from the "
             "model that settled it.", "",
             "| model | porosity (interior) | contacts per grain | weak / strong | mean / max "
             "speed (m/s) | time to rest (s) | steps, wall seconds |", "|---|---|---|---|---|---|---|"]
    for name, phi, weak, strong in PAPER:
        lines.append(f"| paper, {name} (deposition, 0.1 m box) | {phi} (–) | – | {weak} / {strong} "
                     "| – | – | – |")
    for r in results.values():
        lines.append(f"| {r['model']} | {r['porosity']:.4f} ({r['porosity_interior']:.4f}) | "
                     f"{r['contacts_per_grain']:.2f} | {r['weak_fraction']:.3f} / "
                     f"{r['strong_fraction']:.3f} | {r['speed_mean']:.1e} / {r['speed_max']:.1e} | "
                     f"{r['t']:.3f}{'' if r.get('at_rest', True) else '*'} | {r['settle_steps']}, {r['settle_seconds']:.0f} |")
    return "\n".join(lines + ["", MARK_END]) + "\n"


if __name__ == "__main__":
    sys.exit(main())
