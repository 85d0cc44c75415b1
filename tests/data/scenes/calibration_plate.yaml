# A plate facing the rig; only its object is used (the tests set its translation_mm).
rig: {baseline_mm: 1}
objects:
  - {type: plate, size_mm: [120, 80], pose: {rotation_deg: [180, 0, 0]}}
