format: beamnlp-experiment/1
name: saw
plant: ../plant_calibrated.yaml
controller: open_loop
initial:
  q:
  - -1.6486782358189482
  qdot:
  - -0.3204144981273447
reference:
  theta_deg: 0.0
data: saw.csv
excluded:
  ST1:
  - - 0
    - 852
notes: 'IST flexible-joint rig, scope_data_saw.mat, samples from t = 9 s (start-up
  trim; t re-zeroed). Va = u, Thm = pot volts (theta = 34.18 deg/V), ST1 = gauge volts
  (alpha = -3.307 deg/V). ST1: 727 samples at the +-10 V rail, 852 excluded (whole
  channel: it sits at the rail).'
