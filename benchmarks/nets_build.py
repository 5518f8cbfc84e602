#!/usr/bin/env python
"""`jaxdem nets build SHAPE --quick` timed end to end: its wall time per step and its nets'
accuracy and MAE on the fresh-seed test data, beside the shipped nets of the same shape (the full
recipe) and the paper's Fig. 14. Writes a marked section of docs/BENCHMARKS.md.

    python benchmarks/nets_build.py --shape sand --work out/bench_build --out docs/BENCHMARKS.md
"""

from __future__ import annotations

import argparse
import json
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

from common import heading, write_section

from jaxdem.nets import pretrained
from jaxdem.nets.build import PAPER_FIG14

MARK_BEGIN, MARK_END = "<!-- nets-build:begin -->", "<!-- nets-build:end -->"


def render(report: dict, shape: str, command: str) -> str:
    steps = report["steps"]
    total = sum(s["seconds"] for s in steps.values())
    shipped = pretrained(shape).meta.get("test_metrics", {}) if shape in PAPER_FIG14 else {}
    lines = heading(MARK_BEGIN, "## Nets for a new shape: `jaxdem nets build --quick`", command) + [
        f"`jaxdem nets build {shape} --quick` from an empty folder (compiled programs may come from the cache of earlier runs): {', '.join(f'{k} {v:,}' for k, v in report['samples'].items())} "
        f"poses, the build's own test sets (seed 1001). Wall time **{total / 60:.1f} minutes** "
        "(target ≤ 10 minutes on 2 cores).", "",
        "| kind | quick: accuracy % | quick: mean MAE | shipped (full recipe) | paper Fig. 14 |",
        "|---|---:|---:|---|---|"]
    for kind, m in report["metrics"].items():
        full = shipped.get(kind)
        ref = f"{full['accuracy']:.2f} % / {full['mae_mean']:.2e}" if full else "–"
        paper = PAPER_FIG14.get(shape, {}).get(kind)
        lines.append(f"| {kind} | {m['accuracy']:.2f} | {m['mae_mean']:.2e} | {ref} | "
                     + (f"{paper[0]:.2f} % / {paper[1]:.2e}" if paper else "–") + " |")
    lines += ["", "Steps (wall seconds):", ""]
    lines += [f"- {name}: {s['seconds']:.0f} s" for name, s in steps.items()]
    return "\n".join(lines + ["", MARK_END, ""])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shape", default="sand")
    ap.add_argument("--work", type=Path, default=Path("out/bench_build"),
                    help="the build folder (removed first: the timing starts from nothing)")
    ap.add_argument("--out", type=Path, help="markdown file to write the section into")
    args = ap.parse_args()
    shutil.rmtree(args.work, ignore_errors=True)
    subprocess.run([sys.executable, "-m", "jaxdem.cli", "nets", "build", args.shape, "--quick",
                    "--out", str(args.work), "--quiet"], check=True)
    report = json.loads((args.work / "report.json").read_text())
    section = render(report, args.shape, "python " + shlex.join(sys.argv))
    print(section)
    if args.out:
        write_section(args.out, section, MARK_BEGIN, MARK_END)


if __name__ == "__main__":
    main()
