description: 500 random valid pixels (NYUv2 protocol; the paper's Sparse-Random on NYU).
model: random
params: {n_points: 500}
