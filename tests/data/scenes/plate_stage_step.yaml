# A plate at the convergence distance, then 1 mm further: DESIGN.md's disparity and parallax.
rig: {convergence_distance_mm: 499.82, noise: {enabled: false}}
lights: [{type: point, position_mm: [0, 0, 0]}]
objects:
  - name: plate
    type: plate
    size_mm: [400, 400]
    pose: {translation_mm: [0, 0, 499.82], rotation_deg: [180, 0, 0]}
    stage_heights_mm: [0, -1]
