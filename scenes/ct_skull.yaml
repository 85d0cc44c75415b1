# A real mouse skull: the C57BL/6J specimen of the Maga et al. 2017 micro-CT atlas
# (assets/mouse_ct, GPL-3.0), its bone isosurface extracted at load (Otsu threshold, 400k
# triangles) and put in the skull frame from its landmarks (13 = bregma, 16 = lambda). The dorsal
# vault carries the suture layout fitted to bregma and lambda; the rest of the skull is bone.
# The rig and lighting are those of scenes/skull.yaml.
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
  # Bregma 1 mm above the convergence plane, as in scenes/skull.yaml.
  - name: skull
    type: skull
    ct:
      volume: ../assets/mouse_ct/strains/C57BL6_J_.nii.gz
      landmarks: ../assets/mouse_ct/strains/C57BL6_J_.mrk.json
      bregma: "13"
      lambda: "16"
    pose: {translation_mm: [0, 0, 498.82], rotation_deg: [180, 0, 0]}
  # The plate below the whole skull (its base is about 7 mm below bregma).
  - name: plate
    type: plate
    size_mm: [90, 60]
    pose: {translation_mm: [0, 0, 507.5], rotation_deg: [180, 0, 0]}
    material: {texture: speckle, speckle_size_mm: 0.2, albedo: [0.55, 0.6, 0.65], albedo_dark: [0.1, 0.12, 0.14]}
