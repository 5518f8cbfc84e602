#!/usr/bin/env python
"""Shipped nets against the paper (Fig. 14) and the issue's targets, recomputed with
`jaxdem evaluate` on the fresh-seed test sets, with each net's recipe (commands, wall times,
data sizes). Writes a section of docs/BENCHMARKS.md.

    python benchmarks/nets_pretrained.py --out docs/BENCHMARKS.md
(the test sets are made by `python training/pretrained.py NAME`, step 2)
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import subprocess
import sys
from pathlib import Path

from common import machine, write_section

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "training"))
from pretrained import data_dir  # noqa: E402

from jaxdem.nets import pretrained  # noqa: E402
from jaxdem.nets.build import PAPER_FIG14  # noqa: E402
from jaxdem.nets.bundle import PRETRAINED_DIR  # noqa: E402

MARK_BEGIN, MARK_END = "<!-- nets-pretrained:begin -->", "<!-- nets-pretrained:end -->"
TARGET = {("sand", "pp"): (99.0, 5e-3), ("sand", "pb"): (99.8, 1.5e-3),
          ("sand-patch", "pp"): (99.0, 5e-3), ("sand-patch", "pb"): (99.8, 1.5e-3),
          ("sphere", "pp"): (99.7, None), ("bolt", "pp"): (97.5, 1.5e-2),
          ("bolt-wide", "pp"): (97.5, 1.5e-2)}
NAMES = ("sphere", "sand", "bolt", "sand-fast", "sand-patch", "sand-fast-patch", "bolt-wide")
# other nets on the base shape's data (training/pretrained.py VARIANTS and PATCHED)
BASE = {"sand-fast": "sand", "sand-patch": "sand", "sand-fast-patch": "sand", "bolt-wide": "bolt"}
ORDER = ["data_pp_s1", "data_pb_s1", "data_pp_t1001", "data_pb_t1001", "data_pp_shallow_s3",
         "data_pp_shallow_t1002", "guide", "data_pp_guided", "train_pp", "train_pb", "evaluate",
         "evaluate_shallow"]


def evaluate(name: str) -> tuple[str, dict]:
    base = BASE.get(name, name)
    cmd = ["evaluate", "--nets", name, "--data", str(data_dir(base, "pp_t1001").relative_to(ROOT)),
           str(data_dir(base, "pb_t1001").relative_to(ROOT)), "--json"]
    exe = str(Path(sys.executable).with_name("jaxdem"))
    out = subprocess.run([exe, *cmd], check=True, text=True, stdout=subprocess.PIPE, cwd=ROOT).stdout
    return "jaxdem " + " ".join(cmd), json.loads(out)


def verdict(name: str, kind: str, acc: float, mae: float) -> str:
    t = TARGET.get((name, kind))
    if t is None:
        return "—"
    mark = lambda ok: "met" if ok else "**missed**"  # noqa: E731
    out = f"accuracy ≥ {t[0]} %: {mark(acc >= t[0])}"
    if t[1] is not None:
        out += f"; MAE ≤ {t[1]:.1e}: {mark(mae <= t[1])}"
    return out


def render(results: dict) -> str:
    lines = [MARK_BEGIN, "## Shipped contact nets against the paper", "",
             "Command: `python benchmarks/nets_pretrained.py --out docs/BENCHMARKS.md`  ",
             f"Machine: {machine()}  ", f"Date: {dt.date.today().isoformat()}", "",
             "Each shipped net evaluated by `jaxdem evaluate` on test sets made with seed 1001, which "
             "no training step used (100,000 pp and 50,000 pb poses from the paper's sampler). "
             "Accuracy over all poses; MAE over true contacts, mean over the features (pp: volume, "
             "area, point 3, normal 3; pb: volume, area, point 3), unit-size frame, as the paper's "
             "Fig. 14.", "",
             "| nets | kind | accuracy % | paper % | mean MAE | paper MAE | target |",
             "|---|---|---:|---:|---:|---:|---|"]
    for name in NAMES:
        for kind in ("pp", "pb"):
            r = results[name]["report"][kind]
            pa, pm = PAPER_FIG14[BASE.get(name, name)][kind]
            lines.append(f"| {name} | {kind} | {r['accuracy']:.2f} | {pa:.2f} | {r['mae_mean']:.2e} | "
                         f"{pm:.2e} | {verdict(name, kind, r['accuracy'], r['mae_mean'])} |")
    lines += ["", "Per-feature MAE:", "", "| nets | kind | " + " | ".join(
        ["volume", "area", "point x", "point y", "point z", "normal x", "normal y", "normal z"]) + " |",
        "|---|---|" + "---:|" * 8]
    for name in NAMES:
        for kind in ("pp", "pb"):
            m = results[name]["report"][kind]["mae"]
            vals = [f"{v:.2e}" for v in m.values()] + ["—"] * (8 - len(m))
            lines.append(f"| {name} | {kind} | " + " | ".join(vals) + " |")
    lines += ["", "How each was made (`python training/pretrained.py NAME`; wall times on this "
              "machine, 2 cores, often shared by two jobs):", ""]
    for name in NAMES:
        meta = results[name]["meta"]
        size = sum(f.stat().st_size for f in (PRETRAINED_DIR / name).rglob("*") if f.is_file())
        tr = meta["training"]
        lines.append(f"**{name}** ({meta['shape']['n_vertices']} vertices, hash `{meta['shape_hash']}`, "
                     f"{size / 1e6:.2f} MB on disk; pp {tr['pp']['config']['cls']['width']}x"
                     f"{tr['pp']['config']['cls']['depth']} classifier, "
                     f"{tr['pp']['config']['reg']['width']}x{tr['pp']['config']['reg']['depth']} "
                     f"regressor, {tr['pp']['epochs_run']} epochs on {tr['pp']['data']['samples']:,} "
                     f"samples; pb {tr['pb']['config']['cls']['width']}x"
                     f"{tr['pb']['config']['cls']['depth']} classifier, "
                     f"{tr['pb']['config']['reg']['width']}x"
                     f"{tr['pb']['config']['reg']['depth']} regressor, {tr['pb']['epochs_run']} epochs "
                     f"on {tr['pb']['data']['samples']:,} samples)")
        lines.append("")
        steps = meta["recipe"]["steps"]
        for step, s in sorted(steps.items(), key=lambda kv: ORDER.index(kv[0])):
            shared = f" (made by the {BASE[name]} recipe)" if name in BASE and not step.startswith(
                ("train", "evaluate")) and step in results[BASE[name]]["meta"]["recipe"]["steps"] else ""
            lines.append(f"- {step}: `{s['command']}` — {s['seconds']:.0f} s{shared}")
        lines.append(f"- check: `{results[name]['command']}`")
        lines.append("")
    lines.append(MARK_END)
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=None)
    a = ap.parse_args()
    results = {}
    for name in NAMES:
        cmd, report = evaluate(name)
        results[name] = {"command": cmd, "report": report, "meta": pretrained(name).meta}
        print(name, json.dumps({k: (v["accuracy"], v["mae_mean"]) for k, v in report.items()}), flush=True)
    section = render(results)
    print(section)
    if a.out:
        write_section(Path(a.out), section, MARK_BEGIN, MARK_END)


if __name__ == "__main__":
    main()
