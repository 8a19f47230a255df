# configs/experimental.yaml on the exact 20-mode beam (docs/nlp.md, "Continuation in model order"):
# the same motor, instruments and constraint set; `beamnlp design` runs its starts on the 3-mode
# truncation of this plant and refines the best answer through 10 modes to all 20
# (solver_options.order_continuation: auto, the default; false designs the 20-mode plant directly).
format: beamnlp-design/1
name: experimental-20-modes
plant: {preset: experimental, modes: {integrals: exact, count: 20}}
controller: {structure: full}
constraints:
  max_real: -2.5
  estimator_window: [-55, -35]
  min_imag_lowest: 0.8
objective: sensitivity
solver: ipopt
solver_options: {phase1: false}
