# Thesis Ch. 7: example system, b = 2.5, full output feedback, objective gain_norm (reference iterator)
format: beamnlp-design/1
plant: example
controller:
  structure: full
constraints:
  max_real: -2.5
objective: gain_norm
solver: reference
