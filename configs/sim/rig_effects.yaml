# The rig as Ch. 8 met it: hub friction with stiction, an amplifier limit, a small delay,
# strain-gauge noise with 60 Hz hum, six exact-integral beam modes as the true plant, the law
# sampled at 1 kHz; the log carries recording noise. The initial-displacement test V_a = -1.8 Thm
# - 14.6 w_th from 45 deg.
name: rig_effects
plant: experimental
controller:
  gains: {G_sys: 1.0, G_th: 1.8, G_thdot: 14.6, G_est_th: 4.0}
  g2: 10.0
initial: {theta_deg: 45.0}
duration_s: 10.0
sample_rate_hz: 200.0
control_rate_hz: 1000.0
seed: 1
recording_noise: {volts_rms: 0.002}
effects:
  coulomb_friction: {torque_lb_in: 0.28125, stiction_lb_in: 0.35}
  actuator_saturation: {volts: 10.0}
  time_delay: {seconds: 0.002}
  sensor_noise: {volts_rms: 0.01, hum_60hz_volts: 0.02}
  unmodelled_modes: {count: 6}
