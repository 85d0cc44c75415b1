# The registration experiment's sequence (skull_sequence.yaml) in the surgical field as real ones
# look: the same skull, rig, lighting flicker, noise and drill, the skull inside the opened head
# of a black mouse (fur, the cut skin, ears, whiskers, the muscles beside the vault) and living
# bone (translucent, the brain's vessels, blood in the sutures, dry patches, a pool of blood)
# instead of the flaps over dry bone. `mscs-twin experiment registration scenes/surgical_sequence.yaml`.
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
    appearance: {pinkness: 0.8, mottle: 0.25, suture_contrast: 0.3, translucency: 0.75,
                 brain_vessels: 10, suture_blood: 0.6, dry_patches: 0.08, blood_pools: 2}
    material: {specular: 0.4, shininess: 80}
    pose: {translation_mm: [0, 0, 498.82], rotation_deg: [180, 0, 0]}
  # The head around it, posed like the skull.
  - name: head
    type: head
    coat: black
    opening_mm: [5.5, 8.0]
    opening_center_mm: [0, -2.0]
    pose: {translation_mm: [0, 0, 498.82], rotation_deg: [180, 0, 0]}
  # Head holder: ear bars either side and a nose clamp.
  - {name: ear_bar_left, type: box, size_mm: [10, 3, 3], pose: {translation_mm: [-17, 4, 501.5]}}
  - {name: ear_bar_right, type: box, size_mm: [10, 3, 3], pose: {translation_mm: [17, 4, 501.5]}}
  - {name: nose_clamp, type: box, size_mm: [8, 4, 2], pose: {translation_mm: [0, -17.5, 500.5]}}
  # The drill tip sweeps over the right parietal towards a planned craniotomy and back.
  - name: drill
    type: drill
    radius_mm: 0.25
    length_mm: 15
    pose: {translation_mm: [0, 0, 497.0], rotation_deg: [180, 0, 0]}
    motion: {path_mm: [[8, 6, 0], [2.5, 2.0, 1.2], [2.0, 2.5, 1.3], [9, -5, 0]]}
  - name: plate
    type: plate
    size_mm: [160, 120]
    pose: {translation_mm: [0, 0, 507.5], rotation_deg: [180, 0, 0]}
    material: {texture: speckle, speckle_size_mm: 0.3, albedo: [0.78, 0.78, 0.75], albedo_dark: [0.5, 0.5, 0.48]}
