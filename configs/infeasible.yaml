# A deliberately infeasible design: every eigenvalue left of -200 1/s with gains bounded to
# |G| <= 5 (estimators 0.001 ... 5). IPOPT must say `infeasible` (exit code 1), never `optimal`,
# and report the smallest max Re(lambda) it can reach.
format: beamnlp-design/1
plant: experimental
controller: {structure: full}
constraints:
  max_real: -200.0
objective: sensitivity
solver: ipopt
gains:
  bounds: {G_sys: [0.2, 5], G_th: [-5, 5], G_ST1: [-5, 5], G_ST2: [-5, 5], G_ST3: [-5, 5],
           G_thdot: [-5, 5], G_ST2dot: [-5, 5], G_ST3dot: [-5, 5],
           G_est_th: [0.001, 5], G_est_ST2: [0.001, 5], G_est_ST3: [0.001, 5]}
solver_options: {max_iter: 150}
