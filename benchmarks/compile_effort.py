#!/usr/bin/env python
"""Compile effort: the compile time and the step time of a chunk program compiled optimised
(XLA's defaults) and fast (`jaxdem.engine.effort.FAST`), per backend, each configuration in a
fresh process with the persistent compile cache off; the break-even is the run length (in
grain-steps) below which compiling fast saves time. Writes a marked section.

    python benchmarks/compile_effort.py --out docs/BENCHMARKS.md [--rounds 2]
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

from common import machine, write_section

from jaxdem.engine import effort

MARK_BEGIN, MARK_END = "<!-- compile-effort:start -->", "<!-- compile-effort:end -->"
# configuration -> (backend, nets, steps per timed chunk)
SCENES = {"neural (sand)": ("neural", "sand", 200), "neural (sand-quad)": ("neural", "sand-quad", 200),
          "exact": ("exact", None, 10), "sphere": ("sphere", None, 1000)}


def simulation(backend: str, nets: str | None):
    """The cached 60-grain packing (neural under `nets`, exact) or a heap of 64 spheres in a box."""
    import numpy as np

    from jaxdem.engine import Scene, Simulation
    from jaxdem.scenes import scene

    if backend != "sphere":
        return scene("packed", backend=backend, n=60, vertices=400, threads=2, side=0.04, nets=nets)
    d = 0.01
    x = np.stack(np.meshgrid(*[np.arange(4)] * 3, indexing="ij"), -1).reshape(-1, 3) * 1.6 * d
    sc = Scene.paper(damping=0.3)
    sc.add_spheres(d, x + [0, 0, 0.6 * d])
    sc.add_box((-d, -d, 0), (6 * d, 6 * d, 20 * d))
    return Simulation(sc, dt=2e-5)


def one(name: str, fast: bool) -> dict:
    """Compile seconds and median ms/step of the chunk program of configuration `name` (this
    process)."""
    import jax

    from jaxdem.engine import effort
    from jaxdem.engine.programs import chunk_runner

    backend, nets, steps = SCENES[name]
    with jax.enable_x64(True):
        sim = simulation(backend, nets)
        args = (sim.model, sim.state, sim.nbrs)
        low = jax.jit(chunk_runner(steps, sim.caps)).lower(*args)
        t0 = time.perf_counter()
        run = low.compile(compiler_options=effort.FAST if fast else None)
        compile_s = time.perf_counter() - t0
        jax.block_until_ready(run(*args))
        times = []
        for _ in range(3):
            t0 = time.perf_counter()
            jax.block_until_ready(run(*args))
            times.append(time.perf_counter() - t0)
    return {"backend": name, "fast": fast, "n": sim.model.n, "compile_s": compile_s,
            "ms_per_step": 1e3 * statistics.median(times) / steps}


def measure(rounds: int) -> list[dict]:
    """Every backend, optimised and fast interleaved, `rounds` times, in fresh processes."""
    env = {k: v for k, v in os.environ.items() if k != "JAX_COMPILATION_CACHE_DIR"}
    env["JAXDEM_COMPILE_CACHE"] = "0"  # (importing jaxdem here set JAX's cache for children)
    rows = []
    for _ in range(rounds):
        for backend in SCENES:
            for fast in (False, True):
                out = subprocess.run([sys.executable, __file__, "--one", backend, str(int(fast))],
                                     capture_output=True, text=True, env=env, check=True)
                rows.append(json.loads(out.stdout.strip().splitlines()[-1]))
    return rows


def table(rows: list[dict]) -> str:
    """Markdown: medians per backend and effort, and the break-even run length."""
    lines = ["| backend | grains | compile optimised (s) | compile fast (s) | step optimised (ms) | "
             "step fast (ms) | break-even (grain-steps) |", "|---|---|---|---|---|---|---|"]
    for b in SCENES:
        med = {f: {k: statistics.median(r[k] for r in rows if r["backend"] == b and r["fast"] == f)
                   for k in ("compile_s", "ms_per_step")} for f in (False, True)}
        n = next(r["n"] for r in rows if r["backend"] == b)
        saved = med[False]["compile_s"] - med[True]["compile_s"]
        extra = (med[True]["ms_per_step"] - med[False]["ms_per_step"]) * 1e-3
        even = f"{saved / extra * n:.2g}" if extra > 0 else "never slower"
        lines.append(f"| {b} | {n} | {med[False]['compile_s']:.2f} | {med[True]['compile_s']:.2f} | "
                     f"{med[False]['ms_per_step']:.3g} | {med[True]['ms_per_step']:.3g} | {even} |")
    return "\n".join(lines)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path)
    p.add_argument("--rounds", type=int, default=2)
    p.add_argument("--one", nargs=2, metavar=("CONFIGURATION", "FAST"), help=argparse.SUPPRESS)
    a = p.parse_args()
    if a.one:
        print(json.dumps(one(a.one[0], bool(int(a.one[1])))))
        return
    rows = measure(a.rounds)
    work = ", ".join(f"{k} {'always' if v == float('inf') else f'{v:.0e}'}"
                     for k, v in effort.FAST_WORK.items())
    text = (f"{MARK_BEGIN}\n## Compile effort: optimised against fast-compiled step programs\n\n"
            f"Command: `python benchmarks/compile_effort.py --rounds {a.rounds} --out docs/BENCHMARKS.md`  \n"
            f"Machine: {machine()}  \nDate: {dt.datetime.now().isoformat(timespec='minutes')}\n\n"
            "One chunk program per backend (neural, under the `sand` nets and under the default "
            "`sand-quad`, and exact: the cached packing of 60 sand "
            "grains; spheres: 64 spheres in a box), compiled with XLA's defaults and with "
            "`jaxdem.engine.effort.FAST` (`xla_cpu_use_fusion_emitters=False`), each in a fresh "
            "process, the persistent cache off; medians of "
            f"{a.rounds} interleaved rounds. Break-even: the run length below which the compile "
            "time saved exceeds the extra step time; the runner compiles runs fast up to "
            f"`effort.FAST_WORK` grain-steps by the scene's kernel family ({work}): below the "
            "break-evens measured (the nets' is the `sand` nets', 1.8e5 to 4.8e5 over two runs "
            "of this command on 2026-12-25); exact geometry's steps are the host's, equal within "
            "its noise, so it always compiles fast.\n\n" + table(rows) + "\n\nRaw:\n\n"
            + "\n".join(f"    {json.dumps(r)}" for r in rows) + f"\n{MARK_END}\n")
    print(text)
    if a.out:
        write_section(a.out, text, MARK_BEGIN, MARK_END)


if __name__ == "__main__":
    main()
