# Thesis Ch. 8, the case it could not solve: partial output feedback (7 gains, no strain-rate
# estimators), minimum normalised sensitivity subject to Re(lambda) <= -2.5, with the thesis's
# constraint set (as configs/experimental.yaml and configs/thesis/chapter8_partial_*.yaml): the
# estimator pole in the window and the lowest pair kept oscillatory. Without the window, min PI
# drives G_est_th towards the gain bound (a random start ended at PI 32.06 with G_est_th 83.0,
# the estimator pole near -776), the old experimental default's failure (docs/nlp.md).
# Compare with Table 8.1 restricted (2.496, 0.7308, 2.556, 3.529, 1.740, 5.684, 2.232) and
# Table 8.2 (0.651, 0.4813, 7.979, 30.12, 21.20, 1.798, 3.389).
format: beamnlp-design/1
plant: experimental
controller: {structure: partial}
constraints:
  max_real: -2.5
  estimator_window: [-55, -35]   # the thesis's estimator poles sit at -37 ... -50
  min_imag_lowest: 0.8   # below the lowest published pair, 0.94 (Table 7.7)
objective: sensitivity
solver: ipopt
