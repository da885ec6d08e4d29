description: OMNI-DC training sampling, N ~ U{100..2000} with density matching.
model: random
params: {n_points: 100, n_max: 2000, match_density: true}
