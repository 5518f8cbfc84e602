#!/usr/bin/env python
"""How much the angle of repose depends on how it is fitted: the saved final state of each
column-collapse run given (its `checkpoint/`) measured by the scenarios' fit (a least-squares
line through the highest grain tops binned by d_eq along the run-out, between 15 % and 85 % of
the pile's height) and by the variants a paper might use: other height windows, other bin
widths, and the crest-to-toe line atan(H / L). Writes a marked section of the markdown file.

    python benchmarks/repose_fit.py --json out/repose_fit.json --out docs/REPRODUCTION.md \
        runs/collapse_column_exact runs/collapse_column_quadrature
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from common import add_results_args, heading, load_results, report, save_json
from scenarios.packing import D_EQ

MARK_BEGIN, MARK_END = "<!-- repose_fit:start -->", "<!-- repose_fit:end -->"
FITS = (  # (label, window lo, window hi, bin width in d_eq)
    ("scenario fit: 15–85 % of the height, bins of d_eq", 0.15, 0.85, 1.0),
    ("window 0–100 %", 0.0, 1.0, 1.0),
    ("window 25–75 %", 0.25, 0.75, 1.0),
    ("bins of d_eq / 2", 0.15, 0.85, 0.5),
    ("bins of 2 d_eq", 0.15, 0.85, 2.0),
)


def final_tops(run: Path, cfg: dict) -> tuple[np.ndarray, np.ndarray]:
    """(x along the run-out, highest point of each grain) of a run's saved state."""
    import jax
    import orbax.checkpoint as ocp

    import scenarios.common as sc
    from jaxdem import analysis

    with jax.enable_x64(True):
        raw = ocp.StandardCheckpointer().restore((run / "checkpoint" / "state").resolve())
    x, q = np.asarray(raw["x"]), np.asarray(raw["q"])
    if cfg.get("fraction_b", 0.0):
        raise ValueError(f"{run}: one species of grain only")
    shape = sc.grain_species(cfg)[0][0]
    top = analysis.tops([shape], np.zeros(len(x), int), np.full(len(x), D_EQ), x, q)
    return x[:, 0], top


def angles(run: Path) -> dict:
    """The run's angle of repose by every fit of FITS and by the crest-to-toe line."""
    from jaxdem import analysis

    cfg = json.loads((run / "metrics.json").read_text())
    x, top = final_tops(run, cfg)
    out = {"run": str(run), "backend": cfg["backend"],
           "nets": cfg["nets"] if cfg["backend"] == "neural" else None, "kt": cfg["kt"],
           "t": float(cfg["collapse"]), "n": len(x), "metrics_angle": cfg["repose_angle_deg"]}
    fits = {label: analysis.repose_angle(x, top, bw * D_EQ, lo, hi) for label, lo, hi, bw in FITS}
    out["fits"] = {label: f["angle_deg"] for label, f in fits.items()}
    out["points"] = {label: int(np.sum(f["fit"])) for label, f in fits.items()}
    first = out["fits"][FITS[0][0]]
    if abs(first - out["metrics_angle"]) > 1e-6:
        raise ValueError(f"{run}: its checkpoint is not the state its metrics measured "
                         f"({first:.2f}° against {out['metrics_angle']:.2f}°): rerun the run to its end")
    out["fits"]["crest to toe: atan(H / L)"] = float(np.degrees(np.arctan(top.max() / x.max())))
    out["points"]["crest to toe: atan(H / L)"] = 2
    return out


def label(r: dict) -> str:
    """Column heading: model, k_t where it is not the default, and time after the gate."""
    kt = "" if r["kt"] == 3e9 else f", k_t {r['kt']:.0e}"
    return f"{r['nets'] or r['backend']}{kt}, {r['t']:g} s"


def render(r: dict, command: str) -> str:
    rows = r["rows"]
    fits = list(rows[0]["fits"])
    lines = heading(MARK_BEGIN, "### The angle of repose by other fits", command) + [
        f"Each run's saved final state ({', '.join(sorted({str(x['n']) for x in rows}))} "
        "grains). The first row is the angle the scenarios report; the crest-to-toe line "
        "rises by the highest grain top over the farthest grain's distance from the back wall. "
        "In brackets: the profile points the line is fitted to.", "",
        "| fit | " + " | ".join(label(x) for x in rows) + " |",
        "|---|" + "---|" * len(rows)]
    lines += [f"| {f} | " + " | ".join(f"{x['fits'][f]:.1f}° ({x['points'][f]})" for x in rows) + " |"
              for f in fits]
    return "\n".join(lines + ["", MARK_END]) + "\n"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", nargs="+", type=Path, help="column-collapse run folders with a checkpoint")
    add_results_args(ap)
    args = ap.parse_args()
    r = load_results(args.json)
    r["rows"] = [angles(run) for run in args.runs]
    save_json(args.json, r)
    report(args.out, r, render, MARK_BEGIN, MARK_END)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
