# Thesis Ch. 8, Table 8.2: partial output feedback from small gains (the min-gain-norm case).
format: beamnlp-design/1
plant: experimental
controller:
  structure: partial
constraints:
  max_real: -2.5
objective: sensitivity
solver: reference
