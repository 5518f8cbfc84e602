#!/usr/bin/env python
"""The nets against manifold3d on a pile at rest: the final state of a finished column-collapse
run (`scenarios.column_collapse.at_rest`), every candidate pair and wall row evaluated by each
nets and by exact geometry (`jaxdem.bench.against_exact`); results kept in --json as they come
(an interrupted run resumes); writes the marked section of docs/BENCHMARKS.md.

    python benchmarks/pile_fidelity.py --json out/pile_fidelity.json --out docs/BENCHMARKS.md \
        [--run runs/collapse_column_exact] [--nets sand sand-patch sand-quad ...]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from common import (add_results_args, audit_table, band_table, heading, keep, load_results,
                    report)

MARK_BEGIN, MARK_END = "<!-- pile-fidelity:start -->", "<!-- pile-fidelity:end -->"


def audit(run: Path, nets: str, threads: int) -> dict:
    import jax

    import scenarios  # noqa: F401  (registers the scenarios)
    from jaxdem.bench import against_exact
    from scenarios.column_collapse import at_rest

    with jax.enable_x64(True):
        out = against_exact(at_rest(run, "neural", nets, threads), at_rest(run, "exact", None,
                                                                          threads))
    return {"state": f"pile ({run.name})", "nets": nets, **out}


def render(results: dict, command: str) -> str:
    lines = heading(MARK_BEGIN, "## The nets against exact geometry on a pile at rest", command)
    lines += ["The 250-grain column 10 d_eq between its side walls, 5 s after its gate opened, "
              "at rest under exact geometry (`runs/collapse_column_exact`, docs/REPRODUCTION.md, "
              "\"The same column to rest\"); each nets and manifold3d (walls: mesh clipping) on "
              "every candidate of that one state, as in \"The nets against exact geometry on "
              "dense states\". Point error: how far the nets put the point where the force "
              "acts, weighted by force; moment error: of the normal force's moments about both "
              "grains' centroids (what turns the grains). The moments err about twice as much "
              "as the forces: the lines of action pass near the centroids, so the moments are "
              "small and a small turn of the normal or shift of the point changes them much.",
              ""] + audit_table(results.values())
    lines += ["", "By overlap depth (units of d_eq):", ""]
    lines += band_table(results, ("nets", "state"), lambda r: f"{r['nets']} | {r['state']}")
    return "\n".join(lines + ["", MARK_END]) + "\n"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--run", type=Path, default=Path("runs/collapse_column_exact"))
    ap.add_argument("--nets", nargs="+", default=["sand", "sand-fast", "sand-patch",
                                                  "sand-fast-patch", "sand-quad", "sand-fast-quad"])
    add_results_args(ap)
    args = ap.parse_args()
    results = load_results(args.json)
    for nets in args.nets:
        keep(results, nets, lambda: audit(args.run, nets, args.threads), args.json,
             lambda r: {k: v for k, v in r.items() if k != "bands"})
    report(args.out, results, render, MARK_BEGIN, MARK_END)
    return 0


if __name__ == "__main__":
    sys.exit(main())
