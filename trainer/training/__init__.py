"""Training: the fit loop and its schedule, losses, logs and bare `trainer fit`'s recipe. Imports the
model, data, run and scoring rooms; never evaluation/, export/ or commands/."""
