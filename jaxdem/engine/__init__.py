"""The DEM engine (Stage 3, in progress): rigid-body integration so far."""
