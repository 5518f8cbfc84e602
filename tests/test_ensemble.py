"""Ensembles: a friction ensemble is the same program as its members
run one by one, member for member, and friction orders the outcome."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxdem.scenes.gradient import gradient_scene
from jaxdem.ensemble import ensemble

pytestmark = pytest.mark.slow


def test_a_vmapped_friction_ensemble_equals_its_members_run_one_by_one():
    with jax.enable_x64(True):
        sim = gradient_scene("sphere")
        run = sim.rollout(1000, remat=False, log=lambda *_: None)
        mus = jnp.array([0.1, 0.25, 0.4, 0.5])  # all still sliding at 10 ms: 2 v0 / (7 mu g) > t
        batch = jax.jit(lambda: ensemble(run, sim.model, sim.state, mu=mus, wall_mu=mus))()
        assert not np.any(np.asarray(batch.stats["overflow"]))
        one = jax.jit(lambda mu: run(sim.model.set(mu=mu, wall_mu=mu), sim.state))
        for k, mu in enumerate(mus):
            np.testing.assert_allclose(np.asarray(batch.x[k]), np.asarray(one(mu).x), rtol=0, atol=1e-12)
        slide = np.asarray(batch.x[:, 0, 0] - sim.state.x[0, 0])
        assert np.all(np.diff(slide) < 0)  # more friction, shorter slide
        t = 0.01
        assert slide == pytest.approx(0.2 * t - 0.5 * np.asarray(mus) * 9.81 * t ** 2, rel=1e-3)


def test_ensemble_members_rebuild_their_own_lists_in_one_batch():
    """Two clusters of spheres sliding on the floor into each other, at four frictions: their
    first contacts are beyond the initial list's reach, so lists must be rebuilt, and the
    members slide by different amounts, so they rebuild at different steps; the batch decides
    the rebuilds once per step, and every member still equals its own run."""
    from jaxdem.scenes import scene

    with jax.enable_x64(True):
        sim = scene("clusters")
        run = sim.rollout(2000, remat=False, log=lambda *_: None)
        mus = jnp.array([0.0, 0.2, 0.4, 0.8])
        batch = jax.jit(lambda: ensemble(run, sim.model, sim.state, mu=mus, wall_mu=mus))()
        assert not np.any(np.asarray(batch.stats["overflow"]))
        one = jax.jit(lambda mu: run(sim.model.set(mu=mu, wall_mu=mu), sim.state))
        for k, mu in enumerate(mus):
            np.testing.assert_allclose(np.asarray(batch.x[k]), np.asarray(one(mu).x), rtol=0, atol=1e-12)
        xb, vb = np.asarray(batch.x), np.asarray(batch.v)
        assert np.all(vb[:, :8, 0].mean(-1) < 0.25)  # the clusters met and pushed back
        assert np.ptp(xb[:, 0, 0]) > sim.skin  # the members part by more than a rebuild's reach


def test_ensemble_names_bad_fields():
    with jax.enable_x64(True):
        sim = gradient_scene("sphere")
        with pytest.raises(ValueError, match="no field"):
            ensemble(lambda m, s: s, sim.model, sim.state, friction=jnp.ones(2))
        with pytest.raises(ValueError, match="same number"):
            ensemble(lambda m, s: s, sim.model, sim.state, mu=jnp.ones(2), kn=jnp.ones(3))
