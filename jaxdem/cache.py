"""On-disk caches: the folder ($JAXDEM_CACHE, else ~/.cache/jaxdem) that holds packed states and
JAX's persistent cache of compiled programs, so a scene compiled once (in any process) starts
at once the next time (JAX keeps no program that calls the host: exact geometry's compile in
each process). JAXDEM_COMPILE_CACHE=0 turns the program cache off; a program cache the
user configured for JAX (JAX_COMPILATION_CACHE_DIR) is left as it is."""

from __future__ import annotations

import os
import sys
from pathlib import Path

# every program is cached, however quick to compile: the engine's set-up runs hundreds of small
# ones (the folder is not pruned; delete it to reclaim the space)
_SETTINGS = {"jax_persistent_cache_min_compile_time_secs": 0.0}


def cache_dir() -> Path:
    """$JAXDEM_CACHE, else ~/.cache/jaxdem."""
    return Path(os.environ.get("JAXDEM_CACHE", Path.home() / ".cache" / "jaxdem"))


def enable_compile_cache() -> Path | None:
    """Point JAX's persistent compilation cache at cache_dir()/xla; returns the folder in use, or
    None when off. Before JAX is imported this only sets JAX's environment variables (so
    importing jaxdem stays free of JAX, and subprocesses inherit the cache); after, it updates
    JAX's config, which takes effect if nothing has been compiled yet. Programs with host
    callbacks (the exact backend) are never cached by JAX."""
    if os.environ.get("JAXDEM_COMPILE_CACHE", "1").lower() in ("0", "off", "false", "no"):
        return None
    if os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        return Path(os.environ["JAX_COMPILATION_CACHE_DIR"])
    path = cache_dir() / "xla"
    if "jax" not in sys.modules:
        os.environ["JAX_COMPILATION_CACHE_DIR"] = str(path)
        for name, value in _SETTINGS.items():
            os.environ.setdefault(name.upper(), str(value))
        return path
    import jax

    if jax.config.jax_compilation_cache_dir:
        return Path(jax.config.jax_compilation_cache_dir)
    jax.config.update("jax_compilation_cache_dir", str(path))
    for name, value in _SETTINGS.items():
        jax.config.update(name, value)
    return path
