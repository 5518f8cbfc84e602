"""Predicted-against-exact scatter plots of the regressor (like the paper's Figs. 8-9)."""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from ..data import Dataset
from ..plotting import pyplot, save_figure
from .model import ContactNet
from .training import MAE_FEATURES, features_targets


def plot_predictions(net: ContactNet, ds: Dataset, png: str | Path, max_points: int = 20000) -> Path:
    plt = pyplot()
    f, lab, _ = features_targets(ds, net)
    c = np.flatnonzero(lab == 1)[:max_points]
    pred = jax.jit(net.predict)(jnp.asarray(f[c]))
    names = MAE_FEATURES[ds.kind]
    fig, axes = plt.subplots(1, len(names), figsize=(2.6 * len(names), 2.8))
    for ax, name in zip(axes, names):
        key, _, comp = name.partition("_")
        t, p = ds.outputs[key][c], np.asarray(pred[key])
        if comp:
            t, p = t[:, "xyz".index(comp)], p[:, "xyz".index(comp)]
        ax.plot(t, p, ",", alpha=0.5)
        lo, hi = float(min(t.min(), p.min())), float(max(t.max(), p.max()))
        ax.plot([lo, hi], [lo, hi], "k-", lw=0.6)
        ax.set_title(f"{name}\nMAE {np.mean(np.abs(p - t)):.2e}", fontsize=8)
        ax.set_xlabel("exact", fontsize=7)
    axes[0].set_ylabel("predicted", fontsize=7)
    return save_figure(fig, png, dpi=100)
