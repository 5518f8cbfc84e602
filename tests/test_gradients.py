"""Gradients through whole jitted runs (issue 6, part 1): reverse mode against central finite
differences in float64 over 1000 steps of a scene with sliding friction, pair and wall
contacts; jax.checkpoint's memory; the exact backend refusing by name."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxdem.diff import check_gradients, memory_per_step
from jaxdem.scenes.gradient import gradient_scene

pytestmark = pytest.mark.slow


@pytest.mark.parametrize("backend", ["sphere", "neural"])
def test_reverse_mode_matches_finite_differences_over_1000_steps(backend):
    # the classifier-regressor nets: the default quadrature nets' derivatives are measured in
    # docs/PHYSICS.md §4 (within 3e-6 in mu and kn), their 1000-step check costs twice the time
    from jaxdem.nets import pretrained

    m = check_gradients(backend, steps=1000, nets=pretrained("sand") if backend == "neural"
                        else None, log=lambda *_: None)
    d = m["derivatives"]
    # the scene exercises what it claims: friction acts (mu matters) and so do the contacts (kn)
    assert abs(d["mu"]["finite_difference"]) > 1e-5
    assert abs(d["kn"]["finite_difference"]) * 1e14 > 1e-5
    assert m["max_rel_error"] < 1e-2, d


def test_the_scene_has_sliding_pair_and_wall_contacts():
    with jax.enable_x64(True):
        sim = gradient_scene("sphere")
        x0 = np.asarray(sim.state.x)
        out = sim.run(1000, chunk=1000, log=lambda *_: None)
        x = np.asarray(sim.state.x)
    # C lands on B (which then bounces off the floor: undamped) while A slides throughout
    assert out["contacts_pp"].max() >= 1 and out["contacts_pb"].min() >= 1
    t = 0.01  # grain 0 slides at 0.2 m/s, decelerated by mu g
    assert x[0, 0] - x0[0, 0] == pytest.approx(0.2 * t - 0.5 * 0.3 * 9.81 * t ** 2, rel=1e-3)


def test_checkpointing_the_step_keeps_one_state_per_step():
    m = memory_per_step("sphere", steps=(100, 200))
    per = m["bytes_per_step"]
    assert per["checkpointed"] <= 2 * m["state_bytes"]
    assert per["plain"] > 3 * per["checkpointed"]


def test_the_exact_backend_refuses_gradients_by_name():
    from jaxdem.contact.exact import NotDifferentiable, pair_geometry
    from jaxdem.engine import Scene, Simulation
    from jaxdem.shapes import sand

    shape = sand(400)
    sc = Scene(gravity=(0, 0, 0))
    sc.add_particles(shape, 0.01, np.array([[0.0, 0, 0], [0.011, 0, 0]]))
    with jax.enable_x64(True):
        sim = Simulation(sc, dt=1e-5, backend="exact", workers=1)
        with pytest.raises(ValueError, match="not differentiable"):
            sim.rollout(10)
        kinds = ((shape, shape, 1.0),)

        def vol(dx):
            xb = jnp.array([[0.009, 0.0, 0.0]]) + dx
            q = jnp.array([[1.0, 0, 0, 0]])
            return pair_geometry((kinds, 1), jnp.zeros((1, 3)), q, xb, q, jnp.array([0.01]),
                                 jnp.zeros(1, jnp.int32), jnp.ones(1, bool))["volume"].sum()
        assert float(vol(jnp.zeros(3))) > 0
        with pytest.raises(NotDifferentiable, match="backend='neural' and fallback=None"):
            jax.grad(vol)(jnp.zeros(3))


def test_the_exact_fallback_must_be_off_to_differentiate():
    from jaxdem.engine import Scene, Simulation
    from jaxdem.shapes import sand

    sc = Scene(gravity=(0, 0, -9.81))
    sc.add_wall((0, 0, 0), (0, 0, 1))
    sc.add_particles(sand(400), 0.01, np.array([[0.0, 0, 0.02], [0.05, 0, 0.02]]))
    with jax.enable_x64(True):
        sim = Simulation(sc, dt=1e-5, backend="neural")  # fallback="exact" by default
        with pytest.raises(ValueError, match="fallback=None"):
            sim.rollout(10)


def test_calibration_recovers_the_friction_coefficient():
    from jaxdem.diff import calibrate_friction

    m = calibrate_friction(target_mu=0.45, start_mu=0.2, backend="sphere", steps=3000,
                           log=lambda *_: None)
    assert m["rel_error"] < 1e-3
    assert 2 < len(m["history"]) <= 8  # nonlinear (the grain starts rolling), a few steps
    assert abs(m["history"][0]["misfit_m"]) > 1e-4  # it started far off
