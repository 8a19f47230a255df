# Closed-loop response to the same tip impulse (Figs. 7.15-7.18), gains rounded to three
# significant digits as the analog computer's pots were set.
name: impulse_closed
plant: experimental
controller:
  gains: {G_sys: 0.6269307861836689, G_th: 0.6180812043546424, G_ST1: 2.407560088031861,
          G_ST2: -8.799649424807656, G_ST3: 3.898837758204557, G_thdot: 4.07624507834364,
          G_est_th: 19.93130816400773}
manoeuvre: impulse
impulse: {tip_lb_s: 0.002}
gain_rounding: 3
duration_s: 5.0
sample_rate_hz: 500.0
