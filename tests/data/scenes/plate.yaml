# The smallest valid scene: one plate 500 mm in front of the rig, for the reader's tests.
rig: {baseline_mm: 120}
objects:
  - type: plate
    pose: {translation_mm: [0, 0, 500]}
