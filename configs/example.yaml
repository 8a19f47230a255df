# Thesis Ch. 7: example (voltage-driven, back EMF 100) system, full output feedback,
# minimum normalised sensitivity subject to Re(lambda) <= -2.5, with the thesis's constraint
# set (as configs/thesis/*): estimator poles in the window and the lowest pair kept oscillatory.
format: beamnlp-design/1
name: example
plant: example
controller: {structure: full}
constraints:
  max_real: -2.5
  estimator_window: [-55, -35]   # the thesis's estimator poles sit at -37 ... -50
  min_imag_lowest: 3.0   # below the lowest published pair, 3.34 (Table 7.2)
objective: sensitivity
solver: ipopt
