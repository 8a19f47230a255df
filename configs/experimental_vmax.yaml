# configs/experimental.yaml (the thesis's constraint set, min PI) plus a peak-command bound:
# |V_a| <= 10 V along the linear closed-loop response to the thesis's 45 deg slew from rest
# (design/nlp_peak.py; docs/nlp.md "Peak command").
format: beamnlp-design/1
name: experimental_vmax
plant: experimental
controller: {structure: full}
constraints:
  max_real: -2.5
  estimator_window: [-55, -35]   # the thesis's estimator poles sit at -37 ... -50
  min_imag_lowest: 0.8   # below the lowest published pair, 0.94 (Table 7.7)
  peak_command: {manoeuvre: slew, theta_deg: 45.0, v_max: 10.0, horizon_s: 2.0}
objective: sensitivity
solver: ipopt
