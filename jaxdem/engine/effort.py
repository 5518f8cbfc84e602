"""How hard XLA works on a program: a program that will do little work is compiled for speed of
compilation, one that runs long for speed of execution.

On the CPU, XLA's fusion emitters make fast code slowly: without them
(`xla_cpu_use_fusion_emitters=False`) a step program compiles in about half the time, and its
steps run as fast for spheres at a few dozen grains, for exact geometry (the host dominates) and
for the nets that correct the ray quadrature, but up to three times slower for the plain MLP nets
(docs/BENCHMARKS.md, compile effort). So the runner compiles a run fast while the compile time
saved pays for its slower steps: up to `FAST_WORK[family]` grain-steps, by the family of the
scene's contact kernels. The set-up evaluation, run once, is always compiled fast. Results
agree to round-off (tests/test_extensions.py).
"""

from __future__ import annotations

import math

FAST: dict = {"xla_cpu_use_fusion_emitters": False}
# grain-steps up to which compiling fast saves time (the break-evens of the compile-effort
# benchmark, rounded down); a scene of several families takes the smallest
FAST_WORK: dict[str, float] = {"neural": 1e5, "hybrid": 1e5, "sphere": 5e6, "exact": math.inf}


def options(work: float | None, model=None) -> dict | None:
    """XLA compiler options for a program that will advance `work` grain-steps in all of the
    scene of `model` (its kernels' families set the threshold; None: the nets'). Unknown work
    (None, e.g. compiling ahead of time) gets an optimised program, unless the scene's steps
    run as fast either way (a threshold of infinity: exact geometry)."""
    lim = limit(model)
    return FAST if lim == math.inf or (work is not None and work <= lim) else None


def limit(model=None) -> float:
    """The grain-steps up to which a program of `model` is compiled fast: the smallest
    threshold of its pair and wall kernels' families (no contacts: spheres')."""
    if model is None:
        return FAST_WORK["neural"]
    found = [f for f in (model.pp_backend, model.pb_backend) if f]
    return min((FAST_WORK.get(f, FAST_WORK["neural"]) for f in found), default=FAST_WORK["sphere"])
