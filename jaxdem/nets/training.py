"""Training (optax Adam, cosine schedule, early stopping, resumable orbax checkpoints) and
evaluation of contact nets on a dataset made by `jaxdem dataset`.

Classifier loss: negative log-likelihood on all samples. Regressor loss: mean squared error (or
Huber) in normalised target units on contacts only (a non-contact has no geometry to learn);
each step takes a batch of all samples for the classifier and a proportional batch of contacts
for the regressor. One `lax.scan` over an epoch's batches keeps Python out of the inner loop.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import nnx

from ..data import Dataset
from ..contact import quadrature  # module, not names: it imports this package's features
from ..contact.convex import pair_hull
from .features import PATCH_STEPS, pair_rho_tables, pair_table
from .model import TARGETS, ContactNet, NetConfig, default_configs

MAE_FEATURES = {"pp": ["volume", "area", "point_x", "point_y", "point_z",
                       "normal_x", "normal_y", "normal_z"],
                "pb": ["volume", "area", "point_x", "point_y", "point_z"]}


@dataclass(frozen=True)
class TrainConfig:
    """Defaults follow the paper's Table 1 (100 epochs, batch 128, 10 % held out)."""

    epochs: int = 100
    batch_size: int = 128
    lr: float = 1e-3
    lr_final: float = 1e-5
    holdout: float = 0.1
    patience: int = 10
    seed: int = 0
    cls: NetConfig | None = None
    reg: NetConfig | None = None
    fit_classifier: bool = True  # False: train the regressor alone (e.g. an architecture sweep)
    huber_delta: float | None = None  # regressor loss: None = MSE, else Huber with this delta
    relative_floor: float | None = None  # regressor: errors of sqrt V and sqrt A relative to
    # their true value (floored at this, in unit-frame units), so shallow contacts weigh as
    # much as deep ones; None: in normalised units
    patch: int = 0  # pp: k x k rays of radial overlaps added to the features (0: none)
    patch_steps: int = PATCH_STEPS  # fixed-point steps of each ray's entry into B
    quad: int = 0  # pp: fine grid (quad x quad rays) of the quadrature estimate the regressor
    # corrects (0: none); quad_coarse rays a side find the lens, quad_newton steps enter B
    quad_coarse: int = 7
    quad_newton: int = 1
    detect: str = "classifier"  # what decides contact in a run ("rays": the quadrature;
    # "hull": GJK where the classifier is unsure, convex meshes only)

    def rays(self) -> quadrature.Rays | None:
        """The quadrature resolution of the `quad` features, or None."""
        return (quadrature.Rays(coarse=self.quad_coarse, fine=self.quad, newton=self.quad_newton)
                if self.quad else None)

    def to_dict(self) -> dict:
        return asdict(self)


def features(net: ContactNet, inputs: np.ndarray, chunk: int = 4096) -> np.ndarray:
    """`net.features` of raw inputs (n, 7 or 4) as float32, in fixed-size jitted chunks."""
    fn = jax.jit(net.features)
    n = len(inputs)
    x = np.zeros((-(-n // chunk) * chunk, inputs.shape[1]), np.float32)
    x[:n] = inputs
    x[n:] = inputs[0] if n else 0.0  # padding rows: any valid pose
    return np.concatenate([np.asarray(fn(jnp.asarray(x[i:i + chunk])))
                           for i in range(0, len(x), chunk)])[:n]


def features_targets(ds: Dataset, net: ContactNet) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(features, labels, regression targets) as float32/int32 arrays."""
    o = ds.outputs
    cols = [np.sqrt(o["volume"])[:, None], np.sqrt(o["area"])[:, None], o["point"]]
    if ds.kind == "pp":
        cols.append(o["normal"])
    y = np.concatenate(cols, axis=1)
    return features(net, ds.inputs), o["flag"].astype(np.int32), y.astype(np.float32)


def split_indices(n: int, holdout: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    perm = np.random.default_rng(seed).permutation(n)
    k = max(1, int(round(holdout * n)))
    return perm[k:], perm[:k]


def _set_normalisation(net: ContactNet, f: np.ndarray, lab: np.ndarray, y: np.ndarray) -> None:
    for mlp in (net.classifier, net.regressor):  # the classifier reads the leading columns
        n = mlp.x_mean[...].shape[0]
        mlp.x_mean[...] = jnp.asarray(f[:, :n].mean(0))
        mlp.x_std[...] = jnp.asarray(f[:, :n].std(0) + 1e-6)
    c = lab == 1
    yc = y[c] - np.asarray(net.baseline(jnp.asarray(f[c])))  # what the MLP adds
    net.regressor.y_mean[...] = jnp.asarray(yc.mean(0))
    net.regressor.y_std[...] = jnp.asarray(yc.std(0) + 1e-6)


def _loss(params, gdef, rest, x, lab, xc, yc, fit_classifier=True, huber_delta=None,
          relative_floor=None):
    """Classifier NLL on a batch of all samples (x, lab) plus regressor loss on a batch of
    contacts (xc, yc): the regressor never spends compute on poses without geometry."""
    net = nnx.merge(gdef, params, rest)
    nll = (-jnp.take_along_axis(net.log_probs(x), lab[:, None], axis=1).mean() if fit_classifier
           else jnp.zeros((), x.dtype))
    reg = net.regressor
    err = reg.raw(xc) - (yc - net.baseline(xc) - reg.y_mean[...]) / reg.y_std[...]
    if relative_floor is not None:  # sqrt V, sqrt A: error over the true value
        scale = reg.y_std[...][:2] / jnp.maximum(yc[:, :2], relative_floor)
        err = jnp.concatenate([err[:, :2] * scale, err[:, 2:]], axis=1)
    per = jnp.square(err) if huber_delta is None else optax.huber_loss(err, delta=huber_delta)
    return nll + per.mean(), (nll, per.mean())


def _ckpt_io():
    import orbax.checkpoint as ocp

    return ocp.StandardCheckpointer()


def train(ds: Dataset, cfg: TrainConfig = TrainConfig(), ckpt: str | Path | None = None,
          progress: bool = True, log=print, stop_after: int | None = None
          ) -> tuple[ContactNet, dict[str, Any]]:
    """Train classifier and regressor of `ds.kind`; resumes from `ckpt` if it holds a run.

    `stop_after` ends this call after that many epochs in total (the run resumes later from
    `ckpt`), for jobs that must fit a time slot.
    """
    kind = ds.kind
    cls_cfg, reg_cfg = cfg.cls or default_configs(kind)[0], cfg.reg or default_configs(kind)[1]
    shape = ds.shape
    net = ContactNet(kind, cls_cfg, reg_cfg, nnx.Rngs(cfg.seed),
                     *pair_table(shape, ds.shape_b, ds.scale_b), patch=cfg.patch,
                     patch_steps=cfg.patch_steps, quad=cfg.rays(),
                     quad_tables=pair_rho_tables(shape, ds.shape_b, ds.scale_b, cfg.rays()),
                     detect=cfg.detect, hull=pair_hull(shape, ds.shape_b, ds.scale_b)
                     if cfg.detect == "hull" else None)
    f, lab, y = features_targets(ds, net)
    tr, va = split_indices(len(f), cfg.holdout, cfg.seed)
    trc, vac = tr[lab[tr] == 1], va[lab[va] == 1]
    if len(trc) == 0 or len(vac) == 0:
        raise ValueError("the training or held-out split holds no contacts: generate more samples")
    _set_normalisation(net, f[tr], lab[tr], y[tr])
    gdef, params, rest = nnx.split(net, nnx.Param, ...)
    n_batches = len(tr) // cfg.batch_size
    if n_batches == 0:
        raise ValueError(f"{len(tr)} training samples are fewer than one batch of {cfg.batch_size}")
    sched = optax.cosine_decay_schedule(cfg.lr, cfg.epochs * n_batches, cfg.lr_final / cfg.lr)
    tx = optax.adam(sched)
    opt_state = tx.init(params)
    # classifier and regressor stop independently: each keeps its weights of its best
    # held-out epoch (the classifier overfits hard boundary data long before the regressor)
    setup = {**cfg.to_dict(), "cls": cls_cfg.to_dict(), "reg": reg_cfg.to_dict()}
    state = {"epoch": 0, "best": {"cls": float("inf"), "reg": float("inf")},
             "bad": {"cls": 0, "reg": 0}, "history": [], "config": setup}
    best = {"cls": params, "reg": params}
    ckpt = Path(ckpt).resolve() if ckpt else None
    if ckpt and (ckpt / "train_state.json").exists():
        state = json.loads((ckpt / "train_state.json").read_text())
        if state.setdefault("config", setup) != setup:
            diff = sorted(k for k in setup if state["config"].get(k) != setup[k])
            raise ValueError(f"{ckpt} holds a training run with other settings ({', '.join(diff)}): "
                             "rerun with its settings to resume it, or remove it to start afresh")
        target = {"params": params, "opt": opt_state, "best_cls": params, "best_reg": params}
        got = _ckpt_io().restore(ckpt / "train_ckpt", target)
        params, opt_state = got["params"], got["opt"]
        best = {"cls": got["best_cls"], "reg": got["best_reg"]}
        log(f"resumed from {ckpt} at epoch {state['epoch']}")
    parts = ("cls", "reg") if cfg.fit_classifier else ("reg",)

    reg_batch = max(1, len(trc) // n_batches)
    val = tuple(jnp.asarray(a) for a in (f[va], lab[va], f[vac], y[vac]))

    @jax.jit
    def run_epoch(params, opt_state, xb, lb, xcb, ycb):
        def body(carry, batch):
            p, s = carry
            (l, _), g = jax.value_and_grad(_loss, has_aux=True)(p, gdef, rest, *batch,
                                                                 cfg.fit_classifier, cfg.huber_delta,
                                                                 cfg.relative_floor)
            u, s = tx.update(g, s, p)
            return (optax.apply_updates(p, u), s), l
        (params, opt_state), losses = jax.lax.scan(body, (params, opt_state), (xb, lb, xcb, ycb))
        return params, opt_state, losses.mean()

    val_loss = jax.jit(lambda p: _loss(p, gdef, rest, *val, cfg.fit_classifier,
                                       cfg.huber_delta, cfg.relative_floor))
    from tqdm import tqdm

    bar = tqdm(total=cfg.epochs, initial=state["epoch"], unit="epoch", disable=not progress)
    last = cfg.epochs if stop_after is None else min(cfg.epochs, stop_after)
    while state["epoch"] < last and min(state["bad"][k] for k in parts) < cfg.patience:
        t0 = time.perf_counter()
        rng = np.random.default_rng([cfg.seed, state["epoch"]])
        idx = rng.permutation(tr)[: n_batches * cfg.batch_size].reshape(n_batches, -1)
        cdx = rng.permutation(trc)[: n_batches * reg_batch].reshape(n_batches, -1)
        params, opt_state, tl = run_epoch(params, opt_state, f[idx], lab[idx], f[cdx], y[cdx])
        vl, (vn, vm) = val_loss(params)
        rec = {"epoch": state["epoch"] + 1, "train_loss": float(tl), "val_loss": float(vl),
               "val_nll": float(vn), "val_reg": float(vm), "seconds": time.perf_counter() - t0}
        state["history"].append(rec)
        state["epoch"] += 1
        for k, val in (("cls", rec["val_nll"]), ("reg", rec["val_reg"])):
            if val < state["best"][k]:
                state["best"][k], state["bad"][k], best[k] = val, 0, params
            else:
                state["bad"][k] += 1
        if ckpt:
            _save_train_state(ckpt, params, opt_state, best, state)
        bar.update(1)
        bar.set_postfix(train=f"{rec['train_loss']:.4f}", val=f"{rec['val_loss']:.4f}")
    bar.close()
    net = nnx.merge(gdef, nnx.State({**best["reg"], "classifier": best["cls"]["classifier"]}), rest)
    info = {"config": {**cfg.to_dict(), "cls": cls_cfg.to_dict(), "reg": reg_cfg.to_dict()},
            "epochs_run": state["epoch"],
            "best_val_nll": state["best"]["cls"] if cfg.fit_classifier else None,
            "best_val_reg": state["best"]["reg"],
            "best_epoch": {k: 1 + int(np.argmin([h[f"val_{'nll' if k == 'cls' else 'reg'}"]
                                                 for h in state["history"]])) for k in parts},
            "stopped_early": min(state["bad"][k] for k in parts) >= cfg.patience,
            "history": state["history"],
            "train_samples": int(len(tr)), "holdout_samples": int(len(va)),
            "data": {k: ds.meta[k] for k in ("kind", "seed", "samples", "sampler_version",
                                             "shape_hash", "n_vertices", "parts", "shape_b_hash", "scale_b")
                     if k in ds.meta}}
    return net, info


def _save_train_state(ckpt: Path, params, opt_state, best: dict, state: dict) -> None:
    """Checkpoint atomically: orbax writes a temporary directory and renames it."""
    ckpt.mkdir(parents=True, exist_ok=True)
    io = _ckpt_io()
    io.save(ckpt / "train_ckpt", {"params": params, "opt": opt_state, "best_cls": best["cls"],
                                  "best_reg": best["reg"]}, force=True)
    io.wait_until_finished()
    tmp = ckpt / ".train_state.json.tmp"
    tmp.write_text(json.dumps(state))
    os.replace(tmp, ckpt / "train_state.json")


def evaluate(net: ContactNet, ds: Dataset) -> dict[str, Any]:
    """Accuracy (%) of the classifier on all samples and MAE of the regressor on true contacts,
    per feature and their mean (the paper's Fig. 14 measure), in the unit frame."""
    f, lab, _ = features_targets(ds, net)
    with jax.enable_x64(getattr(net, "detect", "") == "hull"):  # GJK in float64, as in a run
        pred = jax.jit(net.predict)(jnp.asarray(f))
    acc = float(np.mean((np.asarray(pred["flag"]) > 0.5) == (lab == 1)) * 100.0)
    c = lab == 1
    truth = {"volume": ds.outputs["volume"], "area": ds.outputs["area"]}
    got = {"volume": np.asarray(pred["volume"]), "area": np.asarray(pred["area"])}
    for j, a in enumerate("xyz"):
        truth[f"point_{a}"], got[f"point_{a}"] = ds.outputs["point"][:, j], np.asarray(pred["point"])[:, j]
        if ds.kind == "pp":
            truth[f"normal_{a}"] = ds.outputs["normal"][:, j]
            got[f"normal_{a}"] = np.asarray(pred["normal"])[:, j]
    mae = {k: float(np.mean(np.abs(got[k][c] - truth[k][c]))) for k in MAE_FEATURES[ds.kind]}
    return {"accuracy": acc, "mae_mean": float(np.mean(list(mae.values()))), "mae": mae,
            "samples": int(len(f)), "contacts": int(c.sum()), "targets": TARGETS[ds.kind]}

