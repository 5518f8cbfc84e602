#!/usr/bin/env python
"""How far the simulated mesh is from its grain where dense states live: exact geometry of the
same settled state on finer meshes of the same grain (the same radius function, remeshed at
more vertices) against the 400-vertex mesh the scenes run, contact by contact
(`jaxdem.nets.fidelity.compare`, the audit's measures and depth bands). It bounds what a model
of the grain, rather than of its facets, can score against manifold3d on the 400-vertex mesh.

    python benchmarks/mesh_resolution.py --json out/mesh_resolution.json --out docs/BENCHMARKS.md \
        [--vertices 1000 4000] [--base 400] [--state settled]
"""

from __future__ import annotations

import argparse
import sys

from common import (add_results_args, band_table, fmt, heading, load_results, save_json,
                    write_results)

MARK_BEGIN, MARK_END = "<!-- mesh_resolution:start -->", "<!-- mesh_resolution:end -->"


def compared(state: str, vertices: int, base: int, threads: int) -> dict:
    """The exact rows of the mesh of `vertices` against those of the mesh of `base`, on one
    state."""
    import jax
    import numpy as np

    from jaxdem.bench import state_scene
    from jaxdem.nets.fidelity import compare, pair_candidates

    with jax.enable_x64(True):
        ref = state_scene(state, "exact", vertices=base, threads=threads)
        fine = state_scene(state, "exact", vertices=vertices, threads=threads)
        m, s = ref.model, ref.state
        cand = {"pp": pair_candidates(np.asarray(s.x), np.asarray(m.r_bound),
                                      np.asarray(ref.nbrs.idx), m.n)}
        out = compare({"pp": fine.rows["pp"]}, {"pp": ref.rows["pp"]}, np.asarray(m.d_eq), cand)
    return {"state": state, "vertices": vertices, "base": base, **out}


def render(results: dict, command: str) -> str:
    lines = heading(MARK_BEGIN, "## How far the 400-vertex mesh is from its grain at rest", command)
    lines += ["Grain pairs of the state, exact geometry (manifold3d) on a finer mesh of the same "
              "grain against exact geometry on the reference mesh (the 400-vertex mesh the scenes "
              "run, unless stated), matched contact by contact; measures and bands as in the "
              "fidelity section.",
              "", "| state | mesh (vertices) | reference mesh | flag error | volume error | "
              "force error | normal error (deg) |", "|---|---|---|---|---|---|---|"]
    for r in results.values():
        lines.append(f"| {r['state']} | {r['vertices']} | {r['base']} | {r['flag_error']:.4f} | "
                     f"{fmt(r['volume_error'])} | **{fmt(r['force_error'])}** | "
                     f"{fmt(r['normal_error_deg'], 2)} |")
    lines += [""] + band_table(results, ("state", "mesh / reference"),
                               lambda r: f"{r['state']} | {r['vertices']} / {r['base']}")
    lines += ["", MARK_END]
    return "\n".join(lines) + "\n"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--vertices", type=int, nargs="+", default=[1000, 4000])
    ap.add_argument("--base", type=int, default=400, help="the reference mesh's vertices")
    ap.add_argument("--state", default="settled", choices=["packed", "settled"])
    add_results_args(ap)
    args = ap.parse_args()
    results = load_results(args.json)
    for v in args.vertices:
        key = f"{args.state}/{v}/{args.base}"
        if key not in results:
            results[key] = compared(args.state, v, args.base, args.threads)
            print(key, {k: results[key][k] for k in ("volume_error", "force_error")}, flush=True)
            save_json(args.json, results)
    write_results(args.out, results, render, MARK_BEGIN, MARK_END)
    return 0


if __name__ == "__main__":
    sys.exit(main())
