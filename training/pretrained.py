#!/usr/bin/env python
"""Make the shipped nets of one shape with the project's own commands, step by step, resumable.

    nohup python training/pretrained.py sand > out/pretrained/sand.log 2>&1 &

Steps (each a `jaxdem` command; finished steps are skipped on a rerun, and the commands resume):
  1. paper-sampler training data: pp 1,000,000 (seed 1), pb 500,000 (seed 1)
  2. fresh-seed test data: pp 100,000, pb 50,000 (seed 1001, never used in training)
  3. guide nets: a first pp model trained on the paper data
  4. boundary-guided pp data: 300,000 poses the guide is unsure about (seed 2)
  5. final nets: pp on paper + guided data, pb on paper data
  6. evaluation on the test data; the nets, their metrics and this recipe are copied into
     jaxdem/nets/pretrained/<shape>/
Variants train other nets on the same data; patch variants (PATCHED) start from shipped nets
and train a patch regressor beside their classifier on the paper and shallow-sampler data.
Datasets go to data/ (never committed), work files to out/pretrained/<shape>/.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SHAPES = {
    "sphere": ["--shape", "sphere", "--n-vertices", "400"],
    "sand": ["--shape", "sand", "--n-vertices", "400", "--shape-seed", "0"],
    "bolt": ["--shape", "bolt", "--n-vertices", "1000"],
}
SIZES = {"pp": 1_000_000, "pb": 500_000, "pp_test": 100_000, "pb_test": 50_000, "guided": 300_000}
TRAIN = {"pp": ["--epochs", "40", "--batch-size", "512", "--lr", "2e-3", "--patience", "10",
                "--cls-width", "128", "--reg-width", "128", "--huber-delta", "0.1"],
         "pb": ["--epochs", "40", "--batch-size", "512", "--lr", "2e-3", "--patience", "10",
                "--cls-width", "64", "--reg-width", "128", "--huber-delta", "0.1"]}
# Smaller nets on the same data: the fast end of the speed/accuracy trade (benchmarks/nets_tradeoff.py)
VARIANTS = {"sand-fast": ("sand", {
    "pp": ["--epochs", "40", "--batch-size", "512", "--lr", "3e-3", "--patience", "10",
           "--cls-width", "32", "--cls-depth", "3", "--reg-width", "64", "--reg-depth", "3",
           "--huber-delta", "0.1"],
    "pb": ["--epochs", "40", "--batch-size", "512", "--lr", "3e-3", "--patience", "10",
           "--cls-width", "16", "--cls-depth", "3", "--reg-width", "32", "--reg-depth", "3",
           "--huber-delta", "0.1"]}),
    # the energy-conserving potential net (jaxdem/nets/potential.py) at sand-fast's regressor
    # size, with sand-fast's wall nets (walls keep the regressor)
    "sand-potential": ("sand", {
        "pp": ["--net", "potential", "--epochs", "40", "--batch-size", "512", "--lr", "3e-3",
               "--patience", "8", "--reg-width", "64", "--reg-depth", "3", "--activation", "silu"],
        "pb": ["--epochs", "40", "--batch-size", "512", "--lr", "3e-3", "--patience", "10",
               "--cls-width", "16", "--cls-depth", "3", "--reg-width", "32", "--reg-depth", "3",
               "--huber-delta", "0.1"]})}
# Patch regressors (docs/PHYSICS.md §4, "Patch features") beside the classifier of a shipped
# tier, trained on the paper data and the shallow sampler's with errors relative to the true
# value: the accurate end of the trade for states at rest. Per variant: the tier whose nets it
# starts from, the nets whose wall model it takes (a wall row is cheap, so the most accurate
# one), and the pp training options.
PATCHED = {
    "sand-patch": ("sand", "sand", [
        "--epochs", "40", "--batch-size", "512", "--lr", "2e-3", "--patience", "10",
        "--reg-width", "128", "--huber-delta", "0.1", "--relative-floor", "0.003",
        "--patch", "9", "--patch-steps", "1"]),
    "sand-fast-patch": ("sand-fast", "sand", [
        "--epochs", "40", "--batch-size", "512", "--lr", "3e-3", "--patience", "10",
        "--reg-width", "64", "--reg-depth", "3", "--huber-delta", "0.1",
        "--relative-floor", "0.003", "--patch", "7", "--patch-steps", "1"])}
SHALLOW = {"pp_shallow_s3": (3, 300_000), "pp_shallow_t1002": (1002, 50_000)}
GUIDE = ["--epochs", "12", "--batch-size", "512", "--lr", "2e-3", "--cls-width", "128",
         "--reg-width", "64"]


def data_dir(name: str, part: str) -> Path:
    nv = SHAPES[name][3]
    return ROOT / "data" / f"{name}{nv}_{part}"


class Recipe:
    """Runs steps once each, recording command lines and wall times in steps.json."""

    def __init__(self, name: str):
        self.name, self.work = name, ROOT / "out" / "pretrained" / name
        self.work.mkdir(parents=True, exist_ok=True)
        self.log_path = self.work / "steps.json"
        self.steps = json.loads(self.log_path.read_text()) if self.log_path.exists() else {}

    def run(self, step: str, args: list[str], capture: bool = False) -> str:
        if step in self.steps and not capture:
            print(f"[{self.name}] {step}: done before ({self.steps[step]['seconds']:.0f} s)", flush=True)
            return ""
        cmd = ["jaxdem", *args]
        print(f"[{self.name}] {step}: {' '.join(cmd)}", flush=True)
        t = time.perf_counter()
        exe = [str(Path(sys.executable).with_name("jaxdem")), *args]
        res = subprocess.run(exe, check=True, text=True, stdout=subprocess.PIPE if capture else None)
        self.steps[step] = {"command": " ".join(cmd), "seconds": round(time.perf_counter() - t, 1)}
        tmp = self.log_path.with_suffix(".tmp")
        tmp.write_text(json.dumps(self.steps, indent=1))
        tmp.replace(self.log_path)
        return res.stdout or ""


def rel(p: Path) -> str:
    return str(p.relative_to(ROOT))


def make(name: str) -> dict:
    """The full recipe of shape `name`, or of a variant (its own nets on the base shape's data
    and guide, which the base recipe makes)."""
    base, train = VARIANTS.get(name, (name, TRAIN))
    r, shape = Recipe(name), SHAPES[base]
    if name != base:
        if not (ROOT / "out" / "pretrained" / base / "guide").exists():
            make(base)
        r_base = Recipe(base)
        r.steps.update({k: v for k, v in r_base.steps.items() if k.startswith(("data_", "guide"))})
    name_data = base
    for part, kind, seed in (("pp_s1", "pp", 1), ("pb_s1", "pb", 1),
                             ("pp_t1001", "pp", 1001), ("pb_t1001", "pb", 1001)):
        n = SIZES[kind if part.endswith("s1") else f"{kind}_test"]
        r.run(f"data_{part}", ["dataset", *shape, "--kind", kind, "--samples", str(n), "--seed",
                               str(seed), "--out", rel(data_dir(name_data, part)), "--workers", "2", "--quiet"])
    guide = ROOT / "out" / "pretrained" / base / "guide"
    r.run("guide", ["train", "--data", rel(data_dir(name_data, "pp_s1")), "--kind", "pp", "--out",
                    rel(guide), *GUIDE, "--quiet"])
    r.run("data_pp_guided", ["dataset", *shape, "--kind", "pp", "--samples", str(SIZES["guided"]),
                             "--seed", "2", "--guide", rel(guide), "--out",
                             rel(data_dir(name_data, "pp_guided_s2")), "--workers", "2", "--quiet"])
    nets = r.work / "nets"
    r.run("train_pp", ["train", "--data", rel(data_dir(name_data, "pp_s1")),
                       rel(data_dir(name_data, "pp_guided_s2")), "--kind", "pp", "--out", rel(nets),
                       *train["pp"], "--quiet"])
    r.run("train_pb", ["train", "--data", rel(data_dir(name_data, "pb_s1")), "--kind", "pb", "--out",
                       rel(nets), *train["pb"], "--quiet"])
    report = json.loads(r.run("evaluate", ["evaluate", "--nets", rel(nets), "--data",
                                           rel(data_dir(name_data, "pp_t1001")), rel(data_dir(name_data, "pb_t1001")),
                                           "--plots", rel(r.work / "plots"), "--json"], capture=True))
    return ship(name, nets, report, r.steps)


def start_nets(start: str, walls: str, out: Path) -> None:
    """The shipped nets `start` with the wall model of `walls`, saved to `out`."""
    from jaxdem.nets import ContactNets, pretrained

    a, w = pretrained(start), pretrained(walls)
    meta = {k: v for k, v in a.meta.items() if k not in ("recipe", "test_metrics")}
    meta["training"] = {**a.meta["training"], "pb": w.meta["training"]["pb"]}
    ContactNets(a.shape, {"pp": a.nets["pp"], "pb": w.nets["pb"]}, meta).save(out)


def make_patched(name: str) -> dict:
    """A patch variant: the shipped nets it starts from, copied, with a new pp regressor."""
    start, walls, train = PATCHED[name]
    base = VARIANTS.get(start, (start,))[0]
    r, shape = Recipe(name), SHAPES[base]
    for part, kind, seed, n, extra in (("pp_s1", "pp", 1, SIZES["pp"], []),
                                       ("pp_t1001", "pp", 1001, SIZES["pp_test"], []),
                                       ("pb_t1001", "pb", 1001, SIZES["pb_test"], []),
                                       *((p, "pp", sd, k, ["--sampler", "shallow"])
                                         for p, (sd, k) in SHALLOW.items())):
        r.run(f"data_{part}", ["dataset", *shape, "--kind", kind, "--samples", str(n), "--seed",
                               str(seed), *extra, "--out", rel(data_dir(base, part)),
                               "--workers", "2", "--quiet"])
    nets = r.work / "nets"
    if not (nets / "meta.json").exists():  # the pp classifier is kept
        start_nets(start, walls, nets)
    r.run("train_pp", ["train", "--data", rel(data_dir(base, "pp_s1")),
                       rel(data_dir(base, "pp_shallow_s3")), "--kind", "pp", "--out", rel(nets),
                       *train, "--keep-classifier", "--quiet"])
    report = json.loads(r.run("evaluate", ["evaluate", "--nets", rel(nets), "--data",
                                           rel(data_dir(base, "pp_t1001")), rel(data_dir(base, "pb_t1001")),
                                           "--plots", rel(r.work / "plots"), "--json"], capture=True))
    shallow = json.loads(r.run("evaluate_shallow", ["evaluate", "--nets", rel(nets), "--data",
                                                    rel(data_dir(base, "pp_shallow_t1002")), "--json"],
                               capture=True))
    report["pp_shallow"] = shallow["pp"]
    return ship(name, nets, report, r.steps)


def ship(name: str, nets: Path, report: dict, steps: dict) -> dict:
    """Copy the nets (weights, normalisation, shape, epoch logs) into the package with their recipe."""
    dest = ROOT / "jaxdem" / "nets" / "pretrained" / name
    tmp = dest.with_name(f".{name}.tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    shutil.copytree(nets, tmp, ignore=shutil.ignore_patterns("train_*"))
    meta = json.loads((tmp / "meta.json").read_text())
    for kind in report:
        report[kind].pop("plot", None)
    meta["test_metrics"] = report
    meta["recipe"] = {"script": f"python training/pretrained.py {name}", "steps": steps}
    (tmp / "meta.json").write_text(json.dumps(meta, indent=1, sort_keys=True))
    shutil.rmtree(dest, ignore_errors=True)
    tmp.rename(dest)
    size = sum(f.stat().st_size for f in dest.rglob("*") if f.is_file())
    print(f"[{name}] shipped {rel(dest)} ({size / 1e6:.2f} MB): "
          + "; ".join(f"{k} accuracy {v['accuracy']:.2f} %, MAE {v['mae_mean']:.2e}" for k, v in report.items()))
    return report


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("shapes", nargs="+", choices=sorted(SHAPES) + sorted(VARIANTS) + sorted(PATCHED))
    for name in ap.parse_args().shapes:
        make_patched(name) if name in PATCHED else make(name)


if __name__ == "__main__":
    main()
