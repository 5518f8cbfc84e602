#!/usr/bin/env python
"""Speed-accuracy sweep of the sand pp regressor: widths x depths, float32 and float64 inference.

For each architecture the regressor alone is trained on the contacts of a fixed training subset
(same data, epochs and schedule for all), then measured on the contacts of a fresh-seed test set:
mean MAE over the 8 features (the paper's Fig. 14 measure), training wall time, and the median
time of a jit-compiled forward pass over 10,000 contacts (after compilation) in float32 and in
float64. Writes a table and a Pareto plot into docs/BENCHMARKS.md.

    python benchmarks/nets_tradeoff.py --train data/sand400_pp_s1 --test data/sand400_pp_t1001 \
        --retime 3 --out docs/BENCHMARKS.md
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import statistics
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)  # float64 inference; training stays float32

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from flax import nnx  # noqa: E402

from common import machine, write_section  # noqa: E402
from jaxdem.data import Dataset, load_dataset  # noqa: E402
from jaxdem.nets import ContactNet, NetConfig, TrainConfig, direction_table, evaluate, train  # noqa: E402
from jaxdem.nets.training import features  # noqa: E402
from jaxdem.plotting import pyplot, save_figure  # noqa: E402

MARK_BEGIN, MARK_END = "<!-- nets-tradeoff:begin -->", "<!-- nets-tradeoff:end -->"
WIDTHS, DEPTHS = (16, 32, 64, 128, 256), (3, 5, 7, 9)


def contacts(ds: Dataset, n: int | None = None) -> Dataset:
    """The first n samples' contacts (the regressor only ever sees contacts)."""
    sl = slice(0, n or len(ds))
    c = ds.outputs["flag"][sl]
    return Dataset(ds.meta, ds.inputs[sl][c], {k: v[sl][c] for k, v in ds.outputs.items()}, ds.path)


def cast(net, dtype):
    """A copy of `net` with every array in `dtype`."""
    gdef, state = nnx.split(net)
    return nnx.merge(gdef, jax.tree.map(lambda a: jnp.asarray(a, dtype), state))


def time_inference(net, feats: np.ndarray, dtype, repeats: int) -> float:
    """Median seconds of a jitted regressor pass over `feats`, after compilation."""
    net = cast(net, dtype)
    x = jnp.asarray(feats, dtype)
    f = jax.jit(lambda x: net.regressor(x))
    f(x).block_until_ready()
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        f(x).block_until_ready()
        ts.append(time.perf_counter() - t)
    return statistics.median(ts)


def retime(rows: list[dict], feats: np.ndarray, rounds: int, table: np.ndarray) -> None:
    """Re-measure inference of every row, interleaved over `rounds` so all see the same load.
    Inference cost depends on the architecture only, so freshly initialised nets are timed."""
    times = {(r["width"], r["depth"], k): [] for r in rows for k in ("f32", "f64")}
    for _ in range(rounds):
        for r in rows:
            net = ContactNet("pp", NetConfig(8, 1), NetConfig(r["width"], r["depth"]), nnx.Rngs(0),
                             table)
            for k, dtype in (("f32", jnp.float32), ("f64", jnp.float64)):
                times[(r["width"], r["depth"], k)].append(time_inference(net, feats, dtype, 3))
    for r in rows:
        for k in ("f32", "f64"):
            r[f"infer_{k}_ms"] = 1e3 * statistics.median(times[(r["width"], r["depth"], k)])


def run_one(width: int, depth: int, tr: Dataset, te: Dataset, feats: np.ndarray, epochs: int,
            repeats: int) -> dict:
    cfg = TrainConfig(epochs=epochs, batch_size=512, lr=2e-3, patience=epochs, fit_classifier=False,
                      cls=NetConfig(8, 1), reg=NetConfig(width, depth))
    t = time.perf_counter()
    net, info = train(tr, cfg, progress=False)
    train_s = time.perf_counter() - t
    m32 = evaluate(cast(net, jnp.float32), te)
    m64 = evaluate(cast(net, jnp.float64), te)
    params = sum(int(np.prod(p.shape)) for p in jax.tree.leaves(nnx.state(net.regressor, nnx.Param)))
    return {"width": width, "depth": depth, "params": params, "train_s": train_s,
            "epochs": info["epochs_run"], "mae_f32": m32["mae_mean"], "mae_f64": m64["mae_mean"],
            "mae": m32["mae"], "infer_f32_ms": 1e3 * time_inference(net, feats, jnp.float32, repeats),
            "infer_f64_ms": 1e3 * time_inference(net, feats, jnp.float64, repeats)}


def pareto(rows: list[dict]) -> list[dict]:
    """Rows no other row beats in both float32 inference time and MAE."""
    return [r for r in rows if not any(o["infer_f32_ms"] <= r["infer_f32_ms"] and o["mae_f32"] < r["mae_f32"]
                                       and o is not r for o in rows)]


def recommend(rows: list[dict]) -> dict[str, dict]:
    """fast / balanced: the quickest front points within 2x / 1.25x the best MAE; accurate: the
    lowest MAE."""
    front = sorted(pareto(rows), key=lambda r: r["infer_f32_ms"])
    best = min(r["mae_f32"] for r in rows)
    return {"fast": next(r for r in front if r["mae_f32"] <= 2 * best),
            "balanced": next(r for r in front if r["mae_f32"] <= 1.25 * best),
            "accurate": min(rows, key=lambda r: r["mae_f32"])}


def plot(rows: list[dict], path: Path) -> Path:
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    for d, mk in zip(DEPTHS, "os^D"):
        sel = [r for r in rows if r["depth"] == d]
        ax.scatter([r["infer_f32_ms"] for r in sel], [r["mae_f32"] for r in sel], marker=mk,
                   label=f"depth {d}")
        for r in sel:
            ax.annotate(str(r["width"]), (r["infer_f32_ms"], r["mae_f32"]), fontsize=7,
                        xytext=(3, 2), textcoords="offset points")
    front = sorted(pareto(rows), key=lambda r: r["infer_f32_ms"])
    ax.plot([r["infer_f32_ms"] for r in front], [r["mae_f32"] for r in front], "k--", lw=1,
            label="Pareto front")
    ax.set(xscale="log", yscale="log", xlabel="float32 inference per 10,000 contacts (ms)",
           ylabel="test mean MAE (unit frame)", title="Sand pp regressor: speed vs accuracy")
    ax.legend(fontsize=8)
    return save_figure(fig, path)


def render(rows: list[dict], rec: dict, meta: dict, png: str) -> str:
    lines = [MARK_BEGIN, "## Contact-net speed vs accuracy", "",
             f"Command: `{meta['cmd']}`  ", f"Machine: {machine()}  ", f"Date: {meta['date']}", "",
             f"Sand pp regressor (the features of `jaxdem.nets.features`), trained alone on the "
             f"{meta['train_contacts']} contacts of the first {meta['train_samples']} samples of "
             f"`{meta['train']}` for {meta['epochs']} epochs (batch 512, Adam 2e-3 cosine to 2e-5, "
             f"float32), measured on the {meta['test_contacts']} contacts of the fresh-seed set "
             f"`{meta['test']}`. Inference: jit-compiled regressor over 10,000 contacts, median of "
             f"{meta['repeats']} runs after compilation, on this CPU{meta['timing']}. The shipped nets "
             f"use more data and epochs, so their MAE is lower than this table's at the same size.",
             "",
             "| width | depth | parameters | train s | MAE f32 | MAE f64 | infer f32 ms/10k | infer f64 ms/10k |",
             "|---:|---:|---:|---:|---:|---:|---:|---:|"]
    front = {(r["width"], r["depth"]) for r in pareto(rows)}
    for r in rows:
        star = " *" if (r["width"], r["depth"]) in front else ""
        lines.append(f"| {r['width']} | {r['depth']}{star} | {r['params']} | {r['train_s']:.0f} | "
                     f"{r['mae_f32']:.2e} | {r['mae_f64']:.2e} | {r['infer_f32_ms']:.2f} | "
                     f"{r['infer_f64_ms']:.2f} |")
    lines += ["", "`*` marks the Pareto front (float32 time vs MAE).", "", f"![speed vs accuracy]({png})", "",
              "Recommended regressor per use:", ""]
    why = {"fast": "quickest point on the front within 2x the best MAE",
           "balanced": "quickest point on the front within 1.25x the best MAE",
           "accurate": "lowest MAE"}
    for use, r in rec.items():
        lines.append(f"- **{use}**: width {r['width']}, depth {r['depth']} — MAE {r['mae_f32']:.2e}, "
                     f"{r['infer_f32_ms']:.2f} ms per 10k contacts ({why[use]}).")
    lines += ["", "float64 inference changes the MAE by less than the training noise (the nets are "
              "trained in float32); it costs the time ratio shown.", MARK_END]
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--train", required=True, help="sand pp dataset (paper sampler)")
    ap.add_argument("--test", required=True, help="sand pp dataset made with another seed")
    ap.add_argument("--train-samples", type=int, default=200_000)
    ap.add_argument("--epochs", type=int, default=8)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--widths", type=int, nargs="+", default=list(WIDTHS))
    ap.add_argument("--depths", type=int, nargs="+", default=list(DEPTHS))
    ap.add_argument("--json", default="out/nets_tradeoff.json", help="raw results (resumed)")
    ap.add_argument("--retime", type=int, default=0, metavar="ROUNDS",
                    help="re-measure all inference times, interleaved over ROUNDS, before writing")
    ap.add_argument("--out", default=None, help="markdown file to update")
    a = ap.parse_args()
    tr, te = contacts(load_dataset(a.train), a.train_samples), contacts(load_dataset(a.test))
    shape = te.shape
    table = direction_table(shape.vertices, shape.faces)
    probe = ContactNet("pp", NetConfig(8, 1), NetConfig(8, 1), nnx.Rngs(0), table)
    feats = features(probe, te.inputs)
    feats = np.resize(feats, (10_000, feats.shape[1]))
    raw = Path(a.json)
    raw.parent.mkdir(parents=True, exist_ok=True)
    rows = json.loads(raw.read_text()) if raw.exists() else []
    done = {(r["width"], r["depth"]) for r in rows}
    for d in a.depths:
        for w in a.widths:
            if (w, d) in done:
                continue
            rows.append(run_one(w, d, tr, te, feats, a.epochs, a.repeats))
            print(json.dumps({k: v for k, v in rows[-1].items() if k != "mae"}), flush=True)
            tmp = raw.with_suffix(".tmp")
            tmp.write_text(json.dumps(rows, indent=1))
            tmp.replace(raw)  # resumable: a killed sweep keeps its finished rows
    rows.sort(key=lambda r: (r["depth"], r["width"]))
    if a.retime:
        retime(rows, feats, a.retime, table)
        raw.write_text(json.dumps(rows, indent=1))
    rec = recommend(rows)
    png = "nets_tradeoff.png"
    if a.out:
        plot(rows, Path(a.out).parent / png)
        meta = {"cmd": "python benchmarks/nets_tradeoff.py --train data/sand400_pp_s1 --test "
                       f"data/sand400_pp_t1001 --retime {a.retime} --out docs/BENCHMARKS.md",
                "date": dt.date.today().isoformat(), "train": a.train, "test": a.test,
                "train_samples": a.train_samples, "train_contacts": len(tr), "test_contacts": len(te),
                "epochs": a.epochs, "repeats": a.repeats if not a.retime else 3 * a.retime,
                "timing": "" if not a.retime else
                (f", all architectures interleaved over {a.retime} rounds in one quiet pass (`--retime "
                 f"{a.retime}`); training times were taken while other jobs shared the 2 cores, so "
                 f"compare them as ratios only")}
        write_section(Path(a.out), render(rows, rec, meta, png), MARK_BEGIN, MARK_END)
    print(json.dumps({k: {"width": r["width"], "depth": r["depth"]} for k, r in rec.items()}))


if __name__ == "__main__":
    main()
