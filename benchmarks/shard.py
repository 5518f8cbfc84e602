#!/usr/bin/env python
"""One scene over several devices: `jaxdem bench shard` (the pair work of the cached packing
split over 1, 2 and 4 devices; strong scaling at 2400 grains, weak scaling at 600 grains per
device) in one process, and its table. On a CPU the devices are host devices forced by XLA_FLAGS
that share the machine's cores, so the figures measure the partition's overhead, not a speedup.
Writes a marked section of docs/BENCHMARKS.md.

    python benchmarks/shard.py --json out/shard.json --out docs/BENCHMARKS.md [--nets sand-fast]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

from common import add_results_args, heading, load_results, report, save_json

MARK_BEGIN, MARK_END = "<!-- shard:start -->", "<!-- shard:end -->"


def measure(nets: str, devices: int, steps: int) -> list[dict]:
    cmd = [sys.executable, "-m", "jaxdem.cli", "bench", "shard", "--devices", str(devices),
           "--nets", nets, "--steps", str(steps), "--json"]
    out = subprocess.run(cmd, capture_output=True, text=True)
    if out.returncode:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{out.stderr[-3000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def render(r: dict, command: str) -> str:
    lines = heading(MARK_BEGIN, "## One scene over several devices", command) + [
        f"Nets `{r['nets']}`, float64, the cached packing; each row {r['rows'][0]['steps']} "
        "steps from the same state timed 3 times (median), `max_abs_diff` the largest position "
        "difference after those steps from the run on one device "
        f"(`jaxdem bench shard --devices {r['devices']} --json`), run on {r['cores']} core(s). "
        f"The {r['devices']} devices are host devices sharing those cores: the columns show what "
        "splitting the pair work costs (the partition, the sums over devices), not what it "
        "gains on hardware with a core or a GPU per device. From a packing at rest the runs "
        "agree to the bit over these steps; a moving packing over 1000 steps agrees to 1e-8 m "
        "(`tests/test_devices.py`).", "",
        "| scaling | devices | grains | ms per step | Cundall | max_abs_diff (m) |",
        "|---|---|---|---|---|---|"]
    lines += [f"| {m['scaling']} | {m['devices']} | {m['n']} | {1e3 * m['seconds']:.1f} | "
              f"{m['cundall']:.3g} | {m['max_abs_diff']:.1e} |" for m in r["rows"]]
    return "\n".join(lines + ["", MARK_END]) + "\n"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--nets", default="sand-fast")
    ap.add_argument("--devices", type=int, default=4)
    ap.add_argument("--steps", type=int, default=20)
    add_results_args(ap)
    args = ap.parse_args()
    r = load_results(args.json)
    if "rows" not in r:
        r = {"nets": args.nets, "devices": args.devices,
             "cores": len(os.sched_getaffinity(0)),
             "rows": measure(args.nets, args.devices, args.steps)}
        save_json(args.json, r)
    report(args.out, r, render, MARK_BEGIN, MARK_END)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
