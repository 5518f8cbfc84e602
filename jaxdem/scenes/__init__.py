"""Small ready-made scenes (the paper's full experiments live in `scenarios/`)."""
