"""A few sand grains dropped on a plane (`jaxdem.scenes.drop`), as a scenario: `jaxdem run drop`
compares the neural and exact backends on the smallest end-to-end run."""

from __future__ import annotations

from pathlib import Path

from jaxdem.scenes.drop import drop

from .common import config
from .registry import Scenario, register

PRESETS = {"quick": {"n": 4, "steps": 20_000, "dt": 1e-5, "d_eq": 0.01}}


def run(backend: str = "neural", preset: str = "quick", out: str | Path = "out/drop",
        seed: int = 0, **overrides) -> dict:
    """Drop the preset's grains from rest; writes out/metrics.json, returns the metrics."""
    cfg = config(PRESETS, preset, backend, None, seed=seed, overrides=overrides)
    return drop(backend, out, n=cfg["n"], steps=cfg["steps"], dt=cfg["dt"], d_eq=cfg["d_eq"],
                seed=seed)


register(Scenario(
    "drop", "a few sand grains dropped on a plane (the smallest end-to-end run)", PRESETS, run,
    metrics={"seconds": "wall seconds of the run",
             "cundall": "steps x grains / wall second",
             "wall_force_over_weight": "the plane's force over the grains' weight at the end",
             "max_speed": "largest grain speed at the end (m/s)"},
    options=("seed", "steps")))
