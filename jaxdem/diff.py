"""Gradients through whole runs, checked: a small scene with every kind of contact (the
"gradient" scene, `jaxdem.scenes.gradient`), its derivatives by reverse mode against central
finite differences, and the memory reverse mode needs per step (with and without
`jax.checkpoint` on the step).

The outcome is the sum of the grains' final x and z; the derivatives are with respect to mu,
kn (one friction coefficient for pairs and walls) and the initial velocities (one random direction), in float64 with float64 nets.
"""

from __future__ import annotations

import time
from dataclasses import replace

import jax
import jax.numpy as jnp
import numpy as np

from .engine import effort
from .scenes import scene


def outcome(state) -> jax.Array:
    """The scalar the checks differentiate: sum of final x and z over the grains (m)."""
    return jnp.sum(state.x[:, 0]) + jnp.sum(state.x[:, 2])


def check_gradients(backend: str = "sphere", steps: int = 1000, nets=None, seed: int = 0,
                    rel_step: float = 1e-6, log=print) -> dict:
    """Reverse-mode derivatives of `outcome` after `steps` steps with respect to mu, kn and the
    initial velocities (along one random direction) against central finite differences."""
    from .engine.rollout import cast_nets

    with jax.enable_x64(True):
        sim = scene("gradient", backend=backend, nets=nets)
        sim.model = cast_nets(sim.model, jnp.float64)
        run = sim.rollout(steps, log=log)
        model0, state0 = sim.model, sim.state
        direction = jnp.asarray(np.random.default_rng(seed).normal(size=state0.v.shape))

        def f(mu, kn, dv):
            final = run(model0.set(mu=mu, wall_mu=mu, kn=kn), state0.replace(v=state0.v + dv))
            return outcome(final), final.stats["overflow"]

        args = (model0.mu, model0.kn, jnp.zeros_like(state0.v))
        t0 = time.perf_counter()
        fast = effort.options(7 * steps * sim.model.n, sim.model)  # one reverse pass, six runs for the FD
        grad = jax.jit(jax.grad(lambda *a: f(*a)[0], argnums=(0, 1, 2)), compiler_options=fast)
        g = grad(*args)
        seconds = time.perf_counter() - t0
        fwd = jax.jit(f, compiler_options=fast)
        value, over = fwd(*args)
        if bool(over):
            raise RuntimeError("the rollout outgrew its buffers: raise margin in Simulation.rollout")
        rows = {}
        for name, i, h, ad in (("mu", 0, rel_step * float(model0.mu), g[0]),
                               ("kn", 1, rel_step * float(model0.kn), g[1]),
                               ("velocity", 2, rel_step, jnp.sum(g[2] * direction))):
            delta = h * direction if i == 2 else h
            hi = list(args)
            lo = list(args)
            hi[i], lo[i] = args[i] + delta, args[i] - delta
            fd = (float(fwd(*hi)[0]) - float(fwd(*lo)[0])) / (2 * h)
            rows[name] = {"grad": float(ad), "finite_difference": fd,
                          "rel_error": abs(float(ad) - fd) / max(abs(fd), 1e-300)}
            log(f"d outcome / d {name}: reverse mode {float(ad):.6e}, finite difference {fd:.6e}")
    return {"backend": backend, "steps": steps, "outcome": float(value), "derivatives": rows,
            "max_rel_error": max(r["rel_error"] for r in rows.values()),
            "grad_seconds": seconds}


def memory_per_step(backend: str = "sphere", steps: tuple[int, int] = (200, 400), nets=None,
                    log=print) -> dict:
    """Temporary memory (bytes) of the compiled reverse pass, per step, from XLA's memory
    analysis at two run lengths: with the step checkpointed and without. The programs are
    compiled fast (`engine.effort`): their buffers are those of the optimised ones (spheres:
    739 and 6263 bytes per step either way) in 84 % of the time."""
    from .engine.rollout import rollout

    out = {}
    with jax.enable_x64(True):
        sim = scene("gradient", backend=backend, nets=nets)
        sim.rollout(max(steps), log=log)  # sizes the buffers for the longer run
        for remat in (True, False):
            temp = []
            for n in steps:
                def loss(mu, n=n, remat=remat):
                    final, _, _ = rollout(replace(sim.model, mu=mu), sim.state, sim.nbrs, n,
                                          sim.caps, remat)
                    return outcome(final)
                compiled = jax.jit(jax.grad(loss)).lower(sim.model.mu).compile(compiler_options=effort.FAST)
                temp.append(compiled.memory_analysis().temp_size_in_bytes)
            out["checkpointed" if remat else "plain"] = (temp[1] - temp[0]) / (steps[1] - steps[0])
    state_bytes = sum(np.asarray(a).nbytes for a in jax.tree.leaves(sim.state))
    return {"backend": backend, "bytes_per_step": out, "state_bytes": int(state_bytes),
            "steps": list(steps)}


def calibrate_friction(target_mu: float = 0.45, start_mu: float = 0.2, backend: str = "sphere",
                       steps: int = 3000, iterations: int = 8, tol: float = 1e-4, nets=None,
                       log=print) -> dict:
    """Recover a friction coefficient from an outcome by gradient steps through the run: the
    sliding distance of grain A in the "gradient" scene is simulated at `target_mu` (the
    "measurement"), then mu is fitted from `start_mu` by Gauss-Newton steps on the squared
    misfit, each from the residual and its derivative by reverse mode through all `steps` steps.
    Over 3000 steps (30 ms) a sphere stops sliding and rolls at 2 v0 / (7 mu g), so the
    distance is nonlinear in mu and the fit takes several steps."""
    with jax.enable_x64(True):
        sim = scene("gradient", backend=backend, nets=nets)
        run = sim.rollout(steps, log=log)
        model0, state0 = sim.model, sim.state

        def distance(mu):
            final = run(model0.set(mu=mu, wall_mu=mu), state0)
            return final.x[0, 0] - state0.x[0, 0]

        fast = effort.options((iterations + 1) * steps * sim.model.n, sim.model)
        measured = float(jax.jit(distance, compiler_options=fast)(jnp.asarray(target_mu)))
        residual = jax.jit(jax.value_and_grad(lambda mu: distance(mu) - measured),
                           compiler_options=fast)
        mu, history = jnp.asarray(start_mu), []
        for it in range(iterations):
            r, dr = residual(mu)
            history.append({"mu": float(mu), "misfit_m": float(r), "slope": float(dr)})
            log(f"iteration {it}: mu {float(mu):.5f}, misfit {float(r):.3e} m")
            if abs(float(r)) < tol * abs(measured):
                break
            mu = jnp.clip(mu - r / dr, 0.0, 2.0)
    return {"backend": backend, "steps": steps, "target_mu": target_mu, "start_mu": start_mu,
            "measured_distance": measured, "mu": history[-1]["mu"], "history": history,
            "rel_error": abs(history[-1]["mu"] - target_mu) / target_mu}
