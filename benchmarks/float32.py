#!/usr/bin/env python
"""float32 against float64, the nets' backend: the 8-grain collision (`jaxdem bench energy`:
energy drift, final positions) and the cached 2400-grain packing (`--steps` steps from the same
state: final positions and speeds; Cundall numbers of both, `jaxdem bench cundall --dtype`, one
process each). Writes a marked section of docs/BENCHMARKS.md.

    python benchmarks/float32.py --json out/float32.json --out docs/BENCHMARKS.md [--nets sand-fast]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys

import numpy as np

from common import add_results_args, heading, load_results, save_json, write_results

MARK_BEGIN, MARK_END = "<!-- float32:start -->", "<!-- float32:end -->"
DTYPES = ("float64", "float32")


def collision(nets: str) -> dict:
    from jaxdem.bench import energy

    return {d: energy("regressor", side=2, steps=3000, nets=nets, dtype=d) for d in DTYPES}


def packing(nets: str, steps: int) -> dict:
    """Final positions and mean speed of the packing after `steps` steps in each dtype."""
    import jax

    from jaxdem.bench import float_type, state_scene

    out = {}
    for d in DTYPES:
        with jax.enable_x64(d == "float64"):
            sim = state_scene("packed", "neural", nets=nets, dtype=d)
            sim.run(steps, chunk=steps, log=lambda *_: None)
            assert sim.state.x.dtype == float_type(d)
            out[d] = {"x": np.asarray(sim.state.x, np.float64),
                      "speed": float(np.mean(np.linalg.norm(np.asarray(sim.state.v), axis=-1)))}
    return {"steps": steps, "max_position_difference": float(np.max(np.abs(
        out["float32"]["x"] - out["float64"]["x"]))),
            "mean_speed": {d: out[d]["speed"] for d in DTYPES}}


def cundall(nets: str, dtype: str, threads: int) -> float:
    cmd = [sys.executable, "-m", "jaxdem.cli", "bench", "cundall", "--backend", "neural",
           "--nets", nets, "--steps", "100", "--dtype", dtype, "--threads", str(threads), "--json"]
    out = subprocess.run(cmd, capture_output=True, text=True)
    if out.returncode:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{out.stderr[-3000:]}")
    return float(json.loads(out.stdout.strip().splitlines()[-1])["cundall"])


def render(r: dict, command: str) -> str:
    c, p = r["collision"], r["packing"]
    dx = np.max(np.abs(np.array(c["float32"]["final_x"]) - np.array(c["float64"]["final_x"])))
    lines = heading(MARK_BEGIN, "## float32 against float64", command) + [
        f"Nets `{r['nets']}`. Collision: the undamped 8-grain collision scene "
        "(`jaxdem bench energy --contact regressor --dtype D`, 3000 steps of 1e-5 s, grains of "
        f"1 cm). Packing: the cached 2400-grain packing, {p['steps']} steps from the same state "
        "in each type. Cundall: `jaxdem bench cundall --backend neural --dtype D --steps 100`, "
        "one process each, one after the other.", "",
        "| measure | float64 | float32 |", "|---|---|---|",
        f"| collision energy drift | {c['float64']['energy_drift']:.4e} | "
        f"{c['float32']['energy_drift']:.4e} |",
        f"| collision final positions, largest difference (m) | – | {dx:.2e} |",
        f"| packing final positions, largest difference (m) | – | "
        f"{p['max_position_difference']:.2e} |",
        f"| packing mean speed after the steps (m/s) | {p['mean_speed']['float64']:.3e} | "
        f"{p['mean_speed']['float32']:.3e} |",
        f"| Cundall number (2400 grains) | {r['cundall']['float64']:.3g} | "
        f"{r['cundall']['float32']:.3g} |", "", MARK_END]
    return "\n".join(lines) + "\n"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--nets", default="sand-fast")
    ap.add_argument("--steps", type=int, default=500)
    add_results_args(ap)
    args = ap.parse_args()
    r = load_results(args.json)
    r["nets"] = args.nets
    if "collision" not in r:
        r["collision"] = collision(args.nets)
        save_json(args.json, r)
    if "packing" not in r:
        r["packing"] = packing(args.nets, args.steps)
        save_json(args.json, r)
    r.setdefault("cundall", {})
    for d in DTYPES:
        if d not in r["cundall"]:
            r["cundall"][d] = cundall(args.nets, d, args.threads)
            save_json(args.json, r)
    print(json.dumps({k: v for k, v in r.items() if k != "collision"}))
    write_results(args.out, r, render, MARK_BEGIN, MARK_END)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
