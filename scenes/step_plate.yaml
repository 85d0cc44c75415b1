# The step-height target of the paper's first experiment in one piece: the default rig over a
# speckled plate on a z-stage, 0, 0.5 and 1 mm towards the rig in frames 0, 1 and 2.
seed: 1
rig:
  convergence_distance_mm: 499.82
  convergence_half_angle_deg: 7.0
  lens: {focal_length_mm: 75.0, magnification: 0.175, f_number: 10.0}
  sensor: {width_px: 1920, height_px: 1080, pixel_pitch_um: 6.7313, binning: 2}
  noise: {enabled: true, full_well_e: 10000, read_noise_e: 5}
render:
  ambient: 0.08
lights:
  - {type: ring, count: 8, radius_mm: 70, z_mm: 0, intensity: 0.8}
objects:
  - name: plate
    type: plate
    size_mm: [90, 60]
    stage_heights_mm: [0, 0.5, 1.0]
    pose: {translation_mm: [0, 0, 500.5], rotation_deg: [180, 0, 0]}
    material: {texture: speckle, speckle_size_mm: 0.2, albedo: [0.55, 0.6, 0.65], albedo_dark: [0.1, 0.12, 0.14]}
