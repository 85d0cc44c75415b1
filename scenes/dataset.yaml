# Synthetic segmentation and landmark data (`mscs-twin dataset --config scenes/dataset.yaml --count
# N --out DIR`): every sample is scenes/surgical_field.yaml (a skull in the opened head of a mouse)
# with the specimen, its pose and look, the head, the field, the light and the camera drawn from
# the ranges below (uniform; [low, high]; the pixel size log-uniform), keyed by (seed, index).
# The ranges are wide enough to cover real cameras: phones and stereo microscopes from 15 to 80 µm
# a pixel at the skull, the head pointing any way, any white balance, exposure, blur and JPEG.
# The test split's specimens are never in training: other procedural seeds and other strains.
seed: 1
base_scene: surgical_field.yaml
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
  rotation_deg: [6, 6, 10]
bone:
  pinkness: [0.6, 1.0]          # 0 dry ivory bone, 1 fresh bone with the blood showing through
  mottle: [0.15, 0.4]
  suture_contrast: [0.0, 0.25]
  suture_half_width_mm: [0.05, 0.12]
  vessels: [0, 6]
  blood_spots: [0, 6]
  specular: [0.15, 0.6]         # wet periosteum and saline: from a dull to a sharp sheen
  shininess: [30, 200]
  translucency: [0.5, 1.0]      # the brain's red-purple and vessels through the bone
  parietal_pallor: [0.2, 0.9]   # the parietal plates paler than the bone around them
  brain_vessels: [4, 18]
  suture_blood: [0.0, 0.4]
  dry_patches: [0.0, 0.15]
  blood_pools: [0, 4]
field:
  drill_probability: 0.25
  drill_x_mm: [-4, 4]
  drill_y_mm: [-5, 5]
  drill_height_mm: [0.2, 3.0]   # tip above bregma's height
  in_plane_deg: [-45, 45]       # the whole field turned about the camera axis (locate also
                                # tries the image upside down: the head may point up or down)
  holder_probability: 0.3       # ear bars and nose clamp
  background: [0.35, 0.95]      # the bench's grey level
  head:
    coats: [0.55, 0.35, 0.04, 0.06]  # weights of black, agouti, white, grey
    opening_x_mm: [3.8, 6.5]    # semi-axes of the scalp's opening
    opening_y_mm: [5.5, 9.5]
    opening_center_y_mm: [-3.5, 0.0]
    hair_angle_deg: [-25, 25]
    hair_length_mm: [1.5, 3.5]
    skin_edge_mm: [0.15, 0.8]
    whiskers: [0, 30]
camera:
  pixel_um: [15, 80]            # at the skull, log-uniform
  light_intensity: [0.55, 0.95]
  ambient: [0.03, 0.10]
  exposure: [0.6, 1.05]
  white_balance: [0.93, 1.07]   # red and blue gains: colour temperature and tint
  f_number: [8, 14]
  read_noise_e: [2, 20]
  jpeg_quality: [50, 98]
  defocus_probability: 0.15
  blur_px: [0.0, 2.0]
