# mscs-twin sweep: baseline x convergence half-angle around the paper's rig (f = 75 mm,
# B = 135 mm, phi = 7 deg), before buying optics. Each cell keeps the specimen at the rig's
# convergence point (d_c = B / (2 tan phi)), refocuses the lens there and scales the exposure with
# the distance squared (follow), renders its own calibration targets, calibrates, and runs the
# step-height, resolution, depth-map and registration experiments and the reconstruction timing.
# The requirements are the paper's Table "Requirements for the 3D Vision System"; they only
# read the figures, so editing them reruns no cell. Paths here are relative to this file.
grid:
  - {key: rig.baseline_mm, values: [90, 112.5, 135, 157.5]}
  - {key: rig.convergence_half_angle_deg, values: [3, 5, 7, 12]}
follow: {specimen: true, focus: true, exposure: true}
cell:
  captures: 3               # noisy captures per stage step (the single experiments use 10)
  registration_frames: 3    # the first frames of the built-in 105-frame sequence
  registration_method: R+Cs+Co
requirements:
  - {name: "working distance 300-600 mm", metric: geometry.working_distance_mm, min: 300, max: 600}
  - {name: "field of view wider than 23 mm", metric: geometry.fov_width_mm, min: 23}
  - {name: "field of view taller than 12 mm", metric: geometry.fov_height_mm, min: 12}
  - {name: "accuracy better than 0.14 mm (step height, linear model)", metric: step_height.linear.rmse_mm, max: 0.14}
  - {name: "accuracy better than 0.14 mm (depth map)", metric: depth_map.rmse_mm, max: 0.14}
  - {name: "accuracy better than 0.14 mm (registration, same skull)", metric: registration.same_skull.e_t_mm, max: 0.14}
  - {name: "more than 10 frames/s (reconstruction)", metric: speed.reconstruct_fps, min: 10}
best: {metric: registration.same_skull.e_t_mm, goal: min}
