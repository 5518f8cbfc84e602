"""Creep of a settled packing with each contact model: the paper's Sec. 4.2
finds the neural contact forces fluctuating, with the COV of the mean contact force about 20
times the exact code's. Here the cached settled packing of n sand grains (`scenes/packed.py`)
runs with the paper's parameters (kn 1e14, kt 1e5, mu 0.3, c 0.7, dt 1e-5 s) under each model:
exact geometry, the regressor nets (sand-fast) and the potential net (sand-potential, whose wall
nets are sand-fast's size). The packing first settles `--presettle` steps more with the
potential net (the cache predates the contact point's fix, and its grains now roll); from there
each model settles `--settle` steps into its own equilibrium,
then the mean grain-grain normal force is sampled every 100 steps over `--steps`: its COV, the
mean grain speed (the creep) and the drift of the mean height, over the whole window and over
its last `--tail` fraction (a packing that comes to rest has settled there: what is left is
the contact model's own noise); the time per step.

    python benchmarks/creep.py --presettle 30000 --settle 5000 --steps 100000 --out out/creep_1s.json

Each model's series is checkpointed every 2000 steps (next to --out, with the state): rerunning
the same command reads finished series back and resumes an unfinished one. The series are
plotted next to --out (.png).
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import jax
import numpy as np

DT, EVERY = 1e-5, 100  # the paper's step (s); steps between samples
MODELS = {"exact": ("exact", None), "regressor": ("neural", "sand-fast"),
          "potential": ("neural", "sand-potential")}


def simulation(model: str, x, q, side: float):
    """The packing (positions x, quaternions q) in its box, with the paper's parameters."""
    from jaxdem.engine import Scene, Simulation
    from jaxdem.nets import load_nets
    from jaxdem.shapes import sand

    backend, nets = MODELS[model]
    sc = Scene.paper(gravity=(0.0, 0.0, -9.81))
    sc.add_box((0.0, 0.0, 0.0), (side, side, 10 * side))
    sc.add_particles(sand(400), 0.01, x, q)
    return Simulation(sc, dt=DT, backend=backend, nets=nets and load_nets(nets), workers=2)


def presettled(n: int, side: float, steps: int) -> dict:
    """The cached packing (`scenes/packed.py`), settled `steps` more with the potential net
    (its grains now roll, and re-settle): the common start of every model."""
    from jaxdem.scenes.packed import packed_grains

    p = packed_grains(n=n, d_eq=0.01, side=side)
    with jax.enable_x64(True):
        sim = simulation("potential", p["x"], p["q"], p["side"])
        if steps:
            sim.run(steps, chunk=1000, log=lambda *_: None)
        return {"x": np.asarray(sim.state.x), "q": np.asarray(sim.state.q), "side": p["side"],
                "mean_speed": float(np.linalg.norm(np.asarray(sim.state.v), axis=1).mean())}


def run(model: str, start, settle: int, steps: int, ckpt: Path, every: int = EVERY,
        save_every: int = 20) -> dict:
    """The sampled series of one model: settle, then sample every `every` steps. The state and
    the samples so far are saved in `ckpt` every `save_every` samples; a rerun resumes from
    them, and a finished series is read back without a simulation. `start()` gives the
    common start (called only when the model must run)."""
    path = ckpt / "series.json"
    series = json.loads(path.read_text()) if path.exists() else \
        {"fn": [], "speed": [], "height": [], "seconds": 0.0}
    if len(series["fn"]) >= steps // every:
        return series
    with jax.enable_x64(True):
        x0 = start()
        sim = simulation(model, x0["x"], x0["q"], x0["side"])
        if series["fn"]:
            sim.restore(ckpt)
        else:
            sim.run(settle, chunk=every, log=lambda *_: None)
        while len(series["fn"]) < steps // every:
            t0 = time.perf_counter()
            sim.run(every, chunk=every, log=lambda *_: None)
            jax.block_until_ready(sim.state.x)
            series["seconds"] += time.perf_counter() - t0
            series["fn"].append(float(sim.contacts()["pp"]["fn"].mean()))  # live contacts only
            series["speed"].append(float(np.linalg.norm(np.asarray(sim.state.v), axis=1).mean()))
            series["height"].append(float(np.asarray(sim.state.x)[:, 2].mean()))
            if len(series["fn"]) % save_every == 0 or len(series["fn"]) == steps // every:
                sim.save(ckpt)
                _write(str(path), series)
    return series


def summary(series: dict, steps: int, tail: float) -> dict:
    """COV of the mean contact force and mean grain speed over the whole window and over its
    last `tail` fraction (where a packing that comes to rest has settled), there also less its
    linear trend (the fluctuation without a slow drift of the mean); height drift; cost."""
    fn, speed, height = (np.asarray(series[k]) for k in ("fn", "speed", "height"))
    k = len(fn) - max(3, round(tail * len(fn)))
    t = np.arange(len(fn) - k)
    wiggle = fn[k:] - np.polyval(np.polyfit(t, fn[k:], 1), t)  # the tail less its linear trend
    return {"fn_mean": float(fn.mean()), "fn_cov": float(fn.std() / fn.mean()),
            "mean_speed": float(speed.mean()), "fn_cov_tail": float(fn[k:].std() / fn[k:].mean()),
            "fn_cov_tail_detrended": float(wiggle.std() / fn[k:].mean()),
            "mean_speed_tail": float(speed[k:].mean()), "height_drift": float(height[-1] - height[0]),
            "ms_per_step": 1e3 * series["seconds"] / steps, "fn_series": fn.tolist()}


def plot(res: dict, every_s: float, path: Path) -> None:
    """The mean contact force of each model over the sampling window, over its own mean."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.2))
    for m, r in res.items():
        fn = np.asarray(r["fn_series"])
        ax.plot(every_s * np.arange(1, len(fn) + 1), fn / fn.mean(), lw=0.9,
                label=f"{m} (COV {r['fn_cov']:.4f})")
    ax.set_xlabel("time in the sampling window (s)")
    ax.set_ylabel("mean contact force / its mean")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _write(path: str, obj: dict) -> None:
    with open(path + ".tmp", "w") as f:
        json.dump(obj, f, indent=1)
    os.replace(path + ".tmp", path)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=60)
    ap.add_argument("--side", type=float, default=0.04)
    ap.add_argument("--presettle", type=int, default=0,
                    help="steps the cached packing settles with the potential net first")
    ap.add_argument("--settle", type=int, default=5000, help="steps each model settles alone")
    ap.add_argument("--steps", type=int, default=10000)
    ap.add_argument("--tail", type=float, default=0.4,
                    help="fraction of the window at its end over which the tail COV is taken")
    ap.add_argument("--models", nargs="+", default=["potential", "regressor", "exact"])
    ap.add_argument("--out", default="out/creep.json")
    a = ap.parse_args()
    meta = {"n": a.n, "side": a.side, "presettle": a.presettle, "settle": a.settle,
            "steps": a.steps, "tail": a.tail, "date": time.strftime("%Y-%m-%d"),
            "command": "python benchmarks/creep.py " + " ".join(
                f"--{k} {v}" for k, v in (("n", a.n), ("side", a.side), ("presettle", a.presettle),
                                          ("settle", a.settle), ("steps", a.steps), ("tail", a.tail)))}
    starts: list[dict] = []

    def start() -> dict:  # the common start, made once and only if a model must run
        if not starts:
            starts.append(presettled(a.n, a.side, a.presettle))
            meta["presettled_speed"] = starts[0]["mean_speed"]
            print(f"presettled {a.presettle} steps: mean speed {starts[0]['mean_speed']:.2e} m/s",
                  flush=True)
        return starts[0]

    res = {}
    for m in a.models:
        work = Path(a.out).with_suffix("") / f"{m}_n{a.n}_p{a.presettle}_s{a.settle}_t{a.steps}"
        res[m] = {"model": m, **summary(run(m, start, a.settle, a.steps, work), a.steps, a.tail)}
        _write(a.out, {"meta": meta, "results": res})  # each model as it finishes
        print(json.dumps({k: v for k, v in res[m].items() if k != "fn_series"}), flush=True)
    if "exact" in res:
        for r in res.values():
            r["cov_over_exact"] = r["fn_cov"] / res["exact"]["fn_cov"]
            r["cov_tail_over_exact"] = r["fn_cov_tail"] / res["exact"]["fn_cov_tail"]
            r["cov_tail_detrended_over_exact"] = (r["fn_cov_tail_detrended"]
                                                  / res["exact"]["fn_cov_tail_detrended"])
    _write(a.out, {"meta": meta, "results": res})
    plot(res, EVERY * DT, Path(a.out).with_suffix(".png"))
    for m, r in res.items():
        print(f"{m}: COV {r['fn_cov']:.4f} ({r.get('cov_over_exact', float('nan')):.2f} x exact), "
              f"last {a.tail:.0%}: {r['fn_cov_tail']:.2e} "
              f"({r.get('cov_tail_over_exact', float('nan')):.2f} x exact), mean speed "
              f"{r['mean_speed']:.2e} m/s ({r['mean_speed_tail']:.2e}), {r['ms_per_step']:.2f} ms/step")


if __name__ == "__main__":
    main()
