# Min PI on the experimental preset with a peak-command bound: |V_a| <= 10 V along the linear
# closed-loop response to the thesis's 45 deg slew from rest (design/nlp_peak.py; docs/nlp.md,
# "Peak command"). Only max_real otherwise (the pre-issue-14 default): without the bound, min PI
# drives G_est_th onto the gain bound 100 and the slew's command to 15.8 V. (With the thesis's
# set of configs/experimental.yaml the command is already 6.3 V; the bound then guards it.)
format: beamnlp-design/1
name: experimental_vmax
plant: experimental
controller: {structure: full}
constraints:
  max_real: -2.5
  peak_command: {manoeuvre: slew, theta_deg: 45.0, v_max: 10.0, horizon_s: 2.0}
objective: sensitivity
solver: ipopt
