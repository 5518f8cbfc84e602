#!/usr/bin/env python
"""Cost against the number of grains: the neural Cundall number and the memory of dense
packings of 1e3, 1e4 and 1e5 sand grains (`jaxdem bench cundall --n N`, one process each; the
box side grows as sqrt(N) so that every packing has the height of the 2400-grain one, and
packings beyond 2400 grains tile copies of a simulated one). Memory per grain is the slope of
the peak resident memory between sizes (a process's fixed part, JAX and the compiled program,
cancels). Writes a marked section of docs/BENCHMARKS.md.

    python benchmarks/scaling.py --json out/scaling.json --out docs/BENCHMARKS.md [--nets sand-fast]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys

from common import add_results_args, heading, load_results, save_json, write_results

MARK_BEGIN, MARK_END = "<!-- scaling:start -->", "<!-- scaling:end -->"


def measure(n: int, nets: str, steps: int, threads: int | None) -> dict:
    cmd = [sys.executable, "-m", "jaxdem.cli", "bench", "cundall", "--backend", "neural",
           "--nets", nets, "--n", str(n), "--steps", str(steps), "--repeats", "3", "--json"]
    cmd += ["--threads", str(threads)] if threads else []
    out = subprocess.run(cmd, capture_output=True, text=True)
    if out.returncode:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{out.stderr[-3000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def render(r: dict, command: str) -> str:
    rows = sorted(r["rows"].values(), key=lambda m: m["n"])
    lines = heading(MARK_BEGIN, "## Cost against the number of grains", command) + [
        f"Nets `{r['nets']}`, float64, {rows[0]['threads']} thread(s), {rows[0]['steps']} steps "
        "timed 3 times (median), dense "
        "packings of 1 cm sand grains at rest, the box side scaled as sqrt(N) "
        "(`jaxdem bench cundall --n N`; beyond 2400 grains the packing is t x t copies of a "
        "simulated one side by side).", "",
        "| grains | box side (m) | contacts per grain | neighbour slots | ms per step | "
        "Cundall | µs per grain-step | peak memory (GiB) | memory per grain added (kB) |",
        "|---|---|---|---|---|---|---|---|---|"]
    prev = None
    for m in rows:
        per = "–" if prev is None else (
            f"{(m['peak_rss_bytes'] - prev['peak_rss_bytes']) / (m['n'] - prev['n']) / 1e3:.1f}")
        lines.append(
            f"| {m['n']} | {m['side']:.3f} | {m['contacts_per_particle']:.2f} | "
            f"{m['neighbour_slots']} | {1e3 * m['seconds'] / m['steps']:.1f} | "
            f"{m['cundall']:.3g} | {1e6 / m['cundall']:.1f} | "
            f"{m['peak_rss_bytes'] / 2 ** 30:.2f} | {per} |")
        prev = m
    first, last = rows[0], rows[-1]
    lines += ["", f"From {first['n']} to {last['n']} grains the cost per grain-step changes by "
              f"a factor {first['cundall'] / last['cundall']:.2f}: linear cost has 1. The peak "
              "memory includes the process's own build of the packing it times.", "",
              MARK_END]
    return "\n".join(lines) + "\n"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--nets", default="sand-fast")
    ap.add_argument("--sizes", type=int, nargs="+", default=[1000, 10000, 100000])
    ap.add_argument("--steps", type=int, default=20)
    add_results_args(ap)
    args = ap.parse_args()
    r = load_results(args.json)
    r["nets"] = args.nets
    r.setdefault("rows", {})
    for n in args.sizes:
        if str(n) not in r["rows"]:
            r["rows"][str(n)] = measure(n, args.nets, args.steps, args.threads)
            save_json(args.json, r)
            print(json.dumps(r["rows"][str(n)]), flush=True)
    write_results(args.out, r, render, MARK_BEGIN, MARK_END)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
