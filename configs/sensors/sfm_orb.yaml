description: >
  SfM/VIO-like points at the 500 strongest ORB keypoints with valid depth (VOID-500 density),
  1 % log-normal triangulation error; 1000 random points if fewer than 20 keypoints (OMNI-DC).
model: sfm
params: {detector: orb, n_points: 500, noise_rel: 0.01, fallback_points: 1000, min_keypoints: 20}
