#!/usr/bin/env python
"""Exact contact geometry benchmark: µs per pair contact against manifold3d alone, and dataset
samples/s with 2 workers. Writes a section of docs/BENCHMARKS.md.

    python benchmarks/geometry.py --out docs/BENCHMARKS.md
"""

from __future__ import annotations

import argparse
import datetime as dt
import platform
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from common import cpu, write_section
from jaxdem.data import generate_dataset, pp_bounds, sample_pp
from jaxdem.data.sampling import shard_rng
from jaxdem.geometry.exact import _kernel, _pose_matrices
from jaxdem.shapes import sand

MARK_BEGIN, MARK_END = "<!-- geometry:begin -->", "<!-- geometry:end -->"


def time_pairs(n_vertices: int, n_pairs: int, repeats: int) -> dict:
    """Median µs per pair: manifold3d Boolean + volume alone, and the full exact_pair_contact."""
    shape = sand(n_vertices, seed=0)
    k = _kernel(shape, None, 1.0)
    x = sample_pp(shard_rng(123, "pp", 0), n_pairs, *pp_bounds(shape))
    mats = _pose_matrices(x[:, :3], x[:, 3:])
    alone, full = [], []
    for _ in range(repeats):  # interleaved so both see the same machine load
        t = time.perf_counter()
        for m in mats:
            (k.a ^ k.b.transform(m)).volume()
        alone.append((time.perf_counter() - t) / n_pairs * 1e6)
        t = time.perf_counter()
        flags = [k.pair(m)[0] for m in mats]
        full.append((time.perf_counter() - t) / n_pairs * 1e6)
    return {"n_vertices": shape.n_vertices, "pairs": n_pairs, "contact_fraction": float(np.mean(flags)),
            "manifold_us": statistics.median(alone), "pipeline_us": statistics.median(full)}


def time_dataset(kind: str, samples: int, workers: int) -> dict:
    shape = sand(400, seed=0)
    with tempfile.TemporaryDirectory() as tmp:
        s = generate_dataset(shape, kind, samples, seed=99, out=tmp, workers=workers,
                             shard_size=2500, progress=False)
    return {"kind": kind, "samples": samples, "workers": s["workers"],
            "samples_per_s": s["samples_per_s"], "contact_fraction": s["contact_fraction"]}


def render(pairs: list[dict], data: list[dict], cmd: str) -> str:
    lines = [MARK_BEGIN, "## Exact contact geometry", "",
             f"Command: `{cmd}`  ", f"Machine: {cpu()}, {platform.machine()}, "
             f"Python {platform.python_version()}  ",
             f"Date: {dt.date.today().isoformat()}", "",
             "Sand grain (seed 0), poses drawn by the paper's sampler (r uniform between inner- and "
             "bounding-sphere tangency), one core. `manifold3d alone` is the Boolean `A ^ B.transform(M)` "
             "with `.volume()`; `exact_pair_contact` adds the face-provenance split, S, G, point, "
             "centroid and the bounding-sphere early exit. Medians of interleaved repeats.", "",
             "| vertices | pairs | contact fraction | manifold3d alone µs/pair | exact_pair_contact µs/pair | overhead |",
             "|---:|---:|---:|---:|---:|---:|"]
    for r in pairs:
        lines.append(f"| {r['n_vertices']} | {r['pairs']} | {r['contact_fraction']:.2f} | "
                     f"{r['manifold_us']:.0f} | {r['pipeline_us']:.0f} | "
                     f"{100 * (r['pipeline_us'] / r['manifold_us'] - 1):+.0f} % |")
    m400 = next(r for r in pairs if abs(r["n_vertices"] - 400) < 20)
    ideal = 2e6 / m400["manifold_us"]
    lines += ["", "Dataset generation, sand 400 vertices, `generate_dataset` (sampling, exact geometry, "
              "atomic shard writes):", "",
              "| kind | samples | workers | samples/s | contact fraction | ideal (2 cores × manifold3d alone) |",
              "|---|---:|---:|---:|---:|---:|"]
    for r in data:
        lines.append(f"| {r['kind']} | {r['samples']} | {r['workers']} | {r['samples_per_s']:.0f} | "
                     f"{r['contact_fraction']:.2f} | {ideal:.0f} (pp) |")
    lines += ["", "Target: ≥ 3000 pp samples/s on 2 workers.", MARK_END]
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=None, help="markdown file to update (section between markers)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--samples", type=int, default=20000)
    a = ap.parse_args()
    pairs = []
    for n in (200, 400, 1000, 2000, 5000):
        r = time_pairs(n, 2000 if n <= 1000 else 600, a.repeats)
        print(r, flush=True)
        pairs.append(r)
    data = [time_dataset("pp", a.samples, 2), time_dataset("pb", a.samples // 2, 2)]
    for r in data:
        print(r, flush=True)
    section = render(pairs, data, "python benchmarks/geometry.py --out docs/BENCHMARKS.md")
    print(section)
    if a.out:
        write_section(Path(a.out), section, MARK_BEGIN, MARK_END)


if __name__ == "__main__":
    main()
