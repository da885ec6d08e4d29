description: VOID-150-like sparse VIO points (150 strongest FAST corners with valid depth, 1 % depth error).
model: sfm
params: {detector: fast, n_points: 150, noise_rel: 0.01}
