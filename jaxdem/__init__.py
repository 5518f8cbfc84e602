"""jaxdem: differentiable 3D DEM in JAX for polyhedral particles.

Stages live in sub-packages (shapes, geometry, data, ...). Importing `jaxdem` itself stays light
(no JAX), so worker processes of the exact-geometry pool start fast; it points JAX's cache of
compiled programs at ~/.cache/jaxdem/xla (`jaxdem.cache`).
"""

from .cache import enable_compile_cache

__version__ = "0.1.0"

enable_compile_cache()
