# Blind diagnosis benchmark: DEVELOPMENT set. Tune the diagnosis on this one only.
name: dev
seed: 101
cases: 24
none: 4
pairs: 5
recording_noise: 0.002      # V rms on Thm, ST1..ST3 (the shared examples' level)
duration_s: 8.0
sample_rate_hz: 200.0
three_experiment_fraction: 0.3
