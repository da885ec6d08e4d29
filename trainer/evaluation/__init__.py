"""The eval protocol: which data, split and depth patterns `trainer eval` scores, and the hold-out of
a sensor's own returns for captures without ground truth. Imports the model, data, run and scoring
rooms; never training/, export/ or commands/."""
