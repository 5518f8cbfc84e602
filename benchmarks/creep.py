"""Creep of a settled packing with each contact model (issue 6, part 2): the paper's Sec. 4.2
finds the neural contact forces fluctuating, with the COV of the mean contact force about 20
times the exact code's. Here the cached settled packing of n sand grains (`scenes/packed.py`)
runs with the paper's parameters (kn 1e14, kt 1e5, mu 0.3, c 0.7, dt 1e-5 s) under each model:
exact geometry, the regressor nets (sand-fast) and the potential net (sand-potential, whose wall
nets are sand-fast's size). The packing first settles `--presettle` steps more with the
potential net (the cache predates the contact point's fix, and its grains now roll); from there
each model settles `--settle` steps into its own equilibrium,
then the mean grain-grain normal force is sampled every 100 steps over `--steps`: its COV, the
mean grain speed (the creep) and the drift of the mean height; the time per step.

    python benchmarks/creep.py --presettle 30000 --settle 5000 --steps 20000 --out out/creep.json

Each model's result is written as it finishes, and a running model checkpoints every 2000
steps (next to --out): rerunning the same command skips the finished models and resumes.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import jax
import numpy as np


MODELS = {"exact": ("exact", None), "regressor": ("neural", "sand-fast"),
          "potential": ("neural", "sand-potential")}


def simulation(model: str, x, q, side: float):
    """The packing (positions x, quaternions q) in its box, with the paper's parameters."""
    from jaxdem.engine.scene import Scene, Simulation
    from jaxdem.nets import load_nets
    from jaxdem.shapes import sand

    backend, nets = MODELS[model]
    sc = Scene(gravity=(0.0, 0.0, -9.81))
    sc.add_box((0.0, 0.0, 0.0), (side, side, 10 * side))
    sc.add_particles(sand(400), 0.01, x, q)
    return Simulation(sc, dt=1e-5, backend=backend, nets=nets and load_nets(nets), workers=2)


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


def run(model: str, start: dict, settle: int, steps: int, every: int = 100,
        ckpt: Path | None = None, save_every: int = 20) -> dict:
    """Settle, then sample every `every` steps; with `ckpt`, the state and the samples so far
    are saved every `save_every` samples and a rerun resumes from them."""
    series = {"fn": [], "speed": [], "height": [], "seconds": 0.0}
    with jax.enable_x64(True):
        sim = simulation(model, start["x"], start["q"], start["side"])
        if ckpt and (ckpt / "series.json").exists():
            sim.restore(ckpt)
            series = json.loads((ckpt / "series.json").read_text())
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
            if ckpt and len(series["fn"]) % save_every == 0:
                sim.save(ckpt)
                _write(str(ckpt / "series.json"), series)
    fn, height = np.array(series["fn"]), series["height"]
    return {"model": model, "fn_mean": float(fn.mean()), "fn_cov": float(fn.std() / fn.mean()),
            "mean_speed": float(np.mean(series["speed"])), "height_drift": height[-1] - height[0],
            "ms_per_step": 1e3 * series["seconds"] / steps, "fn_series": fn.tolist()}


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
    ap.add_argument("--models", nargs="+", default=["potential", "regressor", "exact"])
    ap.add_argument("--out", default="out/creep.json")
    a = ap.parse_args()
    meta = {"n": a.n, "side": a.side, "presettle": a.presettle, "settle": a.settle,
            "steps": a.steps, "command": "python benchmarks/creep.py " + " ".join(
                f"--{k} {v}" for k, v in (("n", a.n), ("side", a.side), ("presettle", a.presettle),
                                          ("settle", a.settle), ("steps", a.steps)))}
    res = {}
    if os.path.exists(a.out):  # resume: keep the models a run of the same settings finished
        old = json.load(open(a.out))
        if {k: old["meta"].get(k) for k in meta} == meta:
            res = old["results"]
    start = presettled(a.n, a.side, a.presettle)
    meta.update(presettled_speed=start["mean_speed"], date=time.strftime("%Y-%m-%d"))
    print(f"presettled {a.presettle} steps: mean speed {start['mean_speed']:.2e} m/s", flush=True)
    for m in a.models:
        if m not in res:
            work = Path(a.out).with_suffix("") / f"{m}_p{a.presettle}_s{a.settle}_t{a.steps}"
            res[m] = run(m, start, a.settle, a.steps, ckpt=work)
            _write(a.out, {"meta": meta, "results": res})  # each model as it finishes
        print(json.dumps({k: v for k, v in res[m].items() if k != "fn_series"}), flush=True)
    if "exact" in res:
        for m in res:
            res[m]["cov_over_exact"] = res[m]["fn_cov"] / res["exact"]["fn_cov"]
    _write(a.out, {"meta": meta, "results": res})
    for m, r in res.items():
        print(f"{m}: COV {r['fn_cov']:.4f} ({r.get('cov_over_exact', float('nan')):.2f} x exact), "
              f"mean speed {r['mean_speed']:.2e} m/s, {r['ms_per_step']:.2f} ms/step")


if __name__ == "__main__":
    main()
