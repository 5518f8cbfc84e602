"""The paper's experiments (Sec. 4 and 5.2) and the drop test, each a function
`run(backend, preset, out, ...)` returning its metrics, registered by name (`registry`) and run
by `jaxdem run <name> --backend --preset --out`. Importing this package registers them all, in
the order of the import below (the order `jaxdem run` lists them)."""

from . import drop, packing, column_collapse, triaxial, vertex_sweep  # noqa: F401, I001
from .registry import Scenario, get, names, register, registered, unregister

__all__ = ["Scenario", "get", "names", "register", "registered", "unregister"]
