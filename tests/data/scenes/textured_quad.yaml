# An OBJ quad with an image texture and labels by material; the test sets its path and image.
rig: {convergence_distance_mm: 499.82, noise: {enabled: false}}
lights: [{type: point, position_mm: [0, 0, 0]}]
objects:
  - name: quad
    type: mesh
    units: mm
    pose: {translation_mm: [0, 0, 499.82], rotation_deg: [180, 0, 0]}
    material: {texture: image, label: 0, labels_by_material: {bone: 5, suture: 2}}
