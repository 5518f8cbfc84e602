#!/usr/bin/env python
"""Ray quadrature against manifold3d and the nets: `jaxdem bench fidelity --backend quadrature`
on each dense state, `jaxdem bench cundall` of the quadrature beside the nets' tiers in the same
run, and `jaxdem bench energy --contact quadrature` beside the regressor; each in a fresh
process, results kept in --json as they come (an interrupted run resumes); writes the marked
section of docs/BENCHMARKS.md.

    python benchmarks/quadrature.py --json out/quadrature.json --out docs/BENCHMARKS.md \
        [--states packed settled collapse triaxial] [--nets sand-fast sand sand-patch]

It also scores both quadratures on the held-out poses of the paper's sampler (the nets' Fig. 14
test set, `jaxdem dataset --shape sand --kind pp --samples 10000 --seed 1001`, made if absent):
accuracy and the mean MAE of V, A, point and normal on the true contacts, as the nets are
scored (`jaxdem.nets.training.evaluate`).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

from common import (add_results_args, band_table, fmt, heading, jaxdem_bench, keep, load_results,
                    save_json, write_results)

MARK_BEGIN, MARK_END = "<!-- quadrature:start -->", "<!-- quadrature:end -->"


TEST_SET = ["--shape", "sand", "--kind", "pp", "--samples", "10000", "--seed", "1001"]


def paper_poses(data: Path, backend: str) -> dict:
    """Accuracy (%) and MAE of a quadrature kernel on a pp dataset's poses, in the unit frame:
    the fields of `evaluate` (the point compared as the line of action's foot nearest A's
    centroid, the dataset's convention)."""
    import jax.numpy as jnp
    import numpy as np

    from jaxdem.contact import quadrature as Q
    from jaxdem.contact.quadrature_kernels import QuadratureFastPair, QuadraturePair
    from jaxdem.data import load_dataset
    from jaxdem.nets.training import MAE_FEATURES
    from jaxdem.quaternions import quat_to_matrix

    if not data.exists():
        subprocess.run([sys.executable, "-m", "jaxdem.cli", "dataset", *TEST_SET, "--out",
                        str(data), "--quiet"], check=True)
    ds = load_dataset(data)
    rays = {"quadrature": QuadraturePair, "quadrature_fast": QuadratureFastPair}[backend].rays
    t = jnp.asarray(Q.rho_table(ds.shape, rays.table))
    p = jnp.asarray(ds.inputs, jnp.float32)
    rot = quat_to_matrix(p[:, 3:7] / jnp.linalg.norm(p[:, 3:7], axis=-1, keepdims=True))
    c, h, near = Q.chunked(lambda x, r: Q.lens(x, r, t, t, rays), p[:, :3], rot)
    f = {k: np.asarray(v, np.float64) for k, v in Q.chunked(
        lambda x, cc, hh: Q.fields(x, cc, hh, t, t, rays), p, c, h).items()}
    flag = (f["volume"] > 0) & np.asarray(near)
    lab = np.asarray(ds.outputs["flag"], bool)
    n = f["normal"]
    foot = f["point"] - np.sum(f["point"] * n, 1, keepdims=True) * n
    truth = {"volume": ds.outputs["volume"], "area": ds.outputs["area"]}
    got = {"volume": np.where(flag, f["volume"], 0.0), "area": np.where(flag, f["area"], 0.0)}
    for j, a in enumerate("xyz"):
        truth[f"point_{a}"], got[f"point_{a}"] = ds.outputs["point"][:, j], foot[:, j]
        truth[f"normal_{a}"], got[f"normal_{a}"] = ds.outputs["normal"][:, j], n[:, j]
    mae = {k: float(np.mean(np.abs(got[k][lab] - truth[k][lab]))) for k in MAE_FEATURES["pp"]}
    fe = truth["volume"] * truth["area"] * lab
    return {"backend": backend, "samples": int(len(lab)), "contacts": int(lab.sum()),
            "accuracy": float(np.mean(flag == lab) * 100.0),
            "mae_mean": float(np.mean(list(mae.values()))), "mae": mae,
            "volume_error": float(np.abs(got["volume"] - truth["volume"] * lab).sum()
                                  / (truth["volume"] * lab).sum()),
            "force_error": float(np.abs(got["volume"] * got["area"] - fe).sum() / fe.sum())}


def jobs(states: list[str], nets: list[str], threads: int, steps: int, repeats: int) -> dict:
    """key -> bench arguments, in the order they run."""
    t = ["--threads", str(threads)]
    out = {f"fidelity/{s}": ["fidelity", "--backend", "quadrature", "--state", s, *t]
           for s in states}
    out.update({f"fidelity_fast/{s}": ["fidelity", "--backend", "quadrature_fast", "--state", s,
                                       *t] for s in states})
    timing = ["--steps", str(steps), "--repeats", str(repeats), *t]
    out["cundall/quadrature"] = ["cundall", "--backend", "quadrature", *timing]
    out["cundall/quadrature_fast"] = ["cundall", "--backend", "quadrature_fast", *timing]
    out.update({f"cundall/{n}": ["cundall", "--nets", n, *timing] for n in nets})
    for contact in ("quadrature", "regressor", "potential"):
        out[f"energy/{contact}"] = ["energy", "--contact", contact, "--steps", "6000"]
    return out


def render(results: dict, command: str) -> str:
    fid = {k: v for k, v in results.items() if k.startswith("fidelity")}
    cun = {k.split("/")[1]: v for k, v in results.items() if k.startswith("cundall/")}
    ene = {k.split("/")[1]: v for k, v in results.items() if k.startswith("energy/")}
    pap = {k.split("/")[1]: v for k, v in results.items() if k.startswith("paper/")}
    lines = heading(MARK_BEGIN, "## Ray quadrature: the overlap integrated on the direction "
                                "tables, against exact geometry", command) + [
        "`Simulation(backend=\"quadrature\")` (`jaxdem/contact/quadrature.py`): the overlap "
        "volume integrated along rays from the object grain's centroid, where each ray leaves "
        "A (its table) and enters B (Newton's method on B's table), over a coarse grid that "
        "finds the lens and a fine grid over it; S and G are the volume's exact derivatives, "
        "so force and moment are the gradient of 1/2 k_n V^2; walls by mesh clipping. No "
        "training. Audited as the nets are (the section above): every candidate pair and "
        "wall row of each state against manifold3d.", "",
        "`quadrature_fast` is the same on a 12 × 12 fine grid.", "",
        "| backend | state | candidates | flag error | volume error | force error | grain pairs / "
        "walls force error | normal error (deg) |", "|---|---|---|---|---|---|---|---|"]
    for r in fid.values():
        walls = fmt(r["pb"]["force_error"]) if "pb" in r else "–"
        lines.append(f"| {r['backend']} | {r['state']} | {r['candidates']} | "
                     f"{r['flag_error']:.4f} | "
                     f"{fmt(r['volume_error'])} | **{fmt(r['force_error'])}** | "
                     f"{fmt(r['pp']['force_error'])} / {walls} | {fmt(r['normal_error_deg'], 2)} |")
    lines += ["", "By overlap depth (units of d_eq):", ""]
    lines += band_table(fid, ("backend", "state"), lambda r: f"{r['backend']} | {r['state']}")
    if cun:
        base = cun.get("sand-fast", {}).get("cundall")
        lines += ["", "Speed on the cached 2400-grain packing (`jaxdem bench cundall`, median of "
                      "the repeats, one after another in this run):", "",
                  "| contact model | Cundall | ratio to sand-fast | contacts per grain |",
                  "|---|---|---|---|"]
        for name, r in cun.items():
            ratio = f"{r['cundall'] / base:.3f}" if base else "–"
            label = name if name.startswith("quadrature") else f"nets {name}"
            lines.append(f"| {label} | {r['cundall']:.3g} | {ratio} | "
                         f"{r['contacts_per_particle']:.2f} |")
    if pap:
        lines += ["", "On the held-out poses of the paper's sampler (10,000 sand poses, seed 1001, "
                      "centre distances spread from inner-sphere to bounding-sphere tangency, so "
                      "mostly deep overlaps), scored as the nets are (accuracy; mean MAE of V, A, "
                      "point and normal over the true contacts, unit frame); the shipped nets' "
                      "scores are in \"Shipped contact nets against the paper\":", "",
                  "| backend | accuracy | mean MAE | MAE of V / A | volume error | force error |",
                  "|---|---|---|---|---|---|"]
        for name, r in pap.items():
            lines.append(f"| {name} | {r['accuracy']:.2f} % | {r['mae_mean']:.2e} | "
                         f"{r['mae']['volume']:.2e} / {r['mae']['area']:.2e} | "
                         f"{r['volume_error']:.3f} | {r['force_error']:.3f} |")
    if ene:
        lines += ["", "Energy in the undamped, frictionless collision of 27 grains (`jaxdem bench "
                      "energy --steps 6000`: the grains meet and part):", "",
                  "| contact model | energy drift | largest deviation on the way |",
                  "|---|---|---|"]
        for name, r in ene.items():
            lines.append(f"| {name} | {r['energy_drift']:.2e} | {r['max_deviation']:.2e} |")
    lines += ["", MARK_END]
    return "\n".join(lines) + "\n"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--states", nargs="+", default=["packed", "settled", "collapse", "triaxial"])
    ap.add_argument("--nets", nargs="+", default=["sand-fast", "sand", "sand-patch"])
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--data", type=Path, default=Path("data/sand400_pp_t1001"),
                    help="the paper sampler's held-out sand poses (made if absent)")
    add_results_args(ap)
    args = ap.parse_args()
    results = load_results(args.json)
    for backend in ("quadrature", "quadrature_fast"):
        if f"paper/{backend}" not in results:
            results[f"paper/{backend}"] = paper_poses(args.data, backend)
            print(f"paper/{backend}", results[f"paper/{backend}"]["mae_mean"], flush=True)
            save_json(args.json, results)
    for key, cmd in jobs(args.states, args.nets, args.threads, args.steps, args.repeats).items():
        keep(results, key, lambda: jaxdem_bench(*cmd), args.json, lambda r: {
            k: v for k, v in r.items() if k in ("force_error", "cundall", "energy_drift")})
    write_results(args.out, results, render, MARK_BEGIN, MARK_END)
    return 0


if __name__ == "__main__":
    sys.exit(main())
