"""Granular column collapse (paper Sec. 4.2, Figs. 22-24): a column packed in a box, then one
lateral wall (x+) is removed and the grains run out along x between the remaining walls.
Paper: a 0.1 x 0.1 x 0.2 m column of sand grains (about 2400 of d_eq 0.01 m), 5 s. Measured:
angle of repose from a line fitted to the free surface, run-out and final height. The column
is packed in the run (`duration`) or taken from a finished packing run of the same scene
(`--set packing=DIR`: the paper preset's column is the paper packing; the collapse then runs
with its own mu, wall_mu and kt, so one packing serves a study of the contact law)."""

from __future__ import annotations

from pathlib import Path

import jax
import numpy as np

from jaxdem import analysis

from . import packing
from .common import GRAINS, MATERIAL, Recorder, config, contact_summary, plot_series, save_figure, \
    write_metrics
from .registry import Scenario, register

PRESETS = {
    "paper": {"n": 2400, "side": 0.1, "duration": 2.0, "collapse": 5.0, "dt": 1e-5, "every": 1000,
              "vtk_every": 25, "nets": "sand", "packing": None, **MATERIAL},
    "quick": {"n": 250, "side": 0.04, "width": 0.1, "duration": 0.6, "collapse": 0.8, "dt": 2e-5,
              "every": 500, "vtk_every": 10, "nets": "sand-fast", "packing": None, **MATERIAL},
}
GATE = 1  # the box's wall order is x-, x+, y-, y+, floor


class _Collapse(Recorder):
    def extra(self, contacts: dict) -> dict:
        return {"front": float(np.asarray(self.sim.state.x)[:, 0].max())}


REST_AFTER = 1.0  # s after the gate opened: the paper's creep window (Fig. 21) starts here


def rest_metrics(ser: dict, after: float = REST_AFTER) -> dict:
    """The creep of the pile from `after` seconds past the gate's opening to the run's end, the
    paper's Fig. 21 measures: the COV of the mean grain-grain normal force and the mean grain
    speed over that window (NaN when the run ends before it)."""
    c = np.asarray(ser["stage"]) == "collapse"
    t = np.asarray(ser["t"])[c]
    w = t - t[0] >= after if len(t) else np.zeros(0, bool)
    if w.sum() < 2:
        return {"fn_mean_cov_rest": float("nan"), "speed_mean_rest": float("nan")}
    return {"fn_mean_cov_rest": analysis.cov(np.asarray(ser["fn_mean_pp"])[c][w]),
            "speed_mean_rest": float(np.mean(np.asarray(ser["speed_mean"])[c][w]))}


def surface(rec: Recorder) -> tuple[np.ndarray, np.ndarray]:
    s, m = rec.sim.state, rec.sim.model
    x, q = np.asarray(s.x), np.asarray(s.q)
    return x[:, 0], analysis.tops(rec.shapes, np.asarray(m.species), np.asarray(m.d_eq), x, q)


def plot_profile(rec: Recorder, fit: dict, out: Path, title: str) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    x, top = surface(rec)
    c, h = fit["profile"]
    fig, ax = plt.subplots(figsize=(6, 3.2))
    ax.scatter(x, top, s=4, alpha=0.4, label="grain tops")
    ax.plot(c, h, "k-", lw=1, label="free surface")
    if np.isfinite(fit["angle_deg"]):
        xs = c[fit["fit"]]
        ax.plot(xs, fit["slope"] * xs + fit["intercept"], "r--", lw=2,
                label=f"fit: {fit['angle_deg']:.1f} deg")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("z (m)")
    ax.set_aspect("equal")
    ax.legend(fontsize=8)
    return save_figure(fig, out, title)


def _start_from(sim, run_dir: Path, cfg: dict) -> None:
    """Restore the settled state of a `jaxdem run packing` directory of the same scene."""
    import json

    prog = json.loads((run_dir / "progress.json").read_text())
    theirs = prog["config"]
    for k in ("n", "side", "seed", "dt", *GRAINS):
        if theirs.get(k) != cfg.get(k):
            raise ValueError(f"--set packing={run_dir}: that packing has {k} = {theirs.get(k)}, this "
                             f"column {cfg.get(k)}; pack with the same n, side, seed, dt and grains")
    if cfg.get("width", cfg["side"]) != theirs.get("width", theirs["side"]):
        raise ValueError(f"--set packing={run_dir}: the box widths differ")
    sim.restore(run_dir / "checkpoint")


def at_rest(run_dir: str | Path, backend: str, nets=None, workers: int = 2):
    """A Simulation of `backend` (exact: evaluated afresh every step) at the final state a
    column-collapse run saved, its gate removed: the pile at rest, on which contact models are
    audited against each other (`jaxdem.bench.against_exact`)."""
    import json

    run_dir = Path(run_dir)
    if not (run_dir / "metrics.json").exists():
        raise ValueError(f"{run_dir} holds no finished column collapse (no metrics.json): "
                         "finish the run first, its final state is the pile at rest")
    cfg = {**json.loads((run_dir / "progress.json").read_text())["config"], "tol": 0.0,
           "workers": workers}
    with jax.enable_x64(True):
        sim, _ = packing.build(cfg, backend, nets)
        sim.restore(run_dir / "checkpoint")
        sim.remove_wall(GATE)
    return sim


def run(backend: str = "neural", preset: str = "quick", out: str | Path = "out/column_collapse",
        nets=None, seed: int = 0, log=print, progress: bool = False,
        **overrides) -> dict:
    """Pack, remove the x+ wall, let the column collapse; writes the outputs, returns metrics."""
    cfg = config(PRESETS, preset, backend, nets, seed=seed, overrides=overrides)
    out = Path(out)
    with jax.enable_x64(True):
        sim, shapes = packing.build(cfg, backend, nets)
        rec = _Collapse(sim, shapes, out, cfg, cfg["every"], cfg["vtk_every"], log=log,
                        extendable=("collapse",), progress=progress)
        if cfg["packing"] and not rec.resumed:  # start from a finished packing run's state
            _start_from(sim, Path(cfg["packing"]), cfg)
        rec.stage("pack", 0 if cfg["packing"] else int(round(cfg["duration"] / cfg["dt"])))
        x0, top0 = surface(rec)
        h0 = rec.value("height_initial", lambda: float(top0.max()))
        started = rec.progress["stages"].get("collapse", 0) > 0  # a run from before this value
        phi0 = rec.value("porosity_initial", lambda: float("nan") if started else
                         packing.assembly(rec, cfg["side"], cfg.get("width", cfg["side"]))[0])
        rec.stage("collapse", int(round(cfg["collapse"] / cfg["dt"])),
                  setup=lambda: sim.remove_wall(GATE))
        rec.frame()
        rec.checkpoint()
        x, top = surface(rec)
        fit = analysis.repose_angle(x, top, bin_width=packing.D_EQ)
        ser = rec.arrays()
        metrics = {"scenario": "column_collapse", **cfg,
                   "repose_angle_deg": fit["angle_deg"], "height_initial": h0,
                   "porosity_initial": phi0,
                   "height": float(top.max()), "run_out": float(x.max() - cfg["side"]),
                   "aspect_ratio_initial": h0 / cfg["side"],
                   "speed_max_final": float(ser["speed_max"][-1]), **rest_metrics(ser),
                   **contact_summary(sim.contacts()), **rec.timing()}
        title = f"column collapse, {backend}, {cfg['n']} grains"
        metrics["plots"] = [str(plot_profile(rec, fit, out / "profile.png", title)),
                            str(plot_series(ser, [("height_max", "max height (m)"),
                                                  ("front", "front x (m)"),
                                                  ("speed_mean", "mean speed (m/s)")],
                                            out / "collapse.png", title, logy=("speed_mean",)))]
    write_metrics(out, metrics)
    return metrics


register(Scenario(
    "column_collapse", "a packed column runs out when its x+ wall is removed (paper Sec. 4.2)",
    PRESETS, run,
    metrics={"height": "highest grain top at the end (m)",
             "repose_angle_deg": "angle of a line fitted to the free surface",
             "run_out": "front's travel beyond the removed wall (m)",
             "fn_mean_cov_rest": "COV of the mean contact force from 1 s after the gate opened",
             "cundall": "steps x grains / wall second"},
    options=("nets", "seed", "tol", "workers", "shape", "progress")))
