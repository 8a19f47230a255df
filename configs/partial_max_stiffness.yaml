# Thesis Ch. 8: partial output feedback (7 gains), maximum position-loop stiffness
# B1 G_sys G_th G_pot (lb in / rad) subject to Re(lambda) <= -2.5, with bounds a 10 V analog
# computer can realise (|G| <= 40, estimator gain <= 10 i.e. an estimator pole no faster than
# about -100 1/s). The stiffness decides the friction deadband: 0.28125 lb in / stiffness rad.
format: beamnlp-design/1
plant: experimental
controller: {structure: partial}
constraints:
  max_real: -2.5
objective: stiffness
solver: ipopt
gains:
  bounds: {G_th: [0, 40], G_ST1: [-40, 40], G_ST2: [-40, 40], G_ST3: [-40, 40],
           G_thdot: [-40, 40], G_est_th: [0.001, 10]}
multistart: {count: 4, seed: 1}
