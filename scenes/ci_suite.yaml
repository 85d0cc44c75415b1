# mscs-twin ci: the project's own pipeline as the first user of the runner (.ci/run).
# Each scenario renders a scene (cached by its hash), runs a command on its frames, scores what
# the command wrote against the exact ground truth and checks the thresholds. Placeholders:
# {left} {right} {labels} {frame} {calib} {calib_pinhole} {model} {out} {index} {sequence}
# {suite_dir} {mscs_twin}. Paths here are relative to this file.
cache_dir: ../out/ci_cache
timeout_s: 300
scenarios:
  # The dome on the plate (the built-in default scene): SGBM + refinement on the row-aligned pair.
  - name: dome_disparity
    command: "{mscs_twin} reconstruct --left {left} --right {right} --calib {calib} --out {out}"
    score: {type: disparity, estimate: "{out}/disparity.tiff"}
    thresholds:
      - {metric: disparity.rmse, max: 0.25}
      - {metric: disparity.bad_1.of_all, max: 0.08}
      - {metric: disparity.valid_fraction, min: 0.9}
  # The same pair in depth: the linear model's z against the exact one, after the constant d_e.
  - name: dome_depth
    command: "{mscs_twin} reconstruct --left {left} --right {right} --calib {calib} --out {out}"
    score: {type: depth, estimate: "{out}/depth_lm.tiff", frame_of: lm}
    thresholds:
      - {metric: depth.rmse, max: 0.06}
      - {metric: depth.valid_fraction, min: 0.9}
  # Lens distortion on both cameras: the compensation map has to take it out.
  - name: dome_depth_distorted
    set: ["rig.distortion={k1: -0.08, k2: 0.02}"]
    command: "{mscs_twin} reconstruct --left {left} --right {right} --calib {calib} --out {out}"
    score: {type: depth, estimate: "{out}/depth_lm.tiff", frame_of: lm}
    thresholds:
      - {metric: depth.rmse, max: 0.08}
  # Four times the read noise.
  - name: dome_disparity_noisy
    set: [rig.noise.read_noise_e=20]
    command: "{mscs_twin} reconstruct --left {left} --right {right} --calib {calib} --out {out}"
    score: {type: disparity, estimate: "{out}/disparity.tiff"}
    thresholds:
      - {metric: disparity.rmse, max: 0.35}
  # The step-height plate, 1 mm up the z-stage (frame 2): the linear model's depth over the plate.
  - name: step_plate_depth
    scene: step_plate.yaml
    frames: 3
    command: "{mscs_twin} reconstruct --left {left} --right {right} --calib {calib} --out {out}"
    score: {type: depth, estimate: "{out}/depth_lm.tiff", frame_of: lm, frame: 2}
    thresholds:
      - {metric: depth.rmse, max: 0.06}
      - {metric: depth.valid_fraction, min: 0.9}
  # A real skull: the C57BL/6J micro-CT specimen (assets/mouse_ct) in depth, over the whole frame:
  # the plate lies 8.7 mm below bregma, so the search range is widened (the default's 48 px reach
  # about 4 mm: 2.44 mm RMSE, 45 % valid). Measured: 0.175 mm RMSE, 89 % valid; the skull's steep
  # sides and the far plate, outside the calibrated steps, dominate the error.
  - name: ct_skull_depth
    scene: ct_skull.yaml
    command: >-
      {mscs_twin} reconstruct --left {left} --right {right} --calib {calib} --out {out}
      --min-disparity -64 --num-disparities 128
    score: {type: depth, estimate: "{out}/depth_lm.tiff", frame_of: lm}
    thresholds:
      - {metric: depth.rmse, max: 0.25}
      - {metric: depth.median_abs, max: 0.10}
      - {metric: depth.valid_fraction, min: 0.85}
  # The skull sequence: Cloud B from the rendered labels and R+Cs+Co per frame.
  - name: skull_registration
    scene: skull_sequence.yaml
    frames: 5
    skull_seed: 5
    per_frame: true
    command: >-
      {mscs_twin} reconstruct --left {left} --right {right} --calib {calib} --labels {labels}
      --out {out} && {mscs_twin} register --cloud {out}/cloud_b.ply --model {model}/cloud_a.ply
      --method R+Cs+Co --json {out}/pose.json
    score: {type: registration, estimate: "{out}/pose.json", frame_of: lm_desheared}
    thresholds:
      - {metric: registration.e_t_mm.mean, max: 0.15}
      - {metric: registration.success_fraction, min: 1}
  # The default segmenter on a skull frame.
  - name: skull_segmentation
    scene: skull_sequence.yaml
    command: "{mscs_twin} segment --image {left} --model {suite_dir}/../assets/segmenter/model.pt --out {out}/labels.png"
    score: {type: segmentation, estimate: "{out}/labels.png"}
    thresholds:
      - {metric: segmentation.miou, min: 0.5}
