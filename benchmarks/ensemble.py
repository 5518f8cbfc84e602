#!/usr/bin/env python
"""Ensembles against their members run one by one: `jaxdem bench ensemble --members M
--threads T --json` for M = 4, 16, 64 members (friction values on the cached 60-grain packing,
200 steps, sand-fast nets) on one thread and on every core, each in its own process. On one
thread the ensemble's cost per member-step is the members' own arithmetic, which a batch does
not share, so one thread's ratio says how much per-step overhead batching saves and the
ratio on more cores how much of the rest the extra cores take. Writes a marked section of
docs/BENCHMARKS.md.

    python benchmarks/ensemble.py --json out/ensemble.json --out docs/BENCHMARKS.md
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys

from common import add_results_args, heading, load_results, report, save_json

MARK_BEGIN, MARK_END = "<!-- ensemble:start -->", "<!-- ensemble:end -->"
MEMBERS = (4, 16, 64)
N, STEPS, NETS = 60, 200, "sand-fast"  # the bench's defaults


def ensemble_row(members: int, threads: int) -> dict:
    cmd = [sys.executable, "-m", "jaxdem.cli", "bench", "ensemble", "--members", str(members),
           "--threads", str(threads), "--json"]
    out = subprocess.run(cmd, capture_output=True, text=True)
    if out.returncode:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{out.stderr[-3000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def member_step_ms(m: dict, key: str) -> float:
    """Milliseconds per member and step of a row's ensemble or one-by-one run."""
    return 1e3 * m[key] / (m["members"] * m["steps"])


def render(r: dict, command: str) -> str:
    lines = heading(MARK_BEGIN, "## Ensembles against their members one by one", command) + [
        f"A friction ensemble (mu = wall mu from 0.1 to 0.6) of the cached {N}-grain packing, "
        f"{STEPS} steps, `{NETS}` nets, float64: one program with the rebuilds decided once "
        "per step for the batch, against the same members run one after another by one "
        "compiled single run (medians of 3, compile excluded), on one thread and on "
        f"{r['threads']}.", "",
        "| threads | members | ensemble (s) | one by one (s) | speedup | ms per member-step, "
        "ensemble / one by one |", "|---|---|---|---|---|---|"]
    lines += [f"| {m['threads']} | {m['members']} | {m['ensemble_seconds']:.3f} | "
              f"{m['sequential_seconds']:.3f} | **{m['speedup']:.2f}** | "
              f"{member_step_ms(m, 'ensemble_seconds'):.3f} / "
              f"{member_step_ms(m, 'sequential_seconds'):.3f} |"
              for m in sorted(r["rows"], key=lambda m: (m["threads"], m["members"]))]
    return "\n".join(lines + ["", MARK_END]) + "\n"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_results_args(ap)
    args = ap.parse_args()
    r = load_results(args.json)
    r.setdefault("rows", [])
    r["threads"] = args.threads
    for threads in sorted({1, args.threads}):
        for members in MEMBERS:
            if all((m["members"], m["threads"]) != (members, threads) for m in r["rows"]):
                r["rows"].append(ensemble_row(members, threads))
                save_json(args.json, r)
    report(args.out, r, render, MARK_BEGIN, MARK_END)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
