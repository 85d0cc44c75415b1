# A foreign skull mesh placed from its landmarks; the tests set its path, landmarks and dorsal.
rig: {convergence_distance_mm: 499.82, noise: {enabled: false}}
lights: [{type: point, position_mm: [0, 0, 0]}]
objects:
  - name: skull
    type: mesh
    units: um
    pose: {translation_mm: [0, 0, 498.82], rotation_deg: [180, 0, 0]}
    material: {texture: skull}
