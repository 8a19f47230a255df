# Thesis Ch. 7: experimental system, b = 2.5, full output feedback, objective sensitivity (reference iterator)
format: beamnlp-design/1
plant: experimental
controller:
  structure: full
constraints:
  max_real: -2.5
  estimator_window: [-55, -35]   # the thesis's estimator poles sit at -37 ... -50
  min_imag_lowest: 0.8   # below the lowest published pair, 0.94 (Table 7.7)
objective: sensitivity
solver: reference
