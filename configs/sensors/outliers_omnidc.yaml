description: OMNI-DC training outliers, p ~ U(0, 0.05) of points replaced by U(P10, P90) depths.
model: noise
params: {outlier_p: 0.0, outlier_p_max: 0.05}
