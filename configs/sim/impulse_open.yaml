# Open-loop response to an impulse at the tip (Figs. 7.3, 7.14): initial velocities that
# excite every mode; no feedback, Va = 0.
name: impulse_open
plant: experimental
controller: open_loop
manoeuvre: impulse
impulse: {tip_lb_s: 0.002}
duration_s: 5.0
sample_rate_hz: 500.0
