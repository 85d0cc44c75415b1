# The surgical field the segmentation dataset (scenes/dataset.yaml) draws its samples around: the
# rig of skull_sequence.yaml, a skull in the head holder (replaced per sample by a procedural
# individual or a micro-CT strain), skin flaps retracted over its sides with hair at their outer
# edges, the temporal muscles and fascia beside the vault, a drill, and the stage plate.
seed: 7
rig:
  convergence_distance_mm: 499.82
  convergence_half_angle_deg: 7.0
  lens: {focal_length_mm: 75.0, magnification: 0.175, f_number: 10.0}
  sensor: {width_px: 1920, height_px: 1080, pixel_pitch_um: 6.7313, binning: 2}
  noise: {enabled: true, full_well_e: 10000, read_noise_e: 5}
render:
  samples_per_pixel: 1
  ambient: 0.08
lights:
  - {type: ring, count: 8, radius_mm: 70, z_mm: 0, intensity: 0.8}
objects:
  - name: skull
    type: skull
    seed: 0
    pose: {translation_mm: [0, 0, 498.82], rotation_deg: [180, 0, 0]}
  # Temporal muscles with fascia, lateral to the vault and below the flaps.
  - name: muscle_left
    type: flap
    size_mm: [6, 22]
    thickness_mm: 1.0
    bend_radius_mm: 5
    pose: {translation_mm: [-7.5, -1, 500.8], rotation_deg: [180, 0, 0]}
    material: {texture: muscle, albedo: [0.5, 0.09, 0.08], fiber_angle_deg: 80, specular: 0.5, shininess: 60}
  - name: muscle_right
    type: flap
    size_mm: [6, 22]
    thickness_mm: 1.0
    bend_radius_mm: 5
    pose: {translation_mm: [7.5, -1, 500.8], rotation_deg: [180, 0, 0]}
    material: {texture: muscle, albedo: [0.5, 0.09, 0.08], fiber_angle_deg: 100, specular: 0.5, shininess: 60}
  # Skin flaps over the lateral edges of the vault (object +z faces the rig); the dataset sets
  # their texture to skin with hair on the outer edge.
  - name: flap_left
    type: flap
    size_mm: [5, 20]
    thickness_mm: 0.8
    bend_radius_mm: 6
    pose: {translation_mm: [-7.0, 0, 499.6], rotation_deg: [180, 0, 0]}
    material: {albedo: [0.86, 0.58, 0.52], albedo_dark: [0.6, 0.3, 0.28]}
  - name: flap_right
    type: flap
    size_mm: [5, 20]
    thickness_mm: 0.8
    bend_radius_mm: 6
    pose: {translation_mm: [7.0, 0, 499.6], rotation_deg: [180, 0, 0]}
    material: {albedo: [0.86, 0.58, 0.52], albedo_dark: [0.6, 0.3, 0.28]}
  # Head holder: ear bars either side and a nose clamp.
  - {name: ear_bar_left, type: box, size_mm: [10, 3, 3], pose: {translation_mm: [-13, 4, 500.5]}}
  - {name: ear_bar_right, type: box, size_mm: [10, 3, 3], pose: {translation_mm: [13, 4, 500.5]}}
  - {name: nose_clamp, type: box, size_mm: [8, 4, 2], pose: {translation_mm: [0, -16.5, 499.5]}}
  - name: drill
    type: drill
    radius_mm: 0.25
    length_mm: 15
    pose: {translation_mm: [0, 0, 497.0], rotation_deg: [180, 0, 0]}
  - name: plate
    type: plate
    size_mm: [90, 60]
    pose: {translation_mm: [0, 0, 507.5], rotation_deg: [180, 0, 0]}
    material: {texture: speckle, speckle_size_mm: 0.2, albedo: [0.55, 0.6, 0.65], albedo_dark: [0.1, 0.12, 0.14]}
