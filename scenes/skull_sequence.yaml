# The paper's registration experiment: 105 frames of a static skull held in a head holder, with
# skin flaps folded back over its sides, per-frame lighting flicker and sensor noise, and a
# drill tip moving across the view. Ground truth cam_left_from_skull per frame in poses.json.
seed: 7
sequence: {frames: 105, light_flicker: 0.03}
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
  # The individual: seed 5, the median of seeds 0-6 in same-skull error (README) under the
  # strain-fitted variation.
  - name: skull
    type: skull
    seed: 5
    pose: {translation_mm: [0, 0, 498.82], rotation_deg: [180, 0, 0]}
  # Skin flaps over the lateral edges of the vault (object +z faces the rig).
  - name: flap_left
    type: flap
    size_mm: [5, 20]
    thickness_mm: 0.8
    bend_radius_mm: 6
    pose: {translation_mm: [-7.0, 0, 499.6], rotation_deg: [180, 0, 0]}
  - name: flap_right
    type: flap
    size_mm: [5, 20]
    thickness_mm: 0.8
    bend_radius_mm: 6
    pose: {translation_mm: [7.0, 0, 499.6], rotation_deg: [180, 0, 0]}
  # Head holder: ear bars either side and a nose clamp.
  - {name: ear_bar_left, type: box, size_mm: [10, 3, 3], pose: {translation_mm: [-13, 4, 500.5]}}
  - {name: ear_bar_right, type: box, size_mm: [10, 3, 3], pose: {translation_mm: [13, 4, 500.5]}}
  - {name: nose_clamp, type: box, size_mm: [8, 4, 2], pose: {translation_mm: [0, -15.5, 499.5]}}
  # The drill tip sweeps over the right parietal towards a planned craniotomy and back.
  - name: drill
    type: drill
    radius_mm: 0.25
    length_mm: 15
    pose: {translation_mm: [0, 0, 497.0], rotation_deg: [180, 0, 0]}
    motion: {path_mm: [[8, 6, 0], [2.5, 2.0, 1.2], [2.0, 2.5, 1.3], [9, -5, 0]]}
  - name: plate
    type: plate
    size_mm: [90, 60]
    pose: {translation_mm: [0, 0, 507.5], rotation_deg: [180, 0, 0]}
    material: {texture: speckle, speckle_size_mm: 0.2, albedo: [0.55, 0.6, 0.65], albedo_dark: [0.1, 0.12, 0.14]}
