# The bench field of the first segmenter (`mscs-twin dataset --config scenes/dataset_bench.yaml --count N --out DIR`):
# every sample is scenes/dataset_field.yaml with the specimen, its pose and look, the field, the
# light and the camera drawn from the ranges below (uniform; [low, high]), keyed by (seed, index).
# The test split's specimens are never in training: other procedural seeds and other strains.
seed: 1
base_scene: dataset_field.yaml
view: left            # left, right or both
image_format: png     # png (after the JPEG round trip) or jpeg
test_fraction: 0.15
specimens:
  ct_dir: ../assets/mouse_ct/strains   # <strain>.nii.gz and <strain>.mrk.json
  bregma: "13"
  lambda: "16"
  ct_fraction: 0.4
  train: {seeds: [1, 1000000], strains: [A_J_, BALB_CJ_, C3H_HEJ_, DBA_2J_]}
  test: {seeds: [1000000, 2000000], strains: [C57BL6_J_, FVB_NJ_]}
pose:                  # about the base scene's skull pose, uniform in [-v, v]
  shift_mm: [1.5, 1.5, 1.0]
  rotation_deg: [6, 6, 25]
bone:
  pinkness: [0.1, 1.0]          # 0 dry ivory bone, 1 fresh bone with the blood showing through
  mottle: [0.0, 0.35]
  suture_contrast: [0.2, 0.7]
  suture_half_width_mm: [0.05, 0.12]
  vessels: [2, 10]
  blood_spots: [0, 8]
  specular: [0.1, 0.8]          # wet bone and saline: from a dull to a sharp sheen
  shininess: [20, 150]
field:
  flap_x_mm: [6.3, 8.5]         # each skin flap's centre from the midline (5 mm wide)
  drill_probability: 0.6
  drill_x_mm: [-4, 4]
  drill_y_mm: [-5, 5]
  drill_height_mm: [0.2, 3.0]   # tip above bregma's height
camera:
  light_intensity: [0.5, 1.1]
  ambient: [0.03, 0.12]
  exposure: [0.75, 1.3]
  white_balance: [0.88, 1.12]   # red and blue gains
  f_number: [8, 14]
  read_noise_e: [2, 12]
  jpeg_quality: [60, 98]
  defocus_probability: 0.3
