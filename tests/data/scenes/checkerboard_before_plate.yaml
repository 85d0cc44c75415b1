# checkerboard.yaml with strong distortion, 4 samples a pixel and a plate behind: GL vs Embree.
seed: 3
rig:
  convergence_distance_mm: 499.82
  distortion: {k1: 4.0, k2: -20.0, k3: 0, p1: 0.002, p2: -0.001}
  noise: {enabled: false}
render: {samples_per_pixel: 4}
lights: [{type: ring, count: 8, radius_mm: 70, intensity: 1.0}]
objects:
  - name: board
    type: checkerboard
    squares: [12, 9]
    square_mm: 2.5
    margin_mm: 2.5
    pose: {translation_mm: [1.5, -0.7, 500.5], rotation_deg: [187, 6, 4]}
  - name: plate
    type: plate
    size_mm: [120, 80]
    pose: {translation_mm: [0, 0, 512], rotation_deg: [180, 0, 0]}
