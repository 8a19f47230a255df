# Thesis Ch. 8: partial output feedback (7 gains, no strain-rate estimators), started from the
# "robust" gains of Table 8.1 restricted to those 7 gains; objective sensitivity (both stages).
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
gains:
  start: {G_sys: 2.496, G_th: 0.7308, G_ST1: 2.556, G_ST2: 3.529, G_ST3: 1.740, G_thdot: 5.684, G_est_th: 2.232}
