"""The DEM engine (Stage 3, in progress): Model/State, rigid-body integration, the step,
Scene and Simulation."""
