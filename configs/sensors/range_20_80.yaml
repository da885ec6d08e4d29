description: The paper's Range pattern, keep the central 20-80 % of valid depths.
model: range
params: {mode: percentile, low: 20.0, high: 80.0}
