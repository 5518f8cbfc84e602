"""Small ready-made scenes, by name (`scene(name, **kw)` returns a ready Simulation; see
`registry`): clusters, drop, packed, settled (the packing at rest under exact geometry), collapse (the
packing flowing out of its opened box), collision and gradient. The paper's full experiments live in
`scenarios/`. Importing this package stays free of JAX: the builders import it when called."""

from . import clusters, collision, drop, flow, gradient, packed, settled  # noqa: F401  (each registers its scene)
from .registry import register_scene, scene, scene_names, unregister_scene

__all__ = ["register_scene", "scene", "scene_names", "unregister_scene"]
