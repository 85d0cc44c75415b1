# A plate facing the left camera squarely; the tests set rig.distortion and its translation_mm.
rig:
  convergence_distance_mm: 499.82
lights: [{type: point, position_mm: [0, 0, 0]}]
objects:
  - name: plate
    type: plate
    size_mm: [300, 300]
    pose: {rotation_deg: [180, 7, 0]}
