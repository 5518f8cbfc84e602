#!/usr/bin/env python
"""Cundall numbers of the neural and exact backends side by side (one run of this script, each
configuration in its own `jaxdem bench cundall` process so that --threads takes effect), and a
profile of where a neural step's time goes. Writes a section of docs/BENCHMARKS.md.

    python benchmarks/cundall.py --out docs/BENCHMARKS.md [--neural-steps 200] [--exact-steps 5]
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import statistics
import subprocess
import sys
import time
from pathlib import Path

from common import machine, write_section

ROOT = Path(__file__).resolve().parents[1]
MARK_BEGIN, MARK_END = "<!-- cundall:begin -->", "<!-- cundall:end -->"
PAPER = {"neural/exact at 400 vertices": "4.25-5.73 (Table 2, 32 cores)",
         "neural/exact at 5000 vertices": "72.17 (Fig. 29, 1 core)",
         "NetDEM Cundall number": "5.25e4 (32 cores)"}


def bench(backend: str, vertices: int, steps: int, threads: int, nets: str | None) -> dict:
    cmd = [sys.executable, "-m", "jaxdem.cli", "bench", "cundall", "--backend", backend,
           "--vertices", str(vertices), "--steps", str(steps), "--threads", str(threads), "--json"]
    if nets:
        cmd += ["--nets", nets]
    out = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
    if out.returncode:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{out.stderr[-3000:]}")
    row = json.loads(out.stdout.strip().splitlines()[-1])
    row["command"] = "jaxdem " + " ".join(cmd[3:])
    return row


def _median_time(fn, *args, reps: int = 7) -> float:
    import jax

    jax.block_until_ready(fn(*args))
    times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def profile(nets: str | None) -> dict:
    """Median seconds of the pieces of one neural step on the packed state (all threads)."""
    import jax
    import jax.numpy as jnp
    from flax import nnx

    from jaxdem.scenes.packed import packed_simulation
    from jaxdem.contact.buffer import compact
    from jaxdem.contact.neural import relative_pose
    from jaxdem.engine.rigid import angular_velocity
    from jaxdem.engine.step import evaluate, pair_forces, step, wall_forces

    sim = packed_simulation("neural", 2400, 400, 2, nets=nets)
    with jax.enable_x64(True):
        m, s, nb, caps = sim.model, sim.state, sim.nbrs, sim.caps
        omega = angular_velocity(s.q, s.pi, m.inertia)
        kern = m.table.pair[0]
        net = nnx.merge(getattr(kern, "primary", kern).graphdef, m.pp_params[0])
        cap = dict(caps)
        i, j = nb.idx[0], nb.idx[1]
        ok = (i < m.n) & (j < m.n)
        i, j = jnp.where(ok, i, 0), jnp.where(ok, j, 0)
        cand = ok & (jnp.linalg.norm(s.x[j] - s.x[i], axis=-1) < m.r_bound[i] + m.r_bound[j])
        _, at, _ = compact(cand, cap["candidates"])
        rel, q_rel = relative_pose(s.x[i][at], s.q[i][at], s.x[j][at], s.q[j][at], m.d_eq[i][at])
        pose = jnp.concatenate([rel, q_rel], -1).astype(jnp.float32)
        feats = net.features(pose, patch=False)
        c = cap["contacts"]
        steps = 50
        scan = jax.jit(lambda st, n_: jax.lax.scan(
            lambda c, _: (step(m, *c, caps)[:2], None), (st, n_), None, length=steps)[0])
        t = {
            "step, in a scan of 50 (per step)": _median_time(scan, s, nb, reps=5) / steps,
            "step, one jitted call": _median_time(jax.jit(lambda st, n_: step(m, st, n_, caps)), s, nb),
            "neighbour list check": _median_time(jax.jit(lambda x, n_: n_.update(x)), s.x, nb),
            "neighbour list rebuild": _median_time(
                jax.jit(lambda x, n_: n_.update(x + sim.skin)), s.x, nb),
            "evaluate (all forces)": _median_time(jax.jit(lambda st, n_: evaluate(m, st, n_, caps)), s, nb),
            "pair forces": _median_time(jax.jit(lambda st, idx: pair_forces(m, st, idx, omega, cap)), s, nb.idx),
            "wall forces": _median_time(jax.jit(lambda st: wall_forces(m, st, omega, cap)), s),
            "features (candidate buffer)": _median_time(jax.jit(lambda x: net.features(x, patch=False)), pose),
            "classifier (candidate buffer)": _median_time(jax.jit(lambda f: net.log_probs(f)), feats),
            "patch features (contact buffer)": _median_time(jax.jit(net.with_patch), pose[:c], feats[:c]),
            "regressor (contact buffer)": _median_time(jax.jit(lambda f: net.regress(f)),
                                                       net.with_patch(pose[:c], feats[:c])),
        }
    return {"seconds": t, "caps": cap, "neighbour_slots": int(nb.idx.shape[1]),
            "rebuilds_in_benchmark": "rare: the packing is at rest (rebuild when a grain moves skin/2)"}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default="docs/BENCHMARKS.md")
    ap.add_argument("--json", default="out/cundall.json")
    ap.add_argument("--neural-steps", type=int, default=200)
    ap.add_argument("--exact-steps", type=int, default=5)
    ap.add_argument("--nets", nargs="*", default=[None, "sand-fast"],
                    help="neural nets to time (None: the shipped sand nets)")
    ap.add_argument("--render", action="store_true", help="only rewrite the section from --json")
    ap.add_argument("--vertices", type=int, nargs="*", default=[400, 5000])
    ap.add_argument("--keep", action="store_true",
                    help="keep --json's rows at the vertex counts not measured now (marked earlier)")
    args = ap.parse_args()
    if args.render:
        res = json.loads(Path(args.json).read_text())
        write_section(Path(args.out), render(res["rows"], res["profile"]), MARK_BEGIN, MARK_END)
        return
    rows = []
    if args.keep and Path(args.json).exists():
        old = json.loads(Path(args.json).read_text())["rows"]
        rows = [dict(r, earlier=r.get("earlier") or "earlier run: older step code, cores shared")
                for r in old
                if r["vertices"] not in args.vertices]
    for vertices in args.vertices:
        for threads in (1, 2):
            for nets in args.nets:
                rows.append(bench("neural", vertices, args.neural_steps, threads, nets))
            rows.append(bench("exact", vertices, args.exact_steps if vertices == 400 else
                              max(2, args.exact_steps // 2), threads, None))
            print(json.dumps(rows[-1]), flush=True)
    prof = {n or "sand": profile(n) for n in args.nets}
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps({"rows": rows, "profile": prof}, indent=1))
    write_section(Path(args.out), render(rows, prof), MARK_BEGIN, MARK_END)


def render(rows: list[dict], prof: dict) -> str:
    lines = [MARK_BEGIN, "## Cundall number: neural against exact", "",
             f"`python benchmarks/cundall.py --out docs/BENCHMARKS.md` on {dt.date.today()} "
             f"({machine()}). A dense packing of 2400 sand grains (d_eq 0.01 m, paper parameters, "
             "dt 1e-5 s) in a 0.1 m box, made once by `jaxdem.scenes.packed` and cached; each row "
             "is one `jaxdem bench cundall` process (command below), timed after compilation. "
             "Cundall number = steps x particles / wall second.", "",
             "| backend | nets | vertices | threads | steps | seconds | Cundall | compile s | contacts/particle | run |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['backend']} | {r.get('nets', '') or ''} | {r['vertices']} | {r['threads']} | "
                     f"{r['steps']} | {r['seconds']:.2f} | {r['cundall']:.3g} | "
                     f"{r['compile_seconds']:.1f} | {r['contacts_per_particle']:.2f} | "
                     f"{r.get('earlier') or 'this run'} |")
    lines += ["", "Ratios, same threads and vertices, measured in this run:", ""]
    for v in (400, 5000):
        for t in (1, 2):
            ex = [r for r in rows if r["backend"] == "exact" and r["vertices"] == v and r["threads"] == t]
            for r in rows:
                if r["backend"] == "neural" and r["vertices"] == v and r["threads"] == t and ex:
                    lines.append(f"- {v} vertices, {t} thread(s), nets {r.get('nets') or 'sand'}: "
                                 f"neural / exact = {r['cundall'] / ex[0]['cundall']:.1f}")
    best = max((r for r in rows if r["backend"] == "neural" and r["vertices"] == 400 and
                r["threads"] == 2), key=lambda r: r["cundall"], default=None)
    if best:
        ok = "met" if best["cundall"] >= 2.5e5 else "**missed**"
        lines += ["", f"Target neural >= 2.5e5 on 2 cores (400 vertices): {ok}, best "
                      f"{best['cundall']:.3g} with nets {best.get('nets') or 'sand'}. Where the "
                      "time goes is in the profile below: the nets' features and MLPs on the "
                      "candidate and contact buffers, and the pair bookkeeping around them."]
    lines += ["", "Paper: " + "; ".join(f"{k} {v}" for k, v in PAPER.items()) + ".", "",
              "Commands:", ""] + [f"    {r['command']}" for r in rows]
    for name, p in prof.items():
        lines += ["", f"### Where a neural step's time goes (nets {name}, 2 threads, medians)", "",
                  f"Buffers: candidates {p['caps']['candidates']}, contacts {p['caps']['contacts']}, walls {p['caps']['walls']}; "
                  f"{p['neighbour_slots']} neighbour slots. Rebuilds: {p['rebuilds_in_benchmark']}.", "",
                  "Each piece is one jitted call timed alone, so the pieces carry call overheads "
                  "and do not sum to the step inside a scan (the first row, the real cost).", "",
                  "| piece | ms |", "|---|---|"]
        lines += [f"| {k} | {1e3 * v:.2f} |" for k, v in p["seconds"].items()]
    lines.append(MARK_END)
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    main()
