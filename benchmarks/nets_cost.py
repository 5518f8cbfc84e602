#!/usr/bin/env python
"""The cost of shipped nets per grain-grain contact, side by side: the median time of a jitted
`predict_pair` (features, classifier and regressor; float64, as the engine runs them) over the
contacts of a fresh-seed test set, in interleaved rounds so that the machine's noise falls on
all nets alike. Writes a section of docs/BENCHMARKS.md.

    python benchmarks/nets_cost.py --data data/bolt1000_pp_t1001 --nets bolt bolt-wide \
        --out docs/BENCHMARKS.md
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402

from common import heading, report  # noqa: E402

from jaxdem.data import load_dataset  # noqa: E402
from jaxdem.nets import pretrained  # noqa: E402

MARK_BEGIN, MARK_END = "<!-- nets-cost:begin -->", "<!-- nets-cost:end -->"


def timed(f, args, rounds: int) -> list[float]:
    """Seconds of `rounds` calls of the compiled `f(*args)`."""
    out = []
    for _ in range(rounds):
        t = time.perf_counter()
        jax.block_until_ready(f(*args))
        out.append(time.perf_counter() - t)
    return out


def measure(data: Path, names: list[str], contacts: int, rounds: int) -> dict:
    ds = load_dataset(data)
    c = ds.outputs["flag"]
    x = jnp.asarray(ds.inputs[c][:contacts], jnp.float64)
    fns = {n: jax.jit(pretrained(n).predict_pair) for n in names}
    for f in fns.values():
        jax.block_until_ready(f(x[:, :3], x[:, 3:]))
    times: dict[str, list[float]] = {n: [] for n in names}
    for _ in range(rounds):  # interleaved
        for n, f in fns.items():
            times[n] += timed(f, (x[:, :3], x[:, 3:]), 1)
    med = {n: statistics.median(t) for n, t in times.items()}
    first = names[0]
    return {"data": str(data), "contacts": int(x.shape[0]), "rounds": rounds,
            "rows": [{"nets": n, "seconds": med[n], "us_per_contact": 1e6 * med[n] / x.shape[0],
                      "ratio": med[n] / med[first]} for n in names]}


def render(res: dict, command: str) -> str:
    lines = heading(MARK_BEGIN, "## The cost of the nets per contact", command)
    lines += [f"A jitted `predict_pair` over the {res['contacts']} first contacts of "
              f"`{res['data']}`, float64, one process; medians of {res['rounds']} interleaved "
              f"rounds; ratio to `{res['rows'][0]['nets']}`.", "",
              "| nets | seconds | µs per contact | ratio |", "|---|---:|---:|---:|"]
    lines += [f"| {r['nets']} | {r['seconds']:.4f} | {r['us_per_contact']:.2f} | {r['ratio']:.2f} |"
              for r in res["rows"]]
    return "\n".join(lines + ["", MARK_END]) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, required=True, help="a pp test set of the nets' shape")
    ap.add_argument("--nets", nargs="+", required=True, help="shipped nets, the first the baseline")
    ap.add_argument("--contacts", type=int, default=10_000)
    ap.add_argument("--rounds", type=int, default=9)
    ap.add_argument("--out", type=Path, help="docs/BENCHMARKS.md: write the section")
    a = ap.parse_args()
    report(a.out, measure(a.data, a.nets, a.contacts, a.rounds), render, MARK_BEGIN, MARK_END)


if __name__ == "__main__":
    main()
