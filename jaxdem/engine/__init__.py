"""The DEM engine: the scene builder and functional core (`scene`), the static Model and
dynamic State (`model`), the step (`step`, with the contact law's parts in `law`), rigid-body
integration (`rigid`), the runner (`runner`: capacities, neighbour list, compile cache) and
checkpoints (`checkpoint`). Geometry kernels live in `jaxdem.contact`."""

from .runner import Simulation, SimulationError
from .scene import Scene, build, functional
from .timestep import critical_dt, impact_overlap, lens_depth

__all__ = ["Scene", "Simulation", "SimulationError", "build", "critical_dt", "functional",
           "impact_overlap", "lens_depth"]
