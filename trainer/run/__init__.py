"""One run: its config, the folder guard, checkpoints and training state, and the model built or
loaded from them. Imports the model and data rooms only."""
