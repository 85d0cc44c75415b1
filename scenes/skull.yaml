# A procedural mouse skull (seed 1, an individual; seed 0 is the template) on a textured plate,
# seen by the paper's rig at 960x540 under a ring light.
#
# Distances: the lens (f = 75 mm, m = 0.175) focuses at d_w = f (1 + 1/m) = 503.57 mm from
# each perspective centre. This scene converges the optical axes at that distance, so
# convergence_distance_mm = d_w cos(7 deg) = 499.82 mm along rig z and the baseline follows as
# B = 2 d_w sin(7 deg) = 122.74 mm. (The paper's B = 135 mm with phi = 7 deg would converge at
# 549.7 mm instead: set rig.baseline_mm: 135 and drop convergence_distance_mm for that.)
seed: 1
rig:
  convergence_distance_mm: 499.82
  convergence_half_angle_deg: 7.0
  lens: {focal_length_mm: 75.0, magnification: 0.175, f_number: 10.0}
  sensor: {width_px: 1920, height_px: 1080, pixel_pitch_um: 6.7313, binning: 2}
  distortion: {k1: 0.0, k2: 0.0, k3: 0.0, p1: 0.0, p2: 0.0}
  defocus: {enabled: false}
  noise: {enabled: true, full_well_e: 10000, read_noise_e: 5}
render:
  samples_per_pixel: 1
  ambient: 0.08
lights:
  - {type: ring, count: 8, radius_mm: 70, z_mm: 0, intensity: 0.8}
objects:
  # Skull frame: +z dorsal (towards the rig), +y rostral; turned 180 deg about x to face the rig.
  # Bregma 1 mm above the convergence plane, so that the vault (it drops 1-3 mm away from
  # bregma) spans the disparity range around zero.
  - name: skull
    type: skull
    seed: 1
    pose: {translation_mm: [0, 0, 498.82], rotation_deg: [180, 0, 0]}
    material: {specular: 0.35, shininess: 60}
  - name: plate
    type: plate
    size_mm: [90, 60]
    pose: {translation_mm: [0, 0, 507.5], rotation_deg: [180, 0, 0]}
    material: {texture: speckle, speckle_size_mm: 0.2, albedo: [0.55, 0.6, 0.65], albedo_dark: [0.1, 0.12, 0.14]}
