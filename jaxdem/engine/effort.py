"""How hard XLA works on a program: a program that will do little work is compiled for speed of
compilation, one that runs long for speed of execution.

On the CPU, XLA's fusion emitters make fast code slowly: without them
(`xla_cpu_use_fusion_emitters=False`) a step program compiles in 55-65 % of the time and runs
up to 2.3x slower (docs/BENCHMARKS.md, compile effort). The compile time saved pays for the
slower steps up to about 7e4 grain-steps (neural), 6e6 (spheres) and always (exact: the host
dominates), so the runner compiles runs of at most `FAST_WORK` grain-steps fast, and the
set-up evaluation, run once, always. Results agree to round-off (tests/test_extensions.py).
"""

from __future__ import annotations

FAST: dict = {"xla_cpu_use_fusion_emitters": False}
FAST_WORK = 50_000  # grain-steps


def options(work: float | None) -> dict | None:
    """XLA compiler options for a program that will advance `work` grain-steps in all (None:
    unknown, e.g. a benchmark compiling ahead of time: optimised)."""
    return FAST if work is not None and work <= FAST_WORK else None
