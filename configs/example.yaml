# Thesis Ch. 7: example (voltage-driven, back EMF 100) system, full output feedback,
# minimum normalised sensitivity subject to Re(lambda) <= -2.5.
format: beamnlp-design/1
name: example
plant: example
controller: {structure: full}
constraints:
  max_real: -2.5
objective: sensitivity
solver: ipopt
