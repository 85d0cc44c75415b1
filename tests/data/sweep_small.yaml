# A 2 x 2 sweep that runs in seconds a cell (tests: resume, shards, Slurm): depth map and corner
# parallax only, at a quarter of the default resolution (binning 8).
set: [rig.sensor.binning=8]
grid:
  - {key: rig.baseline_mm, values: [110, 135]}
  - {key: rig.convergence_half_angle_deg, values: [6, 8]}
cell:
  experiments: [depth_map]
requirements:
  - {name: "working distance 300-600 mm", metric: geometry.working_distance_mm, min: 300, max: 600}
  - {name: "depth RMSE below 0.5 mm", metric: depth_map.rmse_mm, max: 0.5}
best: {metric: depth_map.rmse_mm, goal: min}
