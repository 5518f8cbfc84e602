#!/usr/bin/env python
"""A/B Cundall numbers of two source trees: for each row, `jaxdem bench cundall --json` runs K
times per tree, interleaved (old, new, old, new, ...), each a fresh process with that tree's
PYTHONPATH and working directory, so both trees see the same machine load. Reports per row the
median Cundall number of each tree, new / old, and every raw value; writes a marked section.

    python benchmarks/ab_cundall.py --old /work/wt-old --new /work/wt-new --rounds 3 \
        --out docs/BENCHMARKS.md [--rows sand sand-fast sand-potential exact] [--json out/ab.json]
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import shlex
import statistics
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

from common import cpu, write_section

MARK_BEGIN, MARK_END = "<!-- ab_cundall:start -->", "<!-- ab_cundall:end -->"
ROWS = ("sand", "sand-fast", "sand-potential", "exact")


@dataclass(frozen=True)
class Row:
    """One benchmark configuration: a neural nets name, or the exact backend (nets None)."""

    name: str
    backend: str
    nets: str | None
    steps: int
    repeats: int


def rows_from(args: argparse.Namespace) -> list[Row]:
    """The requested rows with their step and repeat counts."""
    return [Row(n, "exact", None, args.exact_steps, args.exact_repeats) if n == "exact" else
            Row(n, "neural", n, args.neural_steps, args.neural_repeats) for n in args.rows]


def bench_args(row: Row, args: argparse.Namespace) -> list[str]:
    """The `python -m jaxdem.cli bench cundall ...` arguments of one row."""
    cmd = ["-m", "jaxdem.cli", "bench", "cundall", "--backend", row.backend]
    if row.nets:
        cmd += ["--nets", row.nets]
    return cmd + ["--n", str(args.n), "--vertices", str(args.vertices), "--steps", str(row.steps),
                  "--repeats", str(row.repeats), "--threads", str(args.threads), "--json"]


def tree_env(tree: Path) -> dict[str, str]:
    """This process's environment with PYTHONPATH set to `tree` alone."""
    return dict(os.environ, PYTHONPATH=str(tree))


def check_tree(tree: Path, python: str) -> None:
    """Fail unless `import jaxdem` in `tree` resolves to `tree`'s own package."""
    out = subprocess.run([python, "-c", "import jaxdem; print(jaxdem.__file__)"], cwd=tree,
                         env=tree_env(tree), capture_output=True, text=True, check=True)
    got = Path(out.stdout.strip()).resolve()
    if not got.is_relative_to(tree.resolve()):
        raise RuntimeError(f"in {tree}, jaxdem imports from {got}")


def commit(tree: Path) -> str:
    """`git rev-parse HEAD` of `tree`, marked '(dirty)' when tracked files differ from it."""
    head = subprocess.run(["git", "-C", str(tree), "rev-parse", "HEAD"], capture_output=True,
                          text=True, check=True).stdout.strip()
    dirty = subprocess.run(["git", "-C", str(tree), "status", "--porcelain", "-uno"],
                           capture_output=True, text=True, check=True).stdout.strip()
    return head + (" (dirty)" if dirty else "")


def run_once(tree: Path, cmd: list[str], python: str) -> dict:
    """One fresh `bench cundall` process in `tree`; its JSON result (last stdout line)."""
    out = subprocess.run([python, *cmd], cwd=tree, env=tree_env(tree), capture_output=True,
                         text=True)
    if out.returncode:
        raise RuntimeError(f"{tree}: {shlex.join(cmd)} failed:\n{out.stderr[-3000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def same_commit(tree: Path, expected: str) -> None:
    """Fail when `tree` no longer is at the commit recorded at the start (moved mid-run)."""
    now = commit(tree)
    if now != expected:
        raise RuntimeError(f"{tree} moved from {expected} to {now} during the benchmark")


def measure(row: Row, trees: dict[str, Path], commits: dict[str, str], rounds: int,
            args: argparse.Namespace, save) -> dict:
    """`rounds` interleaved runs of `row` in each tree; the raw Cundall numbers and medians."""
    cmd = bench_args(row, args)
    raw: dict[str, list[float]] = {side: [] for side in trees}
    res = {"row": row.name, "command": "python " + shlex.join(cmd), "raw": raw}
    for k in range(rounds):
        for side, tree in trees.items():
            same_commit(tree, commits[side])
            m = run_once(tree, cmd, args.python)
            same_commit(tree, commits[side])
            raw[side].append(m["cundall"])
            print(f"{dt.datetime.now():%H:%M:%S} {row.name} round {k + 1}/{rounds} {side}: "
                  f"Cundall {m['cundall']:.4g} (seconds_all {m.get('seconds_all')})", flush=True)
            save(res)
    res.update({side: statistics.median(v) for side, v in raw.items()})
    res["ratio"] = res["new"] / res["old"]
    res["paired"] = statistics.median(n / o for o, n in zip(raw["old"], raw["new"]))
    return res


def render(results: list[dict], meta: dict) -> str:
    """The marked markdown section."""
    lines = [MARK_BEGIN, "## Cundall number, old tree against new (A/B, interleaved)", "",
             f"Command: `{meta['command']}`  ",
             f"Machine: {meta['cpu']}, nproc {meta['nproc']}  ", f"Date: {meta['date']}  ",
             f"Old: `{meta['old']}` at {meta['old_commit']}  ",
             f"New: `{meta['new']}` at {meta['new_commit']}", "",
             f"Each row: {meta['rounds']} rounds of old then new, each a fresh process of the row's "
             "command with that tree's PYTHONPATH; Cundall = steps x grains / wall second "
             "(the median of the process's --repeats timings); medians over rounds; "
             "new/old < 1 means the new tree is slower; paired: the median of each round's new / old "
             "(the two runs of a round are neighbours in time).", "",
             "| row | median old | median new | new/old | paired new/old | old raw | new raw |",
             "|---|---|---|---|---|---|---|"]
    for r in results:
        fmt = lambda v: ", ".join(f"{x:.4g}" for x in v)  # noqa: E731
        lines.append(f"| {r['row']} | {r['old']:.4g} | {r['new']:.4g} | {r['ratio']:.3f} | "
                     f"{r['paired']:.3f} | {fmt(r['raw']['old'])} | {fmt(r['raw']['new'])} |")
    lines += ["", "Row commands (in each tree's directory):", ""]
    lines += [f"    {r['row']}: {r['command']}" for r in results]
    return "\n".join(lines + [MARK_END]) + "\n"


def parse() -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--old", type=Path, required=True, help="baseline source tree")
    ap.add_argument("--new", type=Path, required=True, help="source tree to compare")
    ap.add_argument("--rounds", type=int, default=3, help="runs per tree and row, interleaved")
    ap.add_argument("--out", type=Path, default=Path("docs/BENCHMARKS.md"))
    ap.add_argument("--rows", nargs="+", choices=ROWS, default=list(ROWS))
    ap.add_argument("--json", type=Path, default=None, help="also write the raw results here")
    ap.add_argument("--neural-steps", type=int, default=100)
    ap.add_argument("--neural-repeats", type=int, default=3)
    ap.add_argument("--exact-steps", type=int, default=4)
    ap.add_argument("--exact-repeats", type=int, default=3)
    ap.add_argument("--n", type=int, default=2400)
    ap.add_argument("--vertices", type=int, default=400)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--python", default=sys.executable, help="interpreter for both trees")
    return ap.parse_args()


def main() -> None:
    args = parse()
    trees = {"old": args.old.resolve(), "new": args.new.resolve()}
    for tree in trees.values():
        check_tree(tree, args.python)
    meta = {"command": shlex.join(["python", *sys.argv]), "cpu": cpu(),
            "nproc": len(os.sched_getaffinity(0)), "rounds": args.rounds,
            "date": dt.datetime.now().isoformat(timespec="minutes"),
            **{side: str(t) for side, t in trees.items()},
            **{f"{side}_commit": commit(t) for side, t in trees.items()}}
    commits = {side: meta[f"{side}_commit"] for side in trees}
    results: list[dict] = []

    def save(partial: dict | None = None) -> None:
        if args.json:
            args.json.parent.mkdir(parents=True, exist_ok=True)
            rows = results + ([partial] if partial else [])
            args.json.write_text(json.dumps({"meta": meta, "rows": rows}, indent=1))

    for row in rows_from(args):
        results.append(measure(row, trees, commits, args.rounds, args, save))
        save()
    section = render(results, meta)
    write_section(args.out, section, MARK_BEGIN, MARK_END)
    print(section, flush=True)


if __name__ == "__main__":
    main()
