"""Several devices: an ensemble split over 4 forced CPU devices equals its run on one, member for
member. Each check runs in a fresh process, because the device count is fixed when jax starts."""

import json
import os
import subprocess
import sys
import textwrap

import pytest

pytestmark = pytest.mark.slow


def run_on_devices(code: str, devices: int = 4) -> dict:
    """Run `code` (which prints one JSON line last) in a process with `devices` CPU devices."""
    env = {**os.environ, "XLA_FLAGS": f"--xla_force_host_platform_device_count={devices}",
           "JAX_PLATFORMS": "cpu"}
    out = subprocess.run([sys.executable, "-c", textwrap.dedent(code)], env=env,
                         capture_output=True, text=True, timeout=900)
    assert out.returncode == 0, out.stderr[-3000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


ENSEMBLE = """
    import json
    import jax, jax.numpy as jnp, numpy as np
    from jaxdem.engine import Scene, Simulation
    from jaxdem.ensemble import ensemble, replicated

    d = 0.01
    g = (np.arange(2) - 0.5) * 1.05 * d
    cube = np.stack(np.meshgrid(g, g, g + 0.5 * d + 0.525 * d, indexing="ij"), -1).reshape(-1, 3)
    x = np.vstack([cube - [1.6 * d, 0, 0], cube + [1.6 * d, 0, 0]])
    v = np.repeat([[0.5, 0.0, 0.0], [-0.5, 0.0, 0.0]], len(cube), axis=0)
    with jax.enable_x64(True):
        sc = Scene(gravity=(0.0, 0.0, -9.81), damping=0.0, mu=0.3, kt=3e9)
        sc.add_wall((0.0, 0.0, 0.0), (0.0, 0.0, 1.0))
        sc.add_spheres(d, x, velocities=v)
        sim = Simulation(sc, dt=1e-5)
        run = sim.rollout(2000, remat=False, log=lambda *_: None)
        mus = jnp.linspace(0.0, 0.8, 8)
        def go(devices):
            return jax.jit(lambda: ensemble(run, sim.model, sim.state, devices=devices, mu=mus,
                                            wall_mu=mus))()
        one, four, two = go(None), go(4), go(2)
        args = jax.jit(lambda m, s: ensemble(run, m, s, devices=4, mu=mus, wall_mu=mus))(
            *replicated((sim.model, sim.state), 4, len(mus)))
        try:
            ensemble(run, sim.model, sim.state, devices=3, mu=mus, wall_mu=mus)
            refused = ""
        except ValueError as e:
            refused = str(e)
        print(json.dumps({
            "devices": len(jax.devices()),
            "four_on": len(four.x.sharding.device_set),
            "diff4": float(jnp.max(jnp.abs(four.x - one.x))),
            "diff2": float(jnp.max(jnp.abs(two.x - one.x))),
            "diff_args": float(jnp.max(jnp.abs(args.x - one.x))),
            "spread": float(jnp.ptp(one.x[:, 0, 0])), "skin": float(sim.skin),
            "overflow": bool(jnp.any(four.stats["overflow"])), "refused": refused}))
"""


def test_an_ensemble_over_four_devices_equals_its_run_on_one():
    """Eight frictions of two sphere clusters sliding into each other (rebuilds at different
    steps per member), split 4 x 2 and 2 x 4 over forced CPU devices: every member's final
    positions equal the one-device ensemble's to round-off (also with model and state passed
    into the jitted call, replicated over the devices), the result lives on all 4 devices, and
    a member count the devices do not divide is refused by name."""
    r = run_on_devices(ENSEMBLE)
    assert r["devices"] == 4 and r["four_on"] == 4 and not r["overflow"]
    assert r["diff4"] <= 1e-12 and r["diff2"] <= 1e-12 and r["diff_args"] <= 1e-12
    assert r["spread"] > r["skin"]  # the members really differ, by more than a rebuild's reach
    assert "do not split evenly over 3 devices" in r["refused"]
