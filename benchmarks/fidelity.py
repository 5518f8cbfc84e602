#!/usr/bin/env python
"""The nets against manifold3d where dense states live: `jaxdem bench fidelity --json` for each
net and state in a fresh process; writes the marked section of docs/BENCHMARKS.md (the totals
per net and state, and the depth bands of each). Results are kept in --json as they come, so
an interrupted run resumes with the combinations still missing. `--grain bolt`: the bolt nets
on a packing of bolts (their own section).

    python benchmarks/fidelity.py --json out/fidelity.json --out docs/BENCHMARKS.md \
        [--nets sand sand-fast sand-potential] [--states packed settled collapse triaxial]
    python benchmarks/fidelity.py --grain bolt --json out/fidelity_bolt.json \
        --out docs/BENCHMARKS.md --nets bolt bolt-wide --backends quadrature

`--backends`: pure-JAX backends audited beside the nets, on the grain of the first nets.
"""

from __future__ import annotations

import argparse
import sys

from common import (add_results_args, audit_table, band_table, heading, jaxdem_bench, keep,
                    load_results, write_results)

STATES = {"packed": "the cached packing of 2400 grains at rest under the nets that made it",
          "settled": "that packing at rest under exact geometry (`jaxdem.scenes.settled`)",
          "collapse": "that packing flowing out of its opened box, 0.1 s after the gate opened",
          "triaxial": "the paper-size dense specimen sheared to 3 % axial strain"}
# per grain: its section's name and title, its states, and the packing (grains, box side in m)
GRAINS = {
    "sand": ("fidelity", "The nets against exact geometry on dense states", STATES, None),
    "bolt": ("fidelity-bolt", "The bolt nets against exact geometry on a packing at rest",
             {"packed": "the shipped packing of 40 bolts (1 cm) in a 0.04 m box: stacked in "
                        "columns with random orientations, fallen and settled under the `bolt` "
                        "nets until the fastest was below 2 cm/s (`jaxdem.scenes.packed`); a bed "
                        "about 3 cm deep, a seventh of the sand packing's"}, (40, 0.04)),
}


def render(results: dict, command: str, grain: str) -> str:
    mark, title, states, _ = GRAINS[grain]
    begin, end = f"<!-- {mark}:start -->", f"<!-- {mark}:end -->"
    lines = heading(begin, f"## {title}", command) + [
             "Every candidate pair (bounding spheres overlapping) and wall row of the state, "
             "evaluated by the nets as the scenarios run them and by manifold3d (walls: mesh "
             "clipping), matched contact by contact (`jaxdem/nets/fidelity.py`). Flag error: "
             "contacts one has and the other not, per candidate; volume and force errors: "
             "Σ|ΔV|/ΣV and Σ|ΔF|/ΣF (F = kn V A) over the contacts of either; normal error: "
             "force-weighted mean angle. States:", ""]
    lines += [f"- {k}: {v}" for k, v in states.items() if any(r["state"] == k
                                                            for r in results.values())]
    lines += [""] + audit_table(results.values())
    lines += ["", "By overlap depth 2V/A in units of d_eq (the exact contact's, or the nets' where "
                  "only they see one); force share: the band's part of the exact force:", ""]
    lines += band_table(results, ("nets", "state"), lambda r: f"{r['nets']} | {r['state']}")
    lines += ["", end]
    return "\n".join(lines) + "\n"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--nets", nargs="+", default=["sand", "sand-fast", "sand-potential"])
    ap.add_argument("--states", nargs="+", default=None, choices=list(STATES),
                    help="default: packed and settled, those the grain has")
    ap.add_argument("--grain", default="sand", choices=list(GRAINS),
                    help="the grain whose nets are audited, and so the section written")
    ap.add_argument("--backends", nargs="*", default=[], choices=["quadrature", "quadrature_fast"],
                    help="pure-JAX backends audited beside the nets (on the first nets' grain)")
    add_results_args(ap)
    args = ap.parse_args()
    mark, _, states, packing = GRAINS[args.grain]
    args.states = args.states or [s for s in ("packed", "settled") if s in states]
    if set(args.states) - set(states):
        ap.error(f"{args.grain} grains are audited on the states {', '.join(states)}")
    size = () if packing is None else ("--n", str(packing[0]), "--side", str(packing[1]))
    results = load_results(args.json)
    for state in args.states:
        for nets in args.nets:
            keep(results, f"{nets}/{state}", lambda: jaxdem_bench(
                "fidelity", "--nets", nets, "--state", state, "--threads", str(args.threads),
                *size), args.json, lambda r: {k: v for k, v in r.items() if k != "bands"})
        for backend in args.backends:
            keep(results, f"{backend}/{state}", lambda: jaxdem_bench(
                "fidelity", "--backend", backend, "--nets", args.nets[0], "--state", state,
                "--threads", str(args.threads), *size), args.json,
                lambda r: {k: v for k, v in r.items() if k != "bands"})
    write_results(args.out, results, lambda r, c: render(r, c, args.grain),
                  f"<!-- {mark}:start -->", f"<!-- {mark}:end -->")
    return 0


if __name__ == "__main__":
    sys.exit(main())
