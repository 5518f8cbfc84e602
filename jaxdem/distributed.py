"""Several hosts: one program over the devices of several processes (`jax.distributed`).

Every process runs the same script and calls `initialize()` before any other JAX work. It
connects the process to the others from the environment:

    JAXDEM_COORDINATOR    host:port of process 0 (any free port), e.g. node0:12345
    JAXDEM_NUM_PROCESSES  how many processes take part
    JAXDEM_PROCESS_ID     this process's rank, 0 .. JAXDEM_NUM_PROCESSES - 1

(without them, `jax.distributed.initialize` reads a cluster's own variables: SLURM, Open MPI).
Afterwards `jax.devices()` lists the devices of every process, and an ensemble split over all
of them (`ensemble(..., devices=jax.device_count())`, called under `jax.jit` with the scene
and the member values built alike in every process) runs each process's members on its own
devices; `gathered` brings the members' results to every process. On CPUs the processes
exchange through gloo.
"""

from __future__ import annotations

import os
from collections.abc import Mapping

import jax

ENV = ("JAXDEM_COORDINATOR", "JAXDEM_NUM_PROCESSES", "JAXDEM_PROCESS_ID")


def initialize(env: Mapping[str, str] = os.environ) -> dict:
    """Join the processes named by the environment (see the module text); returns this
    process's rank, the process count and the global and local device counts."""
    given = [k for k in ENV if k in env]
    if given and len(given) < len(ENV):
        missing = sorted(set(ENV) - set(given))
        raise ValueError(f"{', '.join(given)} set but {', '.join(missing)} not: set all three "
                         "(or none, to let jax.distributed read the cluster's variables)")
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    if given:
        jax.distributed.initialize(coordinator_address=env["JAXDEM_COORDINATOR"],
                                   num_processes=int(env["JAXDEM_NUM_PROCESSES"]),
                                   process_id=int(env["JAXDEM_PROCESS_ID"]))
    else:
        jax.distributed.initialize()
    return {"process_id": jax.process_index(), "processes": jax.process_count(),
            "devices": jax.device_count(), "local_devices": jax.local_device_count()}


def gathered(tree):
    """Every leaf of `tree` (arrays spread over the processes' devices) whole, on every
    process, as numpy arrays."""
    from jax.experimental import multihost_utils

    return multihost_utils.process_allgather(tree, tiled=True)
