"""The DEM engine (Stage 3): Model/State, rigid-body integration, the step,
Scene and Simulation."""
