# Thesis Ch. 8, Table 8.2: partial output feedback from small gains (the min-gain-norm case).
format: beamnlp-design/1
plant: experimental
controller:
  structure: partial
constraints:
  max_real: -2.5
  estimator_window: [-55, -35]   # the thesis's estimator poles sit at -37 ... -50
  min_imag_lowest: 0.8   # below the lowest published pair, 0.94 (Table 7.7)
objective: sensitivity
solver: reference
