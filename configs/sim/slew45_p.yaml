# 45 deg slew with position feedback only (V_a = -1.8 Thm + r) on the rig with its
# 4.5 oz in hub friction: the hub sticks short of the reference (the deadband of Ch. 8).
name: slew45_p
plant: experimental
controller:
  gains: {G_sys: 1.0, G_th: 1.8}
manoeuvre: slew
duration_s: 10.0
sample_rate_hz: 200.0
effects:
  coulomb_friction: {torque_lb_in: 0.28125}
