"""Vertex sweep (paper Sec. 5.2, Figs. 28-29): the Cundall number of the neural and exact
backends on one thread as the meshes get finer. Paper: 512 sand grains of d_eq 0.1 m packed in a
1 m box, dt 1e-4 s, 200 to 5000 vertices. Quick: 60 grains of 1 cm in a 4 cm box (about four
layers, as the paper's 10 d wide box holds five). Each measurement is a `jaxdem bench cundall` process
(so that the thread limit holds) on a packing made once and cached. The neural backend's cost
does not depend on the mesh; its nets (trained at 400 vertices) get the finer mesh's direction
table, a timing stand-in (`jaxdem.scenes.packed.retabled`). The paper times a packing as it settles; we
time the settled packing. Its 10 cm packing is the 1 cm one scaled up, run at kn 1e12, under
which it is at rest (`jaxdem.scenes.packed.similar_kn`): the paper does not give this test's kn, at 1e14
the scaled packing flies apart, and the step's cost does not depend on kn."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from jaxdem.scenes.packed import packed_grains

from .common import config, save_figure, write_metrics
from .registry import Scenario, register

PRESETS = {
    "paper": {"n": 512, "d_eq": 0.1, "side": 1.0, "dt": 1e-4, "vertices": [200, 500, 1000, 2000, 5000],
              "steps": {"neural": 200, "exact": 5}, "threads": 1, "repeats": 1},
    # quick: 200 against 1000 vertices, not 500: at 500 the exact step costs only 1.7 times the
    # 200-vertex one, within the noise of 2 timed steps on shared cores (a CI run, 2026-12-16);
    # each figure is the median of 5 timings
    "quick": {"n": 60, "d_eq": 0.01, "side": 0.04, "dt": 1e-5, "vertices": [200, 1000],
              "steps": {"neural": 50, "exact": 2}, "threads": 1, "repeats": 5},
}


def measure(backend: str, vertices: int, cfg: dict) -> dict:
    cmd = [sys.executable, "-m", "jaxdem.cli", "bench", "cundall", "--backend", backend,
           "--n", str(cfg["n"]), "--vertices", str(vertices), "--steps", str(cfg["steps"][backend]),
           "--threads", str(cfg["threads"]), "--d-eq", str(cfg["d_eq"]), "--side", str(cfg["side"]),
           "--dt", str(cfg["dt"]), "--repeats", str(cfg["repeats"]), "--json"]
    res = subprocess.run(cmd, capture_output=True, text=True)
    if res.returncode:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{res.stderr[-2000:]}")
    row = json.loads(res.stdout.strip().splitlines()[-1])
    row["command"] = "jaxdem " + " ".join(cmd[3:])
    return row


def plot(rows: list[dict], path: Path, title: str) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.5))
    for b in sorted({r["backend"] for r in rows}):
        rr = [r for r in rows if r["backend"] == b]
        ax.plot([r["vertices"] for r in rr], [r["cundall"] for r in rr], "o-", label=b)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("vertices per grain")
    ax.set_ylabel("Cundall number (1 thread)")
    ax.legend()
    ax.grid(alpha=0.3, which="both")
    return save_figure(fig, path, title)


def run(backend: str = "both", preset: str = "quick", out: str | Path = "out/vertex_sweep",
        log=print, **overrides) -> dict:
    """Cundall numbers per vertex count of `backend` ('neural', 'exact' or 'both')."""
    cfg = config(PRESETS, preset, backend, None, overrides=overrides)
    backends = ["neural", "exact"] if backend == "both" else [backend]
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    packed_grains(n=cfg["n"], d_eq=cfg["d_eq"], side=cfg["side"], log=log)  # cached, on all threads
    rows = []
    for v in cfg["vertices"]:
        for b in backends:
            rows.append(measure(b, v, cfg))
            log(f"{b} at {v} vertices: Cundall number {rows[-1]['cundall']:.3g}")
    table = {b: {r["vertices"]: r["cundall"] for r in rows if r["backend"] == b} for b in backends}
    metrics = {"scenario": "vertex_sweep", **cfg, "rows": rows,
               "cundall": table, "contacts_per_particle": float(np.mean(
                   [r["contacts_per_particle"] for r in rows]))}
    if len(backends) == 2:
        metrics["ratio_neural_over_exact"] = {v: table["neural"][v] / table["exact"][v]
                                              for v in cfg["vertices"]}
    metrics["plots"] = [str(plot(rows, out / "vertex_sweep.png",
                                 f"vertex sweep, {cfg['n']} grains, d_eq {cfg['d_eq']} m"))]
    write_metrics(out, metrics)
    return metrics


register(Scenario(
    "vertex_sweep", "Cundall numbers of the backends on one thread as meshes get finer (paper Sec. 5.2)",
    PRESETS, run,
    metrics={"cundall": "Cundall number per backend and vertex count (1 thread)"},
    options=(), backends=("neural", "exact", "both")))
