"""Scoring a model: depth metrics and least-squares alignment, per-package figures, and the loop
over datasets and depth patterns that `trainer eval` and training's validation share. Imports the
model, data and run rooms only."""
