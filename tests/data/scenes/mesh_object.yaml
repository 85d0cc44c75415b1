# One mesh object, for the broken-mesh tests: each sets objects.0.path to the file it writes.
rig: {baseline_mm: 120}
objects:
  - type: mesh
