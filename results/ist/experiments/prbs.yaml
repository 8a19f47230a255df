format: beamnlp-experiment/1
name: prbs
plant: ../plant_calibrated.yaml
controller: open_loop
initial:
  q:
  - -0.48353460626492123
  qdot:
  - 0.2184644305413823
reference:
  theta_deg: 0.0
data: prbs.csv
notes: 'IST flexible-joint rig, scope_data_PRBS.mat, samples from t = 9 s (start-up
  trim; t re-zeroed). Va = u, Thm = pot volts (theta = 34.18 deg/V), ST1 = gauge volts
  (alpha = -3.307 deg/V). ST1: 0 samples at the +-10 V rail, 0 excluded.'
