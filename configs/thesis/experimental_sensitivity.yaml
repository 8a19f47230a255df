# Thesis Ch. 7: experimental system, b = 2.5, full output feedback, objective sensitivity (reference iterator)
format: beamnlp-design/1
plant: experimental
controller:
  structure: full
constraints:
  max_real: -2.5
objective: sensitivity
solver: reference
