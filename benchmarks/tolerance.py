#!/usr/bin/env python
"""The incremental exact trade on the dense states: for each state (packed, settled, collapse,
triaxial) and backend (exact, hybrid), `jaxdem bench tolerance --json` in a fresh process;
writes the marked section of docs/BENCHMARKS.md (one table per state) and a plot of force error
against Cundall number. Results are kept in --json as they come, so an interrupted run
resumes with the combinations still missing.

    python benchmarks/tolerance.py --out docs/BENCHMARKS.md --plot docs/tolerance.png \
        --json out/tolerance.json [--states packed settled collapse triaxial] [--backends exact hybrid]
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import shlex
import subprocess
import sys
from pathlib import Path

from common import add_results_args, load_results, machine, write_section

MARK_BEGIN, MARK_END = "<!-- tolerance:start -->", "<!-- tolerance:end -->"
STATES = {"packed": "the cached packing of 2400 sand grains (box 0.1 m, d_eq 0.01 m, kn 1e14), "
                    "at rest under the nets that made it",
          "settled": "that packing settled again under exact geometry (tolerance 0.05, kt 3e9) "
                     "until its mean grain speed fell below 2e-4 m/s (`jaxdem.scenes.settled`)",
          "collapse": "that packing 0.1 s after its x+ wall opened, flowing out along x",
          "triaxial": "the paper-size dense specimen (2150 grains, kn 1e16, 100 kPa) sheared "
                      "to 3 % axial strain at 0.05 m/s by the sand-fast nets, then 1000 steps "
                      "further under exact geometry (tolerance 0.05), so that it is in shear "
                      "under exact forces (`scenarios.triaxial.exact_sheared`)"}


def bench_cmd(state: str, backend: str, args: argparse.Namespace) -> list[str]:
    return ["-m", "jaxdem.cli", "bench", "tolerance", "--state", state, "--backend", backend,
            "--steps", str(args.steps), "--tols", *map(str, args.tols), "--energy-steps",
            str(args.energy_steps), "--threads", str(args.threads), "--json"]


def run(cmd: list[str]) -> list[dict]:
    out = subprocess.run([sys.executable, *cmd], capture_output=True, text=True)
    if out.returncode:
        raise RuntimeError(f"{shlex.join(cmd)} failed:\n{out.stderr[-3000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def table(rows: list[dict]) -> list[str]:
    lines = ["| backend | tol | Cundall | evaluated per step | let through (hybrid) | "
             "Σ\\|ΔF\\|/ΣF | p95 \\|ΔF\\|/F | normal error (deg) | missed / extra | energy drift |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        flagged = f"{r['flagged_fraction']:.3f}" if r["backend"] == "hybrid" else "–"
        lines.append(
            f"| {r['backend']} | {r['tol']:g} | {r['cundall']:.3g} | {r['refresh_fraction']:.4f} | "
            f"{flagged} | {r['force_error']:.2e} | {r['force_error_p95']:.2e} | "
            f"{r['normal_error_deg']:.3f} | {r['missed']} / {r['extra']} | " +
            (f"{r['energy_drift']:.1e} |" if "energy_drift" in r else "– |"))
    return lines


def render(results: dict, meta: dict) -> str:
    lines = [MARK_BEGIN, "## Incremental exact geometry: tolerance against speed and accuracy", "",
             f"Command: `{meta['command']}` (renders the JSON that the commands below the "
             f"section filled; each state and backend a fresh process of `{meta['row']}`)  ",
             f"Machine: {meta['machine']}  ", f"Date: {meta['date']}", "",
             "Each row: a fresh Simulation of the backend at that tolerance on the state (its "
             "first evaluation, at set-up or restore, is a Boolean for every candidate, not "
             "timed), then the timed steps; its last step's normal contact forces F = fn n against a fresh exact "
             "(tolerance 0) evaluation of the same state, over the contacts of either "
             "(missed / extra: contacts one has and the other not); energy drift: the undamped, "
             "frictionless collision of 8 grains (`jaxdem.scenes.collision`, side 2) over "
             f"{meta['energy_steps']} steps with the same backend and tolerance." +
             (" Hybrid: the sand nets' classifier lets through the candidates with a contact "
              "probability of at least 0.05; only those are resolved by incremental exact "
              "geometry." if "hybrid" in meta["backends"] else ""), ""]
    for state, text in STATES.items():
        rows = [r for b in meta["backends"] for r in results.get(f"{state}/{b}", [])]
        if not rows:
            continue
        lines += [f"**{state}**: {text}; {rows[0]['n']} grains, {rows[0]['steps']} timed steps, "
                  f"{rows[0]['candidates_per_step']:.0f} candidate pairs per step, max speed "
                  f"{max(r['max_speed'] for r in rows):.3g} m/s.", ""] + table(rows) + [""]
    if meta.get("plot"):
        lines += [f"![force error against Cundall number]({meta['plot']})", ""]
    return "\n".join(lines + [MARK_END]) + "\n"


def plot(results: dict, path: Path, backends: list[str]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4))
    for state, colour in zip(STATES, ("C0", "C3", "C1", "C2")):
        for backend, marker in zip(backends, ("o", "s")):
            rows = [r for r in results.get(f"{state}/{backend}", []) if r["tol"] > 0]
            if rows:
                ax.plot([r["cundall"] for r in rows], [r["force_error"] for r in rows],
                        marker=marker, color=colour, ls="-" if backend == "exact" else "--",
                        label=f"{state}, {backend}")
                for r in rows:
                    ax.annotate(f"{r['tol']:g}", (r["cundall"], r["force_error"]), fontsize=6,
                                xytext=(3, 3), textcoords="offset points")
    ax.axhline(0.01, color="k", lw=0.5, ls=":")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("Cundall number (steps x grains / s, 2 cores)")
    ax.set_ylabel("Σ|ΔF| / ΣF against tolerance 0")
    ax.set_title("incremental exact geometry: labels are tolerances", fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--states", nargs="+", default=list(STATES), choices=list(STATES))
    ap.add_argument("--backends", nargs="+", default=["exact", "hybrid"], choices=["exact", "hybrid"])
    ap.add_argument("--tols", type=float, nargs="+", default=[0.0, 0.05, 0.1, 0.2, 0.3, 0.5])
    ap.add_argument("--steps", type=int, default=40)
    ap.add_argument("--energy-steps", type=int, default=3000)
    add_results_args(ap)
    ap.add_argument("--plot", type=Path, help="PNG of force error against Cundall number")
    args = ap.parse_args()
    results = load_results(args.json)
    for state in args.states:
        for backend in args.backends:
            key = f"{state}/{backend}"
            if key in results:
                continue
            print(f"{dt.datetime.now():%H:%M:%S} {key}", flush=True)
            results[key] = run(bench_cmd(state, backend, args))
            args.json.parent.mkdir(parents=True, exist_ok=True)
            tmp = args.json.with_suffix(".tmp")
            tmp.write_text(json.dumps(results, indent=1))
            os.replace(tmp, args.json)
    if args.plot:
        plot(results, args.plot, args.backends)
    if args.out:
        meta = {"command": "python " + shlex.join(sys.argv), "machine": machine(),
                "date": f"{dt.datetime.now():%Y-%m-%d}", "backends": args.backends,
                "row": "python -m jaxdem.cli bench tolerance --state STATE --backend BACKEND "
                       "--steps S --tols ... --energy-steps E --threads 2 --json",
                "energy_steps": args.energy_steps,
                "plot": os.path.relpath(args.plot, args.out.parent) if args.plot else None}
        write_section(args.out, render(results, meta), MARK_BEGIN, MARK_END)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
