# Issue 8, the alternative the report compares against: integral action on the angle instead of a
# stiff position loop (no min_stiffness), otherwise as configs/robust.yaml.
# (configs/robust.yaml: the controller a lab would run on the rig.)
# Integral action removes the steady-state error without a stiff loop, but with stiction it
# hunts: the report shows the friction limit cycle this gives on the rig.
format: beamnlp-design/1
name: robust_integral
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
  integral: true                             # x_I' = G_pot theta_ref - Thm, V_a += G_sys G_int x_I
  prefilter: {omega_rad_s: 4.0}              # theta_f = w^3/(s+w)^3 theta_ref, from theta(0)
constraints:
  max_real: -2.5
  # strain noise to V_a (V rms per V/sqrt(Hz) on each gauge, 100 Hz sensor band); 40 keeps
  # the simulated V_a above 20 Hz near 0.025 V rms for 0.02 V rms noise plus 0.03 V hum, and
  # the noise-driven re-slips of the stuck hub rare enough for the beam to stay settled
  # (60 gives 0.03 V but ST1 misses 5 s in 3 of 8 noise seeds on the 20 deg test)
  max_noise_gain: 40.0
objective: sensitivity
solver: ipopt
gains:
  bounds: {G_lp_ST1: [5, 60], G_lp_ST2: [5, 60], G_lp_ST3: [5, 60], G_est_th: [0.5, 10]}
  # where the search already went: the design a 5-start search (multistart count 4, seed 0,
  # 164 s) reached on 2026-12-17 (results/robust of that day), to three digits. From here IPOPT
  # certifies it (optimal, KKT residual 7e-10) in 16 iterations, ~2 s. The same five starts
  # with today's code end at PI 257 (feasible) or not converged after 500 iterations, each
  # 20-75 s: the limited-memory paths of this problem change with the last bits of a gradient.
  # It sits on the default gain bound of G_int (100); the report is about what integral
  # action does with stiction, not about this optimum.
  start: {G_sys: 1.0, G_th: 38.4, G_ST1: -2.76, G_ST2: -5.56, G_ST3: -4.96, G_thdot: -6.63,
          G_int: 100.0, G_est_th: 6.1, G_lp_ST1: 56.7, G_lp_ST2: 49.0, G_lp_ST3: 17.8}
multistart: {count: 0, seed: 0}
solver_options: {phase1: false}            # the start is feasible: no push inside first
