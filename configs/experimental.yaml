# Thesis Ch. 7: experimental (torque-driven) system, full output feedback (11 gains),
# minimum normalised sensitivity subject to Re(lambda) <= -2.5.
format: beamnlp-design/1
name: experimental
plant: experimental
controller: {structure: full}
constraints:
  max_real: -2.5
objective: sensitivity
solver: ipopt
