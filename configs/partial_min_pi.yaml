# Thesis Ch. 8, the case it could not solve: partial output feedback (7 gains, no strain-rate
# estimators), minimum normalised sensitivity subject to Re(lambda) <= -2.5.
# Compare with Table 8.1 restricted (2.496, 0.7308, 2.556, 3.529, 1.740, 5.684, 2.232) and
# Table 8.2 (0.651, 0.4813, 7.979, 30.12, 21.20, 1.798, 3.389).
format: beamnlp-design/1
plant: experimental
controller: {structure: partial}
constraints:
  max_real: -2.5
objective: sensitivity
solver: ipopt
