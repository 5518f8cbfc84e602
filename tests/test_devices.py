"""Several devices and hosts: an ensemble split over 4 forced CPU devices, or over two processes
of 2 devices each joined by `jaxdem.distributed`, equals its run on one device, member for
member. Each check runs in fresh processes, because the device count is fixed when jax starts."""

import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

pytestmark = pytest.mark.slow


def _env(devices: int, **extra) -> dict:
    return {**os.environ, "XLA_FLAGS": f"--xla_force_host_platform_device_count={devices}",
            "JAX_PLATFORMS": "cpu", **extra}


def _result(out: str) -> dict:
    return json.loads(out.strip().splitlines()[-1])


def run_on_devices(code: str, devices: int = 4) -> dict:
    """Run `code` (which prints one JSON line last) in a process with `devices` CPU devices."""
    out = subprocess.run([sys.executable, "-c", textwrap.dedent(code)], env=_env(devices),
                         capture_output=True, text=True, timeout=900)
    assert out.returncode == 0, out.stderr[-3000:]
    return _result(out.stdout)


ENSEMBLE = """
    import json
    import jax, jax.numpy as jnp, numpy as np
    from jaxdem.ensemble import ensemble, replicated
    from jaxdem.scenes import scene

    with jax.enable_x64(True):
        sim = scene("clusters")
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


PROCESSES = """
    import json, os
    import numpy as np
    if os.environ.get("JAXDEM_COORDINATOR"):
        from jaxdem.distributed import gathered, initialize
        info = initialize()
    else:
        info, gathered = {"processes": 1}, np.asarray
    import jax, jax.numpy as jnp
    from jaxdem.ensemble import ensemble
    from jaxdem.scenes import scene

    with jax.enable_x64(True):
        sim = scene("clusters")
        run = sim.rollout(600, remat=False, log=lambda *_: None)
        mus = jnp.linspace(0.0, 0.8, 8)
        final = jax.jit(lambda: ensemble(run, sim.model, sim.state, devices=jax.device_count(),
                                         mu=mus, wall_mu=mus))()
        xs = np.asarray(gathered(final.x))
    print(json.dumps({**info, "x": xs.tolist()}))
"""


def test_two_processes_joined_by_jax_distributed_agree_with_one():
    """Two processes on localhost, 2 CPU devices each, joined through `jaxdem.distributed`
    (coordinator, process count and rank from the environment), split an 8-member ensemble
    over the 4 devices; both hold every member's result after `gathered`, equal to one
    process with 4 devices to round-off."""
    import socket

    with socket.socket() as sk:
        sk.bind(("localhost", 0))
        port = sk.getsockname()[1]
    code = textwrap.dedent(PROCESSES)
    procs = [subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True,
                              env=_env(2, JAXDEM_COORDINATOR=f"localhost:{port}",
                                       JAXDEM_NUM_PROCESSES="2", JAXDEM_PROCESS_ID=str(k)))
             for k in range(2)]
    outs = [p.communicate(timeout=900) for p in procs]
    for p, (_, err) in zip(procs, outs):
        assert p.returncode == 0, err[-3000:]
    a, b = (_result(o) for o, _ in outs)
    one = run_on_devices(PROCESSES, devices=4)
    assert (a["process_id"], b["process_id"]) == (0, 1)
    assert a["processes"] == b["processes"] == 2 and a["devices"] == 4 and a["local_devices"] == 2
    xa, xb, x1 = (np.asarray(r["x"]) for r in (a, b, one))
    assert xa.shape == x1.shape == (8, 16, 3)
    np.testing.assert_allclose(xa, x1, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(xa, xb)
    assert np.ptp(x1[:, 0, 0]) > 1e-5  # the members differ


def test_distributed_names_a_partial_environment():
    from jaxdem.distributed import initialize

    with pytest.raises(ValueError, match="JAXDEM_PROCESS_ID not: set all three"):
        initialize({"JAXDEM_COORDINATOR": "localhost:1", "JAXDEM_NUM_PROCESSES": "2"})


SCENE = """
    import json
    import jax, jax.numpy as jnp, numpy as np
    from jaxdem.scenes import scene

    def final(backend, devices, steps):
        sim = scene("packed", backend=backend, n=60, vertices=400, threads=1, side=0.04,
                    fallback=None if backend == "neural" else "exact", devices=devices)
        kick = 0.05 * jnp.sin(jnp.arange(3.0 * sim.model.n)).reshape(-1, 3)  # set it moving
        sim.state = sim.state.replace(v=sim.state.v + kick)
        out = sim.run(steps, chunk=250, log=lambda *_: None)
        return sim, out

    with jax.enable_x64(True):
        one, out1 = final("neural", None, 1000)
        four, out4 = final("neural", 4, 1000)
        ex1, _ = final("exact", None, 40)
        ex4, _ = final("exact", 4, 40)
        try:
            scene("packed", backend="neural", n=60, vertices=400, threads=1, side=0.04, devices=5)
            refused = ""
        except ValueError as e:
            refused = str(e)
        moved = float(jnp.max(jnp.linalg.norm(one.state.x - scene(
            "packed", backend="neural", n=60, vertices=400, threads=1, side=0.04).state.x, axis=1)))
        print(json.dumps({
            "diff": float(np.max(np.abs(np.asarray(four.state.x) - np.asarray(one.state.x)))),
            "diff_q": float(np.max(np.abs(np.asarray(four.state.q) - np.asarray(one.state.q)))),
            "diff_exact": float(np.max(np.abs(np.asarray(ex4.state.x) - np.asarray(ex1.state.x)))),
            "contacts": [int(out1["contacts_pp"].sum()), int(out4["contacts_pp"].sum())],
            "on": len(four.state.x.sharding.device_set), "moved": moved, "refused": refused}))
"""


def test_one_scene_split_over_four_devices_equals_its_run_on_one():
    """A packing of 60 sand grains set moving, its pair work split over 4 forced CPU devices
    (each evaluates a quarter of the neighbour slots; forces summed over devices): after 1000
    neural steps the positions equal the one-device run's to round-off (1e-6 d_eq; the sums
    run in another order) with the same contact counts, and so do 40 steps of exact geometry
    (manifold3d called from each device); the state lives on all four devices, and more
    devices than the process has are refused by name."""
    r = run_on_devices(SCENE)
    assert r["moved"] > 1e-4  # grains moved a hundredth of their size: the check is not of rest
    assert r["diff"] <= 1e-8 and r["diff_q"] <= 1e-6 and r["diff_exact"] <= 1e-10
    assert r["contacts"][0] == r["contacts"][1] > 0
    assert r["on"] == 4
    assert "this process has 4 device(s)" in r["refused"]
