# A 15x8 calibration board; only its object is used (the tests set its pose), the rest is default.
rig: {baseline_mm: 1}
objects:
  - {type: checkerboard, squares: [15, 8], square_mm: 4, margin_mm: 4}
