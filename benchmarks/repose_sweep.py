"""A friction sweep of the angle of repose in one compiled program (a worked
example): the quick column collapse (`scenarios/column_collapse.py`: 250 sand grains packed in a
4 cm column, sand-fast nets) is packed once; then the gate is removed and `--members` copies
collapse at once, one friction coefficient each (pairs and walls alike), by
`jaxdem.ensemble.ensemble` over `Simulation.rollout`. Each member's angle of repose comes from a
line fitted to its free surface, as the scenario does. With `--sequential` the same members
also run one by one through the same compiled rollout, for the throughput comparison.

    python benchmarks/repose_sweep.py --out out/repose_sweep.json
"""

from __future__ import annotations

import argparse
import json
import os
import time
from dataclasses import replace
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np


def packed_column(nets: str, log=print):
    """The quick column collapse's Simulation after its packing stage, gate removed."""
    from jaxdem.contact.table import without_fallback
    from jaxdem.nets import load_nets
    from scenarios import column_collapse, packing
    from scenarios.common import config

    cfg = config(column_collapse.PRESETS, "quick", "neural", nets, seed=0)
    sim, shapes = packing.build(cfg, "neural", load_nets(nets))
    sim.model = replace(sim.model, table=without_fallback(sim.model.table))  # pure JAX rollouts
    t0 = time.perf_counter()
    sim.run(int(round(cfg["duration"] / cfg["dt"])), chunk=cfg["every"], log=lambda *_: None)
    log(f"packed {cfg['n']} grains in {time.perf_counter() - t0:.0f} s")
    sim.remove_wall(column_collapse.GATE)
    return sim, shapes, cfg


def repose(shapes, model, x, q) -> dict:
    from jaxdem import analysis
    from scenarios.packing import D_EQ

    x, q = np.asarray(x), np.asarray(q)
    top = analysis.tops(shapes, np.asarray(model.species), np.asarray(model.d_eq), x, q)
    fit = analysis.repose_angle(x[:, 0], top, bin_width=D_EQ)
    return {"repose_angle_deg": float(fit["angle_deg"]), "height": float(top.max()),
            "front": float(x[:, 0].max())}


def sweep(members: int, mu_min: float, mu_max: float, collapse: float, nets: str,
          sequential: bool, log=print) -> dict:
    from jaxdem.ensemble import ensemble

    with jax.enable_x64(True):
        sim, shapes, cfg = packed_column(nets, log)
        steps = int(round(collapse / cfg["dt"]))
        mus = jnp.linspace(mu_min, mu_max, members)
        # buffers and the neighbour domain are sized by a forward run of the lowest friction,
        # whose grains spread the farthest
        sim.model = sim.model.set(mu=mus[0], wall_mu=mus[0])
        run = sim.rollout(steps, remat=False, log=log)
        model, state = sim.model, sim.state
        batched = jax.jit(lambda m, s: ensemble(run, m, s, mu=mus, wall_mu=mus))
        t0 = time.perf_counter()
        final = jax.block_until_ready(batched(model, state))
        t_first = time.perf_counter() - t0
        t0 = time.perf_counter()
        final = jax.block_until_ready(batched(model, state))
        t_ens = time.perf_counter() - t0
        rows = [{"mu": float(mus[k]), **repose(shapes, model, final.x[k], final.q[k]),
                 "overflow": bool(final.stats["overflow"][k])} for k in range(members)]
        t_seq = None
        if sequential:
            single = jax.jit(lambda m, s: run(m, s))
            one = lambda k: single(model.set(mu=mus[k], wall_mu=mus[k]), state)  # noqa: E731
            jax.block_until_ready(one(0).x)  # compile
            t0 = time.perf_counter()
            for k in range(members):
                jax.block_until_ready(one(k).x)
            t_seq = time.perf_counter() - t0
    return {"members": members, "n": cfg["n"], "steps": steps, "dt": cfg["dt"], "nets": nets,
            "rows": rows, "ensemble_seconds": t_ens, "ensemble_first_call_seconds": t_first,
            "sequential_seconds": t_seq,
            "speedup": None if t_seq is None else t_seq / t_ens, "date": time.strftime("%Y-%m-%d")}


def plot(res: dict, png: Path) -> Path:
    import matplotlib.pyplot as plt

    mu = [r["mu"] for r in res["rows"]]
    fig, ax = plt.subplots(figsize=(4.5, 3.2))
    ax.plot(mu, [r["repose_angle_deg"] for r in res["rows"]], "o-")
    ax.set_xlabel("friction coefficient mu (pairs and walls)")
    ax.set_ylabel("angle of repose (deg)")
    ax.set_title(f"{res['members']} collapses in one program, {res['n']} grains")
    fig.tight_layout()
    fig.savefig(png, dpi=120)
    plt.close(fig)
    return png


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--members", type=int, default=4)
    ap.add_argument("--mu-min", type=float, default=0.1)
    ap.add_argument("--mu-max", type=float, default=0.7)
    ap.add_argument("--collapse", type=float, default=0.5, help="seconds after the gate opens")
    ap.add_argument("--nets", default="sand-fast")
    ap.add_argument("--sequential", action="store_true", help="also time the members one by one")
    ap.add_argument("--out", default="out/repose_sweep.json")
    a = ap.parse_args()
    res = sweep(a.members, a.mu_min, a.mu_max, a.collapse, a.nets, a.sequential)
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    res["plot"] = str(plot(res, out.with_suffix(".png")))
    tmp = out.with_suffix(".tmp")
    tmp.write_text(json.dumps(res, indent=1))
    os.replace(tmp, out)
    for r in res["rows"]:
        print(f"mu {r['mu']:.2f}: repose {r['repose_angle_deg']:.1f} deg, height {r['height']:.4f} m, "
              f"front {r['front']:.4f} m{' (overflowed)' if r['overflow'] else ''}")
    print(f"ensemble {res['ensemble_seconds']:.1f} s"
          + ("" if res["speedup"] is None else
             f", one by one {res['sequential_seconds']:.1f} s: speedup {res['speedup']:.2f}"))


if __name__ == "__main__":
    main()
