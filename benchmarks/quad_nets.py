#!/usr/bin/env python
"""Nets that correct the ray quadrature (`jaxdem train --quad K`) against manifold3d and against
their own quadrature: `jaxdem bench fidelity` on dense states, the held-out poses of the paper's
and the shallow sampler scored with and without the MLP, and `jaxdem bench cundall` beside the
other sand tiers, one after another in this run; each bench in a fresh process, results kept in
--json as they come (an interrupted run resumes); writes the marked section of
docs/BENCHMARKS.md.

    python benchmarks/quad_nets.py --json out/quad_nets.json --out docs/BENCHMARKS.md \
        [--nets sand-quad sand-fast-quad] [--states packed settled collapse triaxial] \
        [--speed sand-fast sand sand-fast-patch sand-fast-quad sand-patch sand-quad] \
        [--backends quadrature_fast] \
        [--parts fidelity poses cundall]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from common import (add_results_args, audit_table, band_table, fmt, heading, jaxdem_bench, keep,
                    load_results, report)

MARK_BEGIN, MARK_END = "<!-- quad-nets:start -->", "<!-- quad-nets:end -->"
TEST_SETS = {"paper": "data/sand400_pp_t1001", "shallow": "data/sand400_pp_shallow_t1002"}


def poses(nets: str, data: str) -> dict:
    """The pp nets on a dataset's poses, and their quadrature estimate alone (the MLP's output
    zero): accuracy of the nets' contact verdict (classifier or rays), and on the true contacts mean MAE (the paper's
    Fig. 14 measure), volume error and force error (F ~ V A)."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from jaxdem.data import load_dataset
    from jaxdem.nets import load_nets
    from jaxdem.nets.training import evaluate, features

    net, ds = load_nets(nets).nets["pp"], load_dataset(Path(data))
    c = ds.outputs["flag"].astype(bool)
    f = jnp.asarray(features(net, ds.inputs[c]))
    V, A = ds.outputs["volume"][c], ds.outputs["area"][c]
    truth = np.concatenate([V[:, None], A[:, None], ds.outputs["point"][c],
                            ds.outputs["normal"][c]], 1)

    def scores(y: np.ndarray) -> dict:
        v, a = np.square(np.maximum(y[:, 0], 0)), np.square(np.maximum(y[:, 1], 0))
        n = y[:, 5:8] / np.maximum(np.linalg.norm(y[:, 5:8], axis=1, keepdims=True), 1e-12)
        got = np.concatenate([v[:, None], a[:, None], y[:, 2:5], n], 1)
        return {"mae_mean": float(np.mean(np.abs(got - truth))),
                "volume_error": float(np.abs(v - V).sum() / V.sum()),
                "force_error": float(np.abs(v * a - V * A).sum() / (V * A).sum())}

    full = np.asarray(jax.jit(lambda x: net.regressor(x) + net.baseline(x))(f))
    alone = np.asarray(jax.jit(net.baseline)(f))
    return {"nets": nets, "data": data, "accuracy": evaluate(net, ds)["accuracy"],
            "contacts": int(c.sum()), "net": scores(full), "quadrature": scores(alone)}


def jobs(nets: list[str], states: list[str], speed: list[str], backends: list[str],
         threads: int) -> dict:
    """key -> (kind, arguments), in the order they run."""
    t = ["--threads", str(threads)]
    out = {f"fidelity/{n}/{s}": ("bench", ["fidelity", "--nets", n, "--state", s, *t])
           for s in states for n in nets}
    out.update({f"poses/{n}/{k}": ("poses", [n, d]) for n in nets for k, d in TEST_SETS.items()})
    out.update({f"cundall/{n}": ("bench", ["cundall", "--nets", n, "--steps", "100",
                                           "--repeats", "3", *t]) for n in speed})
    out.update({f"cundall/{b}": ("bench", ["cundall", "--backend", b, "--steps", "100",
                                           "--repeats", "3", *t]) for b in backends})
    return out


def render(results: dict, command: str) -> str:
    fid = {k: v for k, v in results.items() if k.startswith("fidelity/")}
    pos = {k: v for k, v in results.items() if k.startswith("poses/")}
    cun = {k.split("/")[1]: v for k, v in results.items() if k.startswith("cundall/")}
    lines = heading(MARK_BEGIN, "## Nets that correct the ray quadrature", command) + [
        "Regressors whose features include the ray quadrature's estimate of their targets on a "
        "K × K grid over the lens, and whose output is that estimate plus the MLP's "
        "(docs/PHYSICS.md §4, \"Quadrature features\"): `sand-quad` lets the rays decide "
        "contact, `sand-fast-quad` keeps the `sand-fast` classifier. Audited "
        "against manifold3d on dense states as in \"The nets against exact geometry on dense "
        "states\" above.", ""] + audit_table(fid.values())
    if fid:
        lines += ["", "By overlap depth (units of d_eq):", ""]
        lines += band_table(fid, ("nets", "state"), lambda r: f"{r['nets']} | {r['state']}")
    if pos:
        lines += ["", "On held-out poses (`" + "`, `".join(TEST_SETS.values()) + "`): the "
                  "accuracy of the nets' contact verdict on all poses (the classifier's, or the rays' for nets "
                  "that detect by rays); on the true contacts the mean MAE of V, "
                  "A, point and normal, and the summed volume and force errors, of the nets and "
                  "of their quadrature estimate alone (the MLP's output zero):", "",
                  "| nets | poses | accuracy | mean MAE: nets / quadrature | volume error: nets / "
                  "quadrature | force error: nets / quadrature |", "|---|---|---|---|---|---|"]
        for key, r in pos.items():
            n, q = r["net"], r["quadrature"]
            lines.append(f"| {r['nets']} | {key.split('/')[2]} | {r['accuracy']:.2f} % | "
                         f"{n['mae_mean']:.2e} / {q['mae_mean']:.2e} | {fmt(n['volume_error'])} / "
                         f"{fmt(q['volume_error'])} | {fmt(n['force_error'])} / "
                         f"{fmt(q['force_error'])} |")
    if cun:
        lines += ["", "Speed on the cached 2400-grain packing (`jaxdem bench cundall --nets NETS "
                  "--steps 100 --repeats 3`, or `--backend BACKEND` for a contact model without "
                  "nets; median, one after another in this run):", "",
                  "| nets / backend | Cundall | ratio to the first | contacts per grain |",
                  "|---|---|---|---|"]
        first = next(iter(cun.values()))["cundall"]
        for name, r in cun.items():
            lines.append(f"| {name} | {r['cundall']:.3g} | {r['cundall'] / first:.3f} | "
                         f"{r['contacts_per_particle']:.2f} |")
    return "\n".join(lines + ["", MARK_END]) + "\n"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--nets", nargs="+", default=["sand-quad", "sand-fast-quad"])
    ap.add_argument("--states", nargs="+", default=["packed", "settled", "collapse", "triaxial"])
    ap.add_argument("--speed", nargs="+", default=["sand-fast", "sand", "sand-fast-patch",
                                                   "sand-fast-quad", "sand-patch", "sand-quad"])
    ap.add_argument("--backends", nargs="*", default=["quadrature_fast"],
                    help="contact models without nets timed beside them")
    ap.add_argument("--parts", nargs="+", default=["fidelity", "poses", "cundall"],
                    choices=["fidelity", "poses", "cundall"], help="which measurements to run")
    add_results_args(ap)
    args = ap.parse_args()
    results = load_results(args.json)
    for key, (kind, argv) in jobs(args.nets, args.states, args.speed, args.backends,
                                  args.threads).items():
        if key.split("/")[0] in args.parts:
            keep(results, key, lambda: jaxdem_bench(*argv) if kind == "bench" else poses(*argv),
                 args.json, lambda r: {k: v for k, v in r.items() if k != "bands"})
    report(args.out, results, render, MARK_BEGIN, MARK_END)
    return 0


if __name__ == "__main__":
    sys.exit(main())
