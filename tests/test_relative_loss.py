"""The regressor's relative loss: errors of sqrt V and sqrt A count as fractions of their true
values, so that a shallow contact's error weighs as much as a deep one's of the same fraction,
and the floor caps the weight of the tiniest volumes."""

import jax.numpy as jnp
import numpy as np
from flax import nnx

from jaxdem.nets.features import pair_table
from jaxdem.nets.model import ContactNet, default_configs
from jaxdem.nets.training import _loss
from jaxdem.shapes import sand


def test_relative_errors_of_sqrt_v_and_sqrt_a_weigh_alike_at_every_size():
    net = ContactNet("pp", *default_configs("pp"), nnx.Rngs(0), *pair_table(sand(400), None, 1.0))
    reg = net.regressor
    xc = jnp.asarray(np.random.default_rng(0).normal(size=(6, reg.x_mean.shape[0])), jnp.float32)
    raw = np.asarray(reg.raw(xc), np.float64)
    std = np.asarray(reg.y_std[...], np.float64)
    # shift the sqrt V and sqrt A columns' mean so that every prediction there is positive
    mean = np.asarray(reg.y_mean[...], np.float64)
    mean[:2] = 1e-3 - (raw[:, :2] * std[:2]).min(0)
    reg.y_mean[...] = jnp.asarray(mean, jnp.float32)
    pred = raw * std + mean  # the regressor's prediction in target units
    gdef, params, rest = nnx.split(net, nnx.Param, ...)
    rel = np.array([0.1, -0.05, 0.2, 0.02, -0.1, 0.3])
    y = pred.copy()
    y[:, :2] = pred[:, :2] / (1 + rel[:, None])  # predictions err by rel of the truth

    def loss(floor):
        return float(_loss(params, gdef, rest, xc, jnp.zeros(6, jnp.int32), xc,
                           jnp.asarray(y, jnp.float32), fit_classifier=False,
                           relative_floor=floor)[1][1])

    cols = raw.shape[1]
    np.testing.assert_allclose(loss(1e-9), 2 * np.mean(rel ** 2) / cols, rtol=2e-3)
    floor = 10 * y[:, :2].max()  # every truth below the floor: errors over the floor
    expect = np.sum(((pred[:, :2] - y[:, :2]) / floor) ** 2) / (6 * cols)
    np.testing.assert_allclose(loss(floor), expect, rtol=2e-3)
    # without it, the same errors count in normalised units
    plain = np.sum(((pred[:, :2] - y[:, :2]) / std[:2]) ** 2) / (6 * cols)
    np.testing.assert_allclose(loss(None), plain, rtol=2e-3)
