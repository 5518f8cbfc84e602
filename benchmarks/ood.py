"""Out-of-distribution contacts in a real run.

The quick packing (200 sand grains falling into a 6 cm box, `scenarios/packing.py`) runs with
the shipped sand-fast nets. At a few instants the grain-grain candidates are audited against
manifold3d (`jaxdem.nets.audit`): how many lie beyond the training range or have an unsure
classifier verdict, and which share of the nets' errors those hold. Then the same settling runs
with the exact fallback at confidence 0 (out-of-range only) and 0.9 (also verdicts between 0.1
and 0.9): the counts the run logs, the time per step, and the settled packing.

    python benchmarks/ood.py --out out/ood.json
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace

import jax
import numpy as np

from jaxdem.contact.table import with_confidence


def settle(confidence: float, steps: int, audit_at: tuple[int, ...] = (), nets_name="sand-fast"):
    from jaxdem.nets import load_nets
    from jaxdem.nets.audit import audit_pairs
    from scenarios import packing

    cfg = dict(packing.PRESETS["quick"], seed=0)
    nets = load_nets(nets_name)
    with jax.enable_x64(True):
        sim, _ = packing.build(cfg, "neural", nets)  # fallback="exact": out-of-range contacts
        sim.model = replace(sim.model, table=with_confidence(sim.model.table, confidence))
        sim.run(500, chunk=500, log=lambda *_: None)  # compile and the first 10 ms
        audits, counts = [], {"out_of_range": 0, "unsure": 0}
        done, seconds = 500, 0.0
        for stop in sorted(set(audit_at) | {steps}):
            t0 = time.perf_counter()
            out = sim.run(stop - done, chunk=1000, log=lambda *_: None)
            jax.block_until_ready(sim.state.x)
            seconds += time.perf_counter() - t0
            counts = {k: counts[k] + int(np.sum(out[k])) for k in counts}
            done = stop
            if stop in audit_at:
                audits.append({"t": float(sim.state.t), **audit_pairs(sim, nets)})
        z = np.asarray(sim.state.x)[:, 2]
    return {"confidence": confidence, "steps": steps, "ms_per_step": 1e3 * seconds / (steps - 500),
            "evaluations": counts, "mean_height": float(z.mean()), "audits": audits}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=35000, help="the quick preset's 0.7 s at dt 2e-5")
    ap.add_argument("--out", default="out/ood.json")
    a = ap.parse_args()
    rows = [settle(0.0, a.steps, audit_at=(2500, 10000, a.steps)), settle(0.9, a.steps)]
    with open(a.out, "w") as f:
        json.dump(rows, f, indent=1)
    for r in rows:
        print(f"confidence {r['confidence']}: {r['ms_per_step']:.2f} ms/step, evaluations sent "
              f"{r['evaluations']}, mean height {r['mean_height']:.4f} m")
    for au in rows[0]["audits"]:
        print(f"t {au['t']:.3f} s: {au['candidates']} candidates, {au['contacts']} contacts, "
              f"{au['out_of_range']} out of range, error rate {au['error_rate']:.4f}, volume error "
              f"{au['volume_error']:.4f}")
        for lv in au["levels"]:
            print(f"   confidence {lv['confidence']}: sent {lv['sent_fraction']:.4f}, errors caught "
                  f"{lv['errors_caught']:.3f}, error rate after {lv['error_rate_after']:.4f}, "
                  f"volume error after {lv['volume_error_after']:.4f}")


if __name__ == "__main__":
    main()
