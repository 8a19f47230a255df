# The thesis's 45 deg slewing manoeuvre from rest (Figs. 7.8-7.13, 7.19-7.22) with a
# partial-output-feedback gain set (7 gains, no strain-rate estimators).
name: slew45
plant: experimental
controller:
  gains: {G_sys: 0.6269307861836689, G_th: 0.6180812043546424, G_ST1: 2.407560088031861,
          G_ST2: -8.799649424807656, G_ST3: 3.898837758204557, G_thdot: 4.07624507834364,
          G_est_th: 19.93130816400773}
  g2: 10.0
manoeuvre: slew          # from rest, reference 45 deg
duration_s: 10.0
sample_rate_hz: 200.0
