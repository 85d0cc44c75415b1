# A 12x9 checkerboard under a ring light, without noise: detected corners vs the true ones.
seed: 3
rig:
  convergence_distance_mm: 499.82
  distortion: {k1: 0, k2: 0, k3: 0, p1: 0, p2: 0}
  noise: {enabled: false}
render: {samples_per_pixel: 64}
lights: [{type: ring, count: 8, radius_mm: 70, intensity: 1.0}]
objects:
  - name: board
    type: checkerboard
    squares: [12, 9]
    square_mm: 2.5
    margin_mm: 2.5
    pose: {translation_mm: [1.5, -0.7, 500.5], rotation_deg: [187, 6, 4]}
