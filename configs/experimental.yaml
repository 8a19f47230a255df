# Thesis Ch. 7: experimental (torque-driven) system, full output feedback (11 gains),
# minimum normalised sensitivity subject to Re(lambda) <= -2.5, with the thesis's constraint
# set (as configs/thesis/*): estimator poles in the window and the lowest pair kept oscillatory.
format: beamnlp-design/1
name: experimental
plant: experimental
controller: {structure: full}
constraints:
  max_real: -2.5
  estimator_window: [-55, -35]   # the thesis's estimator poles sit at -37 ... -50
  min_imag_lowest: 0.8   # below the lowest published pair, 0.94 (Table 7.7)
objective: sensitivity
solver: ipopt
# Phase 1 (push every Re(lambda) 0.2 inside, ignoring the window, share and floor rows) hurts
# this set: from the default start IPOPT ended feasible at PI 4.3e4 with it and optimal at
# PI 27.41 without (the reference iterator: 32.45); from 6 starts 1 against 3 certified
# (docs/nlp.md, "Practical designs"). On configs/example.yaml phase 1 helps, so it keeps it.
solver_options: {phase1: false}
