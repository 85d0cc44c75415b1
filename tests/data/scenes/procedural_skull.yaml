# The procedural skull of seed 4 near the convergence point, without noise: its rendered labels.
rig: {convergence_distance_mm: 499.82, noise: {enabled: false}}
lights: [{type: point, position_mm: [0, 0, 0]}]
objects:
  - name: skull
    type: skull
    seed: 4
    pose: {translation_mm: [0.5, -0.3, 498.82], rotation_deg: [183, 2, 5]}
