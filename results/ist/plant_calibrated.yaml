# written by beamnlp ist: the linear rig model calibrated on the prbs run
plant:
  name: ist-flexible-joint
  preset: example
  damping: none
  hub_damping: 0.0
  modal_zeta:
  - 0.043791004664654264
  - 0.013855704536164309
  modes:
    integrals: exact
    count: 2
  beam:
    length_in: 15.173228346456693
    EI_lb_in2: 127.99841576139701
    mass_per_length: 6.9e-05
    hub_inertia: 0.08513492872746038
  motor:
    drive: voltage
    input_gain: 2.8258435665748762
    back_emf: 2.3415536338962912
  instruments:
    pot_gain: 1.676295480195504
    half_thickness_in: 0.0156
    bridge_gain:
    - 0.0056147174415136425
    - 0.0056147174415136425
    - 0.0056147174415136425
    gauge_positions:
    - 0.0
    - 0.2164
    - 0.4964
