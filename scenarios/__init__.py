"""The paper's experiments (Sec. 4 and 5.2), each a function `run(backend, preset, out, ...)`
returning its metrics, and `jaxdem run <name> --backend --preset --out`."""

SCENARIOS = ("packing", "column_collapse", "triaxial", "vertex_sweep")
PRESETS = ("quick", "paper")
