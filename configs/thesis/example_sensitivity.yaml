# Thesis Ch. 7: example system, b = 2.5, full output feedback, objective sensitivity (reference iterator)
format: beamnlp-design/1
plant: example
controller:
  structure: full
constraints:
  max_real: -2.5
  estimator_window: [-55, -35]   # the thesis's estimator poles sit at -37 ... -50
  min_imag_lowest: 3.0   # below the lowest published pair, 3.34 (Table 7.2)
objective: sensitivity
solver: reference
