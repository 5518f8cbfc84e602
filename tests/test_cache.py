"""jaxdem.cache: compiled programs land in $JAXDEM_CACHE/xla and a second process reads them;
the switch and a cache the user set for JAX are respected."""

import os
import subprocess
import sys

# compiles one small program after importing jaxdem; prints how many cache hits JAX reported
PROGRAM = """
import jaxdem, jax, jax.numpy as jnp
from jax._src import monitoring
hits = []
monitoring.register_event_listener(
    lambda event, **kw: hits.append(event) if event == "/jax/compilation_cache/cache_hits" else None)
jax.jit(lambda x: jnp.sin(x) * 3.0 + 1.0)(jnp.arange(7.0)).block_until_ready()
print(len(hits))
"""


def _hits(**env) -> int:
    clean = {k: v for k, v in os.environ.items()
             if k not in ("JAX_COMPILATION_CACHE_DIR", "JAXDEM_COMPILE_CACHE")}
    res = subprocess.run([sys.executable, "-c", PROGRAM], env={**clean, **env},
                         capture_output=True, text=True, check=True)
    return int(res.stdout.split()[-1])


def test_a_second_process_reads_the_programs_the_first_compiled(tmp_path):
    assert _hits(JAXDEM_CACHE=str(tmp_path)) == 0  # compiled, and written
    assert any((tmp_path / "xla").iterdir())
    assert _hits(JAXDEM_CACHE=str(tmp_path)) >= 1  # read back


def test_the_switch_and_a_users_own_jax_cache_are_respected(tmp_path):
    assert _hits(JAXDEM_CACHE=str(tmp_path), JAXDEM_COMPILE_CACHE="0") == 0
    assert not (tmp_path / "xla").exists()
    own = tmp_path / "own"
    assert _hits(JAXDEM_CACHE=str(tmp_path), JAX_COMPILATION_CACHE_DIR=str(own),
                 JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0") == 0
    assert any(own.iterdir()) and not (tmp_path / "xla").exists()
