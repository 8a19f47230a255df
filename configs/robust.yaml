# Issue 8: the controller a lab would run on the rig, deadband-robust and noise-robust at once.
# Law (README, "The robust law"): position gains on Thm and on low-passed ST1..ST3, a rate
# estimator on the pot only (no strain-rate estimation: the thesis's noise instability), and
# a third-order reference shaper so that the stiff loop does not saturate the amplifier.
# One multi-model NLP: every eigenvalue of every plant variant at Re <= -2.5, a stiff position
# loop, a bounded strain-noise H2 gain, then the minimum PI on the nominal plant.
format: beamnlp-design/1
name: robust
plant: experimental                          # the thesis-integral model (nominal, for the PI)
plants:                                      # the same gains must work on all of these
  - {preset: experimental, modes: {integrals: exact, count: 6}}
  - {preset: experimental, hub_damping: 0.36}                      # half the App. B value
  - {preset: experimental, hub_damping: 1.44}                      # twice
  - {preset: experimental, modes: {integrals: exact, count: 6}, hub_damping: 0.36}
  - {preset: experimental, modes: {integrals: exact, count: 6}, hub_damping: 1.44}
controller:
  structure: partial                         # Thm, ST1, ST2, ST3 position gains; estimator on Thm
  lowpass: [ST1, ST2, ST3]                   # x_c' = G_lp_c (m_c - x_c), fed back instead of m_c
  prefilter: {omega_rad_s: 4.0}              # theta_f = w^3/(s+w)^3 theta_ref, from theta(0)
constraints:
  max_real: -2.5
  # 0.28125 lb in of Coulomb torque over 0.5 deg (0.008727 rad) needs 32.2 lb in/rad; 40
  # leaves at most 0.40 deg
  min_stiffness: 40.0
  # strain noise to V_a (V rms per V/sqrt(Hz) on each gauge, 100 Hz sensor band); 40 keeps
  # the simulated V_a above 20 Hz near 0.025 V rms for 0.02 V rms noise plus 0.03 V hum, and
  # the noise-driven re-slips of the stuck hub rare enough for the beam to stay settled
  # (60 gives 0.03 V but ST1 misses 5 s in 3 of 8 noise seeds on the 20 deg test)
  max_noise_gain: 40.0
objective: sensitivity
solver: ipopt
gains:
  bounds: {G_lp_ST1: [5, 60], G_lp_ST2: [5, 60], G_lp_ST3: [5, 60], G_est_th: [0.5, 10]}
multistart: {count: 4, seed: 0}
