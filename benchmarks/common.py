"""Helpers shared by the benchmark scripts: machine description, marked-section writing and
results kept as they come."""

from __future__ import annotations

import datetime as dt
import json
import os
import platform
import re
from pathlib import Path


def cpu() -> str:
    try:
        txt = Path("/proc/cpuinfo").read_text()
        return re.search(r"model name\s*:\s*(.*)", txt).group(1).strip()
    except Exception:
        return platform.processor() or "unknown"


def machine() -> str:
    import os

    return f"{cpu()}, {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}"


def write_section(path: Path, section: str, begin: str, end: str) -> None:
    """Replace the text between `begin` and `end` markers (appending it if absent)."""
    text = path.read_text() if path.exists() else "# Benchmarks\n\n"
    if begin in text:
        text = text[: text.index(begin)] + section + text[text.index(end) + len(end) + 1:]
    else:
        text = text.rstrip("\n") + "\n\n" + section
    path.write_text(text)


def write_results(out: Path | None, results: dict, render, begin: str, end: str) -> None:
    """Render `results` with the command line that made them into the marked section of `out`
    (nothing without `out` or results)."""
    import shlex
    import sys

    if out and results:
        write_section(out, render(results, "python " + shlex.join(sys.argv)), begin, end)


def report(out: Path | None, results: dict, render, begin: str, end: str) -> None:
    """Print `results` as one JSON line and write their section into `out` (`write_results`)."""
    print(json.dumps(results))
    write_results(out, results, render, begin, end)


def heading(begin: str, title: str, command: str) -> list[str]:
    """The first lines of a marked section: its marker, title, command, machine and date."""
    return [begin, title, "", f"Command: `{command}`  ",
            f"Machine: {machine()}; {dt.date.today()}.", ""]


def save_json(path: Path, obj) -> None:
    """Write `obj` to `path` atomically (an interrupted run keeps the last complete file)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(obj, indent=1))
    os.replace(tmp, path)


def add_results_args(ap) -> None:
    """The options every resumable benchmark script takes: --threads, --json (results so far,
    resumed from) and --out (the markdown file its section goes into)."""
    ap.add_argument("--threads", type=int, default=len(os.sched_getaffinity(0)))
    ap.add_argument("--json", type=Path, required=True, help="results so far (resumed from)")
    ap.add_argument("--out", type=Path, help="markdown file to write the section into")


def load_results(path: Path) -> dict:
    """The results kept in `path` so far ({} before the first)."""
    return json.loads(path.read_text()) if path.exists() else {}


def fmt(v, digits: int = 3) -> str:
    """A figure to `digits` decimals, or "–" where there is none."""
    return "–" if v is None else f"{v:.{digits}f}"


def band_table(results: dict, head: tuple[str, str], label) -> list[str]:
    """Markdown rows of the fidelity audit's depth bands, one row per result: its label (two
    cells, `label(result)`), then each band's force error and force share."""
    bands = next(iter(results.values()))["bands"]
    lines = [f"| {head[0]} | {head[1]} | " + " | ".join(f"{b['depth_from']:g}–{b['depth_to']:g}"
                                                       for b in bands) + " |",
             "|---|---|" + "---|" * len(bands)]
    for r in results.values():
        cells = [f"{fmt(b['force_error'], 2)} ({fmt(b['force_share'], 2)})" for b in r["bands"]]
        lines.append(f"| {label(r)} | " + " | ".join(cells) + " |")
    return lines + ["", "Cells: force error (force share)."]


def jaxdem_bench(*args: str) -> dict:
    """`jaxdem bench ARGS --json` in a fresh process: its result (a RuntimeError with the
    command and the end of its stderr if it fails)."""
    import shlex
    import subprocess
    import sys

    cmd = ["-m", "jaxdem.cli", "bench", *args, "--json"]
    out = subprocess.run([sys.executable, *cmd], capture_output=True, text=True)
    if out.returncode:
        raise RuntimeError(f"{shlex.join(cmd)} failed:\n{out.stderr[-3000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def keep(results: dict, key: str, make, path: Path, shown=lambda r: r) -> None:
    """results[key] = make() unless present, printed (`shown` picks what) and saved to `path`
    at once, so that an interrupted run resumes with the keys still missing."""
    if key in results:
        return
    results[key] = make()
    print(key, json.dumps(shown(results[key])), flush=True)
    save_json(path, results)


def audit_table(results) -> list[str]:
    """Markdown rows of fidelity audits (`jaxdem bench fidelity` results), one per result:
    nets, state, candidates, flag, volume and force errors, the force error of the grain pairs
    and of the walls, the normal error, and (audits that have them) the point's and the normal
    force's moment's errors."""
    lines = ["| nets | state | candidates | flag error | volume error | force error | "
             "grain pairs / walls force error | normal error (deg) | point error (d_eq) | "
             "moment error |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in results:
        walls = fmt(r["pb"]["force_error"]) if "pb" in r else "–"
        lines.append(f"| {r['nets']} | {r['state']} | {r['candidates']} | {r['flag_error']:.4f} | "
                     f"{fmt(r['volume_error'])} | **{fmt(r['force_error'])}** | "
                     f"{fmt(r['pp']['force_error'])} / {walls} | {fmt(r['normal_error_deg'], 2)} | "
                     f"{fmt(r.get('point_error'), 4)} | {fmt(r.get('moment_error'))} |")
    return lines
