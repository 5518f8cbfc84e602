#!/usr/bin/env python
"""The speed-accuracy trade of the shipped sand tiers: the Cundall number of each on the
cached 2400-grain packing (`jaxdem bench cundall`, one process per measurement, the tiers in
turn for --rounds rounds so that they share the machine's load alike; medians and the ratio
to the first tier), beside its force error on each dense state from the fidelity results
(`benchmarks/fidelity.py --json`). Writes a marked section of docs/BENCHMARKS.md.

    python benchmarks/tiers.py --json out/tiers.json --fidelity out/fidelity.json \
        --out docs/BENCHMARKS.md [--nets sand sand-patch ...] [--rounds 3] [--steps 100]
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
from pathlib import Path

from common import add_results_args, fmt, heading, load_results, save_json, write_results

MARK_BEGIN, MARK_END = "<!-- tiers:start -->", "<!-- tiers:end -->"
NETS = ["sand-fast", "sand-fast-patch", "sand", "sand-patch", "sand-potential"]


def cundall(nets: str, steps: int, threads: int) -> float:
    cmd = [sys.executable, "-m", "jaxdem.cli", "bench", "cundall", "--backend", "neural",
           "--nets", nets, "--steps", str(steps), "--threads", str(threads), "--json"]
    out = subprocess.run(cmd, capture_output=True, text=True)
    if out.returncode:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{out.stderr[-3000:]}")
    return float(json.loads(out.stdout.strip().splitlines()[-1])["cundall"])


def render(results: dict, command: str) -> str:
    fid = results.get("fidelity", {})
    states = sorted({r["state"] for r in fid.values()}, key=["packed", "settled", "collapse",
                                                             "triaxial"].index)
    nets = [n for n in results["order"] if n in results["cundall"]]
    first = statistics.median(results["cundall"][nets[0]])
    lines = heading(MARK_BEGIN, "## The shipped sand tiers: speed against accuracy at rest",
                    command) + [
        f"Cundall number: median of {len(results['cundall'][nets[0]])} runs of `jaxdem bench "
        f"cundall --backend neural --nets NETS --steps {results['steps']}` on the cached "
        "2400-grain packing, the tiers in turn in each round (ratio: against the first tier, "
        "measured in the same rounds). Force error: Σ|ΔF|/ΣF against manifold3d on every "
        "candidate of each dense state (the fidelity section).", "",
        "| nets | Cundall (2400 grains) | ratio | " + " | ".join(
            f"force error, {s}" for s in states) + " |",
        "|---|---|---|" + "---|" * len(states)]
    for n in nets:
        c = statistics.median(results["cundall"][n])
        errs = [fid.get(f"{n}/{s}", {}).get("force_error") for s in states]
        lines.append(f"| {n} | {c:.3g} | {c / first:.2f} | " + " | ".join(fmt(e) for e in errs)
                     + " |")
    lines += ["", MARK_END]
    return "\n".join(lines) + "\n"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--nets", nargs="+", default=NETS)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--fidelity", type=Path, help="results of benchmarks/fidelity.py --json")
    add_results_args(ap)
    args = ap.parse_args()
    results = load_results(args.json) or {"cundall": {}}
    results.update(order=args.nets, steps=args.steps)
    for r in range(args.rounds):  # round r: every tier measured r + 1 times (resumes mid-round)
        for n in args.nets:
            if len(results["cundall"].get(n, [])) <= r:
                results["cundall"].setdefault(n, []).append(cundall(n, args.steps, args.threads))
                print(n, results["cundall"][n], flush=True)
                save_json(args.json, results)
    if args.fidelity:
        results["fidelity"] = load_results(args.fidelity)
    write_results(args.out, results, render, MARK_BEGIN, MARK_END)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
